"""Orbax checkpoints: a policy (parameters + what is needed to use them) and the whole TrainState.

Orbax writes every checkpoint into a temporary directory and renames it when complete, so a run killed
mid-save leaves the previous checkpoint intact (atomic); ``keep`` bounds how many are kept.
"""

from __future__ import annotations

import json
import os

import jax
import jax.numpy as jnp
import numpy as np
import orbax.checkpoint as ocp


def _abstract(tree):
    return jax.tree_util.tree_map(ocp.utils.to_shape_dtype_struct, tree)


def _uncommitted(tree):
    """Orbax restores arrays committed to a device; jitted functions return uncommitted ones, and jit's
    cache tells them apart, so restored state would compile the epoch twice. Hand back uncommitted copies."""
    return jax.tree_util.tree_map(lambda a: jnp.asarray(np.asarray(a)), tree)


def save_policy(path: str, params, meta: dict) -> str:
    """``path/params`` (Orbax) and ``path/policy.json`` (policy config, action statistics, suite, tasks)."""
    path = os.path.abspath(path)
    os.makedirs(path, exist_ok=True)
    ckpt = ocp.StandardCheckpointer()
    ckpt.save(os.path.join(path, "params"), params, force=True)
    ckpt.wait_until_finished()
    with open(os.path.join(path, "policy.json"), "w") as f:
        json.dump(meta, f, indent=1)
    return path


def load_policy_meta(path: str) -> dict:
    path = os.path.abspath(path)
    meta_file = os.path.join(path, "policy.json")
    if not os.path.exists(meta_file):
        raise FileNotFoundError(f"no policy checkpoint at {path!r} (missing policy.json); run the 'sft' stage "
                                "first or point ttrl.base at one")
    with open(meta_file) as f:
        return json.load(f)


def load_policy(path: str, like):
    """Parameters saved by ``save_policy``, restored into the structure of ``like`` (e.g. fresh init)."""
    path = os.path.abspath(path)
    return _uncommitted(ocp.StandardCheckpointer().restore(os.path.join(path, "params"), _abstract(like)))


class TrainCheckpoints:
    """The TrainState every N epochs, the last ``keep`` kept, with the host-side loop state beside it."""

    def __init__(self, directory: str, keep: int = 3):
        self.directory = os.path.abspath(directory)
        self._mgr = ocp.CheckpointManager(
            self.directory, options=ocp.CheckpointManagerOptions(max_to_keep=keep, create=True))

    def latest(self) -> int | None:
        return self._mgr.latest_step()

    def save(self, epoch: int, state, host: dict) -> None:
        self._mgr.save(epoch, args=ocp.args.Composite(state=ocp.args.StandardSave(state),
                                                      host=ocp.args.JsonSave(host)))
        self._mgr.wait_until_finished()

    def restore(self, like, epoch: int | None = None):
        epoch = self.latest() if epoch is None else epoch
        out = self._mgr.restore(epoch, args=ocp.args.Composite(state=ocp.args.StandardRestore(_abstract(like)),
                                                               host=ocp.args.JsonRestore()))
        return _uncommitted(out["state"]), out["host"]

    def close(self):
        self._mgr.close()

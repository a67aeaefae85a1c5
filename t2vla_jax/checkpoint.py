"""Orbax checkpoints: a policy (parameters + what is needed to use them) and the whole TrainState.

Orbax writes every checkpoint into a temporary directory and renames it when complete, so a run killed
mid-save leaves the previous checkpoint intact (atomic); ``keep`` bounds how many are kept. A kept
checkpoint that no longer restores (a file cut short or damaged on disk) is moved to
``<directory>/unrestorable/<epoch>`` with a one-line warning, and the previous one is restored instead.
"""

from __future__ import annotations

import json
import logging
import os
import shutil
import sys
import warnings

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


def params_like(policy, spec):
    """The shapes and dtypes of ``policy.init(key, spec)`` without running it: a restore needs nothing else,
    and initialising the small policy eagerly takes ~17 s on a 2-core CPU (this, 0.1 s)."""
    return jax.eval_shape(lambda key: policy.init(key, spec), jax.random.PRNGKey(0))


def load_policy(path: str, like):
    """Parameters saved by ``save_policy``, restored into the structure of ``like`` (``params_like``, or
    any parameters of the same structure)."""
    path = os.path.abspath(path)
    return _uncommitted(ocp.StandardCheckpointer().restore(os.path.join(path, "params"), _abstract(like)))


class CheckpointError(ValueError):
    """No kept checkpoint of a run restores; the message names the folder."""


def _first_line(e: BaseException, limit: int = 200) -> str:
    """The first line of the root cause (Orbax wraps TensorStore's precise error in a generic one that
    dumps the whole TensorStore spec)."""
    while e.__cause__ is not None:
        e = e.__cause__
    line = (str(e).strip().splitlines() or [""])[0].strip() or type(e).__name__
    return line if len(line) <= limit else line[:limit - 3] + "..."


class _Quiet:
    """Orbax logs a damaged file at length; the caller reports one line instead."""

    _NAMES = ("absl", "orbax")

    def __enter__(self):
        self._levels = [(lg, lg.level) for lg in map(logging.getLogger, self._NAMES)]
        for lg, _ in self._levels:
            lg.setLevel(logging.CRITICAL)
        return self

    def __exit__(self, *exc):
        for lg, level in self._levels:
            lg.setLevel(level)
        return False


def _abandoned_read(unraisable) -> bool:
    code = getattr(unraisable.object, "cr_code", None)
    if code is not None and f"{os.sep}orbax{os.sep}" in code.co_filename:
        return True
    # their TensorStore reads finish later and call back into Orbax's closed event loop
    return isinstance(unraisable.exc_value, RuntimeError) and str(unraisable.exc_value) == "Event loop is closed"


def _not_an_orbax_task(record: logging.LogRecord) -> bool:
    """False for asyncio's "Task exception was never retrieved" (or "destroyed but pending") of an Orbax
    read, and its "Future exception was never retrieved" of the TensorStore read beneath it (whose report
    names no Orbax file, only the TensorStore spec)."""
    message = record.getMessage()
    return f"{os.sep}orbax{os.sep}" not in message and not (
        "exception was never retrieved" in message and "tensorstore_spec" in message)


def _mute_abandoned_reads() -> None:
    """A failed restore leaves Orbax's other reads pending. Each reports its own copy of the error (a
    screenful of TensorStore spec) when it is collected, as late as interpreter exit: as an unraisable
    exception of its coroutine, as "Event loop is closed" from its TensorStore callback (through the
    unraisable hook or sys.excepthook), as asyncio's "Task exception was never retrieved", or, for a read
    never started, as "coroutine ... was never awaited". Drop those reports (and pass every other one on)."""
    previous = sys.unraisablehook
    if not getattr(previous, "_orbax_reads_muted", False):
        def hook(unraisable):
            if not _abandoned_read(unraisable):
                previous(unraisable)

        hook._orbax_reads_muted = True
        sys.unraisablehook = hook
    previous_except = sys.excepthook
    if not getattr(previous_except, "_orbax_reads_muted", False):
        # TensorStore reports a callback's error through PyErr_Print, that is sys.excepthook
        def except_hook(kind, value, tb):
            if not (isinstance(value, RuntimeError) and str(value) == "Event loop is closed"):
                previous_except(kind, value, tb)

        except_hook._orbax_reads_muted = True
        sys.excepthook = except_hook
    logging.getLogger("asyncio").addFilter(_not_an_orbax_task)  # added once: a filter list holds no duplicates
    # a read never started warns "coroutine ... was never awaited" when collected; CPython reports that
    # through this function of the warnings module (a hook since 3.8), given the coroutine itself
    previous_warn = getattr(warnings, "_warn_unawaited_coroutine", None)
    if previous_warn is not None and not getattr(previous_warn, "_orbax_reads_muted", False):
        def warn_unawaited(coro):
            code = getattr(coro, "cr_code", None)
            if code is None or f"{os.sep}orbax{os.sep}" not in code.co_filename:
                previous_warn(coro)

        warn_unawaited._orbax_reads_muted = True
        warnings._warn_unawaited_coroutine = warn_unawaited


class TrainCheckpoints:
    """The TrainState every N epochs, the last ``keep`` kept, with the host-side loop state beside it."""

    UNRESTORABLE = "unrestorable"

    def __init__(self, directory: str, keep: int = 3, warn=print):
        self.directory = os.path.abspath(directory)
        self.keep = keep
        self._warn = warn
        self._mgr = self._manager()

    def _manager(self):
        with _Quiet():  # a damaged _CHECKPOINT_METADATA is logged here; restoring reports what matters
            return ocp.CheckpointManager(
                self.directory, options=ocp.CheckpointManagerOptions(max_to_keep=self.keep, create=True))

    def latest(self) -> int | None:
        return self._mgr.latest_step()

    def steps(self) -> list[int]:
        return sorted(self._mgr.all_steps())

    def save(self, epoch: int, state, host: dict) -> None:
        self._mgr.save(epoch, args=ocp.args.Composite(state=ocp.args.StandardSave(state),
                                                      host=ocp.args.JsonSave(host)))
        self._mgr.wait_until_finished()

    def _restore(self, epoch: int, like):
        out = self._mgr.restore(epoch, args=ocp.args.Composite(state=ocp.args.StandardRestore(_abstract(like)),
                                                               host=ocp.args.JsonRestore()))
        return _uncommitted(out["state"]), out["host"]

    def restore(self, like, epoch: int | None = None):
        """The state and host dict of ``epoch``, or else of the latest checkpoint that restores: each newer
        one that fails is reported in one line and moved to ``unrestorable/`` (so that the resumed run can
        save those epochs again). Raises CheckpointError when none restores (nothing is moved then)."""
        if epoch is not None:
            return self._restore(epoch, like)
        steps = self.steps()[::-1]
        if not steps:
            raise CheckpointError(f"no checkpoint in {self.directory}")
        failed = []
        # before the first attempt: a failing read's TensorStore callbacks can report before its exception
        # reaches the except clause below
        _mute_abandoned_reads()
        for i, step in enumerate(steps):
            try:
                with _Quiet():
                    out = self._restore(step, like)
            except Exception as e:  # Orbax, TensorStore and JSON errors alike: the file is what is wrong
                failed.append(step)
                then = f"trying epoch {steps[i + 1]}" if i + 1 < len(steps) else "no earlier checkpoint is kept"
                self._warn(f"[checkpoint] WARNING: epoch {step} ({os.path.join(self.directory, str(step))}) does "
                           f"not restore: {_first_line(e)}; {then}")
                continue
            if failed:
                self._set_aside(failed, step)
            return out
        raise CheckpointError(f"no checkpoint in {self.directory} restores (epochs {', '.join(map(str, steps))} "
                              "tried); pass overwrite=true to start the run again, or choose another run_dir")

    def _set_aside(self, steps, restored: int) -> None:
        self._mgr.close()
        aside = os.path.join(self.directory, self.UNRESTORABLE)
        os.makedirs(aside, exist_ok=True)
        for step in steps:
            dest = os.path.join(aside, str(step))
            n = 1
            while os.path.exists(dest):  # an earlier fallback set this epoch aside already
                n += 1
                dest = os.path.join(aside, f"{step}.{n}")
            shutil.move(os.path.join(self.directory, str(step)), dest)
        self._warn(f"[checkpoint] restored epoch {restored}; epoch {', '.join(map(str, steps))} moved to {aside}")
        self._mgr = self._manager()

    def close(self):
        self._mgr.close()

"""Helper run in a subprocess by test_pipeline.test_multi_device_matches_single_device:
``XLA_FLAGS=--xla_force_host_platform_device_count=4 python tests/_multidevice_epoch.py BASE_DIR OUT.npz ARGS...``
runs one T²VLA epoch with the rollout batch sharded over all devices and saves what it computed."""

import sys

import numpy as np

import t2vla_jax  # noqa: F401
import jax

from envs.env import make_suite
from t2vla_jax import checkpoint, ttrl
from t2vla_jax.actions import ActionStats
from t2vla_jax.config import load_config
from t2vla_jax.policies import make_policy


def main():
    base, out, overrides = sys.argv[1], sys.argv[2], sys.argv[3:]
    cfg = load_config(None, overrides)
    env = make_suite(cfg.env.suite, tasks=cfg.env.tasks)[0]
    policy = make_policy(cfg.policy)
    meta = checkpoint.load_policy_meta(base)
    like = policy.init(jax.random.PRNGKey(0), {k: (tuple(v[0]), v[1]) for k, v in {
        "image": ((32, 32, 3), np.uint8), "proprio": ((6,), np.float32), "instruction": ((20,), np.int32)}.items()})
    params = checkpoint.load_policy(base, like)
    tr = ttrl.Trainer(cfg, env, policy, ActionStats.from_json(meta["action_stats"]), mesh=ttrl.default_mesh())
    new, metrics, extras = tr.epoch(tr.init_state(params, cfg.seed))
    leaves = {f"param_{i}": np.asarray(x) for i, x in enumerate(jax.tree_util.tree_leaves(new.params))}
    np.savez(out, n_devices=len(jax.devices()), reward=np.asarray(extras["reward"]),
             advantage=np.asarray(extras["advantage"]), confidence=np.asarray(extras["confidence"]), **leaves)


if __name__ == "__main__":
    main()

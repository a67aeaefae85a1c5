"""Rollout throughput of the MJX suites: control steps per second (each = 5 physics substeps at 20 Hz).

    python benchmarks/rollout_throughput.py                               # GPU defaults: 1024 and 4096 envs
    python benchmarks/rollout_throughput.py --envs 32 128 --steps 20      # a CPU-sized run

For each suite, batch size and mode it jits one ``lax.scan`` of ``--steps`` vmapped ``env.step`` calls and
reports the compile time (first call) and the median of --repeats timed calls (``block_until_ready``),
each from a fresh batch of resets. Modes: ``physics`` (random actions, no camera), ``camera`` (random
actions, the 32 x 32 ray camera every step), ``policy`` (camera + a random-weights conv/MLP policy that
maps the observation to the action, so the network is in the loop).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import time

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))

import t2vla_jax  # noqa: E402,F401  (JAX set-up first)
import flax.linen as nn  # noqa: E402
import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402

from envs.env import ManipulationEnv  # noqa: E402
from envs.tasks import SUITES  # noqa: E402


class RandomPolicy(nn.Module):
    """A small conv + MLP with random weights: stands in for a VLA's cost in the loop."""

    @nn.compact
    def __call__(self, obs):
        x = obs["image"].astype(jnp.float32) / 255.0
        x = nn.relu(nn.Conv(16, (3, 3), strides=2)(x))
        x = nn.relu(nn.Conv(32, (3, 3), strides=2)(x))
        x = x.reshape(x.shape[:-3] + (-1,))
        x = jnp.concatenate([x, obs["proprio"]], -1)
        x = nn.relu(nn.Dense(128)(x))
        return jnp.tanh(nn.Dense(7)(x))


def make_rollout(env: ManipulationEnv, n_envs: int, steps: int, mode: str):
    policy = RandomPolicy()
    observe = mode != "physics"

    def rollout(key, params):
        k_reset, k_act = jax.random.split(key)
        state = jax.vmap(env.reset)(jax.random.split(k_reset, n_envs))

        def body(state, k):
            if mode == "policy":
                action = policy.apply(params, state.obs)
            else:
                action = jax.random.uniform(k, (n_envs, 7), minval=-1, maxval=1)
            state = jax.vmap(lambda s, a: env.step(s, a, observe=observe))(state, action)
            return state, state.metrics["success"].mean()

        state, succ = jax.lax.scan(body, state, jax.random.split(k_act, steps))
        return succ.sum() + state.pipeline_state.qpos.sum()

    return jax.jit(rollout), policy


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--suites", nargs="+", default=list(SUITES), choices=list(SUITES))
    p.add_argument("--envs", nargs="+", type=int, default=[1024, 4096])
    p.add_argument("--modes", nargs="+", default=["physics", "camera", "policy"],
                   choices=["physics", "camera", "policy"])
    p.add_argument("--steps", type=int, default=50)
    p.add_argument("--image", type=int, default=32)
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--json", default=None)
    args = p.parse_args(argv)
    dev = jax.devices()[0]
    print(f"# jax {jax.__version__} on {dev.platform}: {getattr(dev, 'device_kind', '')}", flush=True)
    rows = []
    for suite in args.suites:
        env = ManipulationEnv(suite, image_size=args.image)
        for n in args.envs:
            for mode in args.modes:
                fn, policy = make_rollout(env, n, args.steps, mode)
                dummy = {"image": jnp.zeros((1, args.image, args.image, 3), jnp.uint8), "proprio": jnp.zeros((1, 6))}
                params = policy.init(jax.random.PRNGKey(0), dummy)
                t0 = time.perf_counter()
                fn(jax.random.PRNGKey(0), params).block_until_ready()
                compile_s = time.perf_counter() - t0
                times = []
                for r in range(args.repeats):
                    t0 = time.perf_counter()
                    fn(jax.random.PRNGKey(r + 1), params).block_until_ready()
                    times.append(time.perf_counter() - t0)
                # The reset inside the call is timed too; it is one step's worth of work, included honestly.
                sec = statistics.median(times)
                row = dict(suite=suite, envs=n, mode=mode, steps_per_s=n * args.steps / sec, compile_s=compile_s,
                           seconds=sec)
                rows.append(row)
                print(f"{suite:>8} {n:>6} envs {mode:>8}: {row['steps_per_s']:10.0f} control steps/s "
                      f"(compile+first call {compile_s:5.1f} s)", flush=True)
    print(f"\n{'suite':>8} | {'envs':>6} | {'mode':>8} | {'ctrl steps/s':>12} | {'compile s':>9}")
    for r in rows:
        print(f"{r['suite']:>8} | {r['envs']:>6} | {r['mode']:>8} | {r['steps_per_s']:12.0f} | {r['compile_s']:9.1f}")
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"jax": jax.__version__, "device": str(dev), "rows": rows}, f, indent=1)


if __name__ == "__main__":
    main()

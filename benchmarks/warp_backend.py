"""MJX's two physics backends on our scenes: JAX (the default) and MuJoCo Warp (``impl="warp"``; NVIDIA GPUs, or the CPU with warp-clang).

    python benchmarks/warp_backend.py --suites spatial object --envs 4096 --json out.json   # on the GPU
    python benchmarks/warp_backend.py --suites goal --envs 8 --steps 10 --impls jax          # a CPU smoke run

For each suite and backend it builds the suite's scene (``envs.env.ManipulationEnv``, no camera), puts a batch
of ``--envs`` worlds at the qpos of one ``env.reset`` draw (key 0), and jits one ``lax.scan`` of ``--steps`` control steps
(``SUBSTEPS`` physics steps each, random actuator targets within their ranges, the same sequence for both
backends). It reports the compile time (first call), control steps/s (median of ``--repeats`` later calls,
``block_until_ready``), and, once both have run, how far Warp's final ``qpos`` lies from the JAX backend's after the same
steps (a check that both simulate the same scene, not a test of equality: contact solvers differ). Warp's
contact and constraint buffers are sized per world (``--contacts-per-world``, ``--constraints-per-world``).
A backend that fails to build or run is reported with its error, and the others still run; the JSON is written
after every measurement, so a run cut by a time limit keeps what it reached.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import time
import traceback

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))

import t2vla_jax  # noqa: E402,F401  (JAX set-up first)
import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
from mujoco import mjx  # noqa: E402

from envs.env import ManipulationEnv  # noqa: E402
from envs.tasks import SUITES  # noqa: E402


def make_batch(env: ManipulationEnv, impl: str, n_envs: int, args) -> tuple[mjx.Model, mjx.Data]:
    """The backend's model and ``n_envs`` worlds at the qpos of ``env.reset(PRNGKey(0))`` (one drawn task and start
    state, the same in every world; velocities and controls start at zero)."""
    m = env.mj_model
    mx = mjx.put_model(m, impl=impl)
    state = env.reset(jax.random.PRNGKey(0))
    qpos = np.asarray(state.pipeline_state.qpos)
    extra = {} if impl == "jax" else {"naconmax": args.contacts_per_world * n_envs,
                                      "njmax": args.constraints_per_world}

    def one(_):
        d = mjx.make_data(m, impl=impl, **extra)
        return d.replace(qpos=jnp.asarray(qpos, d.qpos.dtype))

    data = jax.jit(jax.vmap(one))(jnp.arange(n_envs))
    return mx, data


def make_unroll(env: ManipulationEnv, mx: mjx.Model, substeps: int, steps: int):
    lo = jnp.asarray(env.mj_model.actuator_ctrlrange[:, 0], jnp.float32)
    hi = jnp.asarray(env.mj_model.actuator_ctrlrange[:, 1], jnp.float32)

    def unroll(data, key):
        def control_step(d, k):
            ctrl = jax.random.uniform(k, d.ctrl.shape, minval=lo, maxval=hi).astype(d.ctrl.dtype)
            d = d.replace(ctrl=ctrl)
            d = jax.lax.fori_loop(0, substeps, lambda _, x: jax.vmap(mjx.step, (None, 0))(mx, x), d)
            return d, None

        data, _ = jax.lax.scan(control_step, data, jax.random.split(key, steps))
        return data.qpos

    return jax.jit(unroll)


def measure(env, impl, n_envs, args) -> dict:
    t0 = time.perf_counter()
    mx, data = make_batch(env, impl, n_envs, args)
    jax.block_until_ready(data)
    build_s = time.perf_counter() - t0
    unroll = make_unroll(env, mx, env.physics["substeps"], args.steps)
    key = jax.random.PRNGKey(1)
    t0 = time.perf_counter()
    qpos = jax.block_until_ready(unroll(data, key))
    compile_s = time.perf_counter() - t0
    times = []
    for _ in range(args.repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(unroll(data, key))
        times.append(time.perf_counter() - t0)
    run_s = statistics.median(times)
    return {"build_s": round(build_s, 2), "compile_s": round(compile_s, 2), "run_s": round(run_s, 4),
            "control_steps_per_s": round(n_envs * args.steps / run_s),
            "physics_steps_per_s": round(n_envs * args.steps * env.physics["substeps"] / run_s),
            "finite": bool(np.isfinite(np.asarray(qpos)).all()), "_qpos": np.asarray(qpos)}


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--suites", nargs="+", default=list(SUITES), choices=list(SUITES))
    p.add_argument("--envs", nargs="+", type=int, default=[4096])
    p.add_argument("--impls", nargs="+", default=["jax", "warp"], choices=["jax", "warp"])
    p.add_argument("--steps", type=int, default=50, help="control steps per timed call")
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--contacts-per-world", type=int, default=64)
    p.add_argument("--constraints-per-world", type=int, default=512)
    p.add_argument("--json", default=None)
    args = p.parse_args(argv)
    for name, v in (("--envs", min(args.envs)), ("--steps", args.steps), ("--repeats", args.repeats),
                    ("--contacts-per-world", args.contacts_per_world),
                    ("--constraints-per-world", args.constraints_per_world)):
        if v < 1:
            p.error(f"{name} must be >= 1, got {v}")
    dev = jax.devices()[0]
    out = {"device": f"{dev.platform}:{getattr(dev, 'device_kind', '')}", "jax": jax.__version__,
           "steps": args.steps, "repeats": args.repeats, "rows": []}
    print(f"device {out['device']}", flush=True)
    for suite in args.suites:
        env = ManipulationEnv(suite, camera_enabled=False)
        for n in args.envs:
            final_qpos = {}
            for impl in args.impls:
                row = {"suite": suite, "envs": n, "impl": impl}
                try:
                    r = measure(env, impl, n, args)
                    final_qpos[impl] = r.pop("_qpos")
                    row.update(r)
                except Exception as e:  # report and go on: one backend failing must not lose the others
                    row["error"] = f"{type(e).__name__}: {e}"[:2000]
                    traceback.print_exc()
                out["rows"].append(row)
                if len(final_qpos) == 2:
                    diff = np.abs(final_qpos["warp"] - final_qpos["jax"])
                    out["rows"][-1]["max_abs_qpos_diff_warp_vs_jax"] = float(diff.max())
                    out["rows"][-1]["median_abs_qpos_diff_warp_vs_jax"] = float(np.median(diff))
                print(json.dumps(out["rows"][-1]), flush=True)
                if args.json:
                    with open(args.json, "w") as f:
                        json.dump(out, f, indent=1)
    print("\n| suite | envs | backend | compile s | control steps/s | max abs qpos diff, Warp vs JAX |")
    print("| --- | ---: | --- | ---: | ---: | ---: |")
    for r in out["rows"]:
        print(f"| {r['suite']} | {r['envs']} | {r['impl']} | {r.get('compile_s', '-')} | "
              f"{r.get('control_steps_per_s', r.get('error', '-')[:80])} | {r.get('max_abs_qpos_diff_warp_vs_jax', '-')} |")


if __name__ == "__main__":
    main()

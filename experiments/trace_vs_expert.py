"""Where does a base's gripper go, against the scripted expert, on one task's fixed evaluation states?

Both start from the same evaluation state: the greedy policy (the base's decoding rule unless
``--decode``) and the expert at one fixed pace (``--pace``; the demonstrations were drawn at 0.9-1.0).
For each episode it reports the *landing point*, the gripper's xy the first time it comes below
``--land-z`` (m), relative to the task's first object A, and whether the simulation went non-finite;
``--steps`` also prints both paths step by step for the first episode. A policy that lands where the
expert does but fails has a grasp or push problem; one that lands elsewhere has an aim problem, and the
direction of the miss says which (e.g. between two tasks' landing points: it blends them).

    python -m experiments.trace_vs_expert --base bases/goal_discrete_full --task push_blue_block_left --inits 8 \
        --json docs/measurements/trace/goal_push_blue_block_left.json
"""
import argparse
import json
import os
import sys
import time

import t2vla_jax  # noqa: F401  (JAX set-up first)
from t2vla_jax.bases import load_standalone as load_base


def landing(ee, land_z):
    """Index of the first step with the gripper below ``land_z`` (or -1), for one (T, 3) path."""
    import numpy as np

    low = np.flatnonzero(ee[:, 2] < land_z)
    return int(low[0]) if low.size else -1


def main(argv=None):
    import jax
    import jax.numpy as jnp
    import numpy as np

    from envs.expert import rollout_expert
    from t2vla_jax.evaluate import n_chunks_for
    from t2vla_jax.rollout import rollout

    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--base", required=True)
    p.add_argument("--task", required=True, help="a task name of the base's suite")
    p.add_argument("--inits", type=int, default=8, help="fixed evaluation states (1..50)")
    p.add_argument("--pace", type=float, default=0.95, help="the expert's pace factor (0 < pace <= 1)")
    p.add_argument("--land-z", type=float, default=0.06, help="height (m) below which the gripper has landed")
    p.add_argument("--decode", default=None, help="override a discrete base's decoding rule")
    p.add_argument("--execute", type=int, default=None,
                   help="actions of each chunk executed before re-planning (default: the whole chunk)")
    p.add_argument("--steps", action="store_true", help="print both paths of the first episode")
    p.add_argument("--json", default=None)
    args = p.parse_args(argv)
    if not 1 <= args.inits <= 50:
        p.error(f"--inits must be in 1..50, got {args.inits}")
    if not 0 < args.pace <= 1:
        p.error(f"--pace must be in (0, 1], got {args.pace}")

    meta, policy, env, params, stats = load_base(args.base, decode=args.decode)
    names = [t.name for t in env.suite.tasks]
    if args.task not in names:
        p.error(f"--task must be one of {names}, got {args.task!r}")
    t = names.index(args.task)
    a_ent = int(env.task_arrays["plan_a"][t, 0])
    horizon = int(env.tasks.horizon[t])
    n = args.inits
    tasks, inits = jnp.full((n,), t, jnp.int32), jnp.arange(n, dtype=jnp.int32)
    resets = jax.random.split(jax.random.PRNGKey(0), n)
    n_chunks = n_chunks_for(env, args.execute or policy.horizon, None)

    @jax.jit
    def run_policy(params):
        state = jax.vmap(env.reset_to)(resets, tasks, inits)
        _, rec = rollout(env, policy, params, stats, state, jax.random.PRNGKey(0), n_chunks=n_chunks, greedy=True,
                         execute=args.execute)
        return rec["success"], rec["ee"]

    @jax.jit
    @jax.vmap
    def run_expert(init, key):
        traj = rollout_expert(env, key, t, init, horizon, speed_range=(args.pace, args.pace))[1]
        return traj["success"], traj["ee"]

    @jax.jit
    def object_xy():
        state = jax.vmap(env.reset_to)(resets, tasks, inits)
        return jax.vmap(lambda d: env.entity_state(d)[0][a_ent, :2])(state.pipeline_state)

    t0 = time.time()
    p_succ, p_ee = (np.asarray(x)[:, :horizon] for x in run_policy(params))
    e_succ, e_ee = (np.asarray(x) for x in run_expert(inits, jax.random.split(jax.random.PRNGKey(1), n)))
    obj = np.asarray(object_xy())
    rows = []
    for e in range(n):
        row = {"init": e, "object_xy": obj[e].round(4).tolist()}
        for who, succ, ee in (("expert", e_succ, e_ee), ("policy", p_succ, p_ee)):
            k = landing(ee[e], args.land_z)
            row[who] = {"success": bool(succ[e].any()), "non_finite": bool(~np.isfinite(ee[e]).all()),
                        "landing_step": k,
                        "landing_dxy": (ee[e, k, :2] - obj[e]).round(4).tolist() if k >= 0 else None}
        rows.append(row)
    print(f"{args.task}: {n} states, {time.time() - t0:.0f} s; landing = first step below z {args.land_z} m, "
          "xy relative to the object\n")
    print("| state | expert: success, landing step, dx, dy (mm) | policy: success, landing step, dx, dy (mm) | policy non-finite |")
    print("| ---: | --- | --- | --- |")
    fmt = lambda r: (f"{'yes' if r['success'] else 'no'}, {r['landing_step']}, "  # noqa: E731
                     + (", ".join(f"{1000 * v:+.0f}" for v in r["landing_dxy"]) if r["landing_dxy"] else "-"))
    for r in rows:
        print(f"| {r['init']} | {fmt(r['expert'])} | {fmt(r['policy'])} | {'yes' if r['policy']['non_finite'] else ''} |")
    summary = {}
    for who in ("expert", "policy"):
        d = np.asarray([r[who]["landing_dxy"] for r in rows if r[who]["landing_dxy"] is not None])
        summary[who] = {"success": float(np.mean([r[who]["success"] for r in rows])),
                        "non_finite": int(sum(r[who]["non_finite"] for r in rows)),
                        "landing_dxy_median_mm": (np.median(d, 0) * 1000).round(1).tolist() if len(d) else None}
        print(f"\n{who}: success {100 * summary[who]['success']:.0f}%, non-finite {summary[who]['non_finite']}, "
              f"median landing dx, dy {summary[who]['landing_dxy_median_mm']} mm", end="")
    print()
    if args.steps:
        print("\n| step | expert xyz | policy xyz |\n| ---: | --- | --- |")
        for s in range(0, min(horizon, 64), 4):
            print(f"| {s} | {e_ee[0, s].round(3).tolist()} | {p_ee[0, s].round(3).tolist()} |")
    if args.json:
        os.makedirs(os.path.dirname(args.json) or ".", exist_ok=True)
        dev = jax.devices()[0]
        with open(args.json, "w") as f:
            json.dump({"command": "python -m experiments.trace_vs_expert " + " ".join(argv or sys.argv[1:]),
                       "base": args.base, "task": args.task, "pace": args.pace, "land_z": args.land_z, "execute": args.execute,
                       "decode": args.decode or meta["policy"].get("decode"),
                       "device": f"{dev.platform} {getattr(dev, 'device_kind', '')}", "jax": jax.__version__,
                       "summary": summary, "episodes": rows}, f, indent=1)
    return summary


if __name__ == "__main__":
    main()

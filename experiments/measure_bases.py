"""Greedy success of shipped bases on both sets of fixed initial states, each by its own rule.

    python -m experiments.measure_bases [--bases bases/spatial_discrete_full ...] [--inits 50] --out FILE.json

Every base is evaluated on the selection states and on the evaluation states (``envs.tasks.STATE_SETS``)
with one compiled program, by its recorded greedy rule (decode, execute), LIBERO's protocol: per-task and
overall success with Wilson 95% intervals. ``python -m experiments.record_base_sets FILE.json`` writes
them into ``bases/bases.json``.
"""

from __future__ import annotations

import argparse
import glob
import json
import os
import time

import t2vla_jax  # noqa: F401  (JAX set-up first)


def measure(path: str, inits: int) -> dict:
    import numpy as np

    from envs.tasks import STATE_SET_OFFSETS
    from t2vla_jax.bases import load_standalone as load_base
    from t2vla_jax import evaluate

    meta, policy, env, params, stats = load_base(path)
    run = evaluate.make_evaluator(env, policy, stats, n_inits=inits)
    out = {"base": path, "suite": meta["suite"], "decode": getattr(policy, "decode", None),
           "execute": policy.executed, "inits": inits}
    for name, offset in STATE_SET_OFFSETS.items():
        t0 = time.time()
        success = np.asarray(run(params, offset=offset)[0])
        s = evaluate.summarize(success, list(env.suite.task_names), inits, env.suite.name)
        out[name] = {**s["overall"], "tasks": {k: v["rate"] for k, v in s["tasks"].items()},
                     "eval_s": round(time.time() - t0, 1)}
        print(f"{path} {name}: {100 * s['overall']['rate']:.1f}% [{100 * s['overall']['ci95'][0]:.1f}, "
              f"{100 * s['overall']['ci95'][1]:.1f}] ({out[name]['eval_s']} s)", flush=True)
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--bases", nargs="+", default=None, help="base folders (default: every bases/*/ with a policy.json)")
    p.add_argument("--inits", type=int, default=50, help="fixed states per task and set (1..50)")
    p.add_argument("--out", required=True)
    args = p.parse_args(argv)
    if not 1 <= args.inits <= 50:
        p.error(f"--inits must be in 1..50, got {args.inits}")
    bases = args.bases or sorted(os.path.dirname(f) for f in glob.glob("bases/*/policy.json"))
    missing = [b for b in bases if not os.path.exists(os.path.join(b, "policy.json"))]
    if missing:
        p.error(f"no policy.json in {missing}")
    import jax

    rows = []
    for b in bases:
        rows.append(measure(b, args.inits))
        with open(args.out, "w") as f:  # after every base: a cut run keeps what it measured
            json.dump({"device": jax.devices()[0].device_kind, "date": time.strftime("%Y-%m-%d"), "rows": rows}, f, indent=1)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

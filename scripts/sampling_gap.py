"""Success of a base policy decoded greedily (what evaluation measures) and sampled at the temperatures
test-time RL rolls out with (what the update improves), on the same fixed evaluation states.

    python scripts/sampling_gap.py --base bases/spatial_discrete_full --inits 10 --temperatures 1.0 1.6

A large gap means gains of the sampled policy need not show in the greedy evaluation (docs/RESULTS.md).
"""
import argparse
import json
import os
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
import t2vla_jax  # noqa: E402,F401  (JAX set-up first)


def main(argv=None):
    import jax
    import numpy as np

    from envs.env import make_suite, observation_spec
    from t2vla_jax import checkpoint, evaluate
    from t2vla_jax.actions import ActionStats
    from t2vla_jax.config import PolicyConfig
    from t2vla_jax.policies import make_policy

    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--base", required=True, help="a policy folder written by calibrate or the sft stage")
    p.add_argument("--inits", type=int, default=50, help="fixed initial states per task")
    p.add_argument("--temperatures", type=float, nargs="+", default=[1.0, 1.6])
    p.add_argument("--seeds", type=int, default=1, help="sampling seeds per temperature")
    p.add_argument("--max-steps", type=int, default=None)
    p.add_argument("--out", default=None, help="write the results as JSON here")
    args = p.parse_args(argv)

    meta = checkpoint.load_policy_meta(args.base)
    env, _ = make_suite(meta["suite"], image_size=meta["image_size"], tasks=meta["tasks"])
    policy = make_policy(PolicyConfig(**meta["policy"]))
    spec = observation_spec(meta["image_size"])
    params = checkpoint.load_policy(args.base, policy.init(jax.random.PRNGKey(0), spec))
    stats = ActionStats.from_json(meta["action_stats"])
    kw = dict(n_inits=args.inits, max_steps=args.max_steps)
    rows = []

    def record(mode, success, seconds):
        k, n = int(np.sum(success)), int(np.size(success))
        lo, hi = evaluate.wilson_interval(k, n)
        rows.append({"mode": mode, "successes": k, "episodes": n, "rate": k / n, "ci95": [lo, hi],
                     "seconds": round(seconds, 1)})
        print(f"{mode:16} {100 * k / n:5.1f}%  [{100 * lo:.1f}, {100 * hi:.1f}]  ({n} episodes, {seconds:.0f} s)",
              flush=True)

    t0 = time.time()
    record("greedy", np.asarray(evaluate.make_evaluator(env, policy, stats, **kw)(params)[0]), time.time() - t0)
    sampler = evaluate.make_evaluator(env, policy, stats, sample=True, **kw)
    for temperature in args.temperatures:
        for seed in range(args.seeds):
            t0 = time.time()
            success = np.asarray(sampler(params, temperature, jax.random.PRNGKey(seed))[0])
            record(f"T={temperature:g} seed {seed}", success, time.time() - t0)
    result = {"base": args.base, "suite": meta["suite"], "inits": args.inits, "backend": jax.default_backend(),
              "device": str(jax.devices()[0].device_kind), "rows": rows}
    if args.out:
        with open(args.out, "w") as f:
            json.dump(result, f, indent=1)
    return result


if __name__ == "__main__":
    main()

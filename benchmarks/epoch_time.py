"""Wall time of one T²VLA epoch, split into rollout / scoring (confidence + pool + DTW + reward) / update,
plus compile time, at the paper's shapes by default (16 groups x 8 rollouts, the suite's full horizon).

    python benchmarks/epoch_time.py --suite spatial --size small            # paper shapes
    python benchmarks/epoch_time.py --suite goal --groups 2 --group-size 4   # CPU-sized

Each phase is its own jitted function (so the split adds a host round trip per phase; the full epoch is
timed as the single jitted function the trainer runs). Compile time is the first call of the full epoch
(the persistent compilation cache is off). Times are medians of ``--repeats`` calls after a warm-up.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time

os.environ["T2VLA_NO_COMPILE_CACHE"] = "1"

import t2vla_jax  # noqa: E402,F401
import jax  # noqa: E402


def main(argv=None):
    from scaling_curve import build_trainer, median_time  # the scaling curve's set-up and timing

    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--suite", default="spatial")
    p.add_argument("--policy", default="discrete", choices=["discrete", "flow"])
    p.add_argument("--size", default="small")
    p.add_argument("--groups", type=int, default=16)
    p.add_argument("--group-size", type=int, default=8)
    p.add_argument("--max-steps", type=int, default=None)
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--out", default=None, help="write the result as JSON here")
    args = p.parse_args(argv)
    tr, state, _ = build_trainer(args.suite, args.policy, args.size, args.groups, args.group_size, args.max_steps)

    result = {
        "suite": args.suite, "policy": args.policy, "size": args.size, "rollouts": tr.n_rollouts,
        "max_steps": tr.t_max, "backend": jax.default_backend(), "device": str(jax.devices()[0].device_kind),
        "jax": jax.__version__, "host": platform.node(), "cpus": os.cpu_count(),
    }

    def record(**values):
        # Each figure is printed and written as soon as it is measured, so a run cut short by a time
        # limit still reports what it reached (the whole benchmark compiles four functions).
        result.update({k: round(v, 4) for k, v in values.items()})
        print(json.dumps(values), flush=True)
        if args.out:
            with open(args.out, "w") as f:
                json.dump(result, f, indent=1)

    t0 = time.perf_counter()
    jax.block_until_ready(tr.epoch(state))
    record(compile_s=time.perf_counter() - t0)
    epoch_s = median_time(lambda: tr.epoch(state), args.repeats)
    record(epoch_s=epoch_s, epochs_300_min=300 * epoch_s / 60)

    roll = jax.jit(tr.rollout_phase)
    score = jax.jit(tr.scoring_phase)
    upd = jax.jit(tr.update_phase)
    rec = jax.block_until_ready(roll(state))
    rollout_s = median_time(lambda: roll(state), args.repeats)
    record(rollout_s=rollout_s, control_steps_per_s=tr.n_rollouts * tr.t_max / rollout_s)
    _, s, aux = jax.block_until_ready(score(state, rec))
    scoring_s = median_time(lambda: score(state, rec), args.repeats)
    record(scoring_s=scoring_s)
    jax.block_until_ready(upd(state, rec, aux["chunk_mask"], s.advantage))
    update_s = median_time(lambda: upd(state, rec, aux["chunk_mask"], s.advantage), args.repeats)
    record(update_s=update_s)
    compile_s = result["compile_s"]
    print(json.dumps(result, indent=1))
    print(f"\n{'phase':10} {'seconds':>9}\n{'rollout':10} {rollout_s:9.3f}\n{'scoring':10} {scoring_s:9.3f}\n"
          f"{'update':10} {update_s:9.3f}\n{'epoch':10} {epoch_s:9.3f}\n{'compile':10} {compile_s:9.1f}")


if __name__ == "__main__":
    main()

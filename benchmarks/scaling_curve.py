"""The scaling curve of the T²VLA epoch: wall time and control steps/s against rollouts per epoch, one
shape after another in one process, on whatever device JAX sees.

    python benchmarks/scaling_curve.py --suite spatial --size small --rollouts 128 256 512 1024 2048 4096 8192
    python benchmarks/scaling_curve.py --suite goal --size tiny --rollouts 8 16 32 --max-steps 32   # CPU-sized

Each shape is ``rollouts / group-size`` groups of ``--group-size`` rollouts; the epoch is the trainer's
single jitted function (rollout, scoring, update), timed as the median of ``--repeats`` calls after its
first (compiling) call, with the persistent compilation cache off. The result is written after every shape
(JSON, and a plot of epoch time and control steps/s with the ideal flat line), so a run cut short by a time
limit keeps what it reached. ``latency_bound_up_to`` is the largest shape whose epoch costs at most twice
the smallest one's: below it, more rollouts are nearly free.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import time

os.environ["T2VLA_NO_COMPILE_CACHE"] = "1"

import t2vla_jax  # noqa: E402,F401  (JAX set-up first)
import jax  # noqa: E402
import numpy as np  # noqa: E402


def build_trainer(suite, policy_kind, size, groups, group_size, max_steps=None, env=None):
    """A trainer at the given shape around a randomly initialised policy (the epoch's cost does not depend on
    the weights) and action statistics of uniform actions; ``env`` is reused across shapes when given."""
    from envs.env import make_suite, observation_spec
    from t2vla_jax.actions import ActionStats
    from t2vla_jax.config import load_config
    from t2vla_jax.policies import make_policy
    from t2vla_jax.ttrl import Trainer

    over = [f"env.suite={suite}", f"policy.kind={policy_kind}", f"policy.size={size}", f"ttrl.groups={groups}",
            f"ttrl.group_size={group_size}"] + ([f"env.max_steps={max_steps}"] if max_steps else [])
    cfg = load_config(None, over)
    env = env if env is not None else make_suite(suite)[0]
    policy = make_policy(cfg.policy)
    params = policy.init(jax.random.PRNGKey(0), observation_spec(cfg.env.image_size))
    acts = np.random.default_rng(0).uniform(-1, 1, (512, 7))
    acts[:, 3:5] = 0
    tr = Trainer(cfg, env, policy, ActionStats.from_actions(acts))
    return tr, tr.init_state(params, 0), env


def median_time(fn, repeats):
    """The median wall time of ``repeats`` calls of ``fn``, each waited for (``block_until_ready``)."""
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(fn())
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def time_epoch(tr, state, repeats):
    """(compile_s, epoch_s): the first call (compile and one run) and the median of ``repeats`` later calls."""
    compile_s = median_time(lambda: tr.epoch(state), 1)
    return compile_s, median_time(lambda: tr.epoch(state), repeats)


def latency_bound_up_to(points):
    """The largest rollouts per epoch whose epoch time is at most twice the smallest shape's."""
    base = min(points, key=lambda p: p["rollouts"])["epoch_s"]
    return max(p["rollouts"] for p in points if p["epoch_s"] <= 2 * base)


def plot(result, path):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    pts = result["points"]
    n = [p["rollouts"] for p in pts]
    fig, (a, b) = plt.subplots(1, 2, figsize=(10, 3.8))
    a.plot(n, [p["epoch_s"] for p in pts], "o-", label="epoch")
    a.plot(n, [pts[0]["epoch_s"]] * len(n), "k:", label="flat (ideal)")
    a.plot(n, [2 * pts[0]["epoch_s"]] * len(n), "k--", lw=0.8, label="2x the smallest")
    a.set(ylim=(0, None), xlabel="rollouts per epoch", ylabel="seconds per epoch")
    b.plot(n, [p["control_steps_per_s"] for p in pts], "o-")
    b.set(ylim=(0, None), xlabel="rollouts per epoch", ylabel="control steps / s (whole epoch)")
    for ax in (a, b):
        ax.set_xscale("log", base=2)
        ax.set_xticks(n, [str(x) for x in n])
        ax.minorticks_off()
        ax.grid(True, alpha=0.3)
    a.legend(fontsize=8)
    fig.suptitle(f"{result['suite']}, {result['policy']} {result['size']}, {result['max_steps']} steps, "
                 f"{result['device']}", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def merge(paths, out):
    parts = [json.load(open(f)) for f in paths]
    keys = ("suite", "policy", "size", "group_size", "device", "max_steps")
    differ = [k for k in keys if len({str(q.get(k)) for q in parts}) > 1]
    if differ:
        raise SystemExit(f"--merge: the results differ in {differ}; merge only one suite, policy and device")
    result = dict(parts[0], sources=[os.path.basename(f) for f in paths],
                  repeats=sorted({q["repeats"] for q in parts}))
    result["points"] = sorted((pt for q in parts for pt in q["points"]), key=lambda pt: pt["rollouts"])
    result["latency_bound_up_to"] = latency_bound_up_to(result["points"])
    with open(out, "w") as f:
        json.dump(result, f, indent=1)
    plot(result, os.path.splitext(out)[0] + ".png")
    print(f"{len(result['points'])} shapes -> {out}; epoch at most 2x the smallest shape's up to "
          f"{result['latency_bound_up_to']} rollouts per epoch")


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--suite", default="spatial")
    p.add_argument("--policy", default="discrete", choices=["discrete", "flow"])
    p.add_argument("--size", default="small")
    p.add_argument("--rollouts", type=int, nargs="+", default=[128, 256, 512, 1024, 2048, 4096, 8192])
    p.add_argument("--group-size", type=int, default=8)
    p.add_argument("--max-steps", type=int, default=None, help="horizon (default: the suite's)")
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--out", default="scaling_curve.json", help="JSON result; the plot goes beside it (.png)")
    p.add_argument("--merge", nargs="+", default=None, metavar="JSON",
                   help="measure nothing: merge these results of one suite and policy (e.g. calls cut short by a "
                        "time limit) into --out and plot them")
    args = p.parse_args(argv)
    if args.merge:
        return merge(args.merge, args.out)
    bad = [r for r in args.rollouts if r <= 0 or r % args.group_size]
    if bad:
        p.error(f"--rollouts must be positive multiples of --group-size ({args.group_size}); got {bad}")
    result = {"suite": args.suite, "policy": args.policy, "size": args.size, "group_size": args.group_size,
              "backend": jax.default_backend(), "device": str(jax.devices()[0].device_kind), "jax": jax.__version__,
              "host": platform.node(), "cpus": os.cpu_count(), "repeats": args.repeats, "points": []}
    env = None
    for n in sorted(args.rollouts):
        tr, state, env = build_trainer(args.suite, args.policy, args.size, n // args.group_size, args.group_size,
                                       args.max_steps, env)
        compile_s, epoch_s = time_epoch(tr, state, args.repeats)
        point = {"rollouts": n, "groups": n // args.group_size, "compile_s": round(compile_s, 3),
                 "epoch_s": round(epoch_s, 4), "control_steps_per_s": round(n * tr.t_max / epoch_s, 1)}
        result["max_steps"] = tr.t_max
        result["points"].append(point)
        result["latency_bound_up_to"] = latency_bound_up_to(result["points"])
        print(json.dumps(point), flush=True)
        with open(args.out, "w") as f:
            json.dump(result, f, indent=1)
        plot(result, os.path.splitext(args.out)[0] + ".png")
        del tr, state
    print(f"epoch at most 2x the smallest shape's up to {result['latency_bound_up_to']} rollouts per epoch")


if __name__ == "__main__":
    main()

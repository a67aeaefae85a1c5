"""Why a base policy fails its pick-and-place tasks: each greedy episode sorted into one outcome.

For every task whose first plan step is ``pick_place A -> B``, an episode (greedy decoding, the fixed
evaluation states) is, in this order of checks:

  success        the task's predicate held at some step (LIBERO's rule);
  lifted         A was raised >= 3 cm but the task did not succeed (dropped, misplaced, wrong place);
  wrong object   another movable object was raised >= 3 cm, A was not;
  reached        the fingers came down to A (gripper within 1.5 cm of A in xy, <= 5 cm above it) and
                 nothing was lifted: a missed or slipped grasp;
  not reached    the gripper never came down to A.

``closest_mm`` is the gripper's closest xy approach to A while low, per outcome (median): millimetres of
aim error are what a better view of the scene could remove.

    python -m experiments.failure_modes --base bases/goal_discrete_full --inits 20 \
        --json docs/measurements/failure_modes/goal_discrete_full.json
"""
import json
import os
import time

import t2vla_jax  # noqa: F401  (JAX set-up first)
from experiments.base_loading import (LIFT_M, REACH_XY_M, greedy_episodes, low_xy_distance,
                                      parse_base_args, pick_place_tasks)
from t2vla_jax.bases import load_standalone as load_base

OUTCOMES = ("success", "lifted", "wrong object", "reached", "not reached")


def classify(success, ee, obj_pos, target):
    """Outcome index (OUTCOMES) and the closest low xy approach (m) of one episode.

    success (T,) bool; ee (T, 3) gripper origin; obj_pos (T, n_movable, 3); target: A's movable index."""
    import numpy as np

    lift = obj_pos[:, :, 2].max(0) - obj_pos[0, :, 2]  # (n_movable,)
    closest = float(low_xy_distance(ee, obj_pos[:, target]).min())
    others = np.delete(lift, target)
    if success.any():
        return 0, closest
    if lift[target] >= LIFT_M:
        return 1, closest
    if others.size and others.max() >= LIFT_M:
        return 2, closest
    return (3 if closest <= REACH_XY_M else 4), closest


def main(argv=None):
    import jax
    import numpy as np

    args = parse_base_args(__doc__, argv)
    meta, policy, env, params, stats = load_base(args.base)
    ta = env.task_arrays
    movable_of = {e: i for i, e in enumerate(j for j, o in enumerate(env.suite.objects) if o.movable)}
    picks = pick_place_tasks(env)
    if not picks:
        raise SystemExit(f"suite {meta['suite']!r} has no task that starts with pick_place")

    t0 = time.time()
    tasks, rec, obj = greedy_episodes(env, policy, params, stats, picks, args.inits)
    success, ee, obj = np.asarray(rec["success"]), np.asarray(rec["ee"]), np.asarray(obj)
    horizon = np.asarray(env.tasks.horizon)[np.asarray(tasks)]
    result = {"base": args.base, "suite": meta["suite"], "inits": args.inits, "decode": meta["policy"].get("decode"),
              "device": f"{jax.devices()[0].platform} {getattr(jax.devices()[0], 'device_kind', '')}",
              "seconds": round(time.time() - t0, 1), "tasks": {}}
    print(f"{len(tasks)} episodes in {time.time() - t0:.0f} s\n")
    print("| task | " + " | ".join(OUTCOMES) + " | closest approach, mm (median: reached / not reached) |")
    print("| --- |" + " ---: |" * (len(OUTCOMES) + 1))
    for k, t in enumerate(picks):
        target = movable_of[int(ta["plan_a"][t, 0])]
        rows = [classify(success[e, :h], ee[e, :h], obj[e, :h], target)
                for e, h in zip(range(k * args.inits, (k + 1) * args.inits), horizon[k * args.inits:(k + 1) * args.inits])]
        counts = [sum(r[0] == o for r in rows) for o in range(len(OUTCOMES))]
        med = {OUTCOMES[o]: float(np.median([r[1] for r in rows if r[0] == o])) * 1000
               for o in (3, 4) if counts[o]}
        name = env.suite.tasks[t].name
        result["tasks"][name] = {"counts": dict(zip(OUTCOMES, counts)), "closest_mm_median": med,
                                 "closest_mm": [round(r[1] * 1000, 1) for r in rows], "outcome": [r[0] for r in rows]}
        print(f"| {name} | " + " | ".join(str(c) for c in counts) + " | "
              + " / ".join(f"{med[o]:.0f}" if o in med else "-" for o in ("reached", "not reached")) + " |")
    total = [sum(v["counts"][o] for v in result["tasks"].values()) for o in OUTCOMES]
    result["total"] = dict(zip(OUTCOMES, total))
    print("| **all** | " + " | ".join(f"**{c}**" for c in total) + " | |")
    if args.json:
        os.makedirs(os.path.dirname(args.json) or ".", exist_ok=True)
        with open(args.json, "w") as f:
            json.dump(result, f, indent=1)
    return result


if __name__ == "__main__":
    main()

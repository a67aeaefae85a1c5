"""How far a base gets through each task's plan: which success clauses held, in which order, and what the
policy did after the first plan step was done.

A task's success is a conjunction of clauses and its expert follows a plan of steps; plan step s is paired
with the first clause about the same object. For every greedy episode on the fixed evaluation states:

  step k done     plan step k's clause held at some step;
  success         all clauses held at once (LIBERO's rule);
  undone          plan step 1's clause held, then stopped holding before success (e.g. the placed cube
                  picked up again, or knocked off);
  next lifted     for a second step that is pick_place: its object was raised >= 3 cm after step 1 was done
                  (the policy went on to the next object), whether or not it was placed;
  next reached    for the same steps: after step 1 was done, the gripper came down to that object
                  (within 1.5 cm of it in xy, <= 5 cm above it; failure_modes.py's rule), lifted or not.
                  ``next_closest_mm`` is that closest low approach, so a second pick that was never
                  lifted reads as an aim error (not reached, by how many mm) or a failed grasp (reached).

The clauses are evaluated after the rollout, from the recorded joint positions (MJX kinematics), so the
rollout is the evaluator's own.

    python -m experiments.plan_progress --base bases/long_discrete_full --inits 20 \
        --json docs/measurements/plan_progress/long_discrete_full.json
"""
import json
import os
import time

import t2vla_jax  # noqa: F401  (JAX set-up first)
from experiments.base_loading import LIFT_M, REACH_XY_M, greedy_episodes, low_xy_distance, parse_base_args
from t2vla_jax.bases import load_standalone as load_base

NEAR_MISS_MM = 50.0


def plan_clauses(ta, task: int) -> list[int]:
    """For each plan step of ``task``, the index of the first success clause about the same object (-1: none)."""
    out = []
    for s in range(ta["plan_skill"].shape[1]):
        if int(ta["plan_skill"][task, s]) == 0:
            break
        a = int(ta["plan_a"][task, s])
        match = [c for c in range(ta["clause_type"].shape[1])
                 if int(ta["clause_type"][task, c]) >= 0 and int(ta["clause_a"][task, c]) == a]
        out.append(match[0] if match else -1)
    return out


def summarise(holds, success, lift, steps_clause, approach=None, offset=None):
    """One episode. holds (T, n_clauses) bool; success (T,) bool; lift (T,) height gain of the second step's
    object (or None); steps_clause: plan step -> clause index; approach (T,) the gripper's low xy distance
    to that object (``low_xy_distance``; or None); offset (T, 2) gripper minus object in xy (m; or None),
    recorded at the closest low approach. Returns a dict of flags."""
    import numpy as np

    first = [int(np.argmax(holds[:, c])) if c >= 0 and holds[:, c].any() else -1 for c in steps_clause]
    s_end = int(np.argmax(success)) if success.any() else holds.shape[0]
    out = {"first_step": first, "success": bool(success.any())}
    c0 = steps_clause[0]
    undone = False
    if first[0] >= 0:
        after = holds[first[0]:s_end, c0]
        undone = bool((~after).any())
    out["undone"] = undone
    out["next_lifted"] = bool(lift is not None and first[0] >= 0 and (lift[first[0]:] >= LIFT_M).any())
    closest = float(approach[first[0]:].min()) if approach is not None and first[0] >= 0 else float("inf")
    out["next_reached"] = closest <= REACH_XY_M
    out["next_closest_mm"] = round(closest * 1000, 1) if np.isfinite(closest) else None
    out["next_offset_mm"] = None
    if offset is not None and np.isfinite(closest):
        at = first[0] + int(np.argmin(approach[first[0]:]))
        out["next_offset_mm"] = [round(float(v) * 1000, 1) for v in offset[at]]
    return out


def second_pick_summary(tasks: dict) -> dict:
    """Over the episodes whose step 1 was done and whose step 2 is pick_place: how many lifted the second
    object, and of those that did not, how many reached it (a failed grasp) or not (an aim error, with the
    median closest approach in mm; None if the gripper never came low near it)."""
    import numpy as np

    rows = [r for v in tasks.values() if v["plan"][1] == "pick_place" for r in v["episodes"]
            if r["first_step"][0] >= 0]
    missed = [r for r in rows if not r["next_lifted"]]
    far = [r for r in missed if not r["next_reached"] and r["next_closest_mm"] is not None]
    return {"attempts": len(rows), "lifted": len(rows) - len(missed), "not_lifted": len(missed),
            "reached": sum(r["next_reached"] for r in missed), "not_reached": sum(not r["next_reached"] for r in missed),
            "not_reached_closest_mm_median": round(float(np.median([r["next_closest_mm"] for r in far])), 1) if far else None,
            # where the gripper came down, relative to the object, in the misses within 5 cm: a shared
            # direction is a bias of the policy's aim, a spread is imprecision
            "near_miss_offset_mm": [r["next_offset_mm"] for r in far if r["next_closest_mm"] <= NEAR_MISS_MM],
            "never_low": sum(r["next_closest_mm"] is None for r in missed)}


def main(argv=None):
    import jax
    import numpy as np
    from mujoco import mjx

    from envs.tasks import SKILLS

    args = parse_base_args(__doc__, argv)
    meta, policy, env, params, stats = load_base(args.base)
    ta = env.task_arrays
    multi = [t for t in range(env.n_tasks) if int(ta["plan_skill"][t, 1]) != 0]
    if not multi:
        raise SystemExit(f"suite {meta['suite']!r} has no task with a plan of two or more steps")
    data0 = mjx.make_data(env.sys)

    @jax.jit
    def replay(qpos, tasks):
        """(N, T, n_clauses) bool: the env's own clauses, in the states of the recorded joint positions."""
        at = lambda q, t: env.clauses(mjx.kinematics(env.sys, data0.replace(qpos=q)), t)  # noqa: E731
        return jax.vmap(lambda qs, t: jax.vmap(lambda q: at(q, t))(qs))(qpos, tasks)

    t0 = time.time()
    tasks, rec, obj = greedy_episodes(env, policy, params, stats, multi, args.inits)
    success, holds, obj, ee = (np.asarray(x) for x in (rec["success"], replay(rec["qpos"], tasks), obj, rec["ee"]))
    horizon = np.asarray(env.tasks.horizon)[np.asarray(tasks)]
    movable_of = {e: i for i, e in enumerate(j for j, o in enumerate(env.suite.objects) if o.movable)}
    result = {"base": args.base, "suite": meta["suite"], "inits": args.inits,
              "decode": meta["policy"].get("decode"),
              "device": f"{jax.devices()[0].platform} {getattr(jax.devices()[0], 'device_kind', '')}",
              "seconds": round(time.time() - t0, 1), "tasks": {}}
    # The replayed clauses must say what the env said: their conjunction is the env's success flag.
    result["replay_agreement"] = float((holds.all(-1) == success).mean())
    if result["replay_agreement"] < 0.999:
        raise SystemExit(f"replayed clauses disagree with the env's success on "
                         f"{1 - result['replay_agreement']:.2%} of steps")
    print(f"{len(tasks)} episodes in {time.time() - t0:.0f} s\n")
    cols = ("step 1 done", "step 2 done", "success", "undone", "next lifted", "next reached")
    print("| task | plan | " + " | ".join(cols) + " |")
    print("| --- | --- |" + " ---: |" * len(cols))
    totals = np.zeros(len(cols), int)
    for k, t in enumerate(multi):
        steps_clause = plan_clauses(ta, t)
        skills = [SKILLS[int(ta["plan_skill"][t, s])] for s in range(len(steps_clause))]
        second = (movable_of.get(int(ta["plan_a"][t, 1])) if skills[1] == "pick_place" else None)
        rows = []
        for e in range(k * args.inits, (k + 1) * args.inits):
            h = int(horizon[e])
            lift = approach = offset = None
            if second is not None:
                lift = obj[e, :h, second, 2] - obj[e, 0, second, 2]
                approach = low_xy_distance(ee[e, :h], obj[e, :h, second])
                offset = ee[e, :h, :2] - obj[e, :h, second, :2]
            rows.append(summarise(holds[e, :h], success[e, :h], lift, steps_clause, approach, offset))
        counts = [sum(r["first_step"][0] >= 0 for r in rows), sum(r["first_step"][1] >= 0 for r in rows),
                  sum(r["success"] for r in rows), sum(r["undone"] for r in rows),
                  sum(r["next_lifted"] for r in rows), sum(r["next_reached"] for r in rows)]
        totals += counts
        name = env.suite.tasks[t].name
        result["tasks"][name] = {"plan": skills, "counts": dict(zip(cols, counts)), "episodes": rows}
        shown = [str(c) if (i < 4 or second is not None) else "-" for i, c in enumerate(counts)]
        print(f"| {name} | {' → '.join(skills)} | " + " | ".join(shown) + " |")
    result["total"] = dict(zip(cols, (int(x) for x in totals)))
    print(f"| **all** ({len(tasks)}) | | " + " | ".join(f"**{c}**" for c in totals) + " |")
    result["second_pick"] = second_pick_summary(result["tasks"])
    sp = result["second_pick"]
    print(f"\nsecond pick, after step 1 was done: {sp['attempts']} episodes, {sp['lifted']} lifted; of the "
          f"{sp['not_lifted']} not lifted, {sp['reached']} reached the object (a failed grasp) and "
          f"{sp['not_reached']} did not ({sp['never_low']} never came low near it; the others' closest low approach, "
          f"median: {sp['not_reached_closest_mm_median']} mm)")
    if args.json:
        os.makedirs(os.path.dirname(args.json) or ".", exist_ok=True)
        with open(args.json, "w") as f:
            json.dump(result, f, indent=1)
    return result


if __name__ == "__main__":
    main()

"""How far a base gets through each task's plan: which success clauses held, in which order, and what the
policy did after the first plan step was done.

A task's success is a conjunction of clauses and its expert follows a plan of steps; plan step s is paired
with the first clause about the same object. For every greedy episode on the fixed evaluation states:

  step k done     plan step k's clause held at some step;
  success         all clauses held at once (LIBERO's rule);
  undone          plan step 1's clause held, then stopped holding before success (e.g. the placed cube
                  picked up again, or knocked off);
  next lifted     for a second step that is pick_place: its object was raised >= 3 cm after step 1 was done
                  (the policy went on to the next object), whether or not it was placed.

The clauses are evaluated after the rollout, from the recorded joint positions (MJX kinematics), so the
rollout is the evaluator's own.

    python scripts/plan_progress.py --base bases/long_discrete_full --inits 20 \
        --json docs/measurements/plan_progress/long_discrete_full.json
"""
import json
import os
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
import t2vla_jax  # noqa: E402,F401  (JAX set-up first)
from scripts._bases import greedy_episodes, load_base, parse_base_args  # noqa: E402

LIFT_M = 0.03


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


def summarise(holds, success, lift, steps_clause):
    """One episode. holds (T, n_clauses) bool; success (T,) bool; lift (T,) height gain of the second step's
    object (or None); steps_clause: plan step -> clause index. Returns a dict of flags."""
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
    return out


def main(argv=None):
    import jax
    import numpy as np
    from mujoco import mjx

    from envs.tasks import SKILLS

    args = parse_base_args(__doc__, argv)
    meta, policy, env, params, stats = load_base(args.base)
    ta = env._task_arrays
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
    success, holds, obj_z = (np.asarray(x) for x in (rec["success"], replay(rec["qpos"], tasks), obj[..., 2]))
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
    cols = ("step 1 done", "step 2 done", "success", "undone", "next lifted")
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
            lift = None if second is None else obj_z[e, :h, second] - obj_z[e, 0, second]
            rows.append(summarise(holds[e, :h], success[e, :h], lift, steps_clause))
        counts = [sum(r["first_step"][0] >= 0 for r in rows), sum(r["first_step"][1] >= 0 for r in rows),
                  sum(r["success"] for r in rows), sum(r["undone"] for r in rows),
                  sum(r["next_lifted"] for r in rows)]
        totals += counts
        name = env.suite.tasks[t].name
        result["tasks"][name] = {"plan": skills, "counts": dict(zip(cols, counts)), "episodes": rows}
        shown = [str(c) if (i != 4 or second is not None) else "-" for i, c in enumerate(counts)]
        print(f"| {name} | {' → '.join(skills)} | " + " | ".join(shown) + " |")
    result["total"] = dict(zip(cols, (int(x) for x in totals)))
    print(f"| **all** ({len(tasks)}) | | " + " | ".join(f"**{c}**" for c in totals) + " |")
    if args.json:
        os.makedirs(os.path.dirname(args.json) or ".", exist_ok=True)
        with open(args.json, "w") as f:
            json.dump(result, f, indent=1)
    return result


if __name__ == "__main__":
    main()

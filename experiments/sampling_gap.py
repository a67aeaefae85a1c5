"""Success of a base policy decoded greedily (what evaluation measures) and sampled at the temperatures
test-time RL rolls out with (what the update improves), on the same fixed initial states (the selection
states unless ``--states evaluation``).

    python -m experiments.sampling_gap --base bases/spatial_discrete_full --inits 10 --temperatures 1.0 1.6
    python -m experiments.sampling_gap --base bases/spatial_discrete_full --inits 10 --temperatures \
        --decodes argmax smoothed:2 smoothed:4 mean      # discrete greedy decoding rules, same states
    python -m experiments.sampling_gap --base bases/object_discrete_full --inits 20 --temperatures \
        --decodes mean --execute 8 4 2                   # actions executed per chunk before re-planning
    python -m experiments.sampling_gap --base bases/long_flow_fewshot --inits 20 --temperatures \
        --denoise-steps 5 10 20                          # flow: ODE steps of the greedy (noiseless) chain

A large gap means gains of the sampled policy need not show in the greedy evaluation (docs/RESULTS.md).
Every row is evaluated on the same fixed states, so rows can be compared episode by episode (the JSON
keeps each row's per-episode successes; ``paired`` counts the episodes one rule wins and the other loses).
"""
import argparse
import dataclasses
import json
import time

import t2vla_jax  # noqa: F401  (JAX set-up first)


def main(argv=None):
    import jax
    import numpy as np

    from envs.env import make_suite, observation_spec
    from t2vla_jax import checkpoint, evaluate
    from t2vla_jax.actions import ActionStats
    from t2vla_jax.config import PolicyConfig
    from t2vla_jax.policies import make_policy
    from t2vla_jax.rollout import check_execute

    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--base", required=True, help="a policy folder written by calibrate or the sft stage")
    p.add_argument("--inits", type=int, default=50, help="fixed initial states per task")
    p.add_argument("--states", choices=("selection", "evaluation"), default="selection",
                   help="which set of fixed initial states: choose a rule on the selection states, report it on "
                        "the evaluation ones (default: selection)")
    p.add_argument("--tasks", nargs="+", default=None, help="only these of the base's tasks (default: all)")
    p.add_argument("--temperatures", type=float, nargs="*", default=[1.0, 1.6])
    p.add_argument("--decodes", nargs="+", default=None,
                   help="discrete greedy decoding rules to evaluate: argmax, mean, smoothed:SIGMA_BINS "
                        "(default: the base's own rule)")
    p.add_argument("--denoise-steps", type=int, nargs="+", default=None, metavar="K",
                   help="flow bases: greedy rows integrating the ODE in K steps each (default: the base's own K); "
                        "training samples t uniformly, so any K >= 2 is the same learned velocity field")
    p.add_argument("--checkpoint", default=None, metavar="RUN_DIR:EPOCH",
                   help="evaluate the policy of a test-time RL run's checkpoint (started from --base) instead")
    p.add_argument("--execute", type=int, nargs="+", default=[None],
                   help="actions of each chunk executed before re-planning, one row per value (default: the base's own rule)")
    p.add_argument("--seeds", type=int, default=1, help="sampling seeds per temperature")
    p.add_argument("--max-steps", type=int, default=None)
    p.add_argument("--out", default=None, help="write the results as JSON here")
    args = p.parse_args(argv)

    meta = checkpoint.load_policy_meta(args.base)
    pcfg = PolicyConfig(**meta["policy"])
    policy = make_policy(pcfg)
    # one policy per greedy rule, built (and a bad rule refused) before any compilation
    decodes = [(rule, make_policy(_with_decode(pcfg, rule))) for rule in args.decodes or []]
    decodes += [(f"ode {k}", make_policy(_with_denoise_steps(pcfg, k))) for k in args.denoise_steps or []]
    decodes = decodes or [(None, policy)]
    wrist = meta.get("wrist_camera", False)
    unknown = sorted(set(args.tasks or []) - set(meta["tasks"]))
    if unknown:
        raise SystemExit(f"--tasks: {unknown} are not tasks of this base; its tasks are {meta['tasks']}")
    env, _ = make_suite(meta["suite"], image_size=meta["image_size"], tasks=args.tasks or meta["tasks"], wrist_camera=wrist)
    spec = observation_spec(meta["image_size"], wrist)
    for k in args.execute:  # refused before any compilation
        try:
            check_execute(k, policy.horizon)
        except ValueError as e:
            raise SystemExit(f"--execute: {e}")
    params = checkpoint.load_policy(args.base, checkpoint.params_like(policy, spec))
    stats = ActionStats.from_json(meta["action_stats"])
    if args.checkpoint:
        params = checkpoint_params(args.checkpoint, env, policy, stats, params)
    kw = dict(n_inits=args.inits, max_steps=args.max_steps, states=args.states)
    rows = []

    def record(mode, success, seconds):
        k, n = int(np.sum(success)), int(np.size(success))
        lo, hi = evaluate.wilson_interval(k, n)
        rows.append({"mode": mode, "successes": k, "episodes": n, "rate": k / n, "ci95": [lo, hi],
                     "seconds": round(seconds, 1), "per_episode": np.asarray(success, int).ravel().tolist()})
        print(f"{mode:22} {100 * k / n:5.1f}%  [{100 * lo:.1f}, {100 * hi:.1f}]  ({n} episodes, {seconds:.0f} s)",
              flush=True)

    def label(mode, k):
        return mode if k is None else f"{mode} exec {k}"

    for k in args.execute:
        for rule, rule_policy in decodes:
            t0 = time.time()
            success = np.asarray(evaluate.make_evaluator(env, rule_policy, stats, execute=k, **kw)(params)[0])
            record(label("greedy" if rule is None else f"greedy {rule}", k), success, time.time() - t0)
    for k in args.execute:
        # sampling runs the policy's own execution rule (its log-probs cover the executed actions)
        k_policy = policy if k is None else dataclasses.replace(policy, execute=k)
        sampler = evaluate.make_evaluator(env, k_policy, stats, sample=True, **kw)  # compiles on first call
        for temperature in args.temperatures:
            for seed in range(args.seeds):
                t0 = time.time()
                success = np.asarray(sampler(params, temperature, jax.random.PRNGKey(seed))[0])
                record(label(f"T={temperature:g} seed {seed}", k), success, time.time() - t0)
    base_row = rows[0]
    for row in rows[1:]:
        a, b = np.asarray(row["per_episode"]), np.asarray(base_row["per_episode"])
        row["paired"] = {"vs": base_row["mode"], "wins": int(np.sum(a > b)), "losses": int(np.sum(a < b))}
        print(f"{row['mode']:22} vs {base_row['mode']}: {row['paired']['wins']} episodes won, "
              f"{row['paired']['losses']} lost", flush=True)
    result = {"base": args.base, "checkpoint": args.checkpoint, "suite": meta["suite"], "tasks": list(env.suite.task_names),
              "states": args.states, "inits": args.inits,
              "execute": args.execute, "backend": jax.default_backend(),
              "device": str(jax.devices()[0].device_kind), "rows": rows}
    if args.out:
        with open(args.out, "w") as f:
            json.dump(result, f, indent=1)
    return result


def checkpoint_params(spec: str, env, policy, stats, base_params):
    """The policy parameters of a run's TrainState checkpoint ``RUN_DIR:EPOCH`` (restored into a state
    built from the run's own config.yaml and the base it started from)."""
    import os

    from t2vla_jax import ttrl
    from t2vla_jax.checkpoint import TrainCheckpoints
    from t2vla_jax.config import load_config

    run_dir, _, epoch = spec.rpartition(":")
    if not run_dir or not epoch.isdigit():
        raise SystemExit(f"--checkpoint must be RUN_DIR:EPOCH, got {spec!r}")
    ckpts = TrainCheckpoints(os.path.join(run_dir, "checkpoints"))
    cfg = load_config(os.path.join(run_dir, "config.yaml"))
    like = ttrl.Trainer(cfg, env, policy, stats).init_state(base_params, cfg.seed)
    state, _ = ckpts.restore(like, int(epoch))
    ckpts.close()
    return state.params


def _with_denoise_steps(pcfg, k: int):
    """PolicyConfig of a flow base whose greedy chain integrates the ODE in ``k`` steps."""
    if pcfg.kind != "flow":
        raise SystemExit(f"--denoise-steps applies to flow policies; this base is {pcfg.kind!r}")
    from t2vla_jax.config import DENOISE_STEPS_RANGE

    lo, hi = DENOISE_STEPS_RANGE
    if not lo <= k <= hi:
        raise SystemExit(f"--denoise-steps must be integers in [{lo}, {hi}], got {k}")
    return dataclasses.replace(pcfg, denoise_steps=k)


def _with_decode(pcfg, rule: str):
    """PolicyConfig with the greedy decoding rule ``argmax``, ``mean`` or ``smoothed:SIGMA``."""
    from t2vla_jax.policies.discrete import parse_decode_rule

    if pcfg.kind != "discrete":
        raise SystemExit(f"--decodes applies to discrete policies; this base is {pcfg.kind!r}")
    try:
        name, sigma = parse_decode_rule(rule)
    except ValueError as e:
        raise SystemExit(f"--decodes: {e}")
    return dataclasses.replace(pcfg, decode=name, **({"decode_sigma": sigma} if sigma else {}))


if __name__ == "__main__":
    main()

"""Make the base policies that test-time RL starts from, in the paper's three regimes, for each suite:

  discrete_full   discrete policy, 50 demonstrations per task     target 80-92% (paper OpenVLA-OFT: 86-95%)
  flow_fewshot    flow policy, ``--fewshot`` demonstrations/task   target 50-65% (paper pi0 few-shot: 50-65%)
  discrete_1shot  discrete policy, 1 demonstration per task       target 20-65% (paper: 17-64%)

``python -m t2vla_jax.calibrate --suites spatial object --out bases``. One dataset of 50 demonstrations
per task is generated per suite (seed ``--seed``); the smaller sets are its first k per task. Each regime
trains with SFT and is evaluated every ``--eval-every`` steps on the suite's fixed evaluation states; the
SFT budget (number of steps) is *calibrated*: the first evaluated checkpoint inside the target band is kept,
else the one closest to it. (This selects the budget on the evaluation states, which is what "calibrate
the base" means here; the T²VLA runs that start from a base never see success.) Every kept base is saved
with ``bases.save`` under ``OUT/<suite>_<regime>`` with its evaluation table and the whole
success-vs-steps curve in ``calibration.json``; ``OUT/bases.json`` indexes every base in ``OUT``. Several
suites at once on one GPU: ``scripts/gpu/calibrate_suites.sh``. Each shipped base's options are a recipe file:
``python -m t2vla_jax.calibrate --recipe configs/bases/goal_discrete_full.yaml --out DIR``.
"""

from __future__ import annotations

import argparse
import json
import os
import time

import t2vla_jax  # noqa: F401  (JAX set-up first)

REGIMES = {
    "discrete_full": dict(kind="discrete", per_task=50, band=(0.80, 0.92)),
    "flow_fewshot": dict(kind="flow", per_task=None, band=(0.50, 0.65)),
    "discrete_1shot": dict(kind="discrete", per_task=1, band=(0.20, 0.65)),
}


def _pick(curve, band):
    lo, hi = band
    inside = [c for c in curve if lo <= c["success"] <= hi]
    if inside:
        return inside[0]
    centre = (lo + hi) / 2
    return min(curve, key=lambda c: (min(abs(c["success"] - lo), abs(c["success"] - hi)), abs(c["success"] - centre)))


def stop_training(successes, band: tuple[float, float], n_evals: int) -> bool:
    """Whether a regime's SFT can stop after an evaluation, given its success under each decoding rule
    evaluated (one value, or one per rule): ``_pick`` keeps the first checkpoint inside the band, so
    training past one rule's entry into it cannot change the pick; when every rule is above the band
    (after the first evaluation), more training only moves away from it."""
    successes = [successes] if isinstance(successes, (int, float)) else list(successes)
    lo, hi = band
    inside = any(lo <= s <= hi for s in successes)
    return inside or (all(s > hi for s in successes) and n_evals >= 2)


def stop_reason(successes, band: tuple[float, float], n_evals: int, step: int, max_steps: int,
                now: float, deadline: float) -> str | None:
    """Why a regime's SFT stops after this evaluation: "band" (``stop_training``), "budget" (past the
    deadline before the schedule's end), or None (go on; at the schedule's end the caller records
    "schedule"). Recorded in calibration.json, so a base cut by the time budget says so."""
    if stop_training(successes, band, n_evals):
        return "band"
    if now > deadline and step < max_steps:
        return "budget"
    return None


def paired_counts(per_episode: dict, chosen: str) -> dict:
    """Episodes each other rule wins and loses against the chosen rule, on the same checkpoint and states."""
    ref = per_episode[chosen]
    return {rule: {"won": int((ep & ~ref).sum()), "lost": int((~ep & ref).sum())}
            for rule, ep in per_episode.items() if rule != chosen}


def progress_every(eval_every: int, at_most: int = 500) -> int:
    """SFT steps between progress lines: the largest divisor of ``eval_every`` up to ``at_most``, so the
    evaluations still fall every ``eval_every`` steps (a CPU run is otherwise silent for half an hour). A
    divisor under 50 would sync with the host too often: then ``eval_every`` itself (no extra lines)."""
    d = max(d for d in range(1, min(eval_every, at_most) + 1) if eval_every % d == 0)
    return d if d >= min(50, eval_every) else eval_every


def rule_label(rule) -> str:
    """(decode, execute) -> "mean", "mean exec 4", "exec 4" (flow) or "" (flow, whole chunks): the keys of
    the log lines and of ``paired_vs_chosen`` (one decoding rule alone keeps its bare name, as before)."""
    decode, k = rule
    return " ".join(x for x in (decode or "", f"exec {k}" if k is not None else "") if x)


def calibrate_suite(suite, regimes, out, *, seed, full_demos, tasks, speed_range, size, fewshot, max_steps, eval_every, batch_size, lr, inits,
                    deadline, log, ema_decay=0.0, tag="", decodes=("argmax",), image_size=32, keypoints=0, augment_px=2, object_aux=0.0, wrist_camera=False,
                    object_frame="world", executes=(None,), flow_expert="mlp"):
    import jax
    import numpy as np

    from envs.env import make_suite
    from t2vla_jax import bases, demos, evaluate, sft
    from t2vla_jax.config import PolicyConfig
    from t2vla_jax.policies import make_policy

    env, _ = make_suite(suite, tasks=tasks, image_size=image_size, wrist_camera=wrist_camera)
    t0 = time.time()
    full = demos.generate(env, full_demos, seed, speed_range=speed_range)
    log(f"{suite}: {full['meta']['episodes']} demos in {time.time() - t0:.0f} s")
    results = {}
    for name in regimes:
        if time.time() > deadline:
            log(f"{suite}/{name}: skipped (time budget)")
            continue
        spec = REGIMES[name]
        per_task = min(spec["per_task"] or fewshot, full_demos)
        data = demos.subset(full, per_task)
        # The greedy decoding rule is the discrete policy's; the flow policy has one (the ODE). Every rule,
        # and every number of actions executed per chunk, asked for is evaluated on the same checkpoints
        # (SFT does not depend on them), one evaluator each; a rule is the pair (decode, execute).
        decode_rules = list(decodes) if spec["kind"] == "discrete" else [None]
        rules = [(d, k) for k in executes for d in decode_rules]
        pcfgs = {r: PolicyConfig(kind=spec["kind"], size=size, keypoints=keypoints, object_aux=object_aux,
                                 object_frame=object_frame, execute=r[1], **({"decode": r[0]} if r[0] else {}),
                                 **({"flow_expert": flow_expert} if spec["kind"] == "flow" else {}))
                 for r in rules}
        policies = {r: make_policy(c) for r, c in pcfgs.items()}
        policy = policies[rules[0]]
        stats = demos.action_stats(data)
        evaluators = {r: evaluate.make_evaluator(env, p, stats, n_inits=inits) for r, p in policies.items()}
        curve = []
        stopped = {"why": "schedule"}
        t1 = time.time()

        def on_params(step, params, name=name, spec=spec, curve=curve, t1=t1, evaluators=evaluators, stopped=stopped):
            host = jax.tree_util.tree_map(np.asarray, params)
            rates = []
            for (rule, k), evaluator in evaluators.items():
                success = np.asarray(evaluator(params)[0])
                entry = {"steps": step, "success": float(success.mean())}
                if rule is not None:
                    entry["decode"] = rule
                if k is not None:
                    entry["execute"] = k
                curve.append({**entry, "params": host, "per_episode": success})
                rates.append(float(success.mean()))
            by_rule = ", ".join(f"{rule_label(r)} {v:.3f}".lstrip() for r, v in zip(evaluators, rates))
            why = stop_reason(rates, spec["band"], len(curve) // len(evaluators), step, max_steps, time.time(), deadline)
            log(f"{suite}/{name}: {step} steps, success {by_rule} ({time.time() - t1:.0f} s)"
                + (f"; stopped: {why}" if why else ""))
            if why:
                stopped["why"] = why
            return why is not None

        def on_log(step, loss, rate, name=name):
            if step % eval_every and step != max_steps:  # an evaluation's own line reports those steps
                log(f"{suite}/{name}: step {step}/{max_steps}, loss {loss:.4f}, {rate:.1f} steps/s")

        sft.train(policy, data, steps=max_steps, batch_size=batch_size, lr=lr, weight_decay=1e-4, warmup=100,
                  log_every=progress_every(eval_every), params_every=eval_every, seed=seed, on_log=on_log,
                  on_params=on_params, ema_decay=ema_decay, augment_px=augment_px, object_frame=object_frame)
        if not curve:
            continue
        best = _pick(curve, spec["band"])
        summary = evaluate.summarize(best["per_episode"], list(env.suite.task_names), inits, suite)
        rule = (best.get("decode"), best.get("execute"))
        meta = bases.metadata(vars(pcfgs[rule]), stats, suite=suite, tasks=env.suite.task_names,
                              image_size=env.image_size, wrist_camera=env.wrist_camera,
                              demos={"per_task": per_task, "seed": seed, "episodes": data["meta"]["episodes"],
                                     "speed_range": list(speed_range)},
                              # the cosine schedule's length decides the weights at a given step: recorded too
                              sft={"steps": best["steps"], "schedule_steps": max_steps, "augment_px": augment_px,
                                   "batch_size": batch_size, "lr": lr, "ema_decay": ema_decay},
                              regime=name, tag=tag, band=spec["band"])
        path = os.path.join(out, f"{suite}_{name}{tag}")
        bases.save(path, best["params"], meta)
        with open(os.path.join(path, "eval.json"), "w") as f:
            json.dump(summary, f, indent=1)
        with open(os.path.join(path, "eval.md"), "w") as f:
            f.write(evaluate.markdown_table(summary, f"{suite} {name} ({best['steps']} SFT steps)") + "\n")
        calib = [{k: v for k, v in c.items() if k not in ("params", "per_episode")} for c in curve]
        record = {"chosen_steps": best["steps"], "curve": calib, "band": spec["band"], "stopped": stopped["why"]}
        if len(decode_rules) > 1:
            record["chosen_decode"] = rule[0]
        if len(executes) > 1:
            record["chosen_execute"] = rule[1]
        if len(rules) > 1:
            at_best = {rule_label((c.get("decode"), c.get("execute"))): c["per_episode"]
                       for c in curve if c["steps"] == best["steps"]}
            record["paired_vs_chosen"] = paired_counts(at_best, rule_label(rule))
        with open(os.path.join(path, "calibration.json"), "w") as f:
            json.dump(record, f, indent=1)
        results[name] = {"steps": best["steps"], "success": best["success"], "ci95": summary["overall"]["ci95"],
                         "per_task": per_task, "curve": calib, "decode": rule_label(rule) or None}
        jax.clear_caches()
    return results


class _Parser(argparse.ArgumentParser):
    """A bad argument is one short line (the usage of this many options fills a screen)."""

    def error(self, message):
        self.exit(2, f"{self.prog}: error: {message} (see --help)\n")


def _read_recipe(path: str, parser) -> dict:
    """A recipe file's options (``configs/bases/*.yaml``: the calibrate options of one base, by their
    argument names with underscores), checked against the parser's before anything runs."""
    import yaml

    try:
        with open(path) as f:
            recipe = yaml.safe_load(f) or {}
    except OSError as e:
        parser.error(f"--recipe: cannot read {path!r} ({e.strerror})")
    if not isinstance(recipe, dict):
        parser.error(f"--recipe: {path!r} must be a mapping of option: value")
    allowed = {a.dest for a in parser._actions} - {"help", "recipe"}
    unknown = sorted(set(recipe) - allowed)
    if unknown:
        parser.error(f"--recipe {path}: unknown option(s) {unknown}; the options are {sorted(allowed)}")
    return recipe


def parse_args(argv=None):
    """calibrate's options: ``--recipe FILE`` sets them from a file, and options on the command line
    override it."""
    from envs.tasks import SUITES, load_suite
    from t2vla_jax.config import POLICY_SIZES, PolicyConfig
    from t2vla_jax.demos import OBJECT_FRAMES
    from t2vla_jax.policies.discrete import DECODE_RULES
    from t2vla_jax.policies.flow import FLOW_EXPERTS

    p = _Parser(prog="python -m t2vla_jax.calibrate", description=__doc__,
                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--suites", nargs="+", default=list(SUITES), choices=list(SUITES))
    p.add_argument("--regimes", nargs="+", default=list(REGIMES), choices=list(REGIMES))
    p.add_argument("--out", default="bases")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--size", default="small", choices=list(POLICY_SIZES),
                   help="backbone size (policy.size): small 0.55 M parameters, base 5.2 M (long's full and 1-shot bases)")
    p.add_argument("--image-size", type=int, default=32,
                   help="camera images' side in pixels (the policy sees the scene only through them)")
    p.add_argument("--keypoints", type=int, default=0,
                   help="spatial-softmax keypoint tokens of the image encoder (0: none; policy.keypoints)")
    p.add_argument("--augment-px", type=int, default=2,
                   help="SFT's random image shifts of up to this many pixels (0: none; sft.augment_px)")
    p.add_argument("--object-aux", type=float, default=0.0,
                   help="weight of the auxiliary SFT loss predicting the plan step's object positions from the "
                        "backbone's features (0: off; policy.object_aux)")
    p.add_argument("--object-frame", default="world", choices=list(OBJECT_FRAMES),
                   help="frame of that target: world positions, or offsets from the gripper (policy.object_frame)")
    p.add_argument("--wrist-camera", action="store_true",
                   help="the policy also sees the gripper's downward camera (env.wrist_camera)")
    p.add_argument("--fewshot", type=int, default=5)
    p.add_argument("--full-demos", type=int, default=50, help="demonstrations per task of the full set")
    p.add_argument("--tasks", nargs="+", default=None, help="a subset of tasks (smoke tests)")
    p.add_argument("--speed-min", type=float, default=0.9,
                   help="experts' pace factor range of the demos (0.9-1.0 gave better discrete bases than 0.55-1.0)")
    p.add_argument("--speed-max", type=float, default=1.0)
    p.add_argument("--max-steps", type=int, default=6000)
    p.add_argument("--eval-every", type=int, default=500)
    p.add_argument("--batch-size", type=int, default=128)
    p.add_argument("--lr", type=float, default=3e-4)
    p.add_argument("--inits", type=int, default=50)
    p.add_argument("--ema-decay", type=float, default=0.0,
                   help="keep and evaluate a moving average of the SFT weights (0 = off, e.g. 0.999)")
    p.add_argument("--decode", nargs="+", default=["argmax"], choices=list(DECODE_RULES),
                   help="greedy decoding rule(s) of the discrete regimes; with several, each checkpoint is evaluated "
                        "under each and the first (steps, rule) inside the band is kept (mean lifted spatial's "
                        "full base 68%% -> 85%%)")
    p.add_argument("--execute", type=int, nargs="+", default=None, metavar="K", choices=range(1, PolicyConfig.horizon + 1),
                   help="actions of each chunk executed before re-planning (policy.execute, 1..8; default: the "
                        "whole chunk); with several, each checkpoint is evaluated under each, like --decode, and "
                        "the kept base records its rule (4 of 8 lifted long's full base 66.2%% -> 71.6%% on the CPU)")
    p.add_argument("--flow-expert", default="mlp", choices=list(FLOW_EXPERTS),
                   help="the flow policy's velocity network (policy.flow_expert): per-step mlp, or a pi0-style "
                        "transformer action expert attending to every backbone token")
    p.add_argument("--tag", default="", help="suffix of the base folders (OUT/<suite>_<regime><tag>)")
    p.add_argument("--budget-s", type=float, default=1e9, help="stop starting new work after this many seconds")
    p.add_argument("--recipe", default=None, metavar="FILE",
                   help="a YAML file of these options (configs/bases/<base>.yaml: each shipped base's recipe); "
                        "options given on the command line override it")
    first, _ = p.parse_known_args(argv)
    if first.recipe:
        recipe = _read_recipe(first.recipe, p)
        p.set_defaults(**recipe)
        for action in p._actions:  # a recipe's values pass the same choices as the command line's
            value = recipe.get(action.dest)
            if action.choices is not None and value is not None:
                bad = [v for v in (value if isinstance(value, list) else [value]) if v not in action.choices]
                if bad:
                    p.error(f"--recipe {first.recipe}: {action.dest}: {bad} not in {list(action.choices)}")
    args = p.parse_args(argv)
    if not 8 <= args.image_size <= 256:
        p.error(f"--image-size must be in 8..256 pixels, got {args.image_size}")
    from t2vla_jax.policies.backbone import MAX_KEYPOINTS

    if not 0 <= args.augment_px <= 16:
        p.error(f"--augment-px must be in 0..16 pixels, got {args.augment_px}")
    if not args.object_aux >= 0:
        p.error(f"--object-aux must be >= 0 (0: off), got {args.object_aux}")
    if not 0 <= args.keypoints <= MAX_KEYPOINTS:
        p.error(f"--keypoints must be in 0..{MAX_KEYPOINTS}, got {args.keypoints}")
    for suite in args.suites if args.tasks else ():
        names = list(load_suite(suite).task_names)
        bad = [t for t in args.tasks if t not in names]
        if bad:
            p.error(f"--tasks: {', '.join(bad)} not in the {suite!r} suite, whose tasks are {', '.join(names)}")
    return args


def main(argv=None):
    from t2vla_jax.bases import write_index

    args = parse_args(argv)
    # the log goes into --out: it is opened only once every argument has passed
    os.makedirs(args.out, exist_ok=True)
    deadline = time.time() + args.budget_s
    log_path = os.path.join(args.out, "calibration.log")

    def log(msg):
        print(msg, flush=True)
        with open(log_path, "a") as f:
            f.write(msg + "\n")

    import jax

    log(f"devices: {jax.devices()}")
    table = {}
    for suite in args.suites:
        if time.time() > deadline:
            break
        table[suite] = calibrate_suite(suite, args.regimes, args.out, seed=args.seed, full_demos=args.full_demos,
                                       tasks=args.tasks, speed_range=(args.speed_min, args.speed_max), size=args.size,
                                       fewshot=args.fewshot, max_steps=args.max_steps, eval_every=args.eval_every,
                                       batch_size=args.batch_size, lr=args.lr, inits=args.inits,
                                       ema_decay=args.ema_decay, tag=args.tag, decodes=tuple(dict.fromkeys(args.decode)),
                                       image_size=args.image_size, keypoints=args.keypoints,
                                       augment_px=args.augment_px, object_aux=args.object_aux,
                                       wrist_camera=args.wrist_camera, object_frame=args.object_frame,
                                       executes=tuple(dict.fromkeys(args.execute or [None])),
                                       flow_expert=args.flow_expert,
                                       deadline=deadline, log=log)
        write_index(args.out)
    print(f"\n{'suite':8} {'regime':15} {'demos/task':>10} {'SFT steps':>9} {'rule':>12} {'success':>8}  95% CI")
    for suite, res in table.items():
        for name, r in res.items():
            print(f"{suite:8} {name:15} {r['per_task']:10d} {r['steps']:9d} {r['decode'] or '-':>12} "
                  f"{100 * r['success']:7.1f}%  [{100 * r['ci95'][0]:.1f}, {100 * r['ci95'][1]:.1f}]")


if __name__ == "__main__":
    main()

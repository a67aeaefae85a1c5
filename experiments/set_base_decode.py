"""Make a measured greedy decoding rule a base's own: record it in the base's policy.json and replace its
evaluation table by that rule's, taken from a ``python -m experiments.sampling_gap --decodes`` result on all of the
suite's evaluation states. Runs and evaluations that load the base with ``policy.decode: null`` (the
default) then decode with it. With ``--execute K`` the rule also executes K actions of each chunk before
re-planning (the row ``greedy RULE exec K`` of a ``sampling_gap.py --decodes RULE --execute ... K`` result),
recorded as ``policy.execute``, which ``policy.execute: null`` then takes, in evaluation and test-time RL.

    python -m experiments.sampling_gap --base bases/spatial_discrete_full --inits 50 --temperatures \\
        --decodes argmax mean --out docs/measurements/decode_rules/spatial_discrete_full_cpu.json
    python -m experiments.set_base_decode --base bases/spatial_discrete_full --rule mean \\
        --measured docs/measurements/decode_rules/spatial_discrete_full_cpu.json

The calibration curve (calibration.json) stays as measured, under the rule it was measured with; the
re-evaluation is added to it under ``decode_reevaluation``, and bases.json is rebuilt.
"""
import argparse
import json
import os



def main(argv=None):
    from t2vla_jax import evaluate
    from t2vla_jax.calibrate import write_index
    from t2vla_jax.policies.discrete import parse_decode_rule

    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--base", required=True)
    p.add_argument("--rule", required=True, help="argmax, mean or smoothed:SIGMA, as passed to --decodes")
    p.add_argument("--measured", required=True, help="the JSON written by python -m experiments.sampling_gap --out")
    p.add_argument("--execute", type=int, default=None, metavar="K",
                   help="also execute K actions of each chunk (the measured row 'greedy RULE exec K')")
    args = p.parse_args(argv)

    try:
        name, sigma = parse_decode_rule(args.rule)
    except ValueError as e:
        raise SystemExit(f"--rule: {e}")
    with open(os.path.join(args.base, "policy.json")) as f:
        meta = json.load(f)
    with open(args.measured) as f:
        measured = json.load(f)
    if meta["policy"]["kind"] != "discrete":
        raise SystemExit(f"{args.base} is a {meta['policy']['kind']} policy; decoding rules are the discrete policy's")
    if os.path.normpath(measured["base"]) != os.path.normpath(args.base):
        raise SystemExit(f"{args.measured} measured {measured['base']!r}, not {args.base!r}")
    if measured.get("checkpoint"):
        raise SystemExit(f"{args.measured} measured a run's checkpoint ({measured['checkpoint']}), not the base")
    if measured["inits"] != 50:
        raise SystemExit(f"{args.measured} used {measured['inits']} initial states per task; a base's table uses all 50")
    rows = {r["mode"]: r for r in measured["rows"]}
    mode = f"greedy {args.rule}" + (f" exec {args.execute}" if args.execute is not None else "")
    row = rows.get(mode)
    if row is None and args.execute == meta["policy"].get("horizon", 8):
        row = rows.get(f"greedy {args.rule}")  # the whole chunk, measured without --execute
    if row is None:
        raise SystemExit(f"{args.measured} has no row {mode!r}; it has {sorted(rows)}")

    summary = evaluate.summarize(row["per_episode"], meta["tasks"], measured["inits"], meta["suite"])
    meta["policy"]["decode"] = name
    if sigma:
        meta["policy"]["decode_sigma"] = sigma
    if args.execute is not None:
        meta["policy"]["execute"] = args.execute
    with open(os.path.join(args.base, "policy.json"), "w") as f:
        json.dump(meta, f, indent=1)
    with open(os.path.join(args.base, "eval.json"), "w") as f:
        json.dump(summary, f, indent=1)
    executes = f", executing {args.execute} actions per chunk" if args.execute is not None else ""
    title = (f"{meta['suite']} {meta['regime']} ({meta['sft']['steps']} SFT steps), greedy decoding '{args.rule}'"
             f"{executes} (re-evaluated on {measured['device']}: {args.measured})")
    with open(os.path.join(args.base, "eval.md"), "w") as f:
        f.write(evaluate.markdown_table(summary, title) + "\n")
    calib_path = os.path.join(args.base, "calibration.json")
    with open(calib_path) as f:
        calib = json.load(f)
    calib["decode_reevaluation"] = {"rule": args.rule, "execute": args.execute, "measured": args.measured,
                                    "device": measured["device"],
                                    "rows": {m: {"rate": r["rate"], "ci95": r["ci95"]} for m, r in rows.items()}}
    with open(calib_path, "w") as f:
        json.dump(calib, f, indent=1)
    write_index(os.path.dirname(os.path.normpath(args.base)) or ".")
    o = summary["overall"]
    print(f"{args.base}: decode {args.rule}{executes}, {100 * o['rate']:.1f}% [{100 * o['ci95'][0]:.1f}, {100 * o['ci95'][1]:.1f}]")


if __name__ == "__main__":
    main()

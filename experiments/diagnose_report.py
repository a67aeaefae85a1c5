"""One table of several ``python -m t2vla_jax.diagnose`` outputs: base x variant, within-group AUROC and
top-1 lift with their 95% bootstrap intervals, and whether the go/no-go line is reached.

    python -m experiments.diagnose_report ROOT [--variants confidence/trainer ...] [--out-json FILE]

Per base it also names the trainer's self-reward (``reward.mode`` t2vla or consensus) whose score ranks
successes higher within groups at the base: a choice made on the diagnosis's (selection) states.

ROOT holds one folder per base with its ``diagnose.json`` (``experiments/diagnose_bases.sh`` writes it so).
Where the folder also holds the per-rollout scores (``rollouts_T<temperature>.npz``), a last column gives each
variant's within-group AUROC once its within-group dependence on the effective length is removed
(``signal_stats.length_neutral``, against the robot-stops length, i.e. when the robot stopped, whatever the
variant's horizon): how much of its ranking is not "this rollout stopped sooner". Success is read here to
report only.
"""

from __future__ import annotations

import argparse
import glob
import json
import os
import sys

import numpy as np

from t2vla_jax import signal_stats

DEFAULT_VARIANTS = (
    "confidence/all@T/robot_stop",  # the paper's Eq. 3 (every token, sampling temperature)
    "confidence/acted@T/robot_stop",
    "confidence/acted_sign@T/robot_stop",
    "confidence/acted_sign@T1/robot_stop",
    "confidence/acted_sign@T/fixed",
    "confidence/acted_sign@T/first_success",  # leaks: the paper-literal horizon
    "confidence/sde/robot_stop", "confidence/mode/robot_stop", "confidence/draws/robot_stop",  # flow
    "similarity/dtw_actions_per_task", "similarity/dtw_actions_fixed",
    "similarity/euclidean_actions_per_task", "similarity/dtw_ee_per_task",
    "consensus/endpoint_density/robot_stop", "consensus/endpoint_gripper_density/robot_stop",
    "consensus/path_dtw/robot_stop",
    "advantage/trainer",
)


def _cell(r: dict) -> str:
    a, (alo, ahi) = r["within_group_auroc"], r["within_group_auroc_ci95"]
    lift, (llo, lhi) = 100 * r["top1_lift"], r["top1_lift_ci95"]
    mark = " **go**" if r["carries_signal"] and not r["leaks"] else ""
    if mark and alo > 0.5 and llo > 0:
        mark += " (both intervals clear chance)"
    return f"{a:.2f} [{alo:.2f}, {ahi:.2f}] / {lift:+.1f} [{100 * llo:+.1f}, {100 * lhi:+.1f}]{mark}"


def length_neutral_auroc(cols: dict, variant: str) -> float:
    """Within-group AUROC of ``variant``'s per-rollout score with the robot-stops length regressed out per
    group; nan where the file lacks the score."""
    if variant not in cols:
        return float("nan")
    length = cols.get("length/robot_stop", cols["length"])
    score = signal_stats.length_neutral(cols[variant], length, cols["group"])
    return signal_stats.within_group_auroc(score, cols["success"], cols["group"])


# The two self-rewards the trainer offers, and the base-diagnosis variant that scores each at lr = 0.
REWARD_SCORES = {"t2vla": "confidence/trainer", "consensus": "consensus/path_dtw/robot_stop"}


def recommend_reward(rep: dict) -> tuple[str, dict] | None:
    """The ``reward.mode`` whose score ranks successes higher within groups at the base, with both AUROCs;
    None where the diagnosis lacks either score. The measurements behind this rule (consensus needs most of a
    group to succeed, the confidence works where successes stop sooner) are in docs/RESULTS.md, section 4."""
    if not all(v in rep for v in REWARD_SCORES.values()):
        return None
    aurocs = {mode: rep[v]["within_group_auroc"] for mode, v in REWARD_SCORES.items()}
    return max(aurocs, key=aurocs.get), aurocs


def summed_rewards_auroc(cols: dict) -> float:
    """Within-group AUROC of the two self-rewards' scores added after z-scoring each within its group: whether
    one reward that mixes both ranks as well as picking the better one; nan where the file lacks either."""
    if not all(v in cols for v in REWARD_SCORES.values()):
        return float("nan")
    group = cols["group"]
    total = sum(signal_stats.standardize_within_groups(cols[v], group) for v in REWARD_SCORES.values())
    return signal_stats.within_group_auroc(total, cols["success"], group)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("root")
    p.add_argument("--variants", nargs="*", default=list(DEFAULT_VARIANTS))
    p.add_argument("--out-json", default=None)
    args = p.parse_args(argv)
    files = sorted(glob.glob(os.path.join(args.root, "*", "diagnose.json")))
    if not files:
        print(f"no */diagnose.json under {args.root}", file=sys.stderr)
        return 2
    docs = {os.path.basename(os.path.dirname(f)): json.load(open(f)) for f in files}
    out = {}
    print("within-group AUROC [95% CI] / top-1 lift in points [95% CI]; **go**: AUROC >= 0.65 and lift >= +10 "
          "(point estimates; 'both intervals clear chance': AUROC's above 0.5 and the lift's above 0)\n")
    for name, doc in docs.items():
        for temp, rep in doc["results"].items():
            key = f"{name} (T = {temp})" if doc["kind"] == "discrete" else f"{name} (flow)"
            any_rep = next(iter(rep.values()))
            print(f"### {key}: {doc['policy']}, {doc['suite']}, {doc['states']} states, {any_rep['rollouts']} "
                  f"rollouts in {any_rep['groups']} groups ({any_rep['mixed_groups']} with both outcomes), "
                  f"success {100 * any_rep['success_rate']:.1f}%\n")
            npz = os.path.join(args.root, name, f"rollouts_T{temp}.npz")
            cols = dict(np.load(npz)) if os.path.exists(npz) else None
            print("| variant | AUROC / lift | pooled r | partial r given length | AUROC, length-neutral |")
            print("| --- | --- | ---: | ---: | ---: |")
            for v in args.variants:
                if v not in rep:
                    continue
                r = rep[v]
                label = v + (" (reads success)" if r["leaks"] else "")
                neutral = length_neutral_auroc(cols, v) if cols is not None else float("nan")
                print(f"| {label} | {_cell(r)} | {r['pooled_r']:.2f} | {r.get('partial_r_given_length', float('nan')):.2f} "
                      f"| {'-' if np.isnan(neutral) else f'{neutral:.2f}'} |")
                out.setdefault(key, {})[v] = {k: r[k] for k in ("within_group_auroc", "within_group_auroc_ci95",
                                                                "top1_lift", "top1_lift_ci95", "pooled_r",
                                                                "carries_signal", "leaks")}
                out[key][v]["within_group_auroc_length_neutral"] = None if np.isnan(neutral) else neutral
            best = doc["best"].get(temp, {})
            print(f"\nbest non-leaking: confidence {best.get('best_confidence')}, similarity "
                  f"{best.get('best_similarity')}")
            pick = recommend_reward(rep)
            if pick is not None:
                mode, aurocs = pick
                both = summed_rewards_auroc(cols) if cols is not None else float("nan")
                print("reward that ranks successes higher at the base: reward.mode=" + mode + " ("
                      + ", ".join(f"{m} {a:.2f}" for m, a in aurocs.items())
                      + ("" if np.isnan(both) else f"; the two z-scored within groups and summed {both:.2f}") + ")")
                out.setdefault(key, {})["recommended_reward_mode"] = mode
                out[key]["summed_rewards_auroc"] = None if np.isnan(both) else both
            print()
    if args.out_json:
        with open(args.out_json, "w") as f:
            json.dump(out, f, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())

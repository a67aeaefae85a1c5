"""How a T²VLA run's self-reward tracked success over training, from its per-rollout records
(``ttrl.record_rollouts=true``): one row per epoch with the rollouts' success, the within-group AUROC of
the confidence and of the advantage for success, the top-1 lift of the elected expert (the most confident
rollout of its group), the within-group r of the advantage with success (1 under the oracle, 0 for the
random control: the share of the update that points where the oracle's would), the within-group r of the
local expert's similarity reward with the pool's, the fusion weight w, and the rollouts' effective length
with the within-group r of the advantage and of success with it (an advantage that keeps favouring short
rollouts once shortness no longer predicts success teaches the policy to stop early), and the AUROC of the
advantage once its within-group dependence on length is removed (``signal_stats.length_neutral``). A second
table splits the same by task, over the first and the second half of the epochs: a reward that ranks well
overall can still favour a failing mode on one task, where greedy success then collapses. A first table
puts every run in one line (the same statistics' means over the first and the second half of the epochs).

    python -m experiments.records_report RUN_DIR [RUN_DIR ...] [--out-json FILE] [--figure FILE]

Success is read here to *report* only; the records are written after the update.
"""

from __future__ import annotations

import argparse
import glob
import json
import os
import sys

import numpy as np

from t2vla_jax import runlog, signal_stats


def _local_vs_pool(r_local, r_global, g) -> float:
    finite = np.isfinite(r_global)  # -inf while a task's pool is empty
    return signal_stats.within_group_corr(r_local[finite], r_global[finite], g[finite])


def epoch_rows(cols: dict) -> list[dict]:
    rows = []
    valid = cols["valid"].astype(bool)
    for ep in np.unique(cols["epoch"]):
        m = (cols["epoch"] == ep) & valid
        s = cols["success"][m].astype(float)
        g = cols["group_uid"][m]
        conf, adv = cols["confidence"][m], cols["advantage"][m]
        length = cols["length"][m].astype(float)
        rows.append({
            "epoch": int(ep), "rollouts": int(m.sum()), "success": float(s.mean()),
            "mixed_groups": int(sum(s[g == u].min() != s[g == u].max() for u in np.unique(g))),
            "groups": int(len(np.unique(g))),
            "auroc_confidence": signal_stats.within_group_auroc(conf, s, g),
            "auroc_advantage": signal_stats.within_group_auroc(adv, s, g),
            "auroc_advantage_length_neutral": signal_stats.within_group_auroc(
                signal_stats.length_neutral(adv, length, g), s, g),
            "top1_lift_confidence": signal_stats.top1_lift(conf, s, g),
            "r_within_confidence": signal_stats.within_group_r(conf, s, g),
            "r_within_advantage": signal_stats.within_group_r(adv, s, g),
            # 1 when the pool's reward only repeats the local expert's: then w cannot change the advantage
            "r_local_global": _local_vs_pool(cols["r_local"][m], cols["r_global"][m], g),
            "w": float(np.mean(cols["w"][m])),
            "length": float(length.mean()),
            "r_within_advantage_length": signal_stats.within_group_corr(adv, length, g),
            "r_within_success_length": signal_stats.within_group_r(length, s, g),
        })
    return rows


def task_names(run_dir: str, n: int) -> list[str]:
    """The tasks' names in the records' order: an evaluation summary lists them in the env's order, which is
    the order of the records' task ids; ``task <i>`` where the run has no evaluation yet."""
    for path in sorted(glob.glob(os.path.join(run_dir, "eval", "epoch_*.json"))):
        with open(path) as f:
            names = list(json.load(f)["tasks"])
        if len(names) >= n:
            return names
    return [f"task {i}" for i in range(n)]


def task_rows(cols: dict, names: list[str]) -> list[dict]:
    """Per task, over the first and the second half of the recorded epochs: rollout success and the
    within-group AUROC of the advantage for success (raw, and with length taken out in the second half)."""
    valid = cols["valid"].astype(bool)
    epochs = np.unique(cols["epoch"])
    halves = (epochs[: max(1, len(epochs) // 2)], epochs[len(epochs) // 2:])
    rows = []
    for t in np.unique(cols["task"]):
        row = {"task": names[int(t)] if int(t) < len(names) else f"task {int(t)}"}
        for key, eps in zip(("first", "second"), halves):
            m = valid & (cols["task"] == t) & np.isin(cols["epoch"], eps)
            s, g, adv = cols["success"][m].astype(float), cols["group_uid"][m], cols["advantage"][m]
            row[f"success_{key}"] = float(s.mean()) if m.any() else None
            row[f"auroc_advantage_{key}"] = signal_stats.within_group_auroc(adv, s, g)
            if key == "second":
                row["auroc_advantage_length_neutral_second"] = signal_stats.within_group_auroc(
                    signal_stats.length_neutral(adv, cols["length"][m].astype(float), g), s, g)
        rows.append(row)
    return rows


SUMMARY_KEYS = ("auroc_confidence", "auroc_advantage", "auroc_advantage_length_neutral", "top1_lift_confidence",
                "r_within_confidence")


def summary_row(rows: list[dict]) -> dict:
    """One run in one line: rollout success and length in its first and last epoch, and each signal
    statistic's mean over the first and the second half of its epochs (epochs where a statistic is
    undefined, e.g. no group with both outcomes, are left out of its mean)."""
    half = max(1, len(rows) // 2)  # the split task_rows uses, so the report's tables share their halves
    out = {"epochs": len(rows), "success_first": rows[0]["success"], "success_last": rows[-1]["success"],
           "length_first": rows[0]["length"], "length_last": rows[-1]["length"]}
    for k in SUMMARY_KEYS:
        for part, sel in (("first", rows[:half]), ("second", rows[half:])):
            vals = [r[k] for r in sel if r[k] is not None and np.isfinite(r[k])]
            out[f"{k}_{part}"] = float(np.mean(vals)) if vals else None
    return out


def summary_table(summaries: dict) -> str:
    out = ["### Every run, first half of the epochs -> second half", "",
           "| run | epochs | rollout success, first -> last epoch | AUROC confidence | AUROC advantage "
           "| AUROC advantage, length-neutral | top-1 lift (points) | r within, confidence | length, first -> last |",
           "| --- | ---: | --- | --- | --- | --- | --- | --- | --- |"]
    for name, r in summaries.items():
        cells = [f"{_fmt(r[k + '_first'], k.startswith('top1'))} -> {_fmt(r[k + '_second'], k.startswith('top1'))}"
                 for k in SUMMARY_KEYS]
        out.append(f"| {name} | {r['epochs']} | {100 * r['success_first']:.1f}% -> {100 * r['success_last']:.1f}% | "
                   + " | ".join(cells) + f" | {r['length_first']:.0f} -> {r['length_last']:.0f} |")
    return "\n".join(out)


def task_table(name: str, rows: list[dict]) -> str:
    out = [f"#### {name}, by task (first half of the epochs -> second half)", "",
           "| task | rollout success | AUROC advantage | AUROC advantage, length-neutral (second half) |",
           "| --- | --- | --- | ---: |"]
    for r in rows:
        sf, ss = (("-" if v is None else f"{100 * v:.1f}%") for v in (r["success_first"], r["success_second"]))
        out.append(f"| {r['task']} | {sf} -> {ss} | {_fmt(r['auroc_advantage_first'])} -> "
                   f"{_fmt(r['auroc_advantage_second'])} | {_fmt(r['auroc_advantage_length_neutral_second'])} |")
    return "\n".join(out)


def _fmt(x, pct=False):
    if x is None or not np.isfinite(x):
        return "-"
    return f"{100 * x:+.1f}" if pct else f"{x:.2f}"


def table(name: str, rows: list[dict]) -> str:
    out = [f"### {name}", "",
           "| epoch | success | groups with both outcomes | AUROC confidence | AUROC advantage | top-1 lift (points) "
           "| r within, confidence | r within, advantage | r within, local vs pool reward | w | length "
           "| r within, advantage vs length | r within, success vs length | AUROC advantage, length-neutral |",
           "| ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |"]
    for r in rows:
        out.append(f"| {r['epoch']} | {100 * r['success']:.1f}% | {r['mixed_groups']} / {r['groups']} "
                   f"| {_fmt(r['auroc_confidence'])} | {_fmt(r['auroc_advantage'])} "
                   f"| {_fmt(r['top1_lift_confidence'], pct=True)} | {_fmt(r['r_within_confidence'])} "
                   f"| {_fmt(r['r_within_advantage'])} | {_fmt(r['r_local_global'])} | {r['w']:.2f} "
                   f"| {r['length']:.1f} | {_fmt(r['r_within_advantage_length'])} "
                   f"| {_fmt(r['r_within_success_length'])} | {_fmt(r['auroc_advantage_length_neutral'])} |")
    return "\n".join(out)


def figure(runs: dict, path: str) -> None:
    from t2vla_jax.plots import subplots

    keys = (("success", "rollout success"), ("auroc_confidence", "within-group AUROC, confidence"),
            ("r_within_advantage", "within-group r, advantage vs success"), ("w", "fusion weight w"))
    fig, axes = subplots(1, len(keys), figsize=(4 * len(keys), 3.2))
    for name, rows in runs.items():
        ep = [r["epoch"] for r in rows]
        for ax, (k, _) in zip(axes, keys):
            ax.plot(ep, [np.nan if r[k] is None else r[k] for r in rows], marker=".", lw=1.2, label=name)
    for ax, (_, title) in zip(axes, keys):
        ax.set_title(title, fontsize=9)
        ax.set_xlabel("epoch")
    axes[2].axhline(0, color="gray", lw=0.6)
    axes[0].legend(fontsize=7)
    fig.tight_layout()
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    fig.savefig(path, dpi=90)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m experiments.records_report", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("runs", nargs="+", help="run folders with rollouts/epoch_*.npz")
    p.add_argument("--out-json", default=None)
    p.add_argument("--figure", default=None)
    args = p.parse_args(argv)
    runs, by_task = {}, {}
    for d in args.runs:
        name = os.path.basename(os.path.normpath(d))
        try:
            cols = runlog.read_rollouts(d)
        except FileNotFoundError as e:
            print(f"error: {e}", file=sys.stderr)
            return 2
        runs[name] = epoch_rows(cols)
        by_task[name] = task_rows(cols, task_names(d, int(cols["task"].max()) + 1))
    summaries = {name: summary_row(rows) for name, rows in runs.items()}
    print(summary_table(summaries) + "\n")
    for name, rows in runs.items():
        print(table(name, rows) + "\n")
        print(task_table(name, by_task[name]) + "\n")
    if args.out_json:
        def clean(rows):
            return [{k: (None if isinstance(v, float) and not np.isfinite(v) else v) for k, v in r.items()}
                    for r in rows]
        out = {n: clean(rows) for n, rows in runs.items()}
        out["by_task"] = {n: clean(rows) for n, rows in by_task.items()}
        out["summary"] = summaries
        with open(args.out_json, "w") as f:
            json.dump(out, f, indent=1)
    if args.figure:
        figure(runs, args.figure)
    return 0


if __name__ == "__main__":
    sys.exit(main())

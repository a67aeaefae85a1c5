"""Plot several run folders side by side (eval success with its 95% CI, train-rollout success, reward,
confidence, KL) and print their before/after table.

    python -m experiments.compare_runs --out docs/figures/spatial_100ep_t2vla_vs_oracle.png \\
        T²VLA=docs/measurements/ttrl_spatial_h200_100ep/t2vla oracle=docs/measurements/ttrl_spatial_h200_100ep/oracle

A run folder is what `python -m t2vla_jax.train` writes (``metrics.jsonl`` and ``eval/epoch_*.json``).
"""
import argparse
import glob
import json
import os
import sys

from t2vla_jax.plots import compare_runs
from t2vla_jax.runlog import read_jsonl


def load_run(folder):
    rows = [r for r in read_jsonl(os.path.join(folder, "metrics.jsonl")) if "loss" in r]
    evals = []
    for path in sorted(glob.glob(os.path.join(folder, "eval", "epoch_*.json"))):
        with open(path) as f:
            overall = json.load(f)["overall"]
        evals.append({"epoch": int(os.path.basename(path)[6:10]), "success": overall["rate"], "ci95": overall["ci95"]})
    if not rows and not evals:
        sys.exit(f"{folder}: no metrics.jsonl rows or eval/epoch_*.json")
    return rows, evals


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("runs", nargs="+", help="LABEL=RUN_FOLDER")
    p.add_argument("--out", required=True, help="figure path (.png)")
    p.add_argument("--window", type=int, default=10, help="running-mean window (epochs)")
    args = p.parse_args(argv)
    runs = {}
    for spec in args.runs:
        if "=" not in spec:
            p.error(f"expected LABEL=RUN_FOLDER, got {spec!r}")
        label, folder = spec.rsplit("=", 1)  # labels may hold "=" (T=1.0), folders rarely do
        runs[label] = load_run(folder)
    compare_runs(runs, args.out, window=args.window)
    print("| run | epoch | eval success | 95% CI | train success, first / last 10 epochs |\n| --- | ---: | ---: | --- | --- |")
    for label, (rows, evals) in runs.items():
        ts = [r["train_success"] for r in rows if "train_success" in r]
        train = f"{100 * sum(ts[:10]) / len(ts[:10]):.1f}% / {100 * sum(ts[-10:]) / len(ts[-10:]):.1f}%" if ts else "-"
        for e in evals:
            print(f"| {label} | {e['epoch']} | {100 * e['success']:.1f}% | [{100 * e['ci95'][0]:.1f}, "
                  f"{100 * e['ci95'][1]:.1f}] | {train if e is evals[-1] else ''} |")
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()

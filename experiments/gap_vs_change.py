"""Where greedy success moves under test-time RL, against the base's per-task gap between greedy and sampled
success: for each arm (a set of run folders, e.g. an arm's seeds), per task, the base's greedy minus sampled
success at the first evaluation (both evaluations on the same fixed states), and the greedy change from the
first to the last evaluation, each averaged over the arm's runs; then their correlation over the tasks with a
bootstrap interval (tasks resampled), and the mean change of the half of the tasks with the largest gap
against the other half.

    python -m experiments.gap_vs_change --arm "base voters" 'RUNS/object_full_consensus_base_eval_s*' \
        --arm random 'RUNS/object_full_randomT1_s*' [--out-json FILE] > table.md

A strongly negative r means greedy success falls where the base's samples at the rollout temperature succeed
far less often than its greedy path: the tasks whose greedy decisions sit nearest the sampled policy's
failures. Every run needs ``eval.sampled=true`` (the first and last evaluations' ``sampled`` block).

Where the runs hold per-rollout records (``ttrl.record_rollouts=true``), each task also gets the within-group
AUROC of the advantage for success over the first half of the epochs (``records_report.task_rows``), and its
correlation with the gap: a self-reward that still ranks successes first on the large-gap tasks points the
update the right way there, so a fall of greedy success on them is then not the reward's ranking failing.
"""

from __future__ import annotations

import argparse
import glob
import json
import os
import sys

import numpy as np

from experiments.records_report import task_names, task_rows
from t2vla_jax import runlog


def per_task(run_dir: str) -> dict[str, tuple[float, float]]:
    """task -> (base greedy minus base sampled, greedy after minus greedy before), from ``run_dir/eval``."""
    files = sorted(glob.glob(os.path.join(run_dir, "eval", "epoch_*.json")))
    if len(files) < 2:
        raise SystemExit(f"{run_dir}: needs two evaluations in eval/, found {len(files)}")
    first, last = (json.load(open(f)) for f in (files[0], files[-1]))
    if "sampled" not in first:
        raise SystemExit(f"{files[0]}: no sampled evaluation (run with eval.sampled=true)")
    return {t: (v["rate"] - first["sampled"]["tasks"][t]["rate"], last["tasks"][t]["rate"] - v["rate"])
            for t, v in first["tasks"].items()}


def advantage_auroc(run_dir: str) -> dict[str, float] | None:
    """task -> the within-group AUROC of the advantage for success over the first half of the epochs, from
    ``run_dir/rollouts``; None when the run has no per-rollout records."""
    try:
        cols = runlog.read_rollouts(run_dir)
    except FileNotFoundError:
        return None
    rows = task_rows(cols, task_names(run_dir, int(cols["task"].max()) + 1))
    return {r["task"]: r["auroc_advantage_first"] for r in rows}


def _mean_finite(values) -> float:
    finite = [v for v in values if v is not None and np.isfinite(v)]
    return float(np.mean(finite)) if finite else float("nan")


def _bootstrap_r(x: np.ndarray, y: np.ndarray, n_boot: int, seed: int) -> list[float]:
    """95% interval of r(x, y) with the tasks resampled; draws where either side is constant are skipped."""
    rng = np.random.default_rng(seed)
    boot = []
    for _ in range(n_boot):
        i = rng.integers(0, len(x), len(x))
        if np.std(x[i]) > 0 and np.std(y[i]) > 0:
            boot.append(np.corrcoef(x[i], y[i])[0, 1])
    return [float(np.percentile(boot, 2.5)), float(np.percentile(boot, 97.5))]


def arm_table(run_dirs: list[str], n_boot: int = 5000, seed: int = 0) -> dict:
    """The arm's per-task means over its runs, r(gap, change) with its 95% bootstrap interval, and the
    mean change of the larger-gap half of the tasks against the smaller-gap half."""
    tables = [per_task(d) for d in run_dirs]
    tasks = list(tables[0])
    gap = np.array([np.mean([t[k][0] for t in tables]) for k in tasks])
    change = np.array([np.mean([t[k][1] for t in tables]) for k in tasks])
    order = np.argsort(-gap)
    half = len(tasks) // 2
    out = {"runs": run_dirs, "tasks": tasks, "gap": gap.tolist(), "change": change.tolist(),
           "r": float(np.corrcoef(gap, change)[0, 1]), "r_ci95": _bootstrap_r(gap, change, n_boot, seed),
           "change_large_gap": float(change[order[:half]].mean()),
           "change_small_gap": float(change[order[half:]].mean())}
    aurocs = [a for a in map(advantage_auroc, run_dirs) if a is not None]
    if aurocs:  # NaN where a task had no mixed group in a run's first half; averaged over the runs that had one
        auroc = np.array([_mean_finite([a.get(k, np.nan) for a in aurocs]) for k in tasks])
        ok = np.isfinite(auroc)
        out.update(auroc_first=[float(x) if np.isfinite(x) else None for x in auroc], auroc_runs=len(aurocs),
                   r_gap_auroc=float(np.corrcoef(gap[ok], auroc[ok])[0, 1]),
                   r_gap_auroc_ci95=_bootstrap_r(gap[ok], auroc[ok], n_boot, seed))
    return out


def markdown(arms: dict[str, dict]) -> str:
    lines = ["| arm | runs | r over the tasks (gap, greedy change) [95% CI] | greedy change, larger-gap half | "
             "the other half |", "| --- | ---: | --- | ---: | ---: |"]
    for name, a in arms.items():
        lines.append(f"| {name} | {len(a['runs'])} | {a['r']:+.2f} [{a['r_ci95'][0]:+.2f}, {a['r_ci95'][1]:+.2f}] | "
                     f"{100 * a['change_large_gap']:+.1f} | {100 * a['change_small_gap']:+.1f} |")
    with_auroc = {n: a for n, a in arms.items() if "auroc_first" in a}
    if with_auroc:
        lines += ["", "| arm | runs with records | r over the tasks (gap, advantage AUROC, first half) [95% CI] |",
                  "| --- | ---: | --- |"]
        lines += [f"| {n} | {a['auroc_runs']} | {a['r_gap_auroc']:+.2f} [{a['r_gap_auroc_ci95'][0]:+.2f}, "
                  f"{a['r_gap_auroc_ci95'][1]:+.2f}] |" for n, a in with_auroc.items()]
    first = next(iter(arms.values()))
    lines += ["", "| task | " + " | ".join(f"{n}: gap / change" + (" / AUROC" if n in with_auroc else "")
                                         for n in arms) + " |",
              "| --- | " + " | ".join("---" for _ in arms) + " |"]

    def cell(a, task):
        i = a["tasks"].index(task)
        text = f"{100 * a['gap'][i]:.0f} / {100 * a['change'][i]:+.1f}"
        if "auroc_first" in a:
            text += " / " + ("n/a" if a["auroc_first"][i] is None else f"{a['auroc_first'][i]:.2f}")
        return text

    for task in first["tasks"]:
        cells = [cell(a, task) for a in arms.values()]
        lines.append(f"| {task} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--arm", nargs=2, action="append", metavar=("NAME", "GLOB"), required=True,
                   help="an arm's name and a glob of its run folders (repeatable)")
    p.add_argument("--out-json", default=None)
    args = p.parse_args(argv)
    arms = {}
    for name, pattern in args.arm:
        dirs = sorted(d for d in glob.glob(pattern) if os.path.isdir(d))
        if not dirs:
            raise SystemExit(f"--arm {name!r}: no run folder matches {pattern!r}")
        arms[name] = arm_table(dirs)
    print(markdown(arms))
    if args.out_json:
        with open(args.out_json, "w") as f:
            json.dump(arms, f, indent=1)


if __name__ == "__main__":
    sys.exit(main())

"""Would another score computed from the same rollouts point closer to success than the trainer's advantage?
From per-rollout records (``ttrl.record_rollouts=true``), the within-group Pearson r with success of the
advantage and of scores a self-reward could use instead, all computed without success: the confidence, its
top-k indicator within the group (k = 1, 2, 4: a pseudo-label "this rollout is among the group's k most
confident"), the similarity rewards to the local expert and to the pool, the negated effective length, the
confidence of the first five chunks and of the least confident chunk (``screen_confidence.scores``), and the confidence and the advantage with their
within-group dependence on length removed. The r is the one the gain over the random control scales with
(docs/RESULTS.md, "T²VLA at the GPU size on the 1-shot bases"); it is computed per epoch over the groups with
both outcomes and averaged over the first and the second half of the epochs. ``--metric auroc`` reports the
within-group AUROC instead, ``--task`` keeps one task's rollouts (its index in the run's ``env.tasks``) and
``--per-epoch`` gives every epoch its own row, to follow how a score's ranking of one task changes as the run
trains. Success is read to report only.

    python -m experiments.score_alternatives RUN_DIR [RUN_DIR ...] [--metric r|auroc] [--task I] [--per-epoch]
        [--out-json FILE]
"""

from __future__ import annotations

import argparse
import json
import os
import sys

import numpy as np

from experiments import screen_confidence
from t2vla_jax import runlog, signal_stats

TOP_K = (1, 2, 4)


def top_k_indicator(score, group, k: int):
    """1.0 for the ``k`` highest-scoring rollouts of each group (ties broken by order), else 0.0."""
    score = np.asarray(score, float)
    out = np.zeros_like(score)
    for g in np.unique(group):
        idx = np.flatnonzero(group == g)
        out[idx[np.argsort(-score[idx], kind="stable")[:k]]] = 1.0
    return out


def candidate_scores(cols: dict) -> dict:
    """Every candidate for one epoch's valid rollouts (arrays of equal length, ``group`` the group id)."""
    g, conf, length = cols["group"], cols["confidence"], cols["length"].astype(float)
    chunk_scores = screen_confidence.scores(cols["chunk_logp"])
    scores = {"advantage": cols["advantage"], "confidence": conf}
    scores.update({f"top{k}_confidence": top_k_indicator(conf, g, k) for k in TOP_K})
    scores.update({"r_local": cols["r_local"], "r_global": np.where(np.isfinite(cols["r_global"]),
                                                                   cols["r_global"], 0.0),
                   "shorter": -length,
                   "confidence_first5": chunk_scores["first_5"], "confidence_min_chunk": chunk_scores["min"],
                   "confidence_length_neutral": signal_stats.length_neutral(conf, length, g),
                   "advantage_length_neutral": signal_stats.length_neutral(cols["advantage"], length, g)})
    return scores


METRICS = {"r": lambda x, s, g: signal_stats.within_group_r(x, s.astype(float), g),
           "auroc": lambda x, s, g: signal_stats.within_group_auroc(x, s.astype(bool), g)}


def run_table(cols: dict, metric: str = "r", task: int | None = None, per_epoch: bool = False) -> dict:
    """{row: {score: mean within-group ``metric`` over the row's epochs}}; the rows are the first and the
    second half of the epochs, or (``per_epoch``) each epoch; ``task`` keeps that task's rollouts only."""
    if metric not in METRICS:
        raise ValueError(f"metric must be one of {list(METRICS)}, got {metric!r}")
    epochs = np.unique(cols["epoch"])
    if per_epoch:
        halves = {f"epoch {int(ep)}": [ep] for ep in epochs}
    else:
        halves = {"first": epochs[: len(epochs) // 2], "second": epochs[len(epochs) // 2:]}
    valid = cols["valid"].astype(bool)
    if task is not None:
        if not np.any(cols["task"] == task):
            raise ValueError(f"task {task} has no rollouts in these records (tasks: {np.unique(cols['task']).tolist()})")
        valid = valid & (cols["task"] == task)
    out = {}
    for half, eps in halves.items():
        per = {}
        for ep in eps:
            m = (cols["epoch"] == ep) & valid
            sub = {k: v[m] for k, v in cols.items()}
            for name, x in candidate_scores(sub).items():
                per.setdefault(name, []).append(METRICS[metric](x, sub["success"], sub["group"]))
        out[half] = {k: (float(np.nanmean(v)) if np.isfinite(v).any() else None) for k, v in per.items()}
    return out


def failure_groups(cols: dict, task: int | None = None) -> dict:
    """{epoch: row} of what the advantage does where no rollout of a group succeeds: the groups (of
    ``task``, or all), how many are all failures, and over those the within-group r of the advantage with the
    effective length. The oracle gives such a group no advantage; a self-reward still ranks its rollouts,
    and a negative r means it pushes the policy toward its shorter failures."""
    valid = cols["valid"].astype(bool) if task is None else cols["valid"].astype(bool) & (cols["task"] == task)
    out = {}
    for ep in np.unique(cols["epoch"]):
        m = (cols["epoch"] == ep) & valid
        g, s = cols["group"][m], cols["success"][m].astype(bool)
        ids = np.unique(g)
        failed = [i for i in ids if not s[g == i].any()]
        f = np.isin(g, failed)
        r = (signal_stats.within_group_corr(cols["advantage"][m][f], cols["length"][m][f].astype(float), g[f])
             if failed else float("nan"))
        out[f"epoch {int(ep)}"] = {"groups": int(ids.size), "all_failure_groups": len(failed),
                                   "success": float(s.mean()) if s.size else None,
                                   "r_advantage_length_all_failure": None if not np.isfinite(r) else float(r)}
    return out


GROUP_KINDS = ("no success", "mixed", "all success")


def reward_spread(cols: dict, task: int | None = None) -> dict:
    """{kind: {"groups", "median_ratio"}}: per group (of ``task``, or all) with two or more valid rollouts, the
    standard deviation of its rewards over that epoch's whole-batch standard deviation, by whether none, some or
    all of its rollouts succeed; medians over all epochs. Eq. 13 divides by the group's own deviation, so every
    group's advantages come out the same size; dividing by the batch's instead would shrink a group's push in
    proportion to this ratio, so where the ratio of the groups with no success is close to the mixed groups',
    that change would not take their push away."""
    valid = cols["valid"].astype(bool)
    ratios = {k: [] for k in GROUP_KINDS}
    for ep in np.unique(cols["epoch"]):
        m = (cols["epoch"] == ep) & valid
        batch_sd = float(cols["reward"][m].std())
        if batch_sd <= 0:
            continue
        sel = m if task is None else m & (cols["task"] == task)
        for i in np.unique(cols["group"][sel]):
            g = sel & (cols["group"] == i)
            if g.sum() < 2:
                continue
            s = cols["success"][g].astype(bool)
            kind = GROUP_KINDS[0] if not s.any() else GROUP_KINDS[2] if s.all() else GROUP_KINDS[1]
            ratios[kind].append(float(cols["reward"][g].std()) / batch_sd)
    return {k: {"groups": len(v), "median_ratio": float(np.median(v)) if v else None} for k, v in ratios.items()}


def failure_groups_by_task(runs_cols: list[dict]) -> dict:
    """{task: summary} over several runs' records: how many of the task's groups had no success, over how many
    (run, epoch) cells the advantage could be compared with length there, in how many of them it preferred the
    shorter failures (r < 0), and the median r."""
    tasks = sorted(set().union(*(np.unique(c["task"]).tolist() for c in runs_cols)))
    out = {}
    for t in tasks:
        rs, failed, groups = [], 0, 0
        for c in runs_cols:
            for row in failure_groups(c, t).values():
                failed += row["all_failure_groups"]
                groups += row["groups"]
                if row["r_advantage_length_all_failure"] is not None:
                    rs.append(row["r_advantage_length_all_failure"])
        out[int(t)] = {"all_failure_groups": failed, "groups": groups, "epochs_with_r": len(rs),
                       "epochs_r_negative": int(np.sum(np.asarray(rs) < 0)),
                       "median_r": float(np.median(rs)) if rs else None}
    return out


def table(results: dict) -> str:
    names = list(next(iter(next(iter(results.values())).values())))
    lines = ["| run | epochs | " + " | ".join(names) + " |", "| --- | --- |" + " ---: |" * len(names)]
    for run, halves in results.items():
        for half, row in halves.items():
            cells = ["-" if row[n] is None else f"{row[n]:+.2f}" for n in names]
            lines.append(f"| {run} | {half} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m experiments.score_alternatives", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("runs", nargs="+", help="run folders with rollouts/epoch_*.npz")
    p.add_argument("--metric", choices=sorted(METRICS), default="r", help="within-group r (default) or AUROC")
    p.add_argument("--task", type=int, default=None, help="only this task's rollouts (index in env.tasks)")
    p.add_argument("--per-epoch", action="store_true", help="one row per epoch instead of two halves")
    p.add_argument("--failure-groups", action="store_true",
                   help="also tabulate, per epoch, the groups with no success and how the advantage ranks "
                        "their rollouts by length")
    p.add_argument("--failure-groups-by-task", action="store_true",
                   help="also summarise, per task over all the runs, the groups with no success and how often the "
                        "advantage there preferred the shorter failures")
    p.add_argument("--reward-spread", action="store_true",
                   help="also tabulate each group's reward spread against the batch's, for groups with no, some "
                        "and only successes")
    p.add_argument("--out-json", default=None)
    args = p.parse_args(argv)
    records, results = {}, {}  # each run's records are read once and serve every table
    for d in args.runs:
        name = os.path.basename(os.path.normpath(d))
        try:
            records[name] = runlog.read_rollouts(d)
            results[name] = run_table(records[name], args.metric, args.task, args.per_epoch)
        except FileNotFoundError as e:
            print(f"error: {e}", file=sys.stderr)
            return 2
        except ValueError as e:
            print(f"error: {d}: {e}", file=sys.stderr)
            return 2
    what = {"r": "r", "auroc": "AUROC"}[args.metric]
    spans = "each epoch" if args.per_epoch else "mean over each half's epochs"
    only = "" if args.task is None else f"; task {args.task} only"
    print(f"Within-group {what} with success ({spans}; groups with both outcomes{only})\n")
    print(table(results))
    if args.failure_groups:
        print("\nGroups with no success, per epoch: groups / all-failure groups / success rate / within-group r "
              f"of the advantage with the effective length over the all-failure groups{only}\n")
        print("| run | epoch | groups | all-failure groups | success | r(advantage, length) |")
        print("| --- | --- | ---: | ---: | ---: | ---: |")
        for name, cols in records.items():
            rows = failure_groups(cols, args.task)
            results[name]["failure_groups"] = rows
            for ep, row in rows.items():
                r = row["r_advantage_length_all_failure"]
                print(f"| {name} | {ep} | {row['groups']} | {row['all_failure_groups']} | "
                      f"{100 * (row['success'] or 0):.0f}% | {'-' if r is None else f'{r:+.2f}'} |")
    if args.failure_groups_by_task:
        summary = failure_groups_by_task(list(records.values()))
        print("\nGroups with no success, per task over all the runs' epochs: such groups / all groups, the epochs in "
              "which the advantage could be compared with length there, those where it preferred the shorter "
              "failures (r < 0), and the median r\n")
        print("| task | groups with no success | epochs with such groups | of them r < 0 | median r |")
        print("| ---: | ---: | ---: | ---: | ---: |")
        for t, row in summary.items():
            med = "-" if row["median_r"] is None else f"{row['median_r']:+.2f}"
            print(f"| {t} | {row['all_failure_groups']} / {row['groups']} | {row['epochs_with_r']} | "
                  f"{row['epochs_r_negative']} | {med} |")
        results["_failure_groups_by_task"] = summary
    if args.reward_spread:
        print("\nEach group's reward standard deviation over its epoch's batch standard deviation, median over the "
              f"epochs' groups (groups with two or more valid rollouts{only})\n")
        print("| run | " + " | ".join(GROUP_KINDS) + " |")
        print("| --- |" + " ---: |" * len(GROUP_KINDS))
        for name, cols in records.items():
            row = reward_spread(cols, args.task)
            results[name]["reward_spread"] = row
            cells = ["-" if row[k]["median_ratio"] is None else f"{row[k]['median_ratio']:.2f} ({row[k]['groups']})"
                     for k in GROUP_KINDS]
            print(f"| {name} | " + " | ".join(cells) + " |")
    if args.out_json:
        with open(args.out_json, "w") as f:
            json.dump(results, f, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())

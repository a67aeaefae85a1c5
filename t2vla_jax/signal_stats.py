"""How much a per-rollout score says about success: the statistics ``diagnose`` reports for confidence, the
similarity reward and the advantage (issue: a self-reward that carries signal).

Everything is numpy on host arrays of one value per rollout. ``success`` is read here only to *report*
how well a score predicts it; nothing in this module feeds a reward.

The two headline numbers compare rollouts that started from the same (task, initial state), so neither
task difficulty nor the initial state can explain them:

  within-group AUROC   P(score of a success > score of a failure of the same group), ties 1/2, pooled over
                       every (success, failure) pair of every group with both outcomes;
  top-1 lift           success of the group's highest-scoring rollout (tied maxima: their mean) minus the group's mean success,
                       averaged over groups (what electing that rollout as the expert gains over a random one).

Both come with percentile-bootstrap intervals over groups. Pooled Pearson r, r over score deciles and the
partial r given the effective length are reported beside them.
"""

from __future__ import annotations

import numpy as np


def _groups(group):
    """(unique ids, index lists) of a (N,) group-id array."""
    group = np.asarray(group)
    order = np.argsort(group, kind="stable")
    ids, starts = np.unique(group[order], return_index=True)
    return ids, np.split(order, starts[1:])


def _pair_counts(score, success):
    """(sum over success x failure pairs of [s_succ > s_fail] + 1/2 [tie], number of pairs) of one group."""
    pos, neg = score[success], score[~success]
    if pos.size == 0 or neg.size == 0:
        return 0.0, 0
    diff = pos[:, None] - neg[None, :]
    return float(np.sum(diff > 0) + 0.5 * np.sum(diff == 0)), pos.size * neg.size


def within_group_auroc_parts(score, success, group):
    """Per group: (wins, pairs) for the within-group AUROC."""
    score, success = np.asarray(score, float), np.asarray(success, bool)
    _, members = _groups(group)
    return np.asarray([_pair_counts(score[m], success[m]) for m in members], float).reshape(-1, 2)


def within_group_auroc(score, success, group) -> float:
    """Pooled within-group AUROC of ``score`` for ``success``; nan if no group has both outcomes."""
    parts = within_group_auroc_parts(score, success, group)
    pairs = parts[:, 1].sum()
    return float(parts[:, 0].sum() / pairs) if pairs else float("nan")


def top1_lift_parts(score, success, group):
    """Per group: success of its highest-scoring rollout minus its mean success; tied maxima count by their
    mean success (an all-tied group, e.g. a zero advantage, lifts by 0)."""
    score, success = np.asarray(score, float), np.asarray(success, float)
    _, members = _groups(group)
    return np.asarray([success[m][score[m] == score[m].max()].mean() - success[m].mean() for m in members], float)


def top1_lift(score, success, group) -> float:
    parts = top1_lift_parts(score, success, group)
    return float(parts.mean()) if parts.size else float("nan")


def _demeaned_r(x, y, members) -> float:
    """Pearson r of x and y over the given groups, each group's means subtracted; nan if none."""
    if not members:
        return float("nan")
    x = np.concatenate([x[m] - x[m].mean() for m in members])
    y = np.concatenate([y[m] - y[m].mean() for m in members])
    den = np.sqrt((x * x).sum() * (y * y).sum())
    return float((x * y).sum() / den) if den > 0 else float("nan")


def within_group_r(score, success, group) -> float:
    """Pearson r of score and success once each group's means are subtracted, over the groups with both
    outcomes (the others carry nothing); nan if there are none."""
    score, success = np.asarray(score, float), np.asarray(success, float)
    _, members = _groups(group)
    return _demeaned_r(score, success, [m for m in members if success[m].min() != success[m].max()])


def within_group_corr(x, y, group) -> float:
    """Pearson r of two scores once each group's means are subtracted, over every group (how much of one
    score's within-group spread the other repeats, e.g. the pool's reward against the local expert's)."""
    return _demeaned_r(np.asarray(x, float), np.asarray(y, float), list(_groups(group)[1]))


def length_neutral(score, length, group):
    """``score`` with its within-group linear dependence on ``length`` removed: per group, the residual of a
    least-squares fit of the demeaned score on the demeaned length (a group of one length keeps its demeaned
    score). What a score says about success *beyond* how long the rollouts ran: successful rollouts finish
    and stop sooner, so a score that prefers short rollouts predicts success at first without telling a
    finished rollout from one that stopped early."""
    score, length = np.asarray(score, float), np.asarray(length, float)
    out = np.zeros_like(score)
    for m in _groups(group)[1]:
        x, z = score[m] - score[m].mean(), length[m] - length[m].mean()
        zz = float((z * z).sum())
        out[m] = x - (float((x * z).sum()) / zz) * z if zz > 0 else x
    return out


def standardize_within_groups(score, group):
    """``score`` demeaned and divided by its standard deviation within each group (a constant group gets 0), so
    that scores on different scales can be added group by group."""
    score = np.asarray(score, float)
    out = np.zeros_like(score)
    for m in _groups(group)[1]:
        x = score[m] - score[m].mean()
        sd = float(x.std())
        out[m] = x / sd if sd > 0 else 0.0
    return out


def pearson_r(x, y) -> float:
    x, y = np.asarray(x, float), np.asarray(y, float)
    if x.size < 2 or np.std(x) == 0 or np.std(y) == 0:
        return float("nan")
    return float(np.corrcoef(x, y)[0, 1])


def decile_r(score, success, bins: int = 10) -> float:
    """r between the mean score and the success rate of the score's quantile bins (the paper's binned view)."""
    score, success = np.asarray(score, float), np.asarray(success, float)
    if score.size < bins:
        return float("nan")
    order = np.argsort(score, kind="stable")
    parts = np.array_split(order, bins)
    return pearson_r([score[p].mean() for p in parts], [success[p].mean() for p in parts])


def partial_r(x, y, z) -> float:
    """Partial correlation of x and y given z (both residualised on z by least squares)."""
    x, y, z = (np.asarray(v, float) for v in (x, y, z))
    if np.std(z) == 0:
        return pearson_r(x, y)
    design = np.stack([np.ones_like(z), z], 1)
    res = lambda v: v - design @ np.linalg.lstsq(design, v, rcond=None)[0]  # noqa: E731
    return pearson_r(res(x), res(y))


def bootstrap_ci(group_stat, n_boot: int = 1000, seed: int = 0, level: float = 0.95):
    """Percentile interval of a statistic of per-group parts resampled with replacement over groups.

    ``group_stat`` is (parts (G, ...), fn: parts -> float)."""
    parts, fn = group_stat
    parts = np.asarray(parts)
    if parts.shape[0] == 0:
        return [float("nan"), float("nan")]
    rng = np.random.default_rng(seed)
    draws = [fn(parts[rng.integers(0, parts.shape[0], parts.shape[0])]) for _ in range(n_boot)]
    draws = np.asarray([d for d in draws if np.isfinite(d)])
    if draws.size == 0:
        return [float("nan"), float("nan")]
    lo, hi = np.percentile(draws, [50 * (1 - level), 50 * (1 + level)])
    return [float(lo), float(hi)]


def _auroc_of_parts(parts):
    pairs = parts[:, 1].sum()
    return parts[:, 0].sum() / pairs if pairs else float("nan")


def signal_report(score, success, group, length=None, task=None, n_boot: int = 1000, seed: int = 0) -> dict:
    """Every statistic of one score: within-group AUROC and top-1 lift with bootstrap CIs, the number of
    groups with both outcomes, pooled / decile / length-partial r, and (with ``task``) the AUROC, lift and r
    of each task."""
    score, success, group = np.asarray(score, float), np.asarray(success, bool), np.asarray(group)
    auc_parts = within_group_auroc_parts(score, success, group)
    lift_parts = top1_lift_parts(score, success, group)
    mixed = auc_parts[:, 1] > 0
    out = {
        "within_group_auroc": _auroc_of_parts(auc_parts),
        "within_group_auroc_ci95": bootstrap_ci((auc_parts, _auroc_of_parts), n_boot, seed),
        "top1_lift": float(lift_parts.mean()) if lift_parts.size else float("nan"),
        "top1_lift_ci95": bootstrap_ci((lift_parts, np.mean), n_boot, seed),
        "top1_lift_mixed_groups": float(lift_parts[mixed].mean()) if mixed.any() else float("nan"),
        "groups": int(len(lift_parts)), "mixed_groups": int(mixed.sum()), "rollouts": int(score.size),
        "success_rate": float(success.mean()) if success.size else float("nan"),
        "pooled_r": pearson_r(score, success), "decile_r": decile_r(score, success),
    }
    out["within_group_auroc"] = float(out["within_group_auroc"])
    if length is not None:
        out["partial_r_given_length"] = partial_r(score, success, length)
        out["r_with_length"] = pearson_r(score, length)
    if task is not None:
        task = np.asarray(task)
        out["per_task"] = {
            int(k): {"within_group_auroc": within_group_auroc(score[task == k], success[task == k], group[task == k]),
                     "top1_lift": top1_lift(score[task == k], success[task == k], group[task == k]),
                     "pooled_r": pearson_r(score[task == k], success[task == k]),
                     "success_rate": float(success[task == k].mean())}
            for k in np.unique(task)}
    return out


def carries_signal(report: dict, auroc: float = 0.65, lift: float = 0.10) -> bool:
    """The go/no-go line: within-group AUROC >= 0.65 and top-1 lift >= +10 points."""
    return bool(report["within_group_auroc"] >= auroc and report["top1_lift"] >= lift)

"""The diagnosis statistics on hand cases: each would fail if the statistic compared across groups, ignored
ties, picked the wrong rollout or mis-resampled."""

import numpy as np
import pytest

from t2vla_jax import signal_stats as ss


def test_within_group_auroc_hand_case():
    # group 0: successes score 3, 1; failure 2 -> pairs (3>2) win, (1<2) loss -> 1/2
    # group 1: success 5, failures 5 (tie), 0 (win) -> 1.5/2; group 2: all failures, no pairs
    score = [3, 1, 2, 5, 5, 0, 9, 9]
    success = [1, 1, 0, 1, 0, 0, 0, 0]
    group = [0, 0, 0, 1, 1, 1, 2, 2]
    assert ss.within_group_auroc(score, success, group) == pytest.approx((1 + 1.5) / 4)


def test_within_group_auroc_ignores_between_group_differences():
    # every success sits in a high-scoring group but ranks last inside it: pooled r is high, AUROC is 0
    score = np.array([10, 11, 12, 0, 1, 2], float)
    success = np.array([1, 0, 0, 0, 0, 0], bool)
    success[3] = True
    group = [0, 0, 0, 1, 1, 1]
    assert ss.within_group_auroc(score, success, group) == 0.0
    assert np.isnan(ss.within_group_auroc([1, 2], [0, 0], [0, 0]))


def test_top1_lift_hand_case():
    # group 0: best score (index 1) succeeds, mean 0.5 -> +0.5; group 1: best fails, mean 0.5 -> -0.5;
    # group 2: all succeed -> 0
    score = [0, 2, 1, 3, 1, 0]
    success = [0, 1, 1, 0, 1, 1]
    group = [0, 0, 1, 1, 2, 2]
    parts = ss.top1_lift_parts(score, success, group)
    np.testing.assert_allclose(parts, [0.5, -0.5, 0.0])
    assert ss.top1_lift(score, success, group) == pytest.approx(0.0)


def test_perfect_and_inverted_scores():
    rng = np.random.default_rng(0)
    group = np.repeat(np.arange(40), 8)
    success = rng.random(group.size) < 0.4
    good = success + 0.01 * rng.random(group.size)
    rep = ss.signal_report(good, success, group, length=rng.random(group.size), task=group % 4, n_boot=200)
    assert rep["within_group_auroc"] == 1.0 and rep["top1_lift"] > 0.3
    assert ss.carries_signal(rep)
    lo, hi = rep["top1_lift_ci95"]
    assert lo <= rep["top1_lift"] <= hi and hi - lo > 0
    bad = ss.signal_report(-good, success, group, n_boot=200)
    assert bad["within_group_auroc"] == 0.0 and bad["top1_lift"] < 0 and not ss.carries_signal(bad)
    noise = ss.signal_report(rng.random(group.size), success, group, n_boot=200)
    lo, hi = noise["within_group_auroc_ci95"]
    assert lo < 0.5 < hi  # a score unrelated to success: the interval holds a coin's 0.5
    assert set(rep["per_task"]) == {0, 1, 2, 3}


def test_partial_r_removes_a_shared_length_effect():
    rng = np.random.default_rng(1)
    length = rng.random(2000)
    success = length + 0.1 * rng.standard_normal(2000)
    score = length + 0.1 * rng.standard_normal(2000)  # related to success only through length
    assert ss.pearson_r(score, success) > 0.8
    assert abs(ss.partial_r(score, success, length)) < 0.1


def test_decile_r_and_degenerate_inputs():
    x = np.arange(100.0)
    assert ss.decile_r(x, x > 50) > 0.8
    assert np.isnan(ss.decile_r(x[:5], x[:5] > 2))
    assert np.isnan(ss.pearson_r([1, 1, 1], [0, 1, 0]))


def test_within_group_r_ignores_groups_with_one_outcome_and_group_offsets():
    success = np.array([1, 0, 1, 0, 1, 1], bool)
    group = np.array([0, 0, 1, 1, 2, 2])
    # group 1's scores sit 100 higher: only the offsets within groups count; group 2 has one outcome
    score = np.array([1.0, 0.0, 101.0, 100.0, -5.0, 7.0])
    assert ss.within_group_r(score, success, group) == pytest.approx(1.0)
    assert ss.within_group_r(-score, success, group) == pytest.approx(-1.0)
    assert np.isnan(ss.within_group_r(score, np.ones(6, bool), group))


def test_within_group_corr_removes_group_offsets_and_sees_the_sign():
    group = np.array([0, 0, 0, 1, 1, 1])
    x = np.array([1.0, 2.0, 3.0, 11.0, 12.0, 13.0])
    y = np.array([5.0, 6.0, 7.0, -4.0, -3.0, -2.0])  # pooled r is negative, within each group +1
    assert ss.pearson_r(x, y) < 0
    assert ss.within_group_corr(x, y, group) == pytest.approx(1.0)
    assert ss.within_group_corr(x, -y, group) == pytest.approx(-1.0)
    assert np.isnan(ss.within_group_corr(np.ones(6), y, group))


def test_length_neutral_removes_what_length_explains_and_keeps_the_rest():
    rng = np.random.default_rng(0)
    group = np.repeat(np.arange(20), 8)
    length = rng.integers(60, 160, size=group.size).astype(float)
    success = rng.random(group.size) < 0.4
    # a score that is length alone carries no signal once length is removed ...
    only_length = -length + 5.0 * group
    assert np.allclose(ss.length_neutral(only_length, length, group), 0.0, atol=1e-9)
    # ... one that is success plus length keeps its success signal whole
    mixed = success.astype(float) - 0.03 * length
    neutral = ss.length_neutral(mixed, length, group)
    assert ss.within_group_auroc(neutral, success, group) > 0.9
    assert ss.within_group_auroc(mixed, success, group) < ss.within_group_auroc(neutral, success, group)
    # residuals are orthogonal to length within every group, and a one-length group keeps its demeaned score
    for g in range(20):
        m = group == g
        assert abs(np.dot(neutral[m], length[m] - length[m].mean())) < 1e-6
    flat = ss.length_neutral(np.arange(4.0), np.full(4, 100.0), np.zeros(4, int))
    np.testing.assert_allclose(flat, np.arange(4.0) - 1.5)

"""Group consensus (t2vla_jax.consensus) on hand-made groups: typical rollouts score above outliers,
invalid and lone rollouts are handled, the end point is the horizon's last step, and reference voters (the
frozen base's rollouts) replace the group's own."""

import jax.numpy as jnp
import numpy as np

from t2vla_jax.consensus import (consensus_columns, consensus_reward, end_points, endpoint_consensus, group_members,
                                 trajectory_consensus)

K = 4


def _points():
    # group 0: three end points within 1 cm of each other and one 30 cm away; group 1: all four spread out
    g0 = [[0.0, 0.0, 0.0], [0.01, 0.0, 0.0], [0.0, 0.01, 0.0], [0.3, 0.0, 0.0]]
    g1 = [[0.0, 0.0, 0.0], [0.1, 0.0, 0.0], [0.0, 0.2, 0.0], [0.0, 0.0, 0.3]]
    return jnp.asarray(g0 + g1, jnp.float32)


def test_group_members_are_the_rollouts_own_group():
    x = jnp.arange(8)
    np.testing.assert_array_equal(np.asarray(group_members(x, K)), [[0, 1, 2, 3]] * 4 + [[4, 5, 6, 7]] * 4)


def test_the_outlier_scores_lowest_and_the_cluster_highest():
    dist, dens = endpoint_consensus(_points(), jnp.ones(8, bool), K)
    dist, dens = np.asarray(dist), np.asarray(dens)
    for s in (dist, dens):
        assert s[3] < s[:3].min(), s
    assert np.all(dist <= 0)
    assert np.all((dens >= 0) & (dens <= 1))


def test_invalid_rollouts_neither_count_nor_score_and_a_lone_rollout_scores_zero():
    pts = _points()
    valid = jnp.ones(8, bool).at[3].set(False)
    a = endpoint_consensus(pts, valid, K)
    b = endpoint_consensus(pts.at[3].set(jnp.asarray([5.0, 5.0, 5.0])), valid, K)  # moving it changes nothing
    for x, y in zip(a, b):
        np.testing.assert_allclose(np.asarray(x)[:3], np.asarray(y)[:3], rtol=1e-6)
    lone = jnp.zeros(8, bool).at[4].set(True)  # group 1 has one valid rollout
    for s in endpoint_consensus(pts, lone, K):
        assert float(s[4]) == 0.0


def test_end_points_take_the_horizons_last_step():
    feats = jnp.arange(2 * 5 * 1, dtype=jnp.float32).reshape(2, 5, 1)
    np.testing.assert_array_equal(np.asarray(end_points(feats, jnp.asarray([3, 9]))[:, 0]), [2.0, 9.0])


def test_identical_paths_agree_and_a_different_path_agrees_less():
    t = jnp.linspace(0, 1, 12)
    line = jnp.stack([t, t, t], -1)
    other = jnp.stack([t, -t, 0 * t], -1)
    feats = jnp.stack([line, line, line, other] * 2)  # (8, 12, 3)
    sims = np.asarray(trajectory_consensus(feats, jnp.full((8,), 12), jnp.ones(8, bool), K))
    assert sims[3] < sims[:3].min() and sims[:3].max() <= 1.0 + 1e-6
    cols = consensus_columns(feats, jnp.ones((8, 12, 1)), jnp.full((8,), 12), jnp.ones(8, bool), K)
    assert set(cols) == {"endpoint_distance", "endpoint_density", "endpoint_gripper_density", "path_dtw"}
    assert all(np.asarray(v).shape == (8,) for v in cols.values())


def _paths():
    """(8, 12, 3): in each group of 4 the policy's rollouts 0 and 1 follow ``line``, 2 and 3 ``other``, and the
    reference rollouts all follow ``line`` in group 0 and ``other`` in group 1."""
    t = jnp.linspace(0, 1, 12)
    line, other = jnp.stack([t, t, t], -1), jnp.stack([t, -t, 0 * t], -1)
    rec = jnp.stack([line, line, other, other] * 2)
    ref = jnp.stack([line] * 4 + [other] * 4)
    return rec, ref


def _reference(ee, valid=None):
    n = ee.shape[0]
    return {"ee": ee, "gripper": jnp.ones((n, ee.shape[1], 1)), "n_steps": jnp.full((n,), ee.shape[1]),
            "valid": jnp.ones(n, bool) if valid is None else valid}


def test_reference_voters_decide_which_path_is_typical():
    """With the group split 2-2 its own vote cannot separate the paths; the reference (the base) does, in
    opposite directions in the two groups, for every score; and the group's own rollouts no longer vote."""
    rec, ref = _paths()
    grip, steps, valid = jnp.ones((8, 12, 1)), jnp.full((8,), 12), jnp.ones(8, bool)
    for name in ("path_dtw", "endpoint_distance", "endpoint_density", "endpoint_gripper_density"):
        own = np.asarray(consensus_reward(name, rec, grip, steps, valid, K))
        np.testing.assert_allclose(own[:2], own[2:4], rtol=1e-5)  # 2-2: a tie within the group
        voted = np.asarray(consensus_reward(name, rec, grip, steps, valid, K, reference=_reference(ref)))
        assert voted[:2].min() > voted[2:4].max() and voted[6:8].min() > voted[4:6].max(), (name, voted)
        moved = rec.at[1].set(rec[2])  # a group member changes; rollout 0's voters do not
        again = np.asarray(consensus_reward(name, moved, grip, steps, valid, K, reference=_reference(ref)))
        if name != "path_dtw":  # (the path's min-max scaling spans the whole batch, so it may move a little)
            np.testing.assert_allclose(again[0], voted[0], rtol=1e-6)


def test_invalid_reference_rollouts_do_not_vote():
    rec, ref = _paths()
    grip, steps, valid = jnp.ones((8, 12, 1)), jnp.full((8,), 12), jnp.ones(8, bool)
    ref_valid = jnp.ones(8, bool).at[jnp.arange(4)].set(False)  # group 0 has no valid reference
    bad = ref.at[:4].set(99.0)
    for name in ("endpoint_distance", "endpoint_density"):
        a = np.asarray(consensus_reward(name, rec, grip, steps, valid, K, reference=_reference(ref, ref_valid)))
        b = np.asarray(consensus_reward(name, rec, grip, steps, valid, K, reference=_reference(bad, ref_valid)))
        np.testing.assert_array_equal(a[:4], 0.0)
        np.testing.assert_allclose(a[4:], b[4:], rtol=1e-6)

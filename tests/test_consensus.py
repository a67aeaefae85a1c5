"""Group consensus (t2vla_jax.consensus) on hand-made groups: typical rollouts score above outliers,
invalid and lone rollouts are handled, and the end point is the horizon's last step."""

import jax.numpy as jnp
import numpy as np

from t2vla_jax.consensus import consensus_columns, end_points, endpoint_consensus, group_members, trajectory_consensus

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

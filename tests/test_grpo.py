import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from t2vla_jax.grpo import AdaptiveKLController, clipped_surrogate, group_advantages, length_neutral_rewards
from t2vla_jax.signal_stats import length_neutral


@given(st.lists(st.lists(st.floats(-10, 10, width=32), min_size=2, max_size=8), min_size=1, max_size=5),
       st.integers(0, 2**16))
def test_group_advantages_are_standardised_per_group(groups, seed):
    rewards = np.concatenate([np.array(g, np.float32) for g in groups])
    gid = np.concatenate([np.full(len(g), i) for i, g in enumerate(groups)])
    perm = np.random.default_rng(seed).permutation(len(rewards))  # groups need not be contiguous
    adv = np.asarray(jax.jit(group_advantages, static_argnums=2)(rewards[perm], gid[perm], len(groups)))
    inv = np.empty_like(perm)
    inv[perm] = np.arange(len(perm))
    adv = adv[inv]
    for i, g in enumerate(groups):
        a = adv[gid == i]
        assert np.isfinite(a).all()
        if np.ptp(np.float32(g)) == 0:
            assert np.all(a == 0.0)
        elif np.std(np.float32(g)) > 1e-2:
            assert abs(a.mean()) < 1e-4
            assert np.std(a) == pytest.approx(1.0, rel=1e-3)


def test_constant_group_is_exactly_zero_and_batch_option():
    r = jnp.array([0.1, 0.1, 0.1, 0.3, 1.0, 2.0])
    g = jnp.array([0, 0, 0, 1, 1, 1])
    adv = group_advantages(r, g, 2)
    assert np.all(np.asarray(adv[:3]) == 0.0)
    whole = group_advantages(r, g, 2, per_batch=True)
    np.testing.assert_allclose(whole, (r - r.mean()) / (r.std() + 1e-6), rtol=1e-5)
    unbiased = group_advantages(jnp.array([1.0, 3.0]), jnp.array([0, 0]), 1, ddof=1)
    np.testing.assert_allclose(unbiased, [-1 / (math.sqrt(2) + 1e-6), 1 / (math.sqrt(2) + 1e-6)], rtol=1e-6)
    masked = group_advantages(jnp.array([1.0, 3.0, 1e9]), jnp.array([0, 0, 0]), 1, valid=jnp.array([True, True, False]))
    np.testing.assert_allclose(masked, [-1 / (1 + 1e-6), 1 / (1 + 1e-6), 0.0], rtol=1e-6)


def test_length_neutral_rewards_remove_the_length_trend_and_keep_the_rest():
    """Each group's reward = its own linear trend in length + a signal: the advantage of the length-neutral
    reward follows the signal and is uncorrelated with length; it matches the reporting twin in
    ``signal_stats`` (which drops the group mean); a group whose reward is linear in length, or whose
    rollouts all have one length, behaves as the definition says; invalid rollouts are ignored."""
    rng = np.random.default_rng(0)
    n_groups, k = 6, 8
    g = np.repeat(np.arange(n_groups), k)
    length = rng.integers(40, 160, g.size).astype(np.float32)
    signal = rng.normal(size=g.size).astype(np.float32)
    slope = rng.normal(0, 0.05, n_groups).astype(np.float32)
    reward = (slope[g] * length + 0.3 * signal + rng.normal(size=n_groups)[g]).astype(np.float32)
    reward[g == 4] = (-0.01 * length[g == 4] + 2.0).astype(np.float32)  # pure length: constant once neutral
    length[g == 5] = 100.0  # one length: the reward is kept
    valid = np.ones(g.size, bool)
    valid[3] = False
    out = np.asarray(jax.jit(length_neutral_rewards, static_argnums=3)(reward, length, g, n_groups, valid=valid))
    assert out[3] == reward[3]
    ok = valid & (g != 4)
    twin = length_neutral(reward[ok], length[ok], g[ok])
    means = np.array([reward[valid & (g == i)].mean() for i in range(n_groups)])
    np.testing.assert_allclose(out[ok] - means[g[ok]], twin, atol=2e-4)
    adv = np.asarray(group_advantages(jnp.asarray(out), jnp.asarray(g), n_groups, valid=jnp.asarray(valid)))
    assert np.all(adv[g == 4] == 0.0)
    np.testing.assert_allclose(out[g == 5], reward[g == 5], rtol=1e-6)
    for i in range(4):
        m = valid & (g == i)
        assert abs(np.corrcoef(adv[m], length[m])[0, 1]) < 1e-3
        assert np.corrcoef(adv[m], signal[m])[0, 1] > 0.5
    # without the neutralisation the same advantage is dominated by length where the trend is steep
    raw = np.asarray(group_advantages(jnp.asarray(reward), jnp.asarray(g), n_groups, valid=jnp.asarray(valid)))
    steep = int(np.argmax(np.abs(slope[:4])))
    m = valid & (g == steep)
    assert abs(np.corrcoef(raw[m], length[m])[0, 1]) > 0.5


def test_surrogate_hand_cases_both_clip_sides():
    old = jnp.zeros((4, 1))
    # ratios 1.5, 0.5, 1.1, 0.7 with advantages +1, -1, +2, +1
    new = jnp.log(jnp.array([[1.5], [0.5], [1.1], [0.7]]))
    adv = jnp.array([1.0, -1.0, 2.0, 1.0])
    loss, diag = clipped_surrogate(new, old, adv, jnp.ones((4, 1), bool))
    # per token objective: min(1.5, 1.28) = 1.28 (upper clip, 0.28);
    # A<0: min(-0.5, -0.8) = -0.8 (lower clip at 0.8); min(2.2, 2.2) = 2.2; min(0.7, 0.8) = 0.7
    want = -(1.28 - 0.8 + 2.2 + 0.7) / 4
    assert float(loss) == pytest.approx(want, rel=1e-6)
    assert float(diag["clip_frac"]) == pytest.approx(0.5)
    # Symmetric clip would differ on the upper side: proves the asymmetric bound is used.
    sym, _ = clipped_surrogate(new, old, adv, jnp.ones((4, 1), bool), 0.2, 0.2)
    assert float(sym) == pytest.approx(-(1.2 - 0.8 + 2.2 + 0.7) / 4, rel=1e-6)


def test_surrogate_masks_and_aggregation():
    new = jnp.array([[0.1, 0.2, 5.0], [0.0, 0.0, 0.0]])
    old = jnp.zeros((2, 3))
    adv = jnp.array([1.0, -2.0])
    mask = jnp.array([[True, True, False], [True, False, False]])
    loss, diag = clipped_surrogate(new, old, adv, mask)
    r = np.exp([0.1, 0.2])
    tok = [-min(r[0], 1.28), -min(r[1], 1.28), 2.0]
    assert float(loss) == pytest.approx(np.mean(tok), rel=1e-6)
    seq, _ = clipped_surrogate(new, old, adv, mask, loss_agg="seq_sum_mean")
    assert float(seq) == pytest.approx((tok[0] + tok[1] + tok[2]) / 2, rel=1e-6)
    # per rollout first: the two-token rollout and the one-token rollout weigh the same
    per_seq, _ = clipped_surrogate(new, old, adv, mask, loss_agg="seq_mean_token_mean")
    assert float(per_seq) == pytest.approx(((tok[0] + tok[1]) / 2 + tok[2]) / 2, rel=1e-6)
    # a rollout with no valid token takes no part (not a zero in the mean)
    empty = jnp.array([[True, True, False], [False, False, False]])
    one, _ = clipped_surrogate(new, old, adv, empty, loss_agg="seq_mean_token_mean")
    assert float(one) == pytest.approx((tok[0] + tok[1]) / 2, rel=1e-6)
    kl_want = np.mean([(x - 1) - np.log(x) for x in [r[0], r[1], 1.0]])
    assert float(diag["approx_kl"]) == pytest.approx(kl_want, rel=1e-5)
    # The same logp gives zero loss gradient direction sign: d loss / d logp_new = -A for ratio 1.
    g = jax.grad(lambda x: clipped_surrogate(x, old, adv, mask)[0])(old)
    np.testing.assert_allclose(g, [[-1 / 3, -1 / 3, 0], [2 / 3, 0, 0]], rtol=1e-6)
    with pytest.raises(ValueError, match="loss_agg"):
        clipped_surrogate(new, old, adv, mask, loss_agg="sum")


def test_length_asymmetry_of_token_mean_and_its_fix():
    """One success that stopped after 2 tokens (A = +1) against one failure that ran 6 (A = -1): under
    token_mean the failure carries 3x the success's weight, so the gradient's net push is negative; the
    per-rollout mean gives the two the same weight."""
    logp = jnp.zeros((2, 6))
    adv = jnp.array([1.0, -1.0])
    mask = jnp.array([[True, True, False, False, False, False], [True] * 6])
    weight = {}
    for agg in ("token_mean", "seq_mean_token_mean"):
        g = jax.grad(lambda x: clipped_surrogate(x, logp, adv, mask, loss_agg=agg)[0])(logp)
        weight[agg] = (float(-jnp.sum(g[0])), float(jnp.sum(g[1])))  # |push| on the success, the failure
    assert weight["token_mean"] == pytest.approx((2 / 8, 6 / 8))
    assert weight["seq_mean_token_mean"] == pytest.approx((0.5, 0.5))


def test_adaptive_kl_controller():
    ctl = AdaptiveKLController.create()
    assert float(ctl.value) == pytest.approx(0.02) and ctl.target == 0.04
    up = ctl.update(jnp.float32(0.08), 100)  # error clipped to +0.2
    assert float(up.value) == pytest.approx(0.02 * (1 + 0.2 * 100 / 10000))
    down = ctl.update(jnp.float32(0.03), 10)  # error -0.25 clipped to -0.2
    assert float(down.value) == pytest.approx(0.02 * (1 - 0.2 * 10 / 10000))
    same = ctl.update(jnp.float32(0.04), 10)
    assert float(same.value) == pytest.approx(0.02)
    jitted = jax.jit(lambda c, kl: c.update(kl, 1))(ctl, jnp.float32(0.044))
    assert float(jitted.value) == pytest.approx(0.02 * (1 + 0.1 / 10000))
    many = jax.vmap(lambda kl: ctl.update(kl, 1).value)(jnp.array([0.0, 0.04, 1.0]))
    np.testing.assert_allclose(many, 0.02 * (1 + np.array([-0.2, 0.0, 0.2]) / 10000), rtol=1e-6)
    with pytest.raises(ValueError):
        AdaptiveKLController.create(target_kl=0.0)


def test_jit_and_vmap():
    rng = np.random.default_rng(0)
    r = jnp.asarray(rng.normal(size=(3, 8)).astype(np.float32))
    g = jnp.tile(jnp.repeat(jnp.arange(2), 4), (3, 1))
    adv = jax.jit(jax.vmap(group_advantages, in_axes=(0, 0, None)), static_argnums=2)(r, g, 2)
    np.testing.assert_allclose(adv[1], group_advantages(r[1], g[1], 2), rtol=1e-6)
    lp = jnp.asarray(rng.normal(size=(3, 8, 5)).astype(np.float32)) * 0.1
    loss, diag = jax.jit(jax.vmap(clipped_surrogate))(lp, lp * 0, adv, jnp.ones((3, 8, 5), bool))
    assert loss.shape == (3,) and diag["clip_frac"].shape == (3,)

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from t2vla_jax.reward import FUSION_STRATEGIES, fusion_weight, hybrid_reward, kl_penalty

POOL = jnp.array([-1.0, -2.0, -4.0, 0.0])
VALID = jnp.array([True, True, True, False])  # mean -7/3, min -4, max -1, std sqrt(14/9)
MEAN, STD = -7 / 3, math.sqrt(14 / 9)


def _sig(x):
    return 1 / (1 + math.exp(-x))


@pytest.mark.parametrize(
    "strategy,c,want",
    [
        ("minmax", -1.0, 3 / (3 + 1e-6)),
        ("minmax", -4.0, 0.0),
        ("minmax", -2.5, 1.5 / (3 + 1e-6)),
        ("minmax", -9.0, 0.0),  # below the pool (it did not enter): clipped
        ("static", -3.0, 0.5),
        ("max_routing", -2.0, 1.0),
        ("max_routing", -2.5, 0.0),
        ("amf", -4.0, 1.0),  # -4 >= -7/3 - 2
        ("amf", -4.5, 0.0),
        ("sigmoid", -1.0, _sig((-1 - MEAN) / 2.0)),
        ("sigmoid", -4.0, _sig((-4 - MEAN) / 2.0)),
        ("zscore", -1.0, _sig(2.5 * (-1 - MEAN) / (STD + 1e-6))),
        ("zscore", -4.0, _sig(5.0 * (-4 - MEAN) / (STD + 1e-6))),
    ],
)
def test_fusion_weight_matches_appendix_d(strategy, c, want):
    assert float(fusion_weight(strategy, jnp.float32(c), POOL, VALID)) == pytest.approx(want, rel=1e-5, abs=1e-6)


@given(st.sampled_from(FUSION_STRATEGIES), st.floats(-60, 0, width=32),
       st.lists(st.floats(-60, 0, width=32), min_size=1, max_size=6), st.integers(0, 6))
def test_fusion_weight_in_unit_interval(strategy, c, pool, n_valid):
    conf = jnp.asarray(pool, jnp.float32)
    valid = jnp.arange(len(pool)) < n_valid
    w = float(fusion_weight(strategy, jnp.float32(c), conf, valid))
    assert 0.0 <= w <= 1.0 and math.isfinite(w)


def test_single_entry_and_empty_pool_give_finite_rewards():
    for strategy in FUSION_STRATEGIES:
        for valid in (jnp.array([True, False]), jnp.array([False, False])):
            w = fusion_weight(strategy, jnp.float32(-3.0), jnp.array([-3.0, -jnp.inf]), valid)
            r = hybrid_reward(jnp.array([0.7]), jnp.array([[0.9, jnp.nan]]), valid[None], w[None])
            assert np.isfinite(np.asarray(w)) and np.isfinite(np.asarray(r)).all()
    # Empty pool: the pool term is 0, not max over nothing.
    r = hybrid_reward(jnp.array([0.7]), jnp.array([[0.9, 0.9]]), jnp.zeros((1, 2), bool), jnp.array([0.0]))
    assert float(r[0]) == 0.0


def test_hybrid_reward_eq10_and_modes():
    sim_local = jnp.array([0.5, 0.9])
    sim_pool = jnp.array([[0.2, 0.8, 0.99], [0.1, 0.3, 0.4]])
    valid = jnp.array([[True, True, False], [True, True, True]])
    w = jnp.array([0.25, 1.0])
    np.testing.assert_allclose(hybrid_reward(sim_local, sim_pool, valid, w), [0.25 * 0.5 + 0.75 * 0.8, 0.9])
    np.testing.assert_allclose(hybrid_reward(sim_local, sim_pool, valid, w, mode="local_only"), sim_local)
    np.testing.assert_allclose(hybrid_reward(sim_local, sim_pool, valid, w, mode="global_only"), [0.8, 0.4])
    np.testing.assert_allclose(
        hybrid_reward(sim_local, sim_pool, valid, w, mode="raw_confidence", confidence=jnp.array([-1.0, -2.0])),
        [-1.0, -2.0])
    np.testing.assert_allclose(
        hybrid_reward(sim_local, sim_pool, valid, w, mode="env_success", env_success=jnp.array([True, False])),
        [1.0, 0.0])


def test_self_reward_modes_refuse_env_success():
    args = (jnp.ones(2), jnp.ones((2, 1)), jnp.ones((2, 1), bool), jnp.ones(2))
    for mode in ("t2vla", "local_only", "global_only", "raw_confidence"):
        with pytest.raises(ValueError, match="must not be given env_success"):
            hybrid_reward(*args, mode=mode, confidence=jnp.ones(2), env_success=jnp.ones(2))
    with pytest.raises(ValueError, match="needs env_success"):
        hybrid_reward(*args, mode="env_success")
    with pytest.raises(ValueError, match=r"one of \['t2vla'"):
        hybrid_reward(*args, mode="dtw")
    with pytest.raises(ValueError, match=r"one of \['minmax'"):
        fusion_weight("softmax", jnp.float32(0), jnp.zeros(2), jnp.ones(2, bool))


def test_kl_penalty_sums_valid_steps():
    kl = jnp.array([[0.1, 0.2], [0.3, 0.4], [50.0, 50.0]])
    assert float(kl_penalty(kl, jnp.array([True, True, False]), 0.5)) == pytest.approx(0.5)
    assert float(kl_penalty(jnp.array([1.0, 2.0]), jnp.array([True, True]), 0.02)) == pytest.approx(0.06)


def test_kl_penalty_mean_divides_by_the_effective_horizon():
    kl = jnp.array([[0.1, 0.2], [0.3, 0.4], [50.0, 50.0]])
    assert float(kl_penalty(kl, jnp.array([True, True, False]), 0.5, "mean")) == pytest.approx(0.25)
    # a rollout twice as long with the same per-step KL pays twice the sum but the same mean
    short, long_ = jnp.arange(4) < 2, jnp.arange(4) < 4
    assert float(kl_penalty(jnp.ones(4), long_, 1.0)) == pytest.approx(2 * float(kl_penalty(jnp.ones(4), short, 1.0)))
    assert float(kl_penalty(jnp.ones(4), long_, 1.0, "mean")) == pytest.approx(float(kl_penalty(jnp.ones(4), short, 1.0, "mean")))
    assert float(kl_penalty(jnp.ones(4), jnp.zeros(4, bool), 1.0, "mean")) == 0.0  # no valid step: 0, not NaN
    with pytest.raises(ValueError, match=r"one of \['sum', 'mean'\]"):
        kl_penalty(jnp.ones(4), long_, 1.0, "max")


def test_jit_and_vmap():
    pool_conf = jnp.array([[-1.0, -2.0], [-3.0, -jnp.inf]])
    pool_valid = jnp.array([[True, True], [True, False]])
    c = jnp.array([-1.5, -3.0])
    for strategy in FUSION_STRATEGIES:
        f = jax.jit(jax.vmap(lambda c_, p, v, s=strategy: fusion_weight(s, c_, p, v)))
        w = f(c, pool_conf, pool_valid)
        np.testing.assert_allclose(w, [fusion_weight(strategy, c[i], pool_conf[i], pool_valid[i]) for i in range(2)])
    r = jax.jit(jax.vmap(hybrid_reward))(jnp.ones((3, 2)), jnp.ones((3, 2, 4)), jnp.ones((3, 2, 4), bool), jnp.ones((3, 2)))
    assert r.shape == (3, 2)
    kl = jax.jit(jax.vmap(kl_penalty, in_axes=(0, 0, None)))(jnp.ones((3, 5)), jnp.arange(5)[None] < jnp.array([[1], [2], [5]]), 1.0)
    np.testing.assert_allclose(kl, [1.0, 2.0, 5.0])


def test_random_mode_is_the_drawn_reward_and_reads_nothing_else():
    from t2vla_jax.reward import CONTROL_MODES, SELF_REWARD_MODES

    sim, pool, valid, w = jnp.ones(3), jnp.ones((3, 2)), jnp.ones((3, 2), bool), jnp.ones(3)
    drawn = jnp.array([1.0, 0.0, 1.0])
    np.testing.assert_array_equal(np.asarray(hybrid_reward(sim, pool, valid, w, mode="random", random_reward=drawn)),
                                  np.asarray(drawn))
    with pytest.raises(ValueError, match="random_reward"):
        hybrid_reward(sim, pool, valid, w, mode="random")
    with pytest.raises(ValueError, match="must not be given env_success"):
        hybrid_reward(sim, pool, valid, w, mode="random", random_reward=drawn, env_success=drawn > 0)
    assert "random" in CONTROL_MODES and "random" not in SELF_REWARD_MODES


def test_consensus_mode_is_the_group_agreement_and_refuses_env_success():
    sim, pool, valid, w = jnp.array([0.2, 0.9]), jnp.zeros((2, 1)), jnp.zeros((2, 1), bool), jnp.array([0.5, 0.5])
    agreement = jnp.array([0.7, 0.1])
    out = hybrid_reward(sim, pool, valid, w, mode="consensus", consensus=agreement)
    np.testing.assert_array_equal(np.asarray(out), np.asarray(agreement))
    with pytest.raises(ValueError, match="consensus="):
        hybrid_reward(sim, pool, valid, w, mode="consensus")
    with pytest.raises(ValueError, match="self-reward"):
        hybrid_reward(sim, pool, valid, w, mode="consensus", consensus=agreement, env_success=agreement > 0.5)

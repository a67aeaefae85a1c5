import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from reference import dtw_reference
from t2vla_jax.experts import ExpertPool
from t2vla_jax.scoring import ScoringConfig, score_rollouts

N_TASKS, GROUP, T, A, K = 2, 3, 6, 2, 3


def _batch(seed=0):
    rng = np.random.default_rng(seed)
    n = N_TASKS * GROUP
    actions = rng.normal(size=(n, T, A)).astype(np.float32)
    lengths = rng.integers(2, T + 1, size=n)
    actions[np.arange(T)[None] >= lengths[:, None]] = 1e6  # padding garbage must not matter
    conf = rng.normal(size=n).astype(np.float32)
    task = np.repeat(np.arange(N_TASKS), GROUP)
    return jnp.asarray(actions), jnp.asarray(lengths), jnp.asarray(conf), jnp.asarray(task)


@pytest.fixture(scope="module")
def scorer():
    def run(cfg, pool, actions, lengths, conf, task, kl, beta, epoch, success=None):
        return score_rollouts(cfg, pool, actions, lengths, conf, task, task, kl, beta, epoch,
                              n_groups=N_TASKS, env_success=success)
    return jax.jit(run, static_argnums=0)


def _numpy_scores(actions, lengths, conf, task, kl, beta):
    """The same phase computed by hand, pair by pair, from an empty pool."""
    actions, lengths, conf, task = map(np.asarray, (actions, lengths, conf, task))
    rewards = np.zeros(len(conf))
    for lt in range(N_TASKS):
        members = np.where(task == lt)[0]
        star = members[np.argmax(conf[members])]
        valid_steps = np.concatenate([actions[i, : lengths[i]] for i in members])
        lo, hi = valid_steps.min(0), valid_steps.max(0)
        norm = lambda i: (actions[i, : lengths[i]] - lo) / (hi - lo)  # noqa: E731
        for i in members:
            d = dtw_reference(norm(i), norm(star))
            sim = 1 / (1 + d / max(lengths[i], lengths[star]))
            # Pool after insertion holds only the local expert: w = 0 and max pool sim = sim to it.
            rewards[i] = sim - beta * kl[i, : lengths[i]].sum()
    return rewards


def test_scores_match_a_hand_computation(scorer):
    actions, lengths, conf, task = _batch()
    kl = jnp.asarray(np.random.default_rng(1).uniform(0, 0.1, size=(len(conf), T)).astype(np.float32))
    pool, s = scorer(ScoringConfig(), ExpertPool.empty(N_TASKS, K, T, A), actions, lengths, conf, task, kl, 0.5, 0)
    np.testing.assert_allclose(s.reward, _numpy_scores(actions, lengths, conf, task, np.asarray(kl), 0.5), rtol=2e-5)
    for lt in range(N_TASKS):
        star = int(s.expert_index[lt])
        assert int(task[star]) == lt and float(s.sim_local[star]) == pytest.approx(1.0)
    assert np.asarray(pool.valid).sum() == N_TASKS
    np.testing.assert_allclose(s.fusion_w, 0.0)
    adv = np.asarray(s.advantage).reshape(N_TASKS, GROUP)
    np.testing.assert_allclose(adv.mean(1), 0, atol=1e-5)


def test_pool_grows_and_weights_move_over_epochs(scorer):
    pool = ExpertPool.empty(N_TASKS, K, T, A)
    kl = jnp.zeros((N_TASKS * GROUP, T))
    ws = []
    for epoch in range(5):
        actions, lengths, conf, task = _batch(epoch)
        pool, s = scorer(ScoringConfig(), pool, actions, lengths, conf, task, kl, 0.0, epoch)
        ws.append(np.asarray(s.fusion_w))
        assert np.isfinite(np.asarray(s.reward)).all()
        assert np.all((np.asarray(s.fusion_w) >= 0) & (np.asarray(s.fusion_w) <= 1))
    assert np.asarray(pool.valid).sum() == N_TASKS * K
    assert np.ptp(np.stack(ws)) > 0  # the weight reacts to the local expert's rank in the pool


def test_pool_insert_after_scoring_compares_with_past_experts_only(scorer):
    kl = jnp.zeros((N_TASKS * GROUP, T))
    after = ScoringConfig(pool_insert="after_scoring")
    empty = ExpertPool.empty(N_TASKS, K, T, A)
    batch0, batch1 = _batch(0), _batch(1)
    # epoch 0, empty pool: the local expert alone (w = 1), and the same pool comes out as in Algorithm 1's order
    pool_a, s0 = scorer(after, empty, *batch0, kl, 0.0, 0)
    pool_b, _ = scorer(ScoringConfig(), empty, *batch0, kl, 0.0, 0)
    np.testing.assert_allclose(s0.fusion_w, 1.0)
    np.testing.assert_allclose(s0.reward, s0.sim_local, rtol=1e-6)
    for field in ("actions", "length", "conf", "valid"):
        np.testing.assert_array_equal(getattr(pool_a, field), getattr(pool_b, field))
    # epoch 1: before scoring, each local expert finds itself in the pool (similarity 1); after scoring, the
    # pool holds only epoch 0's experts, which differ from it
    _, s_before = scorer(ScoringConfig(), pool_a, *batch1, kl, 0.0, 1)
    pool_after, s_after = scorer(after, pool_a, *batch1, kl, 0.0, 1)
    for lt in range(N_TASKS):
        star = int(s_after.expert_index[lt])
        assert float(s_before.sim_pool[star].max()) == pytest.approx(1.0)
        assert float(s_after.sim_pool[star][np.asarray(pool_a.valid[lt])].max()) < 0.99
        # w ranks the local expert against the one past expert: 1 above it, 0 below it
        c_past = float(pool_a.conf[lt][np.asarray(pool_a.valid[lt])][0])
        assert float(s_after.fusion_w[lt]) == (1.0 if float(batch1[2][star]) > c_past else 0.0)
    assert int(np.asarray(pool_after.valid).sum()) == 2 * N_TASKS
    with pytest.raises(ValueError, match=r"scoring.pool_insert must be one of \['before_scoring'"):
        ScoringConfig(pool_insert="never")


@pytest.mark.parametrize("mode", ["local_only", "global_only", "raw_confidence"])
def test_other_self_reward_modes(scorer, mode):
    actions, lengths, conf, task = _batch()
    kl = jnp.zeros((len(conf), T))
    _, s = scorer(ScoringConfig(mode=mode), ExpertPool.empty(N_TASKS, K, T, A), actions, lengths, conf, task,
                  kl, 0.0, 0)
    if mode == "raw_confidence":
        np.testing.assert_allclose(s.reward, conf)
    else:  # one pool entry = the local expert, so both reduce to the same similarity
        np.testing.assert_allclose(s.reward, s.sim_local, rtol=1e-6)


@pytest.mark.parametrize("mode", ["t2vla", "raw_confidence"])
def test_length_neutral_advantage_ranks_what_length_does_not_explain(scorer, mode):
    """``length_neutral``: the reward is kept as computed, and the advantage is Eq. 13 of its part that the
    group's lengths do not explain: uncorrelated with length in every group, and equal to the plain advantage
    of the hand-made residual."""
    from t2vla_jax.grpo import group_advantages, length_neutral_rewards

    actions, lengths, conf, task = _batch(3)
    kl = jnp.zeros((len(conf), T))
    pool = ExpertPool.empty(N_TASKS, K, T, A)
    _, plain = scorer(ScoringConfig(mode=mode), pool, actions, lengths, conf, task, kl, 0.0, 0)
    _, neutral = scorer(ScoringConfig(mode=mode, length_neutral=True), pool, actions, lengths, conf, task, kl, 0.0, 0)
    np.testing.assert_allclose(neutral.reward, plain.reward)
    expected = group_advantages(length_neutral_rewards(plain.reward, lengths, task, N_TASKS), task, N_TASKS)
    np.testing.assert_allclose(neutral.advantage, expected, rtol=1e-5, atol=1e-6)
    assert not np.allclose(neutral.advantage, plain.advantage)
    for g in range(N_TASKS):
        m = np.asarray(task) == g
        assert abs(np.dot(np.asarray(neutral.advantage)[m], np.asarray(lengths)[m] - np.asarray(lengths)[m].mean())) < 1e-4


def test_env_success_only_in_oracle_mode(scorer):
    actions, lengths, conf, task = _batch()
    kl = jnp.zeros((len(conf), T))
    success = jnp.array([1, 0, 1, 0, 0, 1], bool)
    pool0 = ExpertPool.empty(N_TASKS, K, T, A)
    _, s = scorer(ScoringConfig(mode="env_success"), pool0, actions, lengths, conf, task, kl, 0.0, 0, success)
    np.testing.assert_allclose(s.reward, np.asarray(success, np.float32))
    with pytest.raises(ValueError, match="must not be given env_success"):
        scorer(ScoringConfig(), pool0, actions, lengths, conf, task, kl, 0.0, 0, success)


def test_bad_config_names_field_and_choices():
    with pytest.raises(ValueError, match=r"scoring.fusion must be one of \['minmax'"):
        ScoringConfig(fusion="soft")
    with pytest.raises(ValueError, match=r"scoring.similarity must be one of \['dtw', 'euclidean'\]"):
        ScoringConfig(similarity="frechet")
    assert dataclasses.replace(ScoringConfig(), mode="local_only").mode == "local_only"


def test_vmapped_over_independent_runs():
    actions, lengths, conf, task = _batch()
    kl = jnp.zeros((len(conf), T))
    pool = ExpertPool.empty(N_TASKS, K, T, A)
    f = lambda c, p: score_rollouts(ScoringConfig(similarity="euclidean"), p, actions, lengths, c, task, task,  # noqa: E731
                                    kl, 0.0, 0, n_groups=N_TASKS)
    pools = jax.tree_util.tree_map(lambda x: jnp.stack([x, x]), pool)
    _, s = jax.jit(jax.vmap(f))(jnp.stack([conf, -conf]), pools)
    assert s.reward.shape == (2, len(conf))
    assert not np.array_equal(np.asarray(s.expert_index[0]), np.asarray(s.expert_index[1]))

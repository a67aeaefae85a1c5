"""The scoring phase of one T²VLA epoch (Algorithm 1, phases 2-4 up to the advantage), as one pure function.

Given a batch of rollouts (their executed actions, effective lengths, confidences and per-step KL to the
reference policy), it elects the local experts, updates the pool, computes DTW similarities to both expert
sources, fuses them into the hybrid reward, subtracts the KL penalty and normalises advantages per group.

Its inputs are what the policy produced and nothing the environment judged: ``env_success`` is accepted
only in the oracle mode ``env_success`` and refused otherwise (``reward.hybrid_reward`` enforces it).
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
from flax import struct

from t2vla_jax.dtw import minmax_normalize, pairwise_similarity
from t2vla_jax.experts import ExpertPool, elect_local_experts
from t2vla_jax.grpo import group_advantages, length_neutral_rewards
from t2vla_jax.reward import (FUSION_STRATEGIES, KL_REDUCTIONS, REWARD_MODES, fusion_weight, hybrid_reward,
                              kl_penalty)

Array = jax.Array

SIMILARITIES = ("dtw", "euclidean")
NORMALIZATIONS = ("per_task", "fixed")
# When the epoch's local experts enter the pool: "before_scoring", as Algorithm 1 orders it (so each rollout's
# closest pool entry is mostly that same expert, and the pool's reward repeats the local one), or
# "after_scoring": the rollouts are compared with the pool of *past* epochs' experts, and the fusion weight
# ranks the local expert against them; an empty pool then gives w = 1 (local expert only).
POOL_INSERTS = ("before_scoring", "after_scoring")


@dataclasses.dataclass(frozen=True)
class ScoringConfig:
    """Static options of the scoring phase (hashable, so it can be a jit static argument)."""

    mode: str = "t2vla"  # one of reward.REWARD_MODES
    fusion: str = "minmax"  # one of reward.FUSION_STRATEGIES
    similarity: str = "dtw"  # one of SIMILARITIES
    normalization: str = "per_task"  # per_task: bounds from this task's batch + pool; fixed: [-1, 1]
    per_batch_advantage: bool = False  # Eq. 13 over the whole batch instead of per group
    kl_reduce: str = "sum"  # Eq. 12 over the rollout: one of reward.KL_REDUCTIONS
    advantage_eps: float = 1e-6
    fusion_eps: float = 1e-6
    dtw_unroll: int | str = "auto"  # lax.scan unroll of the wavefront (dtw.resolve_unroll)
    dtw_batch_size: int | str | None = "auto"  # pairs per sequential chunk (dtw.batched)
    pool_insert: str = "before_scoring"  # one of POOL_INSERTS
    # regress each group's reward on the rollouts' effective lengths and keep the residual before Eq. 13
    # (grpo.length_neutral_rewards): the advantage then cannot prefer a rollout for stopping sooner
    length_neutral: bool = False

    def __post_init__(self):
        for field, value, allowed in (
            ("mode", self.mode, REWARD_MODES),
            ("fusion", self.fusion, FUSION_STRATEGIES),
            ("similarity", self.similarity, SIMILARITIES),
            ("normalization", self.normalization, NORMALIZATIONS),
            ("kl_reduce", self.kl_reduce, KL_REDUCTIONS),
            ("pool_insert", self.pool_insert, POOL_INSERTS),
        ):
            if value not in allowed:
                raise ValueError(f"scoring.{field} must be one of {list(allowed)}, got {value!r}")


@struct.dataclass
class Scores:
    """Everything the scoring phase computed, per rollout (N,) or per task (n_tasks,)."""

    expert_index: Array  # (n_tasks,) rollout elected as local expert
    expert_present: Array  # (n_tasks,)
    fusion_w: Array  # (n_tasks,)
    sim_local: Array  # (N,)
    sim_pool: Array  # (N, K)
    reward_sim: Array  # (N,) before the KL penalty
    kl_penalty: Array  # (N,)
    reward: Array  # (N,)
    advantage: Array  # (N,)


def _task_bounds(actions, lengths, task_ids, valid, pool: ExpertPool, n_tasks):
    """Per-task, per-dimension (lo, hi) over valid steps of the task's rollouts and its pool entries."""
    step_ok = (jnp.arange(actions.shape[1])[None] < lengths[:, None]) & valid[:, None]
    lo_i = jnp.min(jnp.where(step_ok[..., None], actions, jnp.inf), axis=1)  # (N, A)
    hi_i = jnp.max(jnp.where(step_ok[..., None], actions, -jnp.inf), axis=1)
    lo = jax.ops.segment_min(lo_i, task_ids, num_segments=n_tasks)
    hi = jax.ops.segment_max(hi_i, task_ids, num_segments=n_tasks)
    pool_ok = (jnp.arange(pool.actions.shape[2]) < pool.length[..., None]) & pool.valid[..., None]
    lo_p = jnp.min(jnp.where(pool_ok[..., None], pool.actions, jnp.inf), axis=(1, 2))  # (n_tasks, A)
    hi_p = jnp.max(jnp.where(pool_ok[..., None], pool.actions, -jnp.inf), axis=(1, 2))
    return jnp.minimum(lo, lo_p), jnp.maximum(hi, hi_p)


def score_rollouts(
    cfg: ScoringConfig,
    pool: ExpertPool,
    actions: Array,
    lengths: Array,
    confidence: Array,
    task_ids: Array,
    group_ids: Array,
    kl_per_step: Array,
    kl_coef: Array | float,
    epoch: Array | int,
    *,
    n_groups: int,
    valid: Array | None = None,
    env_success: Array | None = None,
    random_reward: Array | None = None,
    consensus: Array | None = None,
) -> tuple[ExpertPool, Scores]:
    """Phases 2-4 of Algorithm 1 for a batch of N rollouts.

    Args:
      cfg: static scoring options.
      pool: the global expert pool (n_tasks, K, T_max, A) before this epoch.
      actions: (N, T_max, A) executed actions, padded; lengths: (N,) effective horizons T_i.
      confidence: (N,) c_i (Eq. 3 or Eq. 5).
      task_ids: (N,) task of each rollout; group_ids: (N,) its GRPO group (task, initial state).
      kl_per_step: (N, T_max) or (N, T_max, ...) KL to the reference policy per step (summed over tokens).
      kl_coef: beta of Eq. 12; epoch: recorded in the pool.
      valid: optional (N,) rollouts to use (default all).
      env_success: (N,) success flags, only for ``cfg.mode == "env_success"`` (the oracle).
      random_reward: (N,) rewards drawn independently of everything, only for ``cfg.mode == "random"``.
      consensus: (N,) each rollout's agreement with its group (``t2vla_jax.consensus``), only for
        ``cfg.mode == "consensus"``.
    Returns:
      The updated pool and the ``Scores``.
    """
    n, t_max, a_dim = actions.shape
    n_tasks = pool.conf.shape[0]
    valid = jnp.ones((n,), bool) if valid is None else valid
    step_mask = jnp.arange(t_max)[None] < lengths[:, None]

    # Phase 2: local experts (Eq. 6) and the pool (Eq. 7).
    idx, present = elect_local_experts(task_ids, confidence, valid, n_tasks)
    c_local = confidence[idx]
    new_pool = pool.insert(present, actions[idx], lengths[idx], c_local, epoch)
    # the pool the rewards compare with
    ref_pool = new_pool if cfg.pool_insert == "before_scoring" else pool

    # Phase 3: similarities to the local expert and every pool entry of the rollout's task (Eqs. 8-9),
    # on actions min-max scaled per dimension.
    if cfg.normalization == "per_task":
        lo, hi = _task_bounds(actions, lengths, task_ids, valid, ref_pool, n_tasks)
        norm = jax.vmap(lambda x, l, a, b: minmax_normalize(x[None], l[None], (a, b))[0])(
            actions, lengths, lo[task_ids], hi[task_ids])
        pool_norm = jax.vmap(lambda x, l, a, b: minmax_normalize(x, l, (a, b)))(
            ref_pool.actions, ref_pool.length, lo, hi)
    else:  # actions are already normalised to [-1, 1] by dataset statistics
        fixed = (-jnp.ones((a_dim,)), jnp.ones((a_dim,)))
        norm = minmax_normalize(actions, lengths, fixed)
        pool_norm = jax.vmap(lambda x, l: minmax_normalize(x, l, fixed))(ref_pool.actions, ref_pool.length)
    refs = jnp.concatenate([norm[idx][:, None], pool_norm], axis=1)[task_ids]  # (N, 1 + K, T, A)
    ref_len = jnp.concatenate([lengths[idx][:, None], ref_pool.length], axis=1)[task_ids]
    sims = pairwise_similarity(norm, lengths, refs, ref_len, metric=cfg.similarity, unroll=cfg.dtw_unroll,
                               batch_size=cfg.dtw_batch_size)
    sim_local, sim_pool = sims[:, 0], sims[:, 1:]

    # Eq. 11 (or an Appendix D alternative), with the pool the rewards compare with.
    w_task = jax.vmap(lambda c, pc, pv: fusion_weight(cfg.fusion, c, pc, pv, eps=cfg.fusion_eps))(
        c_local, ref_pool.conf, ref_pool.valid)
    if cfg.pool_insert == "after_scoring":  # no past expert yet: the local expert alone
        w_task = jnp.where(jnp.any(ref_pool.valid, axis=-1), w_task, 1.0)
    w = w_task[task_ids]
    pool_valid = ref_pool.valid[task_ids]
    r_sim = hybrid_reward(sim_local, sim_pool, pool_valid, w, mode=cfg.mode, confidence=confidence,
                          env_success=env_success, random_reward=random_reward, consensus=consensus)
    # Eq. 12.
    kl_pen = jax.vmap(lambda k, m: kl_penalty(k, m, kl_coef, cfg.kl_reduce))(kl_per_step, step_mask)
    reward = r_sim - kl_pen
    # Phase 4: Eq. 13 (optionally of the reward's length-neutral part; ``reward`` keeps the full one).
    ranked = (length_neutral_rewards(reward, lengths, group_ids, n_groups, valid=valid) if cfg.length_neutral
              else reward)
    adv = group_advantages(ranked, group_ids, n_groups, cfg.advantage_eps, per_batch=cfg.per_batch_advantage,
                           valid=valid)
    scores = Scores(expert_index=idx, expert_present=present, fusion_w=w_task, sim_local=sim_local,
                    sim_pool=sim_pool, reward_sim=r_sim, kl_penalty=kl_pen, reward=reward, advantage=adv)
    return new_pool, scores

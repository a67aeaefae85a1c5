"""The self-reward: DTW hybrid similarity (Eq. 10), its fusion weight (Eq. 11 and Appendix D's
alternatives) and the KL penalty (Eq. 12); plus the baselines' rewards behind one selector.

The self-reward modes take only similarities, pool validity, weights and (for ``raw_confidence``) the
policy's own confidence or (for ``consensus``) the rollouts' agreement within their group. The environment's success enters only in ``env_success`` mode, the oracle
baseline, and passing it to any other mode is an error: the self-reward path cannot read it by accident.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from t2vla_jax._masking import masked_sum
from t2vla_jax.experts import pool_statistics

Array = jax.Array

FUSION_STRATEGIES = ("minmax", "static", "max_routing", "amf", "sigmoid", "zscore")
REWARD_MODES = ("t2vla", "local_only", "global_only", "raw_confidence", "consensus", "env_success", "random")
# How Eq. 12 reduces the per-step KL over a rollout: "sum" as the paper writes it, or "mean" over the
# effective horizon (length-normalised like the confidence, Eq. 3). The sum grows with the rollout's length
# and, over 100 epochs on spatial, reached three times the batch spread of the similarity reward
# (docs/RESULTS.md); "mean" is the ablation that tests whether that matters.
KL_REDUCTIONS = ("sum", "mean")
# The two control arms: the oracle (the env's success, the ceiling) and a reward drawn independently of
# everything (what parameter drift alone does to a policy under the trainer).
CONTROL_MODES = ("env_success", "random")
SELF_REWARD_MODES = tuple(m for m in REWARD_MODES if m not in CONTROL_MODES)


def fusion_weight(
    strategy: str,
    c_local: Array,
    pool_conf: Array,
    pool_valid: Array,
    *,
    eps: float = 1e-6,
    static_w: float = 0.5,
    amf_margin: float = 2.0,
    sigmoid_temperature: float = 2.0,
    zscore_k_pos: float = 2.5,
    zscore_k_neg: float = 5.0,
) -> Array:
    """w in [0, 1] weighting the local expert against the pool (Eq. 11; Appendix D for the others).

    Args:
      strategy: one of ``FUSION_STRATEGIES`` (static, chosen at trace time).
      c_local: (...) confidence of the current local expert c*_local,l.
      pool_conf, pool_valid: (..., K) the task's pool the rewards compare with (in Algorithm 1's order,
        after inserting the current local expert).
    Formulas (c = c_local; pool statistics over valid entries):
      minmax:      clip((c - c_min) / (c_max - c_min + eps), 0, 1)            (Eq. 11, the paper's)
      static:      0.5
      max_routing: 1 if c >= mean_pool else 0
      amf:         1 if c >= mean_pool - m else 0, m = 2.0
      sigmoid:     sigmoid((c - mean_pool) / T), T = 2.0
      zscore:      sigmoid(k * Z), Z = (c - mean_pool) / (std_pool + eps), k = 2.5 if Z >= 0 else 5.0
    An empty pool uses c itself as every statistic (so minmax gives 0; the pool term is then 0 anyway).
    """
    if strategy not in FUSION_STRATEGIES:
        raise ValueError(f"fusion strategy must be one of {list(FUSION_STRATEGIES)}, got {strategy!r}")
    c = jnp.asarray(c_local, jnp.float32)
    st = pool_statistics(pool_conf, pool_valid)
    empty = st["count"] == 0
    c_max = jnp.where(empty, c, st["c_max"])
    c_min = jnp.where(empty, c, st["c_min"])
    mean = jnp.where(empty, c, st["mean"])
    if strategy == "minmax":
        w = jnp.clip((c - c_min) / (c_max - c_min + eps), 0.0, 1.0)
    elif strategy == "static":
        w = jnp.full_like(c, static_w)
    elif strategy == "max_routing":
        w = (c >= mean).astype(jnp.float32)
    elif strategy == "amf":
        w = (c >= mean - amf_margin).astype(jnp.float32)
    elif strategy == "sigmoid":
        w = jax.nn.sigmoid((c - mean) / sigmoid_temperature)
    else:  # zscore
        z = (c - mean) / (st["std"] + eps)
        w = jax.nn.sigmoid(jnp.where(z >= 0, zscore_k_pos, zscore_k_neg) * z)
    return w


def max_pool_similarity(sim_pool: Array, pool_valid: Array) -> Array:
    """max over the valid pool entries of the similarity (last axis); 0 for an empty pool."""
    return jnp.max(jnp.where(pool_valid, sim_pool, 0.0), axis=-1, initial=0.0)


def hybrid_similarity_reward(sim_local: Array, sim_pool: Array, pool_valid: Array, w: Array) -> Array:
    """Eq. 10: r_sim = w * Sim(tau, local) + (1 - w) * max_{p in pool} Sim(tau, p)."""
    return w * sim_local + (1.0 - w) * max_pool_similarity(sim_pool, pool_valid)


def hybrid_reward(
    sim_local: Array,
    sim_pool: Array,
    pool_valid: Array,
    w: Array,
    *,
    mode: str = "t2vla",
    confidence: Array | None = None,
    env_success: Array | None = None,
    random_reward: Array | None = None,
    consensus: Array | None = None,
) -> Array:
    """The trajectory reward before the KL penalty, for T²VLA and the baselines, by ``mode``.

    Args:
      sim_local: (N,) similarity of each rollout to its task's local expert.
      sim_pool: (N, K) similarity to each entry of its task's pool; pool_valid (N, K) marks real entries.
      w: (N,) fusion weight of the rollout's task (``fusion_weight``).
      mode: ``t2vla`` (Eq. 10), ``local_only`` (w = 1), ``global_only`` (w = 0), ``raw_confidence``
        (the rollout's own confidence, Appendix F; needs ``confidence``), ``consensus`` (the rollout's
        agreement with the other rollouts of its group, ``t2vla_jax.consensus``; needs ``consensus``; not
        in the paper), ``env_success`` (the oracle,
        SimpleVLA-RL's binary reward; needs ``env_success``) or ``random`` (the control arm: rewards drawn
        independently of the rollouts; needs ``random_reward``).
    Raises:
      ValueError: unknown mode, a missing input, or ``env_success`` given to a self-reward mode.
    """
    if mode not in REWARD_MODES:
        raise ValueError(f"reward mode must be one of {list(REWARD_MODES)}, got {mode!r}")
    if mode != "env_success" and env_success is not None:
        raise ValueError(f"reward mode {mode!r} is a self-reward mode and must not be given env_success")
    if mode == "t2vla":
        return hybrid_similarity_reward(sim_local, sim_pool, pool_valid, w)
    if mode == "local_only":
        return hybrid_similarity_reward(sim_local, sim_pool, pool_valid, jnp.ones_like(w))
    if mode == "global_only":
        return hybrid_similarity_reward(sim_local, sim_pool, pool_valid, jnp.zeros_like(w))
    if mode == "raw_confidence":
        if confidence is None:
            raise ValueError("reward mode 'raw_confidence' needs confidence=")
        return jnp.asarray(confidence, jnp.float32)
    if mode == "consensus":
        if consensus is None:
            raise ValueError("reward mode 'consensus' needs consensus=")
        return jnp.asarray(consensus, jnp.float32)
    if mode == "random":
        if random_reward is None:
            raise ValueError("reward mode 'random' needs random_reward=")
        return jnp.asarray(random_reward, jnp.float32)
    if env_success is None:
        raise ValueError("reward mode 'env_success' needs env_success=")
    return jnp.asarray(env_success, jnp.float32)


def kl_penalty(kl_per_step: Array, step_mask: Array, beta: Array | float, reduce: str = "sum") -> Array:
    """The Eq. 12 term ``beta * sum_{t <= T_i} KL(pi(.|s_t) || pi_ref(.|s_t))`` of one trajectory
    (``reduce="mean"``: divided by the effective horizon T_i, see ``KL_REDUCTIONS``).

    ``kl_per_step`` is (T,) or (T, ...) (e.g. per token; trailing axes are summed); the reward is
    ``r_sim - kl_penalty(...)``.
    """
    if reduce not in KL_REDUCTIONS:
        raise ValueError(f"kl reduction must be one of {list(KL_REDUCTIONS)}, got {reduce!r}")
    total = masked_sum(kl_per_step, step_mask)
    if reduce == "mean":
        total = total / jnp.maximum(jnp.sum(step_mask), 1)
    return beta * total

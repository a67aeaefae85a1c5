"""GRPO: group-normalised advantages (Eq. 13), the asymmetric clipped surrogate (Eq. 14) and veRL's
adaptive KL coefficient controller."""

from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import struct

from t2vla_jax._masking import broadcast_mask

Array = jax.Array

LOSS_AGGS = ("token_mean", "seq_sum_mean", "seq_mean_token_mean")


def group_advantages(
    rewards: Array,
    group_ids: Array,
    n_groups: int,
    eps: float = 1e-6,
    *,
    per_batch: bool = False,
    valid: Array | None = None,
    ddof: int = 0,
) -> Array:
    """Eq. 13: A_i = (r_i - mu) / (sigma + eps) within each group (or over the whole batch).

    Args:
      rewards: (N,) rewards; group_ids: (N,) int group of each rollout in [0, n_groups).
      per_batch: normalise over the whole batch, as Eq. 13 literally reads, instead of per group.
      valid: optional (N,) mask; invalid rollouts get 0 and do not enter any statistic.
      ddof: 0 for the population std (default), 1 for the unbiased one (torch.std, as in veRL).
    A group whose valid rewards are all equal gets advantage exactly 0 (never NaN).
    """
    rewards = jnp.asarray(rewards, jnp.float32)
    valid = jnp.ones(rewards.shape, bool) if valid is None else jnp.asarray(valid, bool)
    gid = jnp.zeros_like(group_ids) if per_batch else group_ids
    n_seg = 1 if per_batch else n_groups
    seg = lambda x, op=jax.ops.segment_sum: op(x, gid, num_segments=n_seg)  # noqa: E731
    count = seg(valid.astype(jnp.float32))
    mean = seg(jnp.where(valid, rewards, 0.0)) / jnp.maximum(count, 1.0)
    centred = jnp.where(valid, rewards - mean[gid], 0.0)
    var = seg(jnp.square(centred)) / jnp.maximum(count - ddof, 1.0)
    g_max = seg(jnp.where(valid, rewards, -jnp.inf), jax.ops.segment_max)
    g_min = seg(jnp.where(valid, rewards, jnp.inf), jax.ops.segment_min)
    constant = g_max <= g_min  # exact test: rounding in the mean cannot make a constant group non-zero
    adv = centred / (jnp.sqrt(var)[gid] + eps)
    return jnp.where(valid & ~constant[gid], adv, 0.0)


def length_neutral_rewards(
    rewards: Array,
    lengths: Array,
    group_ids: Array,
    n_groups: int,
    *,
    valid: Array | None = None,
    rel_tol: float = 1e-6,
) -> Array:
    """The rewards with their within-group linear dependence on the rollouts' lengths removed: per group,
    the group's mean reward plus the residual of a least-squares fit of the centred reward on the centred
    length (the JAX twin of ``signal_stats.length_neutral``, which reports; this one trains).

    Why: on these suites a successful rollout finishes and stops sooner, so a self-reward that prefers short
    rollouts ranks successes first at the base, and the update then learns to stop early, which shortens
    rollouts without making them succeed. With length regressed out, the advantage carries only what the
    reward says beyond how long a rollout ran. A group of one length keeps its rewards; a group whose rewards
    are (to ``rel_tol`` of their spread) linear in length becomes constant, so its advantage is exactly 0
    rather than rounding noise scaled up by Eq. 13.
    """
    rewards = jnp.asarray(rewards, jnp.float32)
    lengths = jnp.asarray(lengths, jnp.float32)
    valid = jnp.ones(rewards.shape, bool) if valid is None else jnp.asarray(valid, bool)
    seg = lambda x: jax.ops.segment_sum(x, group_ids, num_segments=n_groups)  # noqa: E731
    count = jnp.maximum(seg(valid.astype(jnp.float32)), 1.0)
    r_mean = seg(jnp.where(valid, rewards, 0.0)) / count
    l_mean = seg(jnp.where(valid, lengths, 0.0)) / count
    x = jnp.where(valid, rewards - r_mean[group_ids], 0.0)
    z = jnp.where(valid, lengths - l_mean[group_ids], 0.0)
    zz = seg(z * z)
    slope = jnp.where(zz > 0, seg(x * z) / jnp.where(zz > 0, zz, 1.0), 0.0)
    resid = x - slope[group_ids] * z
    degenerate = seg(resid * resid) <= jnp.square(rel_tol) * seg(x * x)
    resid = jnp.where(degenerate[group_ids], 0.0, resid)
    return jnp.where(valid, r_mean[group_ids] + resid, rewards)


def clipped_surrogate(
    logp_new: Array,
    logp_old: Array,
    advantages: Array,
    token_mask: Array,
    clip_low: float = 0.2,
    clip_high: float = 0.28,
    *,
    loss_agg: str = "token_mean",
) -> tuple[Array, dict[str, Array]]:
    """Eq. 14 as a loss to minimise: -min(rho * A, clip(rho, 1 - clip_low, 1 + clip_high) * A).

    Args:
      logp_new, logp_old: (N, L) per-token log-probs under the current and the rollout policy.
      advantages: (N,) per rollout, broadcast over its tokens.
      token_mask: (N, L) valid tokens (or (N,) per rollout).
      loss_agg: one of ``LOSS_AGGS``: ``token_mean`` (mean over all valid tokens of the batch, as in
        DAPO/veRL), ``seq_sum_mean`` (Eq. 14 literally: sum over a rollout's tokens, mean over rollouts) or
        ``seq_mean_token_mean`` (mean over each rollout's valid tokens, then over rollouts: every rollout
        weighs the same whatever its length; under ``token_mean`` a failure that runs the whole horizon
        outweighs a success that stopped early).
    Returns:
      (loss, diagnostics) with ``clip_frac`` (share of valid tokens where the clipped term was chosen
      and differs), ``approx_kl`` (mean of (rho - 1) - log rho, the k3 estimator of KL(old || new)),
      and ``ratio_mean``.
    """
    if loss_agg not in LOSS_AGGS:
        raise ValueError(f"loss_agg must be one of {list(LOSS_AGGS)}, got {loss_agg!r}")
    mask = broadcast_mask(token_mask, logp_new)
    log_ratio = jnp.where(mask, logp_new - logp_old, 0.0)
    ratio = jnp.exp(log_ratio)
    adv = jnp.broadcast_to(advantages[:, None], logp_new.shape)
    unclipped = ratio * adv
    clipped = jnp.clip(ratio, 1.0 - clip_low, 1.0 + clip_high) * adv
    per_token = -jnp.minimum(unclipped, clipped)
    n_tok = jnp.maximum(jnp.sum(mask), 1)
    per_seq = jnp.sum(jnp.where(mask, per_token, 0.0), axis=1)
    if loss_agg == "token_mean":
        loss = jnp.sum(per_seq) / n_tok
    elif loss_agg == "seq_sum_mean":
        loss = jnp.mean(per_seq)
    else:
        n_seq_tok = jnp.sum(mask, axis=1)
        has = n_seq_tok > 0
        loss = jnp.sum(jnp.where(has, per_seq / jnp.maximum(n_seq_tok, 1), 0.0)) / jnp.maximum(jnp.sum(has), 1)
    mean = lambda x: jnp.sum(jnp.where(mask, x, 0.0)) / n_tok  # noqa: E731
    diag = {
        "clip_frac": mean((clipped < unclipped).astype(jnp.float32)),
        "approx_kl": mean((ratio - 1.0) - log_ratio),
        "ratio_mean": mean(ratio),
    }
    return loss, diag


@struct.dataclass
class AdaptiveKLController:
    """Proportional KL-coefficient controller (Ziegler et al. 2019, as in veRL), as a pure pytree.

    ``value <- value * (1 + clip(kl / target - 1, -0.2, 0.2) * n_steps / horizon)``.
    """

    value: Array
    target: float = struct.field(pytree_node=False, default=0.04)
    horizon: float = struct.field(pytree_node=False, default=10000.0)

    @classmethod
    def create(cls, init_kl_coef: float = 0.02, target_kl: float = 0.04, horizon: float = 10000.0):
        if target_kl <= 0 or horizon <= 0:
            raise ValueError(f"target_kl and horizon must be > 0, got {target_kl}, {horizon}")
        return cls(value=jnp.asarray(init_kl_coef, jnp.float32), target=target_kl, horizon=horizon)

    def update(self, current_kl: Array, n_steps: Array | int) -> "AdaptiveKLController":
        error = jnp.clip(current_kl / self.target - 1.0, -0.2, 0.2)
        return self.replace(value=self.value * (1.0 + error * n_steps / self.horizon))

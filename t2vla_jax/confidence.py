"""Length-normalised generation confidence of a trajectory (Eqs. 3-5).

Confidence is the policy's own score of what it generated; it is the only quantity that elects experts.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from t2vla_jax._masking import broadcast_mask, masked_mean

Array = jax.Array

_LOG_2PI = float(jnp.log(2 * jnp.pi))


def discrete_confidence(token_logp: Array, step_mask: Array) -> Array:
    """Eq. 3: mean log-probability over the valid action tokens of one trajectory.

    Args:
      token_logp: (T, L) log-probs of the generated tokens (T policy steps, L tokens each; any trailing
        shape works), taken under the sampling temperature.
      step_mask: (T,) validity of each step (the effective horizon T_i), or a mask of the full shape.
    """
    return masked_mean(token_logp, step_mask)


def gaussian_chunk_loglik(x_next: Array, mean: Array, sigma: Array, mask: Array | None = None) -> Array:
    """Eq. 4: sum over (h, d) of ``log N(x^{k+1}; mu, sigma)`` for one chunk's stochastic denoising step.

    Args:
      x_next, mean, sigma: (..., H, D) sample, mean and standard deviation of the Gaussian transition.
      mask: optional (..., H) or (..., H, D) mask of valid entries (e.g. unused action dimensions).
    Returns: (...) the summed log-likelihood per chunk.
    """
    z = (x_next - mean) / sigma
    logpdf = -0.5 * jnp.square(z) - jnp.log(sigma) - 0.5 * _LOG_2PI
    if mask is not None:
        logpdf = jnp.where(broadcast_mask(mask, logpdf), logpdf, 0.0)
    return jnp.sum(logpdf, axis=(-2, -1))


def kde_chunk_loglik(executed: Array, draws: Array, bandwidth: float, mask: Array | None = None) -> Array:
    """Log-density at the executed chunk of a Gaussian kernel density estimate of the policy's chunk
    distribution built on M reference chunks drawn from (or decoded by) the policy:

        log( (1/M) * sum_m prod_{(h, d) in mask} N(executed[h, d]; draws[m, h, d], bandwidth^2) ),

    computed with a logsumexp over the draws. It is a proper log-density (of the KDE, over the masked
    entries), so it depends on the policy through its draws; for M = 1 it is the Gaussian log-density
    around that one draw (e.g. the deterministic greedy chunk).

    Args:
      executed: (B, H, A) the executed chunk.
      draws: (B, M, H, A) the M reference chunks of each batch element.
      bandwidth: the kernel's standard deviation (> 0).
      mask: optional bool of shape (H, A) or anything broadcastable to ``executed``: the entries scored
        (the others add nothing).
    Returns: (B,) the per-chunk log-density.
    """
    executed, draws = jnp.asarray(executed), jnp.asarray(draws)
    if draws.ndim != executed.ndim + 1 or draws.shape[:1] + draws.shape[2:] != executed.shape:
        raise ValueError(f"draws of shape {draws.shape} do not match executed {executed.shape} as (B, M, H, A)")
    z = (executed[:, None] - draws) / bandwidth
    logpdf = -0.5 * jnp.square(z) - jnp.log(bandwidth) - 0.5 * _LOG_2PI  # (B, M, H, A)
    if mask is not None:
        m = jnp.broadcast_to(jnp.asarray(mask, bool), executed.shape)[:, None]
        logpdf = jnp.where(m, logpdf, 0.0)
    per_draw = jnp.sum(logpdf, axis=(-2, -1))  # (B, M)
    return jax.nn.logsumexp(per_draw, axis=-1) - jnp.log(draws.shape[1])


def flow_confidence(chunk_loglik: Array, chunk_mask: Array) -> Array:
    """Eq. 5: mean over the valid chunk predictions of their Eq. 4 log-likelihoods.

    Args:
      chunk_loglik: (L,) Eq. 4 sums per chunk; a (L, H, D) array of per-entry log-likelihoods is summed
        over (H, D) first.
      chunk_mask: (L,) validity of each chunk (the effective rollout length L_i).
    """
    if chunk_loglik.ndim > 1:
        chunk_loglik = jnp.sum(chunk_loglik.reshape(chunk_loglik.shape[0], -1), axis=-1)
    return masked_mean(chunk_loglik, chunk_mask)

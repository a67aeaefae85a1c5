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

"""Masked reductions shared by the core modules: padding never enters a mean or a sum."""

from __future__ import annotations

import jax
import jax.numpy as jnp

Array = jax.Array


def broadcast_mask(mask: Array, values: Array) -> Array:
    """Right-pad ``mask`` with unit axes and broadcast it to ``values`` (a (T,) mask over (T, L) values)."""
    mask = jnp.asarray(mask)
    if mask.ndim > values.ndim or values.shape[: mask.ndim] != mask.shape:
        raise ValueError(f"mask of shape {mask.shape} is not a leading-axes prefix of values {values.shape}")
    mask = mask.reshape(mask.shape + (1,) * (values.ndim - mask.ndim))
    return jnp.broadcast_to(mask.astype(bool), values.shape)


def masked_sum(values: Array, mask: Array) -> Array:
    return jnp.sum(jnp.where(broadcast_mask(mask, values), values, 0))


def masked_mean(values: Array, mask: Array) -> Array:
    """Mean over the valid entries; 0 when there are none (never NaN)."""
    m = broadcast_mask(mask, values)
    return jnp.sum(jnp.where(m, values, 0)) / jnp.maximum(jnp.sum(m), 1)

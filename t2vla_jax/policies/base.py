"""The policy protocol the trainer alone depends on.

A policy is a set of pure functions over a parameter pytree. Observations are the environment's
fixed-shape dict (``image`` uint8 (H, W, 3), ``proprio`` float32 (P,), ``instruction`` int32 (L,)),
batched on the leading axis. Actions are chunks (H, A) normalised to [-1, 1].

    init(rng, obs_spec)                       -> params
    sample(params, obs, rng, temperature)     -> (action_chunk (B, H, A), aux)
    log_prob(params, obs, aux)                -> (B, L) per-token (or per-chunk) log-likelihood
    entropy(params, obs, aux)                 -> (B, L)
    kl(params, ref_params, obs, aux)          -> (B, L) KL(pi || pi_ref) per token (or chunk)
    greedy(params, obs)                       -> (B, H, A) deterministic action chunk, for evaluation
    sft_loss(params, batch)                   -> scalar behaviour-cloning loss

A policy may execute only the first ``executed`` actions of each chunk before it is asked again (its
``execute`` field; all H by default). ``log_prob``, ``entropy`` and ``kl`` then cover only those actions:
the rest were never executed, so they take no part in confidence, reward or update.

``aux`` carries what re-scoring needs (token ids and the sampling temperature for discrete policies;
the denoising chain for flow policies), so log_prob(params, obs, aux) equals the log-probability
recorded at sampling time for the same params.
"""

from __future__ import annotations

from typing import Any, Protocol

import jax
from flax import struct

Array = jax.Array


@struct.dataclass
class SampleAux:
    """What re-scoring a sampled chunk needs. ``tokens`` (B, L) int32 for discrete policies, or the
    flow chain (``x_k``, ``x_next``, ``step``) for flow policies; ``temperature`` (B,) float32."""

    tokens: Array | None = None
    x_k: Array | None = None
    x_next: Array | None = None
    step: Array | None = None
    temperature: Array | None = None
    log_prob: Array | None = None  # recorded at sampling time, (B, L)


class Policy(Protocol):
    def init(self, rng: Array, obs_spec: dict[str, tuple[tuple[int, ...], Any]]) -> Any: ...

    def sample(self, params, obs: dict, rng: Array, temperature: float | Array) -> tuple[Array, SampleAux]: ...

    def log_prob(self, params, obs: dict, aux: SampleAux) -> Array: ...

    def entropy(self, params, obs: dict, aux: SampleAux) -> Array: ...

    def kl(self, params, ref_params, obs: dict, aux: SampleAux) -> Array: ...

    def greedy(self, params, obs: dict) -> Array: ...

    def sft_loss(self, params, batch: dict) -> Array: ...


def check_execute(execute, horizon: int) -> int:
    """The number of actions of a chunk to execute: ``None`` means all of them; else 1..horizon."""
    if execute is None:
        return horizon
    if not isinstance(execute, int) or isinstance(execute, bool) or not 1 <= execute <= horizon:
        raise ValueError(f"execute must be an integer in 1..{horizon} (the policy's chunk length), got {execute!r}")
    return execute


def executed_actions(policy) -> int:
    """Actions of each chunk a policy executes before it is asked again: its ``executed`` (the built-in
    policies' ``execute`` field), or the whole chunk for a policy without one."""
    return getattr(policy, "executed", policy.horizon)


def dummy_obs(obs_spec: dict, batch: int = 1) -> dict:
    """Zeros of the spec's shapes and dtypes with a leading batch axis (for ``init``)."""
    import jax.numpy as jnp

    return {k: jnp.zeros((batch,) + tuple(shape), dtype) for k, (shape, dtype) in obs_spec.items()}

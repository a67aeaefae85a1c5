"""Trajectory similarity: exact DTW (Eqs. 8-9), per-dimension min-max scaling, lock-step Euclidean.

All functions take padded arrays plus valid lengths, are pure, and work under ``jax.jit`` and ``jax.vmap``
with static shapes; what lies in the padding never changes a result.

DTW is computed as an anti-diagonal wavefront: a ``lax.scan`` over the M + T - 1 anti-diagonals whose carry
is the two previous diagonals, so memory per pair is O(min(M, T)) and the M x T table is never built.
Cells on one anti-diagonal do not depend on each other, so each scan step is one vectorised update of a
whole diagonal; under ``vmap`` every pair advances one diagonal per step.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from jax import lax

Array = jax.Array


def _valid_steps(length: Array, n: int) -> Array:
    return jnp.arange(n) < length


def _wavefront(a: Array, b: Array, len_a: Array, len_b: Array, unroll: int) -> Array:
    """d_{len_a, len_b} of Eq. 8 with a along the diagonal vector (a is the shorter padded side).

    Diagonal k holds cells (i, k - i); it is stored in a vector indexed by p = i + 1, where p = 0 is the
    virtual row i = -1 (boundary d[-1, j] = inf), so that d[i-1, .] is a shift by one. The only finite
    boundary cell is d[-1, -1] = 0, which sits on diagonal -2 at p = 0.
    """
    m, dim = a.shape
    t = b.shape[0]
    dtype = jnp.result_type(a.dtype, b.dtype, jnp.float32)
    inf = jnp.asarray(jnp.inf, dtype)
    # Zero the padding so NaN/inf garbage cannot reach arithmetic (masked cells are set to inf anyway).
    a = jnp.where(_valid_steps(len_a, m)[:, None], a, 0).astype(dtype)
    b = jnp.where(_valid_steps(len_b, t)[:, None], b, 0).astype(dtype)
    # Feature-major layout (d, n): the per-cell reduction over d becomes d elementwise passes over a
    # vector of cells, which vectorises (1.3x faster on this CPU than reducing a minor axis of length 7).
    a_t = a.T
    # b reversed and zero-padded by m on both sides: b[k - i] for i = 0..m-1 is the contiguous slice
    # b_rev[m + t - 1 - k : m + t - 1 - k + m], a dynamic_slice instead of a gather.
    b_rev = jnp.concatenate([jnp.zeros((dim, m), dtype), b[::-1].T, jnp.zeros((dim, m), dtype)], axis=1)
    rows = jnp.arange(m)
    row_ok = rows < len_a
    target_k = len_a + len_b - 2  # the diagonal holding d[len_a - 1, len_b - 1]

    def step(carry, k):
        prev1, prev2, result = carry  # diagonals k-1 and k-2, each (m + 1,)
        b_k = lax.dynamic_slice_in_dim(b_rev, m + t - 1 - k, m, axis=1)  # b[k - i], (dim, m)
        cost = jnp.sqrt(jnp.sum(jnp.square(a_t - b_k), axis=0))
        j = k - rows
        ok = row_ok & (j >= 0) & (j < len_b)
        best = jnp.minimum(jnp.minimum(prev1[:-1], prev1[1:]), prev2[:-1])
        new = jnp.where(ok, cost + best, inf)
        new = jnp.concatenate([inf[None], new])
        picked = lax.dynamic_index_in_dim(new, len_a, keepdims=False)
        result = jnp.where(k == target_k, picked, result)
        return (new, prev1, result), None

    prev1 = jnp.full((m + 1,), inf)
    prev2 = prev1.at[0].set(0)
    (_, _, result), _ = lax.scan(step, (prev1, prev2, inf), jnp.arange(m + t - 1), unroll=unroll)
    return jnp.where((len_a > 0) & (len_b > 0), result, inf)


GPU_UNROLL, CPU_UNROLL = 32, 2


def resolve_unroll(unroll: int | str) -> int:
    """``"auto"``: the measured best scan unroll of the current backend (docs/PERFORMANCE.md): 32 on a
    GPU (H100: 2.4e10 cells/s against 7.6e9 at 1), 2 on CPU."""
    if unroll == "auto":
        return CPU_UNROLL if jax.default_backend() == "cpu" else GPU_UNROLL
    return int(unroll)


def dtw_distance(a: Array, b: Array, len_a: Array, len_b: Array, *, unroll: int | str = "auto") -> Array:
    """Exact DTW cost d_{M,T} of Eq. 8 with Euclidean local cost ``||a_i - b_j||_2``.

    Args:
      a: (M, d) padded sequence; only the first ``len_a`` steps are used.
      b: (T, d) padded sequence; only the first ``len_b`` steps are used.
      len_a, len_b: valid lengths (int scalars, may be traced).
      unroll: ``lax.scan`` unroll factor, or ``"auto"`` (a speed knob; the result does not depend on it).

    Returns:
      The cumulative cost (not squared, no final square root); ``inf`` if either length is 0.
    """
    if a.ndim != 2 or b.ndim != 2 or a.shape[1] != b.shape[1]:
        raise ValueError(f"dtw_distance expects a (M, d) and b (T, d) with equal d, got {a.shape}, {b.shape}")
    len_a = jnp.asarray(len_a, jnp.int32)
    len_b = jnp.asarray(len_b, jnp.int32)
    unroll = resolve_unroll(unroll)
    # DTW with a symmetric local cost is symmetric, so run the diagonal along the shorter padded side:
    # the scan then computes (M + T - 1) * min(M, T) cells.
    if a.shape[0] <= b.shape[0]:
        return _wavefront(a, b, len_a, len_b, unroll)
    return _wavefront(b, a, len_b, len_a, unroll)


def dtw_similarity(a: Array, b: Array, len_a: Array, len_b: Array, *, unroll: int | str = "auto") -> Array:
    """Eq. 9: ``1 / (1 + D_DTW / max(len_a, len_b))``, in (0, 1]; 0 if either sequence is empty."""
    dist = dtw_distance(a, b, len_a, len_b, unroll=unroll)
    return _similarity_from_distance(dist, len_a, len_b)


def _similarity_from_distance(dist: Array, len_a: Array, len_b: Array) -> Array:
    norm = jnp.maximum(jnp.maximum(len_a, len_b), 1).astype(dist.dtype)
    return jnp.where(jnp.isfinite(dist), 1.0 / (1.0 + dist / norm), 0.0)


def euclidean_distance(a: Array, b: Array, len_a: Array, len_b: Array) -> Array:
    """Lock-step Euclidean cost ``sum_t ||a_t - b_t||_2`` over ``max(len_a, len_b)`` steps.

    Unequal lengths are aligned by holding the shorter sequence at its last valid step (the robot has
    stopped) until the longer one ends; time indices are otherwise matched one to one, which is exactly
    the rigidity that DTW removes (the paper's Fig. 4).
    """
    n = max(a.shape[0], b.shape[0])
    len_a = jnp.asarray(len_a, jnp.int32)
    len_b = jnp.asarray(len_b, jnp.int32)

    def hold_last(x, length):
        idx = jnp.clip(jnp.minimum(jnp.arange(n), length - 1), 0, x.shape[0] - 1)
        return jnp.take(x, idx, axis=0)

    steps = jnp.maximum(len_a, len_b)
    a_h, b_h = hold_last(a, len_a), hold_last(b, len_b)
    ok = jnp.arange(n) < steps
    diff = jnp.where(ok[:, None], a_h - b_h, 0)
    cost = jnp.sum(jnp.sqrt(jnp.sum(jnp.square(diff), axis=-1)))
    return jnp.where((len_a > 0) & (len_b > 0), cost, jnp.inf)


def euclidean_similarity(a: Array, b: Array, len_a: Array, len_b: Array) -> Array:
    """Lock-step counterpart of Eq. 9 for the ablation: ``1 / (1 + D_E / max(len_a, len_b))``.

    See ``euclidean_distance`` for how unequal lengths are aligned (the shorter one holds its last step).
    """
    dist = euclidean_distance(a, b, len_a, len_b)
    return _similarity_from_distance(dist, jnp.asarray(len_a), jnp.asarray(len_b))


def minmax_bounds(trajs: Array, lengths: Array) -> tuple[Array, Array]:
    """Per-dimension (min, max) over the valid steps of a set of trajectories (N, T, d) -> (d,), (d,)."""
    ok = (jnp.arange(trajs.shape[-2]) < lengths[..., None])[..., None]
    lo = jnp.min(jnp.where(ok, trajs, jnp.inf), axis=tuple(range(trajs.ndim - 1)))
    hi = jnp.max(jnp.where(ok, trajs, -jnp.inf), axis=tuple(range(trajs.ndim - 1)))
    return lo, hi


def minmax_normalize(trajs: Array, lengths: Array, bounds: tuple[Array, Array] | None = None) -> Array:
    """Scale every action dimension to [0, 1] using the valid steps of ``trajs`` (N, T, d).

    ``bounds`` = (lo, hi) of shape (d,) replaces the data-derived bounds (e.g. fixed dataset bounds); values
    are then clipped to [0, 1]. A constant dimension (hi == lo), or one with no valid step at all, maps to
    0. Padding steps are returned as 0.
    """
    ok = (jnp.arange(trajs.shape[-2]) < lengths[..., None])[..., None]
    lo, hi = minmax_bounds(trajs, lengths) if bounds is None else bounds
    span = hi - lo
    degenerate = ~(jnp.isfinite(span) & (span > 0))
    safe_span = jnp.where(degenerate, 1.0, span)
    safe_lo = jnp.where(jnp.isfinite(lo), lo, 0.0)
    scaled = jnp.clip((trajs - safe_lo) / safe_span, 0.0, 1.0)
    return jnp.where(ok & ~degenerate, scaled, 0.0).astype(trajs.dtype)


def pairwise_similarity(
    trajs: Array,
    lengths: Array,
    refs: Array,
    ref_lengths: Array,
    *,
    metric: str = "dtw",
    unroll: int | str = "auto",
    batch_size: int | str | None = "auto",
) -> Array:
    """Similarity of each trajectory (N, T, d) to each reference (N, R, T', d) of its own -> (N, R).

    The helper the reward path uses: rollout i is compared with its task's R references (local expert and
    pool entries), one vmapped wavefront for all N * R pairs.
    """
    if metric == "dtw":
        sim = lambda x, y, lx, ly: dtw_similarity(x, y, lx, ly, unroll=unroll)  # noqa: E731
    elif metric == "euclidean":
        sim = euclidean_similarity
    else:
        raise ValueError(f"similarity metric must be one of ['dtw', 'euclidean'], got {metric!r}")
    n, r = refs.shape[:2]
    flat = lambda x: x.reshape((n * r,) + x.shape[2:])  # noqa: E731
    a = jnp.repeat(trajs, r, axis=0)
    la = jnp.repeat(lengths, r, axis=0)
    sims = batched(sim, batch_size)(a, flat(refs), la, flat(ref_lengths))
    return sims.reshape(n, r)


def auto_chunk(seq_len: int) -> int | None:
    """Pairs per sequential chunk on CPU: small enough that a chunk's sequences stay in cache across all
    diagonals (measured on the 2-core dev CPU: 32 pairs for 200 steps, 16 for 500; one vmap over
    768-8192 pairs ran 4-8e7 cells/s, chunks 1.2-1.3e8). ``None`` (one vmap) on GPU."""
    if jax.default_backend() != "cpu":
        return None
    return 32 if seq_len <= 256 else 16


def batched(fn, batch_size: int | str | None = "auto"):
    """``vmap(fn)`` over the leading axis of (a, b, len_a, len_b), optionally in sequential chunks of
    ``batch_size`` pairs (``"auto"``: ``auto_chunk`` of the padded sequence length)."""

    def run(*xs):
        size = auto_chunk(max(xs[0].shape[1], xs[1].shape[1])) if batch_size == "auto" else batch_size
        if size is None:
            return jax.vmap(fn)(*xs)
        return lax.map(lambda x: fn(*x), xs, batch_size=size)

    return run

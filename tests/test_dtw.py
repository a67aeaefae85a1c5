import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from reference import dtw_reference
from t2vla_jax.dtw import (
    dtw_distance,
    dtw_similarity,
    euclidean_distance,
    euclidean_similarity,
    minmax_bounds,
    minmax_normalize,
    pairwise_similarity,
)

M_PAD, T_PAD = 11, 9
DIMS = (1, 2, 3, 7)


@functools.lru_cache(maxsize=None)
def _jitted(fn):
    return jax.jit(fn)


def _pad(x, n, fill):
    out = np.full((n, x.shape[1]), fill, np.float32)
    out[: len(x)] = x
    return out


@st.composite
def pairs(draw):
    d = draw(st.sampled_from(DIMS))
    m = draw(st.integers(1, M_PAD))
    t = draw(st.integers(1, T_PAD))
    seed = draw(st.integers(0, 2**31 - 1))
    rng = np.random.default_rng(seed)
    scale = draw(st.sampled_from([1e-2, 1.0, 30.0]))
    a = (rng.normal(size=(m, d)) * scale).astype(np.float32)
    b = (rng.normal(size=(t, d)) * scale).astype(np.float32)
    return a, b


@given(pairs())
def test_dtw_matches_numpy_reference(pair):
    a, b = pair
    got = _jitted(dtw_distance)(_pad(a, M_PAD, 0), _pad(b, T_PAD, 0), len(a), len(b))
    np.testing.assert_allclose(float(got), dtw_reference(a, b), rtol=1e-5, atol=1e-6)


@given(pairs())
def test_padding_garbage_changes_nothing(pair):
    a, b = pair
    f = _jitted(dtw_distance)
    clean = f(_pad(a, M_PAD, 0), _pad(b, T_PAD, 0), len(a), len(b))
    for fill in (np.nan, np.inf, -1e30, 7.0):
        dirty = f(_pad(a, M_PAD, fill), _pad(b, T_PAD, fill), len(a), len(b))
        assert float(dirty) == float(clean)


@given(pairs())
def test_symmetry_and_identity(pair):
    a, b = pair
    sim = _jitted(dtw_similarity)
    pa, pb = _pad(a, M_PAD, 0), _pad(b, T_PAD, 0)
    # DTW runs along the shorter padded side, so (a, b) and (b, a) take different code paths.
    np.testing.assert_allclose(float(sim(pa, pb, len(a), len(b))), float(sim(pb, pa, len(b), len(a))), rtol=1e-6)
    assert float(sim(pa, pa, len(a), len(a))) == 1.0


def test_matches_dtaidistance():
    dtw_ndim = pytest.importorskip("dtaidistance.dtw_ndim")
    rng = np.random.default_rng(3)
    f = _jitted(dtw_distance)
    for m, t, d in [(11, 9, 7), (5, 9, 3), (11, 2, 1)]:
        a = rng.normal(size=(m, d))
        b = rng.normal(size=(t, d))
        ours = f(_pad(a, M_PAD, 0), _pad(b, T_PAD, 0), m, t)
        theirs = dtw_ndim.distance(a, b, inner_dist="euclidean")
        np.testing.assert_allclose(float(ours), theirs, rtol=1e-5)


def test_distance_unaffected_by_unroll_and_known_value():
    a = jnp.array([[0.0], [1.0], [2.0]])
    b = jnp.array([[0.0], [2.0]])
    # Path (0,0) (1,0)|(1,1) (2,1): costs 0 + 1 + 0 = 1.
    for unroll in (1, 2, 5):
        assert float(dtw_distance(a, b, 3, 2, unroll=unroll)) == 1.0
    assert float(dtw_similarity(a, b, 3, 2)) == pytest.approx(1 / (1 + 1 / 3))


def test_empty_sequence_gives_zero_similarity():
    a = jnp.ones((4, 2))
    assert float(dtw_similarity(a, a, 0, 3)) == 0.0
    assert float(euclidean_similarity(a, a, 3, 0)) == 0.0


def _path(n, speed=1.0, dims=3):
    """A smooth 3-D reach: same geometry at any speed; at half speed it takes twice the steps."""
    s = np.clip(np.arange(n) * speed / 49.0, 0, 1)
    return np.stack([np.sin(np.pi * s), s, np.cos(2 * np.pi * s)][:dims], axis=-1).astype(np.float32)


def test_dtw_forgives_pace_where_lockstep_does_not():
    """Fig. 4 of the paper: a path replayed at half speed is nearly identical under DTW, not lock-step."""
    fast = _path(50)
    slow = _path(100, speed=0.5)
    both = np.zeros((2, 100, 3), np.float32)
    both[0, :50], both[1] = fast, slow
    lengths = jnp.array([50, 100])
    norm = minmax_normalize(jnp.asarray(both), lengths)
    s_dtw = float(dtw_similarity(norm[0], norm[1], 50, 100))
    s_euc = float(euclidean_similarity(norm[0], norm[1], 50, 100))
    assert s_dtw > 0.95
    assert s_euc < 0.8
    assert s_dtw - s_euc > 0.2


def test_minmax_normalize_over_valid_steps_only():
    x = np.zeros((2, 4, 3), np.float32)
    x[0, :2] = [[0, 5, 1], [2, 5, 1]]
    x[1, :3] = [[4, 5, 1], [1, 5, 1], [3, 5, 1]]
    x[0, 2:] = 1e9  # padding
    x[1, 3:] = -1e9
    out = np.asarray(minmax_normalize(jnp.asarray(x), jnp.array([2, 3])))
    np.testing.assert_allclose(out[0, :2, 0], [0.0, 0.5])
    np.testing.assert_allclose(out[1, :3, 0], [1.0, 0.25, 0.75])
    assert np.all(out[..., 1:] == 0)  # constant dimensions map to 0
    assert np.all(out[0, 2:] == 0) and np.all(out[1, 3:] == 0)
    assert np.isfinite(out).all() and out.min() >= 0 and out.max() <= 1
    # All-padding input: no NaN.
    assert np.isfinite(np.asarray(minmax_normalize(jnp.asarray(x), jnp.array([0, 0])))).all()


def test_minmax_with_fixed_bounds_clips():
    x = jnp.array([[[-2.0], [0.0], [3.0]]])
    out = minmax_normalize(x, jnp.array([3]), bounds=(jnp.array([-1.0]), jnp.array([1.0])))
    np.testing.assert_allclose(np.asarray(out)[0, :, 0], [0.0, 0.5, 1.0])


def test_euclidean_holds_the_shorter_sequence():
    a = jnp.array([[0.0], [1.0], [0.0], [0.0]])
    b = jnp.array([[0.0], [1.0], [1.0], [1.0]])
    # a has 2 valid steps, b 4: a is held at 1.0, so every step matches: distance 0.
    assert float(euclidean_similarity(a, b, 2, 4)) == 1.0
    # Both 4 steps: lock-step costs 0 + 0 + 1 + 1 = 2 over 4 steps.
    assert float(euclidean_similarity(a, b, 4, 4)) == pytest.approx(1 / (1 + 2 / 4))


def test_jit_and_vmap_of_every_function():
    rng = np.random.default_rng(0)
    n, m, d = 5, 8, 3
    xs = jnp.asarray(rng.normal(size=(n, m, d)).astype(np.float32))
    ys = jnp.asarray(rng.normal(size=(n, m, d)).astype(np.float32))
    la = jnp.array([8, 3, 1, 6, 7])
    lb = jnp.array([2, 8, 5, 1, 8])
    dist = jax.jit(jax.vmap(dtw_distance))(xs, ys, la, lb)
    for i in range(n):
        np.testing.assert_allclose(float(dist[i]), dtw_reference(xs[i, : la[i]], ys[i, : lb[i]]), rtol=1e-5)
    sims = jax.jit(jax.vmap(dtw_similarity))(xs, ys, la, lb)
    np.testing.assert_allclose(sims, 1 / (1 + dist / np.maximum(la, lb)), rtol=1e-6)
    eu = jax.jit(jax.vmap(euclidean_similarity))(xs, ys, la, lb)
    assert eu.shape == (n,) and np.all((eu > 0) & (eu <= 1))
    eu_d = jax.jit(jax.vmap(euclidean_distance))(xs, ys, la, lb)
    np.testing.assert_allclose(eu, 1 / (1 + eu_d / np.maximum(la, lb)), rtol=1e-6)
    lo, hi = jax.jit(jax.vmap(minmax_bounds))(xs[:, None], la[:, None])
    np.testing.assert_allclose(lo[1], np.asarray(xs[1, :3]).min(0), rtol=1e-6)
    np.testing.assert_allclose(hi[1], np.asarray(xs[1, :3]).max(0), rtol=1e-6)
    norm = jax.jit(jax.vmap(minmax_normalize))(xs[:, None], la[:, None])
    np.testing.assert_allclose(norm[2, 0, 0], 0.0)  # single valid step: every dimension constant
    refs = jnp.stack([ys, xs], axis=1)  # (n, 2, m, d)
    ref_len = jnp.stack([lb, la], axis=1)
    pw = jax.jit(pairwise_similarity)(xs, la, refs, ref_len)
    np.testing.assert_allclose(pw[:, 0], sims, rtol=1e-6)
    np.testing.assert_allclose(pw[:, 1], 1.0, rtol=1e-6)
    chunked = jax.jit(functools.partial(pairwise_similarity, batch_size=3))(xs, la, refs, ref_len)
    np.testing.assert_allclose(chunked, pw, rtol=1e-6)
    with pytest.raises(ValueError, match="dtw"):
        pairwise_similarity(xs, la, refs, ref_len, metric="cosine")

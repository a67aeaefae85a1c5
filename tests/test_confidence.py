import jax
import jax.numpy as jnp
import numpy as np
import pytest

from t2vla_jax.confidence import discrete_confidence, flow_confidence, gaussian_chunk_loglik


def test_discrete_confidence_is_mean_over_valid_tokens_only():
    logp = jnp.array([[-1.0, -3.0], [-2.0, -2.0], [99.0, 99.0]])  # step 3 is padding
    mask = jnp.array([True, True, False])
    assert float(discrete_confidence(logp, mask)) == pytest.approx(-2.0)
    # Length normalisation: repeating the same behaviour for longer does not change the score.
    long = jnp.concatenate([logp[:2], logp[:2]])
    assert float(discrete_confidence(long, jnp.ones(4, bool))) == pytest.approx(-2.0)
    # Full-shape token mask.
    tok_mask = jnp.array([[True, False], [True, True], [False, False]])
    assert float(discrete_confidence(logp, tok_mask)) == pytest.approx(-5.0 / 3)


def test_empty_trajectory_is_finite():
    assert float(discrete_confidence(jnp.full((3, 2), jnp.nan), jnp.zeros(3, bool))) == 0.0
    assert float(flow_confidence(jnp.full((3,), jnp.nan), jnp.zeros(3, bool))) == 0.0


def test_gaussian_chunk_loglik_matches_numpy_density():
    rng = np.random.default_rng(0)
    x, mu = rng.normal(size=(2, 4, 3, 7))
    sigma = rng.uniform(0.1, 2.0, size=(4, 3, 7))
    ref = np.sum(-0.5 * ((x - mu) / sigma) ** 2 - np.log(sigma * np.sqrt(2 * np.pi)), axis=(-2, -1))
    got = gaussian_chunk_loglik(jnp.asarray(x), jnp.asarray(mu), jnp.asarray(sigma))
    np.testing.assert_allclose(got, ref, rtol=1e-5)
    # A masked action dimension does not count.
    mask = np.ones((4, 3, 7), bool)
    mask[..., 6] = False
    ref_masked = ref - np.sum((-0.5 * ((x - mu) / sigma) ** 2 - np.log(sigma * np.sqrt(2 * np.pi)))[..., 6], -1)
    np.testing.assert_allclose(gaussian_chunk_loglik(x, mu, sigma, mask), ref_masked, rtol=1e-5)


def test_flow_confidence_is_mean_of_chunk_sums():
    ll = jnp.array([-10.0, -20.0, -30.0, 5.0])
    mask = jnp.array([True, True, True, False])
    assert float(flow_confidence(ll, mask)) == pytest.approx(-20.0)
    per_entry = jnp.ones((4, 8, 7)) * jnp.array([-1.0, -2.0, -3.0, 4.0])[:, None, None]
    assert float(flow_confidence(per_entry, mask)) == pytest.approx(-2.0 * 56)


def test_jit_and_vmap():
    rng = np.random.default_rng(1)
    logp = jnp.asarray(rng.normal(size=(6, 5, 56)))
    lengths = jnp.array([5, 1, 3, 0, 2, 4])
    masks = jnp.arange(5)[None] < lengths[:, None]
    got = jax.jit(jax.vmap(discrete_confidence))(logp, masks)
    for i in range(6):
        want = np.asarray(logp[i, : lengths[i]]).mean() if lengths[i] else 0.0
        np.testing.assert_allclose(got[i], want, rtol=1e-5, atol=1e-7)
    chunk = jax.jit(jax.vmap(jax.vmap(gaussian_chunk_loglik)))(logp[..., :8, None], logp[..., 8:16, None] * 0,
                                                              jnp.ones((6, 5, 8, 1)))
    flow = jax.jit(jax.vmap(flow_confidence))(chunk, masks)
    assert flow.shape == (6,) and np.isfinite(flow).all()


def test_confidence_window_keeps_only_the_first_chunks_of_the_horizon():
    """``ttrl.confidence_chunks``: the confidence of the first k chunks of each rollout's effective horizon
    (all of it when the rollout is shorter), so the steps after k, where a rollout stops or idles, do not
    enter its score."""
    from t2vla_jax.ttrl import confidence_window

    rng = np.random.default_rng(0)
    n_valid = np.array([2, 6, 10])
    mask = jnp.asarray(np.arange(10)[None] < n_valid[:, None])
    logp = jnp.asarray(rng.normal(size=(3, 10, 4)).astype(np.float32))
    assert confidence_window(mask, 0) is mask
    conf = jax.vmap(discrete_confidence)(logp, confidence_window(mask, 5))
    want = [np.asarray(logp)[i, :min(n, 5)].mean() for i, n in enumerate(n_valid)]
    np.testing.assert_allclose(np.asarray(conf), want, rtol=1e-6)

"""The flow policy's policy-dependent chunk confidence (``chunk_confidence``, ``kde_chunk_loglik``) and the
property that motivates it: the Eq. 4 ``log_prob`` recorded at sampling depends on the noise alone."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from t2vla_jax.confidence import kde_chunk_loglik
from t2vla_jax.policies.flow import FLOW_CONFIDENCES, FlowPolicy
from test_policies import SPEC, _obs  # the same tiny observation spec and random observations

def _perturb(params, seed, scale=0.02):
    leaves, tree = jax.tree_util.tree_flatten(params)
    keys = jax.random.split(jax.random.PRNGKey(seed), len(leaves))
    return jax.tree_util.tree_unflatten(
        tree, [x + scale * jax.random.normal(k, x.shape, x.dtype) for x, k in zip(leaves, keys)])


def _np_gauss_logpdf(x, mu, s):
    return np.sum(-0.5 * ((x - mu) / s) ** 2 - np.log(s) - 0.5 * np.log(2 * np.pi), axis=(-2, -1))


@pytest.fixture(scope="module")
def flow():
    # horizon 4, execute 2, two acted dims: the mask restricts to rows < 2 and dims {0, 3}
    pol = FlowPolicy(horizon=4, action_dim=7, denoise_steps=4, noise_level=0.5, size="tiny", vocab_size=64,
                     execute=2, acted_dims=(0, 3))
    return pol, pol.init(jax.random.PRNGKey(0), SPEC)


def test_kde_matches_the_closed_form_gaussians():
    rng = np.random.default_rng(0)
    x = rng.normal(size=(2, 3, 4))
    d = rng.normal(size=(2, 2, 3, 4))
    bw = 0.7
    one = kde_chunk_loglik(jnp.asarray(x), jnp.asarray(d[:, :1]), bw)
    np.testing.assert_allclose(one, _np_gauss_logpdf(x, d[:, 0], bw), rtol=1e-5)
    two = kde_chunk_loglik(jnp.asarray(x), jnp.asarray(d), bw)
    ref = np.log(0.5 * (np.exp(_np_gauss_logpdf(x, d[:, 0], bw)) + np.exp(_np_gauss_logpdf(x, d[:, 1], bw))))
    np.testing.assert_allclose(two, ref, rtol=1e-5)
    assert one.shape == two.shape == (2,)


def test_kde_mask_drops_entries():
    rng = np.random.default_rng(1)
    x = rng.normal(size=(2, 3, 4))
    d = rng.normal(size=(2, 2, 3, 4))
    mask = np.zeros((3, 4), bool)
    mask[:2, [0, 2]] = True
    base = kde_chunk_loglik(jnp.asarray(x), jnp.asarray(d), 0.5, jnp.asarray(mask))
    x2, d2 = x.copy(), d.copy()
    x2[:, ~mask] += 10.0
    d2[:, :, ~mask] -= 7.0
    np.testing.assert_allclose(kde_chunk_loglik(jnp.asarray(x2), jnp.asarray(d2), 0.5, jnp.asarray(mask)), base,
                               rtol=1e-6)
    # the same value as scoring only the selected entries
    sel = kde_chunk_loglik(jnp.asarray(x[:, :2][..., [0, 2]]), jnp.asarray(d[:, :, :2][..., [0, 2]]), 0.5)
    np.testing.assert_allclose(base, sel, rtol=1e-6)
    # and a masked-in change does move it
    x2[:, 0, 0] += 1.0
    assert not np.allclose(kde_chunk_loglik(jnp.asarray(x2), jnp.asarray(d2), 0.5, jnp.asarray(mask)), base)


def test_recorded_eq4_log_prob_is_blind_to_the_parameters(flow):
    pol, params_a = flow
    params_b = _perturb(params_a, 1)
    obs, key = _obs(3), jax.random.PRNGKey(3)
    sample = jax.jit(pol.sample)
    chunk_a, aux_a = sample(params_a, obs, key)
    np.testing.assert_allclose(pol.log_prob(params_a, obs, aux_a), aux_a.log_prob, rtol=1e-5)
    chunk_b, aux_b = sample(params_b, obs, key)
    assert not np.allclose(chunk_a, chunk_b)  # the chunks differ ...
    np.testing.assert_allclose(aux_b.log_prob, aux_a.log_prob, rtol=1e-5, atol=1e-4)  # ... their Eq. 4 does not
    _, aux_c = sample(params_a, _obs(3, seed=5), key)  # nor does it see the observation
    np.testing.assert_allclose(aux_c.log_prob, aux_a.log_prob, rtol=1e-5, atol=1e-4)


@pytest.mark.parametrize("confidence", ["mode", "draws"])
def test_chunk_confidence_depends_on_the_policy_and_observation(flow, confidence):
    pol, params = dataclasses.replace(flow[0], confidence=confidence, confidence_draws=3), flow[1]
    obs, key = _obs(2), jax.random.PRNGKey(7)
    chunk, _ = pol.sample(params, obs, jax.random.PRNGKey(3))
    executed = chunk[:, :pol.executed]
    conf = jax.jit(pol.chunk_confidence)
    c0 = np.asarray(conf(params, obs, executed, key))
    assert c0.shape == (2,) and np.isfinite(c0).all()
    np.testing.assert_array_equal(c0, conf(params, obs, executed, key))  # deterministic in its key
    c_params = np.asarray(conf(_perturb(params, 1), obs, executed, key))
    assert np.all(np.abs(c_params - c0) > 1e-3), (c0, c_params)
    other = dict(obs, proprio=obs["proprio"] + 1.0)
    c_obs = np.asarray(conf(params, other, executed, key))
    assert np.all(np.abs(c_obs - c0) > 1e-3), (c0, c_obs)
    # only the executed acted entries are scored: changing a never-acted dim does nothing
    np.testing.assert_allclose(conf(params, obs, executed.at[:, :, 1].add(5.0), key), c0, rtol=1e-6)


def test_mode_confidence_is_the_gaussian_around_the_greedy_chunk(flow):
    pol, params = dataclasses.replace(flow[0], confidence="mode", confidence_bandwidth=0.3), flow[1]
    obs = _obs(2)
    executed = jnp.asarray(np.random.default_rng(2).uniform(-1, 1, (2, 2, 7)), jnp.float32)
    g = np.asarray(pol.greedy(params, obs), np.float64)[:, :2][..., [0, 3]]
    ref = _np_gauss_logpdf(np.asarray(executed, np.float64)[..., [0, 3]], g, 0.3)
    np.testing.assert_allclose(pol.chunk_confidence(params, obs, executed, jax.random.PRNGKey(0)), ref, rtol=1e-5)


def test_sde_has_no_chunk_confidence(flow):
    pol, params = flow
    assert pol.confidence == "sde" and FLOW_CONFIDENCES == ("sde", "mode", "draws")
    with pytest.raises(ValueError, match="recorded log_prob"):
        pol.chunk_confidence(params, _obs(2), jnp.zeros((2, 2, 7)), jax.random.PRNGKey(0))


@pytest.mark.parametrize("kw, field", [
    (dict(confidence="ode"), "policy.flow_confidence"),
    (dict(confidence_draws=0), "policy.flow_confidence_draws"),
    (dict(confidence_draws=2.5), "policy.flow_confidence_draws"),
    (dict(confidence_bandwidth=0.0), "policy.flow_confidence_bandwidth"),
    (dict(confidence_bandwidth=-1.0), "policy.flow_confidence_bandwidth"),
])
def test_bad_confidence_config(kw, field):
    with pytest.raises(ValueError, match=field):
        FlowPolicy(horizon=2, action_dim=7, denoise_steps=4, **kw)

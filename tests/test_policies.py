import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest

from t2vla_jax.policies.discrete import DiscretePolicy, actions_to_tokens, tokens_to_actions

SPEC = {"image": ((16, 16, 3), jnp.uint8), "proprio": ((6,), jnp.float32), "instruction": ((20,), jnp.int32)}


def _obs(batch, seed=0):
    rng = np.random.default_rng(seed)
    instr = np.zeros((batch, 20), np.int32)
    instr[:, :5] = rng.integers(2, 60, (batch, 5))
    return {"image": jnp.asarray(rng.integers(0, 256, (batch, 16, 16, 3)), jnp.uint8),
            "proprio": jnp.asarray(rng.normal(size=(batch, 6)), jnp.float32), "instruction": jnp.asarray(instr)}


@pytest.fixture(scope="module")
def discrete():
    pol = DiscretePolicy(horizon=2, action_dim=7, n_bins=32, size="tiny", vocab_size=64)
    params = pol.init(jax.random.PRNGKey(0), SPEC)
    return pol, params


def test_bins_round_trip():
    centres = tokens_to_actions(jnp.arange(256), 256)
    assert float(centres[0]) == pytest.approx(-1 + 1 / 256) and float(centres[-1]) == pytest.approx(1 - 1 / 256)
    np.testing.assert_array_equal(actions_to_tokens(centres, 256), np.arange(256))
    assert actions_to_tokens(jnp.array([-5.0, 5.0]), 256).tolist() == [0, 255]


def test_shapes_dtypes_and_recorded_log_prob(discrete):
    pol, params = discrete
    obs = _obs(3)
    chunk, aux = jax.jit(pol.sample)(params, obs, jax.random.PRNGKey(1), 1.6)
    assert chunk.shape == (3, 2, 7) and chunk.dtype == jnp.float32
    assert aux.tokens.shape == (3, 14) and aux.tokens.dtype == jnp.int32
    assert np.all(np.abs(np.asarray(chunk)) < 1)
    lp = jax.jit(pol.log_prob)(params, obs, aux)
    np.testing.assert_allclose(lp, aux.log_prob, rtol=1e-5, atol=1e-6)
    assert pol.entropy(params, obs, aux).shape == (3, 14)
    assert pol.greedy(params, obs).shape == (3, 2, 7)


def test_temperature_flattens_the_distribution(discrete):
    pol, params = discrete
    obs = _obs(4)
    _, aux = pol.sample(params, obs, jax.random.PRNGKey(2), 1.0)
    hot = aux.replace(temperature=jnp.full((4,), 1.6))
    # Higher temperature: higher entropy everywhere, and the log-prob of the most likely token drops.
    assert np.all(np.asarray(pol.entropy(params, obs, hot)) > np.asarray(pol.entropy(params, obs, aux)))
    best = aux.replace(tokens=jnp.argmax(pol.logits(params, obs), -1).astype(jnp.int32))
    assert np.all(np.asarray(pol.log_prob(params, obs, best.replace(temperature=jnp.full((4,), 1.6))))
                  < np.asarray(pol.log_prob(params, obs, best)))


def test_kl_zero_to_itself_positive_otherwise(discrete):
    pol, params = discrete
    obs = _obs(2)
    _, aux = pol.sample(params, obs, jax.random.PRNGKey(3), 1.6)
    np.testing.assert_allclose(pol.kl(params, params, obs, aux), 0.0, atol=1e-6)
    other = pol.init(jax.random.PRNGKey(7), SPEC)
    assert np.all(np.asarray(pol.kl(params, other, obs, aux)) > 0)


def test_sft_overfits_one_demonstration(discrete):
    pol, params = discrete
    obs = _obs(1)
    target = jnp.asarray(np.random.default_rng(0).uniform(-0.9, 0.9, (1, 2, 7)), jnp.float32)
    batch = {"obs": obs, "actions": target}
    opt = optax.adamw(3e-3)
    state = opt.init(params)

    @jax.jit
    def step(p, s):
        loss, g = jax.value_and_grad(pol.sft_loss)(p, batch)
        u, s = opt.update(g, s, p)
        return optax.apply_updates(p, u), s, loss

    first = None
    for _ in range(150):
        params, state, loss = step(params, state)
        first = float(loss) if first is None else first
    assert float(loss) < 0.1 * first
    np.testing.assert_array_equal(actions_to_tokens(pol.greedy(params, obs), 32), actions_to_tokens(target, 32))


def test_spatial_softmax_finds_a_bright_spot():
    from t2vla_jax.policies.backbone import SpatialSoftmax

    feat = np.zeros((1, 8, 8, 1), np.float32)
    feat[0, 2, 5, 0] = 1.0  # row 2 (y), column 5 (x)
    params = {"params": {"Conv_0": {"kernel": jnp.full((1, 1, 1, 1), 50.0), "bias": jnp.zeros(1)},
                         "log_temperature": jnp.zeros(())}}
    xy = SpatialSoftmax(1).apply(params, jnp.asarray(feat))
    grid = np.linspace(-1, 1, 8)
    np.testing.assert_allclose(np.asarray(xy)[0, 0], [grid[5], grid[2]], atol=1e-3)


@pytest.mark.parametrize("kind", ["discrete", "flow"])
def test_keypoint_tokens_follow_the_image(kind):
    """With keypoints the encoder adds K tokens; a policy still samples, re-scores and decodes, and a
    moved bright spot changes its output (the keypoints read the image)."""
    from t2vla_jax.config import PolicyConfig
    from t2vla_jax.policies import make_policy

    pol = make_policy(PolicyConfig(kind=kind, size="tiny", horizon=2, keypoints=4), vocab_size=64)
    params = pol.init(jax.random.PRNGKey(0), SPEC)
    assert params["params"]["backbone" if kind == "flow" else "Backbone_0"]["kp_embed"].shape == (4, 32)
    obs = _obs(2)
    chunk, aux = pol.sample(params, obs, jax.random.PRNGKey(1), 1.0)
    np.testing.assert_allclose(pol.log_prob(params, obs, aux), aux.log_prob, rtol=1e-5, atol=1e-5)
    dark = {**obs, "image": jnp.zeros_like(obs["image"])}
    moved = [dark["image"].at[:, r:r + 2, c:c + 2].set(255) for r, c in ((2, 2), (12, 12))]
    out = [np.asarray(pol.greedy(params, {**dark, "image": im})) for im in moved]
    assert not np.allclose(out[0], out[1])


@pytest.mark.parametrize("kind", ["discrete", "flow"])
def test_wrist_image_gets_its_own_encoder_and_is_read(kind):
    """With a ``wrist_image`` in the observation the backbone adds a second conv stack; the agent view's
    parameters keep their names (shipped bases load), and the wrist view changes the output."""
    from t2vla_jax.config import PolicyConfig
    from t2vla_jax.policies import make_policy

    pol = make_policy(PolicyConfig(kind=kind, size="tiny", horizon=2), vocab_size=64)
    spec = {**SPEC, "wrist_image": SPEC["image"]}
    key = "backbone" if kind == "flow" else "Backbone_0"
    plain = pol.init(jax.random.PRNGKey(0), SPEC)["params"][key]
    params = pol.init(jax.random.PRNGKey(0), spec)
    assert set(params["params"][key]) - set(plain) == {"wrist_encoder", "wrist_pos"}
    obs = _obs(2)
    obs["wrist_image"] = jnp.zeros_like(obs["image"])
    chunk, aux = pol.sample(params, obs, jax.random.PRNGKey(1), 1.0)
    np.testing.assert_allclose(pol.log_prob(params, obs, aux), aux.log_prob, rtol=1e-5, atol=1e-5)
    lit = {**obs, "wrist_image": obs["wrist_image"].at[:, 4:8, 4:8].set(255)}
    assert not np.allclose(np.asarray(pol.greedy(params, obs)), np.asarray(pol.greedy(params, lit)))


@pytest.mark.parametrize("kind", ["discrete", "flow"])
def test_object_aux_head_learns_the_positions(kind):
    """policy.object_aux > 0 adds a head on the backbone's features whose error enters sft_loss; fitting
    sft_loss drives that error down; with 0 there is no head and the targets are ignored."""
    from t2vla_jax.config import PolicyConfig
    from t2vla_jax.policies import make_policy

    pol = make_policy(PolicyConfig(kind=kind, size="tiny", horizon=2, object_aux=1.0), vocab_size=64)
    off = make_policy(PolicyConfig(kind=kind, size="tiny", horizon=2), vocab_size=64)
    params = pol.init(jax.random.PRNGKey(0), SPEC)
    assert ("objects" if kind == "flow" else "object_head") in params["params"]
    assert not {"objects", "object_head"} & set(off.init(jax.random.PRNGKey(0), SPEC)["params"])
    rng = np.random.default_rng(0)
    batch = {"obs": _obs(8), "actions": jnp.zeros((8, 2, 7)), "rng": jax.random.PRNGKey(3),
             "objects": jnp.asarray(rng.normal(size=(8, 6)), jnp.float32)}

    def aux_error(p):
        out = pol._net.apply(p, batch["obs"]) if kind == "discrete" else \
            pol._net.apply(p, batch["obs"], jnp.zeros((8, 2, 7)), jnp.ones((8,)))
        return float(jnp.mean(jnp.square(out[1] - batch["objects"])))

    moved = {**batch, "objects": batch["objects"] + 1.0}
    assert float(pol.sft_loss(params, moved)) > float(pol.sft_loss(params, batch))
    p_off = off.init(jax.random.PRNGKey(0), SPEC)
    assert float(off.sft_loss(p_off, moved)) == pytest.approx(float(off.sft_loss(p_off, batch)))
    opt = optax.adam(3e-3)
    state = opt.init(params)

    @jax.jit
    def step(p, s):
        g = jax.grad(pol.sft_loss)(p, batch)
        u, s = opt.update(g, s)
        return optax.apply_updates(p, u), s

    first = aux_error(params)
    for _ in range(150):
        params, state = step(params, state)
    assert aux_error(params) < 0.1 * first


def test_bad_config():
    with pytest.raises(ValueError, match=r"policy.size must be one of \['tiny', 'small', 'base'\]"):
        DiscretePolicy(size="huge")
    with pytest.raises(ValueError, match=r"policy.decode must be one of \['argmax', 'smoothed', 'mean'\]"):
        DiscretePolicy(decode="mode")
    with pytest.raises(ValueError, match="policy.decode_sigma must be > 0"):
        DiscretePolicy(decode="smoothed", decode_sigma=0.0)
    with pytest.raises(ValueError, match=r"policy.keypoints must be in 0..64"):
        DiscretePolicy(keypoints=-1)
    with pytest.raises(ValueError, match=r"policy.object_aux must be >= 0"):
        DiscretePolicy(object_aux=-0.5)


def _ragged_logits(n_bins=32):
    """One token whose distribution has an isolated spike at bin 3 (p = 0.2) and a broad hump of
    0.8 spread evenly over bins 20-27 (0.1 each): the most likely bin is the spike, the most likely
    region is the hump."""
    p = np.full(n_bins, 1e-9)
    p[3] = 0.2
    p[20:28] = 0.1
    return jnp.asarray(np.log(p / p.sum()), jnp.float32).reshape(1, 1, n_bins)


def test_greedy_decoding_rules_on_a_hand_case():
    def decode(rule, **kw):
        pol = DiscretePolicy(horizon=1, action_dim=1, n_bins=32, decode=rule, **kw)
        return float(pol.decode_logits(_ragged_logits())[0, 0, 0])

    centre = lambda b: -1 + (2 * b + 1) / 32  # noqa: E731
    assert decode("argmax") == pytest.approx(centre(3))
    # Smoothing over ~2 bins finds the hump's middle (bins 23/24), not the spike.
    assert decode("smoothed", decode_sigma=2.0) in (pytest.approx(centre(23)), pytest.approx(centre(24)))
    # Too little smoothing (0.3 bins) leaves the argmax where it was.
    assert decode("smoothed", decode_sigma=0.3) == pytest.approx(centre(3))
    p = np.exp(np.asarray(_ragged_logits()).ravel())
    assert decode("mean") == pytest.approx(float(np.sum(p * centre(np.arange(32)))), abs=1e-5)


def test_greedy_rules_share_the_network(discrete):
    pol, params = discrete
    obs = _obs(2)
    want = tokens_to_actions(jnp.argmax(pol.logits(params, obs), -1), 32).reshape(2, 2, 7)
    np.testing.assert_array_equal(pol.greedy(params, obs), want)
    smoothed = DiscretePolicy(horizon=2, action_dim=7, n_bins=32, size="tiny", vocab_size=64, decode="smoothed")
    assert smoothed.greedy(params, obs).shape == (2, 2, 7)  # the same parameters load under every rule


# ---------------------------------------------------------------------------------------------- flow
from t2vla_jax.policies.flow import FlowPolicy  # noqa: E402


@pytest.fixture(scope="module")
def flow():
    pol = FlowPolicy(horizon=2, action_dim=7, denoise_steps=4, noise_level=0.5, size="tiny", vocab_size=64)
    return pol, pol.init(jax.random.PRNGKey(0), SPEC)


def test_flow_shapes_and_recorded_log_prob(flow):
    pol, params = flow
    obs = _obs(3)
    chunk, aux = jax.jit(pol.sample)(params, obs, jax.random.PRNGKey(1), 1.0)
    assert chunk.shape == (3, 2, 7) and chunk.dtype == jnp.float32
    assert aux.x_k.shape == aux.x_next.shape == (3, 2, 7)
    assert np.all((np.asarray(aux.step) >= 1) & (np.asarray(aux.step) <= 3))
    lp = jax.jit(pol.log_prob)(params, obs, aux)
    assert lp.shape == (3, 1) and np.isfinite(np.asarray(lp)).all()
    np.testing.assert_allclose(lp, aux.log_prob, rtol=1e-5)
    assert pol.entropy(params, obs, aux).shape == (3, 1)
    g1, g2 = pol.greedy(params, obs), pol.greedy(params, obs)
    np.testing.assert_array_equal(g1, g2)  # evaluation is the noiseless ODE


def test_flow_loglik_is_the_numpy_gaussian_of_the_sde_step(flow):
    pol, params = flow
    obs = _obs(2)
    _, aux = pol.sample(params, obs, jax.random.PRNGKey(4))
    feat = pol._net.apply(params, obs, method=type(pol._net).encode)
    mean, std = pol._sde_step(params, feat, aux.x_k, aux.step)
    t = 1 - np.asarray(aux.step) / 4
    np.testing.assert_allclose(np.asarray(std)[:, 0, 0], 0.5 * np.sqrt(t / (1 - t)) * np.sqrt(1 / 4), rtol=1e-5)
    x, m, s = (np.asarray(a, np.float64) for a in (aux.x_next, mean, std))
    ref = np.sum(-0.5 * ((x - m) / s) ** 2 - np.log(s) - 0.5 * np.log(2 * np.pi), axis=(1, 2))
    np.testing.assert_allclose(np.asarray(aux.log_prob)[:, 0], ref, rtol=1e-4)


def test_flow_kl_zero_to_itself_positive_otherwise(flow):
    pol, params = flow
    obs = _obs(2)
    _, aux = pol.sample(params, obs, jax.random.PRNGKey(5))
    np.testing.assert_allclose(pol.kl(params, params, obs, aux), 0.0, atol=1e-6)
    assert np.all(np.asarray(pol.kl(params, pol.init(jax.random.PRNGKey(9), SPEC), obs, aux)) > 0)


def _flow_overfit_errors(pol, params, obs, lr):
    """Greedy-chunk error against one demonstrated chunk before and after 600 Adam steps of ``sft_loss``."""
    target = jnp.asarray(np.random.default_rng(1).uniform(-0.8, 0.8, (1, 2, 7)), jnp.float32)
    opt = optax.adam(lr)
    state = opt.init(params)

    @jax.jit
    def step(p, s, key):
        loss, g = jax.value_and_grad(pol.sft_loss)(p, {"obs": obs, "actions": target, "rng": key})
        u, s = opt.update(g, s, p)
        return optax.apply_updates(p, u), s, loss

    err0 = float(jnp.mean(jnp.abs(pol.greedy(params, obs) - target)))
    for i in range(600):
        params, state, _ = step(params, state, jax.random.PRNGKey(i))
    return err0, float(jnp.mean(jnp.abs(pol.greedy(params, obs) - target)))


def test_flow_sft_overfits_one_demonstration(flow):
    pol, params = flow
    obs = _obs(1)
    err0, err = _flow_overfit_errors(pol, params, obs, 1e-2)
    assert err < 0.25 * err0 and err < 0.1, (err0, err)


def test_flow_greedy_chain_converges_as_its_steps_grow(flow):
    """``sampling_gap.py --denoise-steps`` re-integrates a base's velocity field with another K, which is
    only the same policy if the Euler chain converges: with the same parameters, K = 128 lies much closer
    to K = 512 than K = 4 does (the error of Euler's method falls with its step; the time embedding's
    frequencies reach 100, so the chain is in that regime only once steps are well under 1/100)."""
    import dataclasses

    pol, params = flow
    obs = _obs(3)
    g = {k: np.asarray(dataclasses.replace(pol, denoise_steps=k).greedy(params, obs)) for k in (4, 128, 512)}
    far, near = np.abs(g[4] - g[512]).max(), np.abs(g[128] - g[512]).max()
    assert far > 1e-4 and near < 0.25 * far, (far, near)


def test_flow_bad_config():
    with pytest.raises(ValueError, match="denoise_steps must be >= 2"):
        FlowPolicy(denoise_steps=1)


@pytest.mark.parametrize("kind", ["discrete", "flow"])
def test_executing_fewer_actions_scores_only_the_executed_ones(kind):
    """``execute=2`` of a 4-action chunk: same parameters and samples, but log_prob, entropy and KL cover
    only the first 2 actions (the discrete tokens 0..13; the flow Gaussian terms of h < 2), and log_prob
    still equals the value recorded at sampling."""
    import dataclasses

    cls = DiscretePolicy if kind == "discrete" else FlowPolicy
    kw = dict(n_bins=32) if kind == "discrete" else dict(denoise_steps=4)
    full = cls(horizon=4, action_dim=7, size="tiny", vocab_size=64, **kw)
    part = dataclasses.replace(full, execute=2)
    assert (full.executed, part.executed) == (4, 2)
    params = full.init(jax.random.PRNGKey(0), SPEC)
    other = full.init(jax.random.PRNGKey(1), SPEC)
    obs = _obs(3)
    chunk_f, aux_f = full.sample(params, obs, jax.random.PRNGKey(2), 1.6)
    chunk_p, aux_p = part.sample(params, obs, jax.random.PRNGKey(2), 1.6)
    np.testing.assert_array_equal(chunk_f, chunk_p)  # the same chunk is sampled; only its scoring differs
    np.testing.assert_allclose(part.log_prob(params, obs, aux_p), aux_p.log_prob, rtol=1e-5, atol=1e-6)
    if kind == "discrete":
        for fn in ("log_prob", "entropy"):
            f, p = getattr(full, fn)(params, obs, aux_f), getattr(part, fn)(params, obs, aux_f)
            assert f.shape == (3, 28) and p.shape == (3, 14)
            np.testing.assert_allclose(p, f[:, :14], rtol=1e-6)
        np.testing.assert_allclose(part.kl(params, other, obs, aux_f), full.kl(params, other, obs, aux_f)[:, :14],
                                   rtol=1e-5)
    else:
        feat = full._net.apply(params, obs, method=type(full._net).encode)
        mean, std = full._sde_step(params, feat, aux_f.x_k, aux_f.step)
        x, m, s = (np.asarray(a, np.float64)[:, :2] for a in (aux_f.x_next, mean, std))
        ref = np.sum(-0.5 * ((x - m) / s) ** 2 - np.log(s) - 0.5 * np.log(2 * np.pi), axis=(1, 2))
        np.testing.assert_allclose(np.asarray(part.log_prob(params, obs, aux_f))[:, 0], ref, rtol=1e-4)
        ent = np.sum(0.5 * np.log(2 * np.pi * np.e * s**2), axis=(1, 2))
        np.testing.assert_allclose(np.asarray(part.entropy(params, obs, aux_f))[:, 0], ent, rtol=1e-5)
        kl_p, kl_f = (np.asarray(pol.kl(params, other, obs, aux_f))[:, 0] for pol in (part, full))
        assert np.all(kl_p > 0) and np.all(kl_p < kl_f)
    with pytest.raises(ValueError, match=r"execute must be an integer in 1\.\.4"):
        dataclasses.replace(full, execute=5)


def test_flow_transformer_expert_couples_the_chunk_and_overfits_one_demonstration():
    """``expert="transformer"``: action 0's velocity depends on action 1's noisy value (the per-step MLP's
    cannot), the protocol holds (recorded log-prob), and SFT still overfits one demonstration."""
    pol = FlowPolicy(horizon=2, action_dim=7, denoise_steps=4, size="tiny", vocab_size=64, expert="transformer")
    params = pol.init(jax.random.PRNGKey(0), SPEC)
    obs = _obs(1)
    feat = pol._net.apply(params, obs, method=type(pol._net).encode)
    x = jnp.zeros((1, 2, 7))
    v = lambda p, pol_, f, x_: pol_._net.apply(p, f, x_, jnp.full((1,), 0.5), method=type(pol_._net).velocity)  # noqa: E731
    moved = v(params, pol, feat, x.at[:, 1].set(1.0))[:, 0] - v(params, pol, feat, x)[:, 0]
    assert float(jnp.abs(moved).max()) > 1e-4
    mlp = FlowPolicy(horizon=2, action_dim=7, denoise_steps=4, size="tiny", vocab_size=64)
    mp = mlp.init(jax.random.PRNGKey(0), SPEC)
    mf = mlp._net.apply(mp, obs, method=type(mlp._net).encode)
    np.testing.assert_allclose(v(mp, mlp, mf, x.at[:, 1].set(1.0))[:, 0], v(mp, mlp, mf, x)[:, 0], atol=1e-6)
    _, aux = pol.sample(params, _obs(3), jax.random.PRNGKey(1))
    np.testing.assert_allclose(pol.log_prob(params, _obs(3), aux), aux.log_prob, rtol=1e-5)
    err0, err = _flow_overfit_errors(pol, params, obs, 3e-3)
    assert err < 0.25 * err0 and err < 0.1, (err0, err)

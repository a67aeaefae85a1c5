"""The trainer's update must optimise: a bandit through the production update path.

The policy's chunks are scored by a reward that is a function of the sampled actions alone (the mean of
one dimension the environment acts on), rewards become GRPO group advantages, and ``Trainer.update_phase``
(the surrogate, the masks, the loss aggregation, the optimiser) updates the policy on the recorded samples,
as an epoch does after its rollout. Repeated, this must raise the policy's expected reward, and lower it
with the advantages' sign flipped; a broken sign, ratio, mask or optimiser fails one of the two.
No MJX rollout is needed, so both policies and both sets of credit-assignment levers run in seconds.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import t2vla_jax  # noqa: F401
from envs.env import make_suite, observation_spec
from t2vla_jax import ttrl
from t2vla_jax.actions import ActionStats
from t2vla_jax.config import load_config
from t2vla_jax.grpo import group_advantages
from t2vla_jax.policies import make_policy

N, C, GROUPS = 8, 2, 2  # rollouts, chunks per rollout, GRPO groups
DIM = 0  # the rewarded action dimension (x: the controller acts on it)
LEVERS = {  # the paper's scoring (every token, token-mean loss) and the trainer's defaults
    "paper": ["ttrl.token_mask=all", "ttrl.gripper_sign=false", "ttrl.loss_agg=token_mean"],
    "acted": ["ttrl.token_mask=acted", "ttrl.gripper_sign=true", "ttrl.loss_agg=seq_mean_token_mean"],
}


@pytest.fixture(scope="module")
def env():
    return make_suite("goal", tasks=["press_button", "open_drawer"])[0]


def _stats():
    """Roll and pitch constant, the gripper binary: as ActionStats.from_actions makes them for our data."""
    varies = jnp.array([True, True, True, False, False, True, False])
    return ActionStats(low=-jnp.ones(7), high=jnp.ones(7), varies=varies)


def _obs(seed):
    rng = np.random.default_rng(seed)
    return {"image": jnp.asarray(rng.integers(0, 255, (N, C, 32, 32, 3)), jnp.uint8),
            "proprio": jnp.asarray(rng.normal(size=(N, C, 6)), jnp.float32),
            "instruction": jnp.ones((N, C, 20), jnp.int32)}


def _trainer(env, overrides):
    """A trainer on ``env`` with the tests' small shapes plus ``overrides``, and its freshly initialised params."""
    cfg = load_config(None, ["env.tasks=[press_button, open_drawer]", "env.max_steps=16", *overrides])
    policy = make_policy(cfg.policy)
    return ttrl.Trainer(cfg, env, policy, _stats()), policy.init(jax.random.PRNGKey(0), observation_spec(32))


def _recorded(tr, params, obs):
    """Samples of ``params`` on ``obs`` recorded as an epoch records them: (flat obs, flat aux, rec)."""
    flat = jax.tree_util.tree_map(lambda x: x.reshape((N * C,) + x.shape[2:]), obs)
    _, aux = jax.jit(tr.policy.sample)(params, flat, jax.random.PRNGKey(0), 1.0)
    rec = {"obs": obs, "aux": jax.tree_util.tree_map(lambda x: x.reshape((N, C) + x.shape[1:]), aux),
           "log_prob": aux.log_prob.reshape(N, C, -1)}
    return flat, aux, rec


def _bandit(env, kind, levers, sign, iters):
    """Expected reward of the policy before and after ``iters`` updates with advantages times ``sign``."""
    extra = ["policy.kind=" + kind, "ttrl.lr=3e-3", "ttrl.entropy_coef=0", "ttrl.schedule=constant",
             "ttrl.update_epochs=2", "ttrl.minibatches=2", "ttrl.groups=2", "ttrl.group_size=4",
             "ttrl.temperature=1.0", *LEVERS[levers]]
    tr, params = _trainer(env, extra)
    state = tr.init_state(params, 0)
    obs = _obs(0)
    flat = jax.tree_util.tree_map(lambda x: x.reshape((N * C,) + x.shape[2:]), obs)
    group_ids = jnp.repeat(jnp.arange(GROUPS), N // GROUPS)
    mask = jnp.ones((N, C), bool)

    @jax.jit
    def sample(params, key):
        chunk, aux = tr.policy.sample(params, flat, key, 1.0)
        reward = chunk[..., DIM].reshape(N, -1).mean(1)  # the rollout's mean x action
        return reward, jax.tree_util.tree_map(lambda x: x.reshape((N, C) + x.shape[1:]), aux)

    def expected(params):  # many fresh samples, the same keys for every policy
        return float(np.mean([np.asarray(sample(params, jax.random.PRNGKey(1000 + i))[0]).mean() for i in range(16)]))

    update = jax.jit(tr.update_phase)
    before = expected(state.params)
    for i in range(iters):
        reward, aux = sample(state.params, jax.random.PRNGKey(i))
        adv = sign * group_advantages(reward, group_ids, GROUPS)
        rec = {"obs": obs, "aux": aux, "log_prob": aux.log_prob}
        params, opt_state, diag = update(state, rec, mask, adv)
        assert all(bool(jnp.all(jnp.isfinite(x))) for x in jax.tree_util.tree_leaves(params))
        state = state.replace(params=params, opt_state=opt_state)
    return before, expected(state.params), diag


@pytest.mark.parametrize("kind,levers", [("discrete", "paper"), ("discrete", "acted"), ("flow", "paper"),
                                         ("flow", "acted")])
def test_update_raises_a_bandit_reward_and_lowers_it_with_the_sign_flipped(env, kind, levers):
    up0, up1, diag = _bandit(env, kind, levers, +1.0, 30)
    down0, down1, _ = _bandit(env, kind, levers, -1.0, 30)
    assert up0 == down0  # the same initial policy and evaluation keys
    # the rewarded dimension lives in [-1, 1]; 30 updates at this lr move its mean by well over 0.1 (fewer can
    # lose to the noise: the flow chain's initial noise, not the scored step, dominates a chunk's spread)
    assert up1 - up0 > 0.1, (up0, up1)
    assert down1 - down0 < -0.1, (down0, down1)
    assert float(diag["approx_kl"]) > 0.0  # later minibatch steps saw a moved policy


def test_acted_mask_leaves_ignored_dimensions_out_of_the_gradient(env):
    """With ``token_mask: acted`` the scored tokens are those of x, y, z, yaw and the gripper only: the
    log-probabilities the update sees have 5 of each action's 7 tokens, and the gripper's is the log of
    its sign's total probability."""
    cfg = load_config(None, ["env.tasks=[press_button, open_drawer]", "env.max_steps=16", "ttrl.token_mask=acted",
                             "ttrl.gripper_sign=true"])
    policy = make_policy(cfg.policy)
    tr = ttrl.Trainer(cfg, env, policy, _stats())
    assert tr.policy.acted_dims == (0, 1, 2, 5, 6) and tr.policy.gripper_sign
    params = policy.init(jax.random.PRNGKey(0), observation_spec(32))
    flat = jax.tree_util.tree_map(lambda x: x.reshape((N * C,) + x.shape[2:]), _obs(1))
    _, aux = tr.policy.sample(params, flat, jax.random.PRNGKey(0), 1.0)
    assert aux.log_prob.shape == (N * C, 8 * 5)
    full = jax.nn.log_softmax(policy.logits(params, flat), -1)  # (B, 56, bins)
    grip = full[:, 6::7]  # the gripper token of each action
    closed = aux.tokens[:, 6::7] >= policy.n_bins // 2
    want = jnp.where(closed, jax.nn.logsumexp(grip[..., policy.n_bins // 2:], -1),
                     jax.nn.logsumexp(grip[..., : policy.n_bins // 2], -1))
    np.testing.assert_allclose(np.asarray(aux.log_prob[:, 4::5]), np.asarray(want), rtol=1e-5, atol=1e-5)
    x_tok = jnp.take_along_axis(full[:, 0::7], aux.tokens[:, 0::7, None], -1)[..., 0]
    np.testing.assert_allclose(np.asarray(aux.log_prob[:, 0::5]), np.asarray(x_tok), rtol=1e-5, atol=1e-5)
    # the roll token's logits do not reach the scored log-probabilities
    g = jax.jacrev(lambda lg: tr.policy._token_logp(jax.nn.log_softmax(lg, -1), aux.tokens).sum())(
        policy.logits(params, flat))
    assert float(jnp.abs(g[:, 3::7]).max()) == 0.0 and float(jnp.abs(g[:, 0::7]).max()) > 0.0


@pytest.mark.parametrize("kind", ["discrete", "flow"])
def test_kl_loss_pulls_the_policy_back_to_the_sft_policy(env, kind):
    """``ttrl.kl_loss_coef``: with every advantage 0 the update's only gradient is the KL to the SFT
    policy, so updates from parameters moved away from it must lower that KL (a flipped sign raises it);
    without the term the same updates leave the parameters as they are."""
    def run(kl_loss_coef):
        tr, ref = _trainer(env, ["policy.kind=" + kind, "ttrl.lr=3e-3", "ttrl.entropy_coef=0", "ttrl.minibatches=2",
                                 "ttrl.groups=2", "ttrl.group_size=4", f"ttrl.kl_loss_coef={kl_loss_coef}"])
        leaves, tree = jax.tree_util.tree_flatten(ref)
        keys = jax.random.split(jax.random.PRNGKey(5), len(leaves))
        moved = tree.unflatten([x + 0.05 * jax.random.normal(k, x.shape) for x, k in zip(leaves, keys)])
        state = tr.init_state(ref, 0).replace(params=moved)  # ref_params stay the SFT policy's
        flat, aux, rec = _recorded(tr, moved, _obs(2))
        kl = jax.jit(lambda p: jnp.mean(tr.policy.kl(p, ref, flat, aux)))
        update = jax.jit(tr.update_phase)
        before = float(kl(state.params))
        for _ in range(5):
            params, opt_state, diag = update(state, rec, jnp.ones((N, C), bool), jnp.zeros(N))
            state = state.replace(params=params, opt_state=opt_state)
        return before, float(kl(state.params)), state.params, moved, diag

    b, a, _, _, diag = run(1.0)
    assert b > 0 and a < 0.8 * b, (b, a)
    assert float(diag["kl_loss"]) > 0
    _, _, params, moved, diag0 = run(0.0)
    assert "kl_loss" not in diag0
    assert all(np.array_equal(np.asarray(x), np.asarray(y))
               for x, y in zip(jax.tree_util.tree_leaves(params), jax.tree_util.tree_leaves(moved)))


def test_warmup_shrinks_the_first_updates_on_pure_noise():
    """``ttrl.warmup_epochs`` in the trainer's optimizer: Adam's first steps move every parameter by about a
    full lr whatever the gradient's signal, so on gradients that are pure noise the first epochs go far; with
    the learning rate warmed up from 0 they move much less, and once warm the steps are the same size (a
    warmup that is not applied, or one counted in the wrong unit, fails)."""
    import optax

    def distances(warmup_epochs, steps):
        cfg = load_config(None, ["ttrl.lr=1e-3", "ttrl.minibatches=2", "ttrl.update_epochs=1", "ttrl.epochs=10",
                                 f"ttrl.warmup_epochs={warmup_epochs}"])
        opt = ttrl.make_optimizer(cfg.ttrl, 20)
        params = jnp.zeros(1000)
        state, out = opt.init(params), []
        for i in range(steps):
            noise = jax.random.normal(jax.random.PRNGKey(i), (1000,))  # a gradient independent of everything
            upd, state = opt.update(noise, state, params)
            new = optax.apply_updates(params, upd)
            out.append(float(jnp.linalg.norm(new - params)))
            params = new
        return np.asarray(out)

    none, warm = distances(0, 12), distances(4, 12)  # 4 epochs x 2 minibatches = 8 warmup steps
    assert none[0] > 2 * none[-1]  # the first, sign-like step is the largest on noise
    assert warm[0] == 0.0 and sum(warm[:4]) < 0.25 * sum(none[:4])
    np.testing.assert_allclose(warm[9:], none[9:], rtol=0.05)  # warm: the same optimizer


def test_warmup_epochs_is_checked_against_the_run_length():
    from t2vla_jax.config import ConfigError

    with pytest.raises(ConfigError, match=r"ttrl.warmup_epochs must be an integer in \[0, 5\], got 6"):
        load_config(None, ["ttrl.epochs=5", "ttrl.warmup_epochs=6"])


def test_early_stop_kl_skips_the_steps_after_the_policy_has_moved(env):
    """``ttrl.early_stop_kl``: once a minibatch's approximate KL to the rollout policy passes 1.5 x the target,
    the epoch's remaining steps leave the parameters as they are. At lr 3e-3 the first step moves the policy far
    past a target of 1e-4, so of the 4 steps (2 passes x 2 minibatches) one is taken and the policy moves less
    than without the stop; a target no step reaches gives the same parameters as no stop (a stop that is never
    triggered, or one that flags steps but still applies them, fails)."""
    import optax

    def distance(a, b):
        return float(optax.global_norm(jax.tree_util.tree_map(lambda x, y: x - y, a, b)))

    def run(early_stop_kl):
        tr, params = _trainer(env, ["ttrl.lr=3e-3", "ttrl.update_epochs=2", "ttrl.minibatches=2", "ttrl.groups=2",
                                    "ttrl.group_size=4", f"ttrl.early_stop_kl={early_stop_kl}"])
        _, _, rec = _recorded(tr, params, _obs(3))
        adv = jnp.array([1.0, -1.0, 0.5, -0.5, 1.0, -1.0, 0.5, -0.5])
        new, _, diag = jax.jit(tr.update_phase)(tr.init_state(params, 0), rec, jnp.ones((N, C), bool), adv)
        return new, distance(new, params), diag

    off, moved_off, diag_off = run(0.0)
    assert "update_steps_taken" not in diag_off
    _, moved_stop, diag_stop = run(1e-4)
    assert float(diag_stop["update_steps_taken"]) == 0.25
    assert 0 < moved_stop < 0.8 * moved_off, (moved_stop, moved_off)
    never, _, diag_never = run(1e3)
    assert float(diag_never["update_steps_taken"]) == 1.0
    # two programs round differently, and Adam turns a rounding-level gradient into a step of up to the lr, so
    # the parameters agree in distance travelled rather than bit for bit
    assert distance(never, off) < 0.05 * moved_off


def test_early_stop_kl_is_checked():
    from t2vla_jax.config import ConfigError

    with pytest.raises(ConfigError, match=r"ttrl.early_stop_kl"):
        load_config(None, ["ttrl.early_stop_kl=-0.1"])

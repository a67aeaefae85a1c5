"""What a run tells its user on the console, and how it reacts to a non-finite gradient (t2vla_jax/ttrl_loop.py),
checked without MJX."""

import types

import t2vla_jax  # noqa: F401
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from t2vla_jax import bases, checkpoint, evaluate, reports, rundir, ttrl, ttrl_loop
from t2vla_jax.config import load_config
from t2vla_jax.scoring import Scores


def _entry(epoch, episodes):
    return {"epoch": epoch, "success": episodes.count("1") / len(episodes), "ci95": [0.0, 1.0],
            "episodes": episodes}


def test_identical_episodes_compares_every_episode():
    assert reports.episode_outcomes([True, False, False, True]) == "1001"
    assert reports.identical_episodes(_entry(0, "1001"), _entry(5, "1001"))
    # the same rate with two episodes swapped is not identical
    assert not reports.identical_episodes(_entry(0, "1001"), _entry(5, "0101"))
    assert not reports.identical_episodes(_entry(0, "1001"), _entry(5, "1011"))
    # one evaluation only (before = after), or entries that do not record their episodes
    assert not reports.identical_episodes(_entry(0, "1001"), _entry(0, "1001"))
    old = {"epoch": 0, "success": 0.5, "ci95": [0.0, 1.0]}
    assert not reports.identical_episodes(old, dict(old, epoch=5))


def test_before_after_table_notes_identical_episodes():
    cfg = load_config(None, [])
    same = reports.before_after(cfg, [_entry(0, "1001"), _entry(3, "1001")], float("nan"))
    assert "identical episode by episode (4 greedy episodes" in same
    moved = reports.before_after(cfg, [_entry(0, "1001"), _entry(3, "0101")], float("nan"))
    assert "identical" not in moved and "| after | 3 | 50.0% |" in moved


def test_the_sampled_line_names_how_each_policy_explores():
    """The discrete policy samples at its temperature; the flow policy ignores it and explores by its
    Flow-SDE noise, so its line names the noise level, not a temperature it never used."""
    o = {"rate": 0.5, "successes": 1, "episodes": 2, "ci95": [0.1, 0.9]}
    discrete = {"overall": o, "states": "selection", "eval_s": 3.0, "sampled": {"overall": o, "temperature": 1.0}}
    flow = dict(discrete, sampled={"overall": o, "temperature": 1.0, "noise_level": 0.5})
    assert "sampled at T = 1 50.0%" in reports.eval_line("epoch 2", discrete)
    line = reports.eval_line("epoch 2", flow)
    assert "sampled at noise level 0.5 50.0%" in line and "T =" not in line


# -------------------------------------------------------------------------------------------------
# A real run loop (ttrl_loop.run_ttrl) and a real jitted epoch (ttrl.Trainer._epoch: update, optimiser, the
# finite flag) around stub rollout and scoring phases and a stub policy: no MJX, compiles in seconds.
BAD_EPOCH = 1  # from this epoch on the update's gradient is non-finite; rewards stay finite throughout


class _SqrtPolicy:
    """log p = -sqrt(x * w): finite everywhere, but where the observation x is 0 the gradient in w is
    0 * inf = NaN (the case of a loss with a finite value and a non-finite gradient)."""

    def log_prob(self, params, obs, aux):
        return -jnp.sqrt(obs["x"][:, None] * params["w"][None, :])

    def entropy(self, params, obs, aux):
        return jnp.zeros((obs["x"].shape[0], params["w"].shape[0])) + 0.0 * jnp.sum(params["w"])


class _StubTrainer(ttrl.Trainer):
    seen = []  # (input state, output state, metrics) of every epoch run

    def __init__(self, cfg, env, policy, stats, mesh=None):
        self.cfg, self.env, self.policy, self.stats, self.mesh, self.t = cfg, env, _SqrtPolicy(), stats, None, cfg.ttrl
        self.chunk, self.n_chunks, self.t_max = 8, 2, 16
        self.n_rollouts = cfg.ttrl.groups * cfg.ttrl.group_size
        self.optimizer = ttrl.make_optimizer(cfg.ttrl, cfg.ttrl.epochs * cfg.ttrl.update_epochs * cfg.ttrl.minibatches)
        jitted = jax.jit(self._epoch)

        def epoch(state):
            out = jitted(state)
            _StubTrainer.seen.append((state, out[0], jax.device_get(out[1])))
            return out

        self.epoch = epoch

    def rollout_phase(self, state, stats=None):
        n, c = self.n_rollouts, self.n_chunks
        # rollouts told apart by x (else the advantages cancel); x = 0 for all from BAD_EPOCH on
        obs = {"x": jnp.where(state.epoch >= BAD_EPOCH, 0.0, 1.0) * jnp.broadcast_to(1.0 + jnp.arange(n)[:, None], (n, c))}
        logp = self.policy.log_prob(state.params, {"x": obs["x"].reshape(-1)}, None).reshape(n, c, -1)
        groups = jnp.repeat(jnp.arange(self.t.groups), self.t.group_size)
        return {"obs": obs, "aux": {"t": jnp.ones((n, c))}, "log_prob": logp, "kl": jnp.zeros((n, c)),
                "valid": jnp.ones(n, bool), "task_ids": groups % self.env.n_tasks, "group_ids": groups,
                "init_ids": groups, "n_valid": jnp.full(n, c), "limit": jnp.full(n, c),
                "action": jax.random.normal(jax.random.PRNGKey(0), (n, self.t_max, 7))}

    def scoring_phase(self, state, rec):
        n, c, k, n_tasks = self.n_rollouts, self.n_chunks, self.t.pool_size, self.env.n_tasks
        reward = jnp.tile(jnp.array([1.0, 0.0]), n // 2)
        s = Scores(expert_index=jnp.arange(n_tasks), expert_present=jnp.ones(n_tasks, bool),
                   fusion_w=jnp.full(n_tasks, 0.5), sim_local=reward, sim_pool=jnp.zeros((n, k)), reward_sim=reward,
                   kl_penalty=jnp.zeros(n), reward=reward, advantage=2 * reward - 1)
        success = reward > 0
        return state.pool, s, {"lengths": jnp.full(n, c * self.chunk), "chunk_mask": jnp.ones((n, c), bool),
                               "env_success": success, "conf": 0.5 + 0.1 * reward, "outcome": success,
                               "terms": rec["log_prob"], "pool_valid": jnp.zeros((n, k), bool)}


@pytest.fixture
def stub_run(monkeypatch, tmp_path):
    env = types.SimpleNamespace(n_tasks=2, suite=types.SimpleNamespace(name="goal", task_names=("press_button", "open_drawer")))
    monkeypatch.setattr(ttrl_loop, "make_env", lambda cfg: env)
    monkeypatch.setattr(bases, "load", lambda cfg, policy: ({"w": jnp.full(3, 0.5)}, None, {}))
    monkeypatch.setattr(ttrl, "Trainer", _StubTrainer)
    outcomes = np.array([True, False, True, False])
    monkeypatch.setattr(evaluate, "make_evaluator", lambda *a, **k: (lambda params: (outcomes, np.zeros(4, int), None)))
    _StubTrainer.seen = []
    cfg = load_config(None, ["stage=ttrl", f"run_dir={tmp_path / 'run'}", "progress=false", "ttrl.epochs=3",
                             "ttrl.groups=2", "ttrl.group_size=2", "ttrl.minibatches=1", "ttrl.checkpoint_every=1",
                             "eval.every=0", "eval.inits=2", "eval.videos=0", "env.tasks=[press_button, open_drawer]"])
    return cfg


def _all_finite(tree):
    return all(bool(jnp.all(jnp.isfinite(x))) for x in jax.tree_util.tree_leaves(tree))


def test_non_finite_gradient_stops_the_run_and_keeps_no_non_finite_params(stub_run, capsys):
    cfg = stub_run
    with pytest.raises(ttrl_loop.RunStopped, match=f"non-finite .* at epoch {BAD_EPOCH}: .* last good checkpoint is epoch {BAD_EPOCH}"):
        ttrl_loop.run_ttrl(cfg)
    (s0, good, m0), (s1, bad, m1) = _StubTrainer.seen
    assert bool(m0["finite"]) and _all_finite(good.params) and not np.array_equal(good.params["w"], s0.params["w"])
    # the bad epoch: finite rewards and loss, a non-finite gradient, and the epoch flags it
    assert np.isfinite(m1["reward"]) and np.isfinite(m1["loss"]) and not np.isfinite(m1["grad_norm"])
    assert not bool(m1["finite"]) and not _all_finite(bad.params)  # what the run must not keep
    # what it keeps: the checkpoint of the last finite epoch, nothing of the bad one
    ck = checkpoint.TrainCheckpoints(rundir.checkpoints_dir(cfg))
    assert ck.steps() == [BAD_EPOCH]
    kept, _ = ck.restore(s0)
    ck.close()
    assert int(kept.epoch) == BAD_EPOCH and _all_finite((kept.params, kept.opt_state))  # (an empty pool slot is -inf)
    np.testing.assert_array_equal(np.asarray(kept.params["w"]), np.asarray(good.params["w"]))
    # and the console said what it was doing before each silent stretch
    out = capsys.readouterr().out
    assert "[eval] epoch_0000: evaluating 4 episodes (2 tasks x 2 evaluation states, greedy; its first call " \
           "compiles it" in out
    assert "[ttrl] compiling the epoch (first call" in out and "[ttrl] epoch 1/3: train success 0.50" in out

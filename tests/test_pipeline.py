"""Demonstrations, SFT, checkpoints, evaluation and the T²VLA epoch on tiny CPU shapes.

Everything runs on two goal-suite tasks with short horizons; compiled functions are shared through
module-scoped fixtures (an MJX function takes ~30-70 s to compile on a 2-core CPU).
"""

import os

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from brax.envs.base import Wrapper

import t2vla_jax  # noqa: F401
from envs.env import make_suite
from t2vla_jax import checkpoint, demos, evaluate, precompile, sft, ttrl
from t2vla_jax.actions import ActionStats
from t2vla_jax.config import load_config
from t2vla_jax.policies import make_policy

TASKS = ["press_button", "open_drawer"]
STEPS = 16  # two chunks of 8


def tiny_overrides(**extra):
    base = {"env.tasks": "[press_button, open_drawer]", "env.max_steps": STEPS, "ttrl.groups": 2,
            "ttrl.group_size": 2, "ttrl.minibatches": 1, "ttrl.lr": 5e-6, "ttrl.epochs": 3, "eval.inits": 2, "eval.videos": 0, "seed": 0}
    base.update(extra)
    return [f"{k}={v}" for k, v in base.items()]


@pytest.fixture(scope="module")
def env():
    return make_suite("goal", tasks=TASKS)[0]


@pytest.fixture(scope="module")
def data(env):
    return demos.generate(env, 2, seed=3, max_steps=48, batch=8)


def _obs_spec():
    return {"image": ((32, 32, 3), jnp.uint8), "proprio": ((6,), jnp.float32), "instruction": ((20,), jnp.int32)}


# ---------------------------------------------------------------------------------------------------
def test_demos_format_and_reproducibility(env, data, tmp_path):
    n = data["length"].shape[0]
    assert n == 4 and data["image"].shape == (4, 48, 32, 32, 3) and data["image"].dtype == np.uint8
    assert data["action"].shape == (4, 48, 7) and data["proprio"].shape == (4, 48, 6)
    assert data["instruction"].shape == (4, 20) and set(data["task_id"]) == {0, 1}
    assert np.all(data["length"] >= 1) and np.all(data["length"] <= 48)
    assert data["meta"]["action_stats"]["varies"][6] is False  # the gripper is binary
    # the stored observation is the one *before* each action: step 0 shows the gripper at home
    np.testing.assert_allclose(data["proprio"][:, 0, :3], np.broadcast_to(data["proprio"][0, 0, :3], (4, 3)),
                               atol=1e-4)
    path = str(tmp_path / "d.npz")
    demos.save(data, path)
    back = demos.load(path)
    for k in ("image", "action", "length", "task_id"):
        np.testing.assert_array_equal(back[k], data[k])
    assert back["meta"] == data["meta"] and os.path.exists(str(tmp_path / "d.json"))
    compiled = []  # the pipeline's hook: called once, after the compilation and before the first run
    again = demos.generate(env, 2, seed=3, max_steps=48, batch=8, on_compiled=lambda: compiled.append(1))
    np.testing.assert_array_equal(again["action"], data["action"])  # same seed -> same data (cached compile)
    assert compiled == [1]
    # the layout the pipeline compiles its later programs for before the demos exist is theirs
    assert demos.expected_stats().same_layout(demos.action_stats(data))
    one = demos.subset(data, 1)
    assert one["length"].shape == (2,) and one["meta"]["per_task"] == 1


def test_demos_record_the_plan_steps_objects(data):
    """``objects`` holds the plan step's A and B; these tasks (press, open) act on one object, so B is A."""
    assert data["objects"].shape == (4, 48, 2, 3) and data["objects"].dtype == np.float32
    np.testing.assert_array_equal(data["objects"][:, :, 0], data["objects"][:, :, 1])
    # the positions follow the state: the button goes down when pressed, the drawer comes out when pulled
    last = data["objects"][np.arange(4), data["length"] - 1, 0]
    first = data["objects"][:, 0, 0]
    press, drawer = data["task_id"] == 0, data["task_id"] == 1
    assert np.all(last[press, 2] < first[press, 2] - 0.005) and np.all(last[drawer, 1] < first[drawer, 1] - 0.05)
    old = {k: v for k, v in data.items() if k != "objects"}
    with pytest.raises(ValueError, match="policy.object_aux > 0 needs object positions"):
        demos.object_norm(old)
    mean, std = demos.object_norm(data)
    assert mean.shape == std.shape == (6,) and np.all(std >= 0.01)
    # the gripper frame is the object's offset from the end effector (proprio[:3]) at the same step
    rel = demos.object_targets(data["objects"], data["proprio"], "gripper")
    np.testing.assert_allclose(rel[..., 1, :] + data["proprio"][..., :3], data["objects"][..., 1, :], atol=1e-6)
    rel_mean, rel_std = demos.object_norm(data, "gripper")
    assert not np.allclose(rel_mean, mean) and np.all(rel_std >= 0.01)
    with pytest.raises(ValueError, match=r"policy.object_frame must be one of \['world', 'gripper'\]"):
        demos.object_targets(data["objects"], data["proprio"], "camera")


def test_wrist_camera_demos_and_sft_with_object_aux():
    """With env.wrist_camera the demos record the wrist view, SFT feeds it to the policy (its own
    encoder), and the auxiliary object loss trains from the recorded positions (here in the gripper
    frame, policy.object_frame)."""
    from envs.env import observation_spec

    wenv = make_suite("goal", tasks=["press_button"], wrist_camera=True)[0]
    wdata = demos.generate(wenv, 1, seed=0, max_steps=12, batch=2, keep_failed=True)  # too short to succeed
    assert wdata["wrist_image"].shape == wdata["image"].shape and wdata["meta"]["wrist_camera"] is True
    assert not np.array_equal(wdata["wrist_image"], wdata["image"])
    policy = make_policy(load_config(None, ["policy.object_aux=1.0"]).policy)
    params, losses = sft.train(policy, wdata, steps=4, batch_size=8, lr=1e-3, weight_decay=0.0, warmup=1,
                               log_every=4, seed=0, object_frame="gripper")
    assert np.all(np.isfinite(losses)) and "wrist_encoder" in params["params"]["Backbone_0"]
    like = policy.init(jax.random.PRNGKey(0), observation_spec(32, wrist_camera=True))
    assert jax.tree_util.tree_structure(like) == jax.tree_util.tree_structure(params)


def test_sample_batch_shapes(data):
    stats = demos.action_stats(data)
    dev = {k: jnp.asarray(data[k]) for k in ("image", "proprio", "instruction", "action", "length")}
    b = jax.jit(lambda k: demos.sample_batch(dev, stats, k, 16, 8))(jax.random.PRNGKey(0))
    assert b["actions"].shape == (16, 8, 7) and b["obs"]["image"].shape == (16, 32, 32, 3)
    assert float(jnp.max(jnp.abs(b["actions"]))) <= 1.0


@pytest.mark.parametrize("frame", ["world", "gripper"])
def test_sample_batch_object_target_undoes_to_the_world_position(data, frame):
    """The standardised target, unstandardised (and, in the gripper frame, added to the sampled step's
    proprio xyz), is the plan step's object position that the batch's observation was taken with."""
    stats = demos.action_stats(data)
    dev = {k: jnp.asarray(data[k]) for k in ("image", "proprio", "instruction", "action", "length", "objects")}
    norm = demos.object_norm(data, frame)
    b = demos.sample_batch(dev, stats, jax.random.PRNGKey(1), 32, 8, norm, frame)
    pos = np.asarray(b["objects"]).reshape(32, 2, 3) * norm[1].reshape(2, 3) + norm[0].reshape(2, 3)
    if frame == "gripper":
        pos = pos + np.asarray(b["obs"]["proprio"])[:, None, :3]
    # each row must be one recorded (episode, step) of the objects whose proprio is the batch's
    flat = data["objects"].reshape(-1, 2, 3)
    prop = data["proprio"].reshape(-1, data["proprio"].shape[-1])
    for p_obs, p_pos in zip(np.asarray(b["obs"]["proprio"]), pos):
        rows = np.flatnonzero(np.all(np.isclose(prop, p_obs, atol=1e-6), axis=1))
        assert rows.size and np.any(np.all(np.isclose(flat[rows], p_pos, atol=1e-4), axis=(1, 2)))


def test_sft_overfits_one_demonstration(data):
    one = demos.subset(data, 1)
    one = {k: (v[:1] if k != "meta" else v) for k, v in one.items()}  # a single episode
    cfg = load_config(None, [])
    policy = make_policy(cfg.policy)
    params, losses = sft.train(policy, one, steps=400, batch_size=32, lr=3e-3, weight_decay=0.0, warmup=10,
                               log_every=100, seed=0, augment_px=0)
    assert losses[-20:].mean() < 0.25 * losses[:5].mean()
    # greedy decoding reproduces the demonstrated chunks (bins) at the demonstration's own observations
    stats = demos.action_stats(one)
    ln = int(one["length"][0])
    t = np.arange(0, ln, 4)
    obs = {"image": jnp.asarray(one["image"][0, t]), "proprio": jnp.asarray(one["proprio"][0, t]),
           "instruction": jnp.asarray(np.repeat(one["instruction"][:1], len(t), 0))}
    idx = np.minimum(t[:, None] + np.arange(8)[None], ln - 1)
    target = np.asarray(stats.normalize(jnp.asarray(one["action"][0][idx])))
    pred = np.asarray(policy.greedy(params, obs))
    assert np.mean(np.abs(pred - target) <= 4 * 2.0 / 256) > 0.85  # within 4 of 256 bins


def test_flow_sft_loss_goes_down(data):
    cfg = load_config(None, ["policy.kind=flow"])
    policy = make_policy(cfg.policy)
    _, losses = sft.train(policy, data, steps=200, batch_size=32, lr=2e-3, weight_decay=0.0, warmup=10,
                          log_every=100, seed=0)
    assert losses[-20:].mean() < 0.5 * losses[:5].mean()


class _QuadraticPolicy:
    """A stand-in policy with a two-number quadratic loss, so the real ``sft.train`` loop (batches,
    augmentation, optimiser, weight average) runs in seconds instead of compiling a VLA twice."""

    horizon = 8

    def sft_loss(self, params, batch):
        target = jnp.mean(batch["actions"]) + jnp.array([1.0, -2.0])
        return jnp.sum((params["w"] - target) ** 2)


def test_sft_weight_average_is_the_moving_average_of_the_raw_weights(data):
    """``ema_decay`` > 0 returns (and hands ``on_params``) the moving average of the very weights the raw
    run visits, with the ramped decay of ``sft.ema_update``; training itself is unchanged."""
    policy = _QuadraticPolicy()
    p0 = {"w": jnp.zeros(2)}
    kw = dict(steps=6, batch_size=8, lr=0.3, weight_decay=0.0, warmup=1, log_every=1, seed=0, params=p0)
    raw, seen = [], []
    final_raw, losses_raw = sft.train(policy, data, on_params=lambda s, p: raw.append(p) and False, **kw)
    final_ema, losses_ema = sft.train(policy, data, ema_decay=0.5, on_params=lambda s, p: seen.append(p) and False, **kw)
    np.testing.assert_array_equal(losses_raw, losses_ema)
    assert len(raw) == len(seen) == 6
    ema = np.zeros(2)
    for step, p in enumerate(raw):
        d = min(0.5, (1 + step) / (10 + step))
        ema = d * ema + (1 - d) * np.asarray(p["w"])
        np.testing.assert_allclose(np.asarray(seen[step]["w"]), ema, rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(np.asarray(final_ema["w"]), ema, rtol=1e-5, atol=1e-6)
    assert not np.allclose(np.asarray(final_ema["w"]), np.asarray(final_raw["w"]))  # an average, not the last weights
    with pytest.raises(ValueError, match="ema_decay must be in"):
        sft.train(policy, data, ema_decay=1.0, **kw)


def test_sft_hands_over_weights_every_params_every_steps_and_blocks_do_not_change_them(data):
    """Progress lines every ``log_every`` steps, weights (evaluations) every ``params_every`` and after the
    last step; cutting the run into shorter jitted blocks leaves the weights bit for bit (calibrate logs
    progress every 500 steps and evaluates every few thousand)."""
    policy = _QuadraticPolicy()
    kw = dict(steps=10, batch_size=8, lr=0.3, weight_decay=0.0, warmup=1, seed=0, params={"w": jnp.zeros(2)})
    logged, handed = [], []
    final, losses = sft.train(policy, data, log_every=2, params_every=4, on_log=lambda s, l, r: logged.append(s),
                              on_params=lambda s, p: handed.append((s, np.asarray(p["w"]))) and False, **kw)
    assert logged == [2, 4, 6, 8, 10] and [s for s, _ in handed] == [4, 8, 10]
    whole, whole_losses = sft.train(policy, data, log_every=4, **kw)  # blocks of 4, 4, 2
    np.testing.assert_array_equal(losses, whole_losses)
    np.testing.assert_array_equal(np.asarray(final["w"]), np.asarray(whole["w"]))
    with pytest.raises(ValueError, match="params_every must be a positive multiple of log_every"):
        sft.train(policy, data, log_every=3, params_every=4, **kw)


def test_policy_checkpoint_round_trip(tmp_path):
    cfg = load_config(None, [])
    policy = make_policy(cfg.policy)
    params = policy.init(jax.random.PRNGKey(1), _obs_spec())
    checkpoint.save_policy(str(tmp_path / "p"), params, {"note": "x"})
    back = checkpoint.load_policy(str(tmp_path / "p"), policy.init(jax.random.PRNGKey(2), _obs_spec()))
    for a, b in zip(jax.tree_util.tree_leaves(params), jax.tree_util.tree_leaves(back)):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    assert checkpoint.load_policy_meta(str(tmp_path / "p")) == {"note": "x"}
    with pytest.raises(FileNotFoundError, match="run the 'sft' stage"):
        checkpoint.load_policy_meta(str(tmp_path / "missing"))


# ---------------------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def base(data):
    cfg = load_config(None, tiny_overrides())
    policy = make_policy(cfg.policy)
    params, _ = sft.train(policy, data, steps=50, batch_size=16, lr=1e-3, weight_decay=0.0, warmup=5,
                          log_every=50, seed=0)
    return cfg, policy, params, demos.action_stats(data)


@pytest.fixture(scope="module")
def prepared(env, base):
    """The evaluator and the trainer as the pipeline builds them (``precompile.start``: compiled in a thread
    from abstract arguments; here for statistics of the same layout but other values, the real ones handed
    over after), and the XLA compilations their first real calls caused."""
    cfg, policy, params, stats = base
    other_values = ActionStats(low=-jnp.ones(7), high=jnp.ones(7), varies=stats.varies)
    prep = precompile.start(cfg, env, other_values, _obs_spec())
    prep.wait_evaluators()
    prep.wait_epoch()
    assert prep.matches(stats)
    prep.adopt(stats)
    state = prep.trainer.init_state(params, 0)
    compiles = []

    def on_event(name, secs, **kw):  # a lowering or a compilation (from a persistent cache or not)
        if name in ("/jax/core/compile/jaxpr_to_mlir_module_duration", "/jax/core/compile/backend_compile_duration"):
            compiles.append(name)

    jax.monitoring.register_event_duration_secs_listener(on_event)
    try:
        first_eval = prep.evaluator(params)
        first_epoch = prep.trainer.epoch(state)
        jax.block_until_ready((first_eval, first_epoch))
    finally:
        jax.monitoring.unregister_event_duration_listener(on_event)
    return prep, state, compiles, first_eval


def test_precompiled_evaluator_and_epoch_run_without_compiling(prepared, base):
    prep, _, compiles, _ = prepared
    assert compiles == []  # a mismatch of any argument's type, weak type or sharding would recompile here
    stats = base[3]
    assert prep.stats is stats and prep.trainer.stats is stats and prep.evaluator.stats is stats
    assert prep.matches(type(stats)(low=stats.low - 1.0, high=stats.high, varies=stats.varies))  # values: arguments
    other = type(stats)(low=stats.low, high=stats.high, varies=~stats.varies)
    assert not prep.matches(other)  # other constant dimensions: the stage builds its own programs
    with pytest.raises(ValueError, match="constant dimensions"):
        prep.trainer.use_stats(other)


def test_evaluator(env, base, prepared):
    cfg, policy, params, stats = base
    success, first, qpos = prepared[3]  # make_evaluator's program, as precompile.start builds it
    assert success.shape == (4,) and success.dtype == jnp.bool_ and qpos is None
    assert np.all(np.asarray(first) <= STEPS)
    s = evaluate.summarize(np.asarray(success), TASKS, 2, "goal")
    assert s["overall"]["episodes"] == 4 and set(s["tasks"]) == set(TASKS)
    assert "press_button" in evaluate.markdown_table(s)


def test_sampling_evaluator_temperature_and_key_are_live(env, base):
    """The sampling evaluator (experiments/sampling_gap.py) is one compile for every temperature and key:
    near-zero temperature decodes the argmax whatever the key; at 1.6 the key changes the episode. It films
    the episodes ``film`` names (experiments/film_checkpoint.py), and refuses ones it does not run."""
    cfg, policy, params, stats = base
    with pytest.raises(ValueError, match=r"film: episodes must lie in \[0, 4\)"):
        evaluate.make_evaluator(env, policy, stats, n_inits=2, max_steps=STEPS, film=[4], sample=True)
    run = evaluate.make_evaluator(env, policy, stats, n_inits=2, max_steps=STEPS, film=[1, 2], sample=True)
    k1, k2 = jax.random.PRNGKey(1), jax.random.PRNGKey(2)
    cold = [np.asarray(run(params, 1e-4, k)[2]) for k in (k1, k2)]
    assert cold[0].shape[0] == 2  # (episodes filmed, steps, nq)
    np.testing.assert_allclose(cold[0], cold[1], atol=1e-6)
    hot = [np.asarray(run(params, 1.6, k)[2]) for k in (k1, k2)]
    assert np.abs(hot[0] - hot[1]).max() > 1e-3
    # the action statistics are the program's argument: other values move the robot, with no new compile
    compiled = run._fn._cache_size()
    run.stats = type(stats)(low=stats.low - 0.5, high=stats.high + 0.5, varies=stats.varies)
    moved = np.asarray(run(params, 1.6, k1)[2])
    assert run._fn._cache_size() == compiled and np.abs(moved - hot[0]).max() > 1e-3


@pytest.fixture(scope="module")
def self_trainer(prepared):
    return prepared[0].trainer, prepared[1]


def _leaves_equal(a, b):
    return all(np.array_equal(np.asarray(x), np.asarray(y))
               for x, y in zip(jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b)))


def test_epoch_runs_and_updates(self_trainer):
    tr, state = self_trainer
    new, m, ex = tr.epoch(state)
    assert int(new.epoch) == 1 and bool(m["finite"])
    assert -1.0 <= float(m["advantage_success_r_within"]) <= 1.0
    assert not _leaves_equal(new.params, state.params)  # the policy moved
    assert _leaves_equal(new.ref_params, state.ref_params)  # the reference did not
    assert int(jnp.sum(new.pool.valid)) == 2  # one local expert per task entered the pool
    assert ex["confidence"].shape == (4,) and np.all(np.asarray(ex["length"]) % 8 == 0)
    # groups share their start: identical confidences would be a bug only if the samples were identical
    assert float(jnp.std(ex["confidence"])) > 0
    new2, m2, _ = tr.epoch(new)
    assert int(new2.epoch) == 2 and bool(m2["finite"])


class CoinFlipSuccess(Wrapper):
    """The env with its success replaced, at reset and at every step, by coin flips independent of everything
    the env does: a self-reward that read any function of success (even one a negation keeps, such as its
    spread within a group) would change, through the env state, the observations or the rollout scan."""

    def _flip(self, state):
        key, sub = jax.random.split(state.info["coin"])
        flips = jax.random.bernoulli(sub, 0.5, state.info["success"].shape)
        return state.replace(info={**state.info, "success": flips, "coin": key},
                             metrics={**state.metrics, "success": flips.astype(jnp.float32)})

    def reset_to(self, rng, task_id, init_index):
        state = self.env.reset_to(rng, task_id, init_index)
        return self._flip(state.replace(info={**state.info, "coin": jax.random.fold_in(rng, 17)}))

    def step(self, state, action, observe=True):
        return self._flip(self.env.step(state, action, observe=observe))


def corrupt_success(rec, mode):
    """A rollout record (``Trainer.sample_rollouts``) with its success negated or replaced by coin flips."""
    success = rec["success"]
    flips = jax.random.bernoulli(jax.random.PRNGKey(5), 0.5, success.shape)
    return {**rec, "success": ~success if mode == "negate" else flips}


def test_no_reward_leak_in_self_reward_mode(self_trainer, env, tmp_path):
    """Success replaced by coin flips inside the environment itself (``CoinFlipSuccess``): a self-reward epoch
    computes the same parameters, pool, rewards, advantages and per-rollout record; only the monitoring
    success changes (so the corruption is real)."""
    tr, state = self_trainer
    ref = tr.epoch(state)
    out = ttrl.Trainer(tr.cfg, CoinFlipSuccess(env), tr.policy, tr.stats).epoch(state)
    assert_blind_to_success(ref, out)
    _assert_record_round_trip(tr, ref[2]["rollouts"], tmp_path)


def assert_blind_to_success(ref, out):
    """Two epochs' outputs (state, metrics, extras) that differ only in the env's success: everything but the
    monitoring of success is equal, and that monitoring did change."""
    assert _leaves_equal(out[0].params, ref[0].params) and _leaves_equal(out[0].pool, ref[0].pool)
    for k in ("reward", "advantage", "confidence", "length"):
        np.testing.assert_array_equal(np.asarray(out[2][k]), np.asarray(ref[2][k]), err_msg=k)
    monitoring = {"success", "success_in_horizon"}
    for k, v in ref[2]["rollouts"].items():
        if k not in monitoring:
            np.testing.assert_array_equal(np.asarray(out[2]["rollouts"][k]), np.asarray(v), err_msg=k)
    assert not np.array_equal(np.asarray(out[2]["rollouts"]["success_in_horizon"]),
                              np.asarray(ref[2]["rollouts"]["success_in_horizon"]))


def _assert_record_round_trip(tr, columns, tmp_path):
    """The per-rollout record of an epoch: one row per rollout, written per epoch and read back whole."""
    from t2vla_jax import runlog

    cols = jax.device_get(columns)
    n = tr.n_rollouts
    assert all(np.asarray(v).shape[0] == n for v in cols.values())
    assert np.asarray(cols["chunk_logp"]).shape == (n, tr.n_chunks)
    for e in (1, 2):
        runlog.write_rollouts(str(tmp_path), e, cols)
    back = runlog.read_rollouts(str(tmp_path))
    assert back["task"].shape == (2 * n,) and sorted(set(back["epoch"].tolist())) == [1, 2]
    np.testing.assert_array_equal(back["advantage"][:n], np.asarray(cols["advantage"]))
    with pytest.raises(FileNotFoundError, match="record_rollouts"):
        runlog.read_rollouts(str(tmp_path / "none"))


def _sampled_chunks(tr, params, data, n=2, c=2):
    """The chunk fields of a rollout record (``obs``, ``aux``, ``log_prob``, shaped (n, c, ...)) as the
    policy samples them at the run's temperature, from demonstration observations (no env program)."""
    ep, step = np.repeat(np.arange(n), c), np.tile(np.arange(c) * 8, n)
    obs = {"image": jnp.asarray(data["image"][ep, step]), "proprio": jnp.asarray(data["proprio"][ep, step]),
           "instruction": jnp.asarray(data["instruction"][ep])}
    _, aux = jax.jit(tr.policy.sample)(params, obs, jax.random.PRNGKey(3), tr.t.temperature)
    rec = {"obs": obs, "aux": aux, "log_prob": aux.log_prob}
    return jax.tree_util.tree_map(lambda x: x.reshape(n, c, *x.shape[1:]), rec)


def test_reference_confidence_rescores_under_the_frozen_policy(self_trainer, env, data):
    tr, state = self_trainer
    new, _, _ = tr.epoch(state)  # the policy has moved away from its reference
    rec = _sampled_chunks(tr, new.params, data)
    key = jax.random.PRNGKey(0)
    # re-scoring under the parameters that sampled reproduces the recorded log-probs ...
    same = tr.confidence_terms(new.params, rec, key, reference=True)
    assert same.shape == rec["log_prob"].shape
    np.testing.assert_allclose(np.asarray(same), np.asarray(rec["log_prob"]), atol=1e-4)
    # ... and under the frozen SFT policy it does not
    frozen = tr.confidence_terms(new.ref_params, rec, key, reference=True)
    assert not np.allclose(np.asarray(frozen), np.asarray(rec["log_prob"]), atol=1e-4)
    assert tr.confidence_params(new)[1] is False
    cfg_ref = load_config(None, tiny_overrides(**{"ttrl.confidence_policy": "reference"}))
    scorer, is_ref = ttrl.Trainer(cfg_ref, env, tr.policy, tr.stats).confidence_params(new)
    assert is_ref and _leaves_equal(scorer, new.ref_params)


def test_non_finite_values_are_flagged(self_trainer):
    tr, state = self_trainer
    bad = state.replace(params=jax.tree_util.tree_map(lambda x: x * jnp.nan, state.params))
    _, m, _ = tr.epoch(bad)
    assert not bool(m["finite"])


def test_train_state_checkpoint_round_trip(self_trainer, tmp_path):
    tr, state = self_trainer
    new, _, _ = tr.epoch(state)
    ck = checkpoint.TrainCheckpoints(str(tmp_path / "ck"), keep=2)
    for e in (1, 2, 3):
        ck.save(e, new, {"evals": [{"epoch": e}]})
    assert ck.latest() == 3 and sorted(os.listdir(tmp_path / "ck")) == ["2", "3"]
    back, host = ck.restore(state)
    assert host == {"evals": [{"epoch": 3}]}
    assert _leaves_equal(back, new)
    assert jax.tree_util.tree_structure(back) == jax.tree_util.tree_structure(new)


def test_multi_device_matches_single_device(self_trainer, base, tmp_path):
    """One epoch with the rollout batch sharded over 4 emulated CPU devices equals the 1-device epoch."""
    import subprocess
    import sys

    tr, state = self_trainer
    cfg, policy, params, stats = base
    checkpoint.save_policy(str(tmp_path / "base"), params, {"action_stats": stats.to_json()})
    env_vars = dict(os.environ, XLA_FLAGS="--xla_force_host_platform_device_count=4")
    out = tmp_path / "md.npz"
    r = subprocess.run([sys.executable, "tests/_multidevice_epoch.py", str(tmp_path / "base"), str(out),
                        *tiny_overrides()], env=env_vars, capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-3000:]
    got = np.load(out)
    assert int(got["n_devices"]) == 4
    new, _, ex = tr.epoch(state)
    np.testing.assert_allclose(got["confidence"], np.asarray(ex["confidence"]), rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(got["reward"], np.asarray(ex["reward"]), rtol=1e-4, atol=1e-5)
    np.testing.assert_allclose(got["advantage"], np.asarray(ex["advantage"]), rtol=1e-3, atol=1e-3)
    for i, leaf in enumerate(jax.tree_util.tree_leaves(new.params)):
        np.testing.assert_allclose(got[f"param_{i}"], np.asarray(leaf), rtol=1e-4, atol=1e-6)


def test_non_finite_rollout_is_dropped_not_propagated(self_trainer):
    """A rollout whose simulation went NaN (seen once in a few thousand exploratory rollouts on the GPU)
    is marked invalid and cannot poison the update; without the guard the parameters become NaN."""
    tr, state = self_trainer
    policy = tr.policy
    n, c = 4, 2
    rng = np.random.default_rng(0)
    obs = {"image": jnp.asarray(rng.integers(0, 255, (n, c, 32, 32, 3)), jnp.uint8),
           "proprio": jnp.asarray(rng.normal(size=(n, c, 6)), jnp.float32),
           "instruction": jnp.ones((n, c, 20), jnp.int32)}
    obs["proprio"] = obs["proprio"].at[1, 1].set(jnp.nan)
    flat = jax.tree_util.tree_map(lambda x: x.reshape((n * c,) + x.shape[2:]), obs)
    _, aux = policy.sample(state.params, flat, jax.random.PRNGKey(0), 1.6)
    aux = jax.tree_util.tree_map(lambda x: x.reshape((n, c) + x.shape[1:]), aux)
    rec = {"obs": obs, "aux": aux, "log_prob": aux.log_prob, "kl": jnp.zeros((n, c)),
           "action": jnp.zeros((n, c * 8, 7)), "motion": jnp.ones((n, c))}
    clean = ttrl.sanitize_rollouts(rec)
    np.testing.assert_array_equal(np.asarray(clean["valid"]), [True, False, True, True])
    assert bool(jnp.all(jnp.isfinite(clean["log_prob"]))) and bool(jnp.all(jnp.isfinite(clean["obs"]["proprio"])))
    mask = jnp.ones((n, c), bool) & clean["valid"][:, None]
    adv = jnp.array([1.0, -1.0, 1.0, -1.0])
    params, _, diag = tr.update_phase(state, clean, mask, adv)
    assert all(bool(jnp.all(jnp.isfinite(x))) for x in jax.tree_util.tree_leaves(params))
    bad, _, _ = tr.update_phase(state, rec, jnp.ones((n, c), bool), adv)
    assert not all(bool(jnp.all(jnp.isfinite(x))) for x in jax.tree_util.tree_leaves(bad))



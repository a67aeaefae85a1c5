"""Fast tests (no MJX): config validation and CLI errors, action statistics, horizon rules, Wilson CIs."""

import os
import re
import subprocess
import sys

import jax.numpy as jnp
import numpy as np
import pytest

import t2vla_jax  # noqa: F401
from t2vla_jax.actions import ActionStats
from t2vla_jax.config import ConfigError, load_config, parse_override
from t2vla_jax.evaluate import wilson_interval
from t2vla_jax.rollout import first_success_chunks, robot_stop_chunks, success_within


def test_default_config_file_loads():
    cfg = load_config("configs/default.yaml")
    assert cfg.stage == "pipeline" and cfg.env.tasks == ["press_button", "open_drawer"]


@pytest.mark.parametrize("path", sorted(__import__("glob").glob("configs/*.yaml")))
def test_every_shipped_config_is_valid(path):
    cfg = load_config(path)
    # a config that starts from a shipped base names one the repository holds, of its own suite and kind
    if cfg.ttrl.base and cfg.ttrl.base.startswith("bases/"):
        import json
        with open(os.path.join(cfg.ttrl.base, "policy.json")) as f:
            meta = json.load(f)
        assert (meta["suite"], meta["policy"]["kind"]) == (cfg.env.suite, cfg.policy.kind)
        from t2vla_jax.bases import check_matches
        check_matches(cfg, meta)  # what the trainer checks before loading: settings, image size


def test_base_check_names_the_mismatch_and_fills_unrecorded_fields():
    from t2vla_jax.bases import check_matches as check_base_matches

    cfg = load_config(None, ["policy.size=small"])
    old = {"policy": {"kind": "discrete", "size": "small", "horizon": 8, "n_bins": 256}, "image_size": 32}
    check_base_matches(cfg, old)  # fields it does not record (keypoints, ...) had their defaults
    with pytest.raises(ValueError, match=r"'keypoints': \(0, 4\)"):
        check_base_matches(load_config(None, ["policy.size=small", "policy.keypoints=4"]), old)
    with pytest.raises(ValueError, match="set env.image_size: 64"):
        check_base_matches(cfg, {**old, "image_size": 64})
    with pytest.raises(ValueError, match="with the wrist camera; set env.wrist_camera: true"):
        check_base_matches(cfg, {**old, "wrist_camera": True})
    with pytest.raises(ValueError, match=r"'object_aux': \(1.0, 0.0\)"):
        check_base_matches(cfg, {**old, "policy": {**old["policy"], "object_aux": 1.0}})
    # the object target's frame is SFT-only: a config may name another one than its base
    check_base_matches(cfg, {**old, "policy": {**old["policy"], "object_frame": "gripper"}})
    with pytest.raises(ValueError, match="trained on the 'spatial' suite; set env.suite: spatial"):
        check_base_matches(cfg, {**old, "suite": "spatial"})  # the default config's suite is goal


def test_yaml_syntax_errors_name_the_file_or_the_override(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("env:\n  suite: [spatial\n")
    with pytest.raises(ConfigError, match=r"bad.yaml' is not valid YAML at line \d+"):
        load_config(str(bad))
    with pytest.raises(ConfigError, match=r"override 'env.tasks=\[press_button'.*not valid YAML"):
        load_config(None, ["env.tasks=[press_button"])


@pytest.mark.parametrize("overrides, field", [
    (["ttrl.lr=.nan"], "ttrl.lr must be a finite number"),
    (["ttrl.temperature=.inf"], "ttrl.temperature must be a finite number"),
    (["policy.flow_confidence_bandwidth=.inf"], "policy.flow_confidence_bandwidth must be a finite"),
    (["policy.kind=flow", "ttrl.confidence_temperature=one"], "ttrl.confidence_temperature applies to discrete"),
    (["policy.flow_confidence=draws"], "policy.flow_confidence applies to flow"),
    (["policy.kind=flow", "ttrl.confidence_policy=reference"], "ttrl.confidence_policy: reference needs"),
    (["ttrl.confidence_policy=sft"], r"ttrl.confidence_policy must be one of"),
    (["reward.space=ee", "reward.normalization=fixed"], "reward.space: ee needs reward.normalization: per_task"),
    (["reward.mode=env_success", "ttrl.horizon=fixed"], "ttrl.horizon has no effect under reward.mode: env_success"),
    (["ttrl.horizon=first"], r"ttrl.horizon must be one of \['robot_stop', 'fixed', 'first_success'\]"),
    (["reward.space=xyz"], r"reward.space must be one of \['actions', 'ee'\]"),
    (["reward.pool_insert=never"], r"reward.pool_insert must be one of \[.before_scoring., .after_scoring.\]"),
    (["reward.mode=env_success", "reward.length_neutral=true"], "reward.length_neutral applies to the self-reward modes"),
    (["reward.length_neutral=maybe"], "reward.length_neutral must be"),
    (["ttrl.confidence_chunks=-1"], r"ttrl.confidence_chunks must be an integer >= 0"),
    (["reward.mode=consensus", "ttrl.group_size=2"], r"reward.mode: consensus needs ttrl.group_size >= 3"),
    (["reward.consensus=majority"], r"reward.consensus must be one of \['path_dtw'"),
    (["reward.consensus_reference=sft"], r"reward.consensus_reference must be one of \['group', 'base'\]"),
    (["reward.consensus_reference=base"], "reward.consensus_reference applies to reward.mode: consensus only"),
    (["reward.mode=consensus", "reward.consensus_voter_temperature=0.5"],
     "reward.consensus_voter_temperature applies to reward.consensus_reference: base only"),
    (["reward.mode=consensus", "reward.consensus_reference=base", "reward.consensus_voter_temperature=0"],
     r"reward.consensus_voter_temperature must be a number > 0, got 0"),
    (["reward.mode=consensus", "reward.consensus_reference=base", "reward.consensus_voter_temperature=0.5",
      "policy.kind=flow"], "reward.consensus_voter_temperature applies to discrete policies"),
    (["reward.mode=consensus", "reward.consensus_reference=base", "ttrl.horizon=first_success"],
     r"set ttrl.horizon to one of \['robot_stop', 'fixed'\]"),
    (["policy.kind=flow", "policy.flow_confidence=kde"], r"policy.flow_confidence must be one of"),
])
def test_self_reward_switches_refuse_bad_values_and_combinations(overrides, field):
    with pytest.raises(ConfigError, match=field):
        load_config(None, overrides)


@pytest.mark.parametrize("override, field, allowed", [
    ("reward.mode=dtw_only", "reward.mode", "t2vla"),
    ("policy.kind=transformer", "policy.kind", "discrete"),
    ("stage=train", "stage", "pipeline"),
    ("env.suite=libero", "env.suite", "spatial"),
    ("reward.fusion=mean", "reward.fusion", "minmax"),
    ("policy.object_frame=camera", "policy.object_frame", "gripper"),
    ("env.tasks=[fly]", "env.tasks", "press_button"),
])
def test_bad_choice_names_field_and_allowed_values(override, field, allowed):
    with pytest.raises(ConfigError) as e:
        load_config(None, [override])
    assert field in str(e.value) and allowed in str(e.value)


def test_unknown_field_and_bad_numbers():
    with pytest.raises(ConfigError, match="unknown config field 'ttrl.epoch'"):
        load_config(None, ["ttrl.epoch=3"])
    with pytest.raises(ConfigError, match="ttrl.group_size must be an integer >= 2"):
        load_config(None, ["ttrl.group_size=1"])
    with pytest.raises(ConfigError, match="ttrl.minibatches must divide"):
        load_config(None, ["ttrl.minibatches=3"])
    with pytest.raises(ConfigError, match="sft.lr must be a number"):
        load_config(None, ["sft.lr=fast"])
    with pytest.raises(ConfigError, match=r"reward.kl_reduce must be one of \['sum', 'mean'\]"):
        load_config(None, ["reward.kl_reduce=max"])
    with pytest.raises(ConfigError, match=r"sft.ema_decay must be a number in \[0, 0.9999\]"):
        load_config(None, ["sft.ema_decay=1.0"])
    with pytest.raises(ConfigError, match=r"policy.decode must be one of \['argmax', 'smoothed', 'mean'\]"):
        load_config(None, ["policy.decode=mode"])
    with pytest.raises(ConfigError, match=r"sft.augment_px must be an integer in \[0, 16\]"):
        load_config(None, ["sft.augment_px=-1"])
    with pytest.raises(ConfigError, match=r"policy.keypoints must be an integer in \[0, 64\]"):
        load_config(None, ["policy.keypoints=65"])
    with pytest.raises(ConfigError, match=r"policy.object_aux must be a number >= 0"):
        load_config(None, ["policy.object_aux=-1"])
    with pytest.raises(ConfigError, match=r"env.wrist_camera must be true or false"):
        load_config(None, ["env.wrist_camera=2"])
    with pytest.raises(ConfigError, match=r"policy.execute must be an integer in \[1, 8\]"):
        load_config(None, ["policy.execute=9"])
    with pytest.raises(ConfigError, match=r"policy.flow_expert must be one of \['mlp', 'transformer'\]"):
        load_config(None, ["policy.kind=flow", "policy.flow_expert=unet"])
    assert load_config(None, ["policy.execute=4"]).policy.execute == 4


def test_override_parsing():
    assert parse_override("a.b=3") == {"a": {"b": 3}}
    assert parse_override("env.tasks=[x, y]") == {"env": {"tasks": ["x", "y"]}}
    assert parse_override("resume=true") == {"resume": True}
    cfg = load_config(None, ["ttrl.lr=1e-5", "env.max_steps=null"])
    assert cfg.ttrl.lr == 1e-5 and cfg.env.max_steps is None


def test_cli_rejects_bad_config_before_compiling():
    out = subprocess.run([sys.executable, "-m", "t2vla_jax.train", "reward.mode=oracle"], capture_output=True,
                         text=True, timeout=120)
    assert out.returncode == 2
    assert "reward.mode must be one of" in out.stderr and "env_success" in out.stderr


def test_cli_says_when_the_default_config_file_is_missing(monkeypatch, tmp_path, capsys):
    """An installed wheel has no configs/ folder: the run must say it falls back to the built-in defaults."""
    from t2vla_jax import train

    monkeypatch.setattr(train, "DEFAULT_CONFIG", str(tmp_path / "configs" / "default.yaml"))
    assert train.main(["reward.mode=oracle"]) == 2  # stops at the config error, after the note
    err = capsys.readouterr().err
    assert f"{tmp_path / 'configs' / 'default.yaml'} is not there: running the built-in defaults" in err
    monkeypatch.undo()
    assert train.main(["reward.mode=oracle"]) == 2
    assert "is not there" not in capsys.readouterr().err


def test_cli_help_lists_fields():
    out = subprocess.run([sys.executable, "-m", "t2vla_jax.train", "--help"], capture_output=True, text=True,
                         timeout=120)
    assert out.returncode == 0 and "ttrl.idle_chunks" in out.stdout and "pipeline" in out.stdout
    # the values a run without overrides uses (configs/default.yaml over the built-in defaults), each with a note
    assert "  ttrl.epochs = 4  [built-in: 300]  -- " in out.stdout
    assert "  ttrl.groups = 2  [built-in: 64]  -- GRPO groups per epoch" in out.stdout
    fields = [ln for ln in out.stdout.splitlines() if re.match(r"  [a-z_.]+ = ", ln)]
    assert len(fields) > 80 and [ln for ln in fields if " -- " not in ln] == []  # a new field needs its comment


def test_action_stats_round_trip():
    rng = np.random.default_rng(0)
    a = rng.uniform(-0.8, 0.9, (500, 7)).astype(np.float32)
    a[:, 3:5] = 0.0
    a[:, 6] = np.where(rng.random(500) > 0.5, 1.0, -1.0)
    st = ActionStats.from_actions(a)
    assert not bool(st.varies[3]) and not bool(st.varies[6]) and bool(st.varies[0])
    n = np.asarray(st.normalize(jnp.asarray(a)))
    assert n.min() >= -1 and n.max() <= 1 and np.all(n[:, 3:5] == 0)
    back = np.asarray(st.denormalize(jnp.asarray(n)))
    inside = (a[:, 0] > float(st.low[0])) & (a[:, 0] < float(st.high[0]))
    np.testing.assert_allclose(back[inside, 0], a[inside, 0], atol=1e-5)
    np.testing.assert_array_equal(back[:, 6], a[:, 6])
    np.testing.assert_array_equal(back[:, 3:5], 0.0)
    assert ActionStats.from_json(st.to_json()).to_json() == st.to_json()


def test_robot_stop_rule():
    motion = jnp.array([[0.02, 0.001, 0.02, 0.001, 0.001, 0.0],   # stops at chunks 3-4 -> length 5
                        [0.02, 0.02, 0.02, 0.02, 0.02, 0.02],     # never stops -> limit
                        [0.0, 0.0, 0.02, 0.02, 0.02, 0.02]])      # idle from the start -> 2
    got = robot_stop_chunks(motion, 2, 0.004, jnp.array([6, 4, 6]))
    np.testing.assert_array_equal(np.asarray(got), [5, 4, 2])
    assert int(robot_stop_chunks(motion[:1], 3, 0.004, jnp.array([6]))[0]) == 6


def test_first_success_rule():
    s = np.zeros((2, 12), bool)
    s[0, 5] = True  # chunk 1 (steps 4..7) with chunk size 4
    got = first_success_chunks(jnp.asarray(s), 4, jnp.array([3, 3]))
    np.testing.assert_array_equal(np.asarray(got), [2, 3])
    np.testing.assert_array_equal(np.asarray(success_within(jnp.asarray(s), jnp.array([5, 12]))), [False, False])
    np.testing.assert_array_equal(np.asarray(success_within(jnp.asarray(s), jnp.array([6, 12]))), [True, False])


def test_wilson_interval():
    lo, hi = wilson_interval(40, 50)
    assert lo == pytest.approx(0.6696, abs=1e-3) and hi == pytest.approx(0.8876, abs=1e-3)
    assert wilson_interval(0, 10)[0] == 0.0 and wilson_interval(10, 10)[1] == 1.0


def test_kl_reduction_reaches_the_scoring_phase():
    from t2vla_jax.scoring import ScoringConfig
    from t2vla_jax.ttrl import scoring_config

    assert scoring_config(load_config(None, [])).kl_reduce == "sum"  # Eq. 12 as written is the default
    assert scoring_config(load_config("configs/ablation_kl_mean.yaml", [])).kl_reduce == "mean"
    with pytest.raises(ValueError, match="scoring.kl_reduce must be one of"):
        ScoringConfig(kl_reduce="max")


@pytest.mark.parametrize("execute", [0, 9, 2.5, True])
def test_execute_out_of_range_is_refused_with_the_allowed_range(execute):
    from t2vla_jax.rollout import check_execute
    with pytest.raises(ValueError, match=r"1\.\.8"):
        check_execute(execute, 8)
    assert check_execute(None, 8) == 8 and check_execute(3, 8) == 3


def test_shorter_execution_replans_after_execute_actions():
    """``execute=4`` runs the first 4 actions of each greedy chunk, then asks the policy again. A stub
    policy that always proposes the same ramp of 8 actions makes it visible: steps 4-7 repeat the ramp's
    first 4 actions instead of its last 4, and 2 chunks make 8 recorded steps; the stub env, a point that
    moves by each action's first three dimensions, shows that exactly those actions were executed. (The
    rollout's chunking does not depend on the physics; the MJX rollouts are tested in test_pipeline.py.)"""
    import types

    import jax
    from brax.envs.base import State

    from t2vla_jax.rollout import rollout

    class PointEnv:  # what rollout reads of an env: step, observe, ee_pose, and a brax State
        def step(self, s, a, observe=True):
            pos = s.pipeline_state + a[:3]
            return s.replace(pipeline_state=pos, info=dict(s.info, success=pos[0] > 100.0))

        def observe(self, pos, task_id):
            return {"proprio": jnp.concatenate([pos, pos])}

        def ee_pose(self, pos):
            return pos, None, jnp.float32(0.0)

    env = PointEnv()
    stats = ActionStats.from_actions(np.random.default_rng(0).uniform(-1, 1, (64, 7)))
    ramp = jnp.linspace(-0.8, 0.8, 8)[:, None] * jnp.ones((8, 7))
    stub = types.SimpleNamespace(horizon=8, greedy=lambda params, obs: jnp.broadcast_to(ramp, (obs["proprio"].shape[0], 8, 7)))
    pos = jnp.zeros((2, 3))
    state = State(pipeline_state=pos, obs={"proprio": jnp.zeros((2, 6))}, reward=jnp.zeros(2), done=jnp.zeros(2),
                  info={"task_id": jnp.zeros(2, jnp.int32), "success": jnp.zeros(2, bool)})
    final, short = jax.jit(lambda s: rollout(env, stub, None, stats, s, jax.random.PRNGKey(0), n_chunks=2,
                                             greedy=True, execute=4))(state)
    assert short["action"].shape == (2, 8, 7)
    assert short["success"].shape == (2, 8) and short["motion"].shape == (2, 2)
    np.testing.assert_allclose(np.asarray(short["action"][0]), np.asarray(jnp.concatenate([ramp[:4], ramp[:4]])))
    executed = stats.denormalize(jnp.concatenate([ramp[:4], ramp[:4]]))[:, :3].sum(0)
    np.testing.assert_allclose(np.asarray(final.pipeline_state[0]), np.asarray(executed), rtol=1e-5, atol=1e-5)

"""Fast tests (nothing is compiled): one run per run folder. A fresh run into a folder with checkpoints, a resume under
another config and a bad calibrate suite are refused before any work (exit 2, a short message, nothing on
disk changed); overwrite=true clears the earlier run; every attempt's config is kept; resume=true keeps
the pipeline's SFT policy; a damaged checkpoint falls back to the previous one."""

import gc
import glob
import json
import logging
import os
import subprocess
import sys

import jax.numpy as jnp
import numpy as np
import pytest

import t2vla_jax  # noqa: F401
from t2vla_jax import bases, checkpoint, rundir, train
from t2vla_jax.checkpoint import CheckpointError, TrainCheckpoints
from t2vla_jax.config import ConfigError, load_config

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
TTRL = ["stage=ttrl", "progress=false", "ttrl.epochs=6", "ttrl.lr=1e-3"]


def _snapshot(folder):
    """Every file under ``folder`` with its modification time and bytes."""
    out = {}
    for path in glob.glob(os.path.join(folder, "**"), recursive=True):
        if os.path.isfile(path):
            with open(path, "rb") as f:
                out[os.path.relpath(path, folder)] = (os.stat(path).st_mtime_ns, f.read())
    return out


def _cli(run_dir, *overrides, cwd=ROOT):
    env = dict(os.environ, JAX_PLATFORMS="cpu")
    return subprocess.run([sys.executable, "-m", "t2vla_jax.train", *overrides, f"run_dir={run_dir}"],
                          capture_output=True, text=True, timeout=300, cwd=cwd, env=env)


def _resolved(overrides):
    """The config as ``train.run`` sees it (the base's decode and execute rules filled in)."""
    return bases.with_base_rules(load_config(None, overrides))


def _earlier_run(run_dir, overrides=TTRL, epochs=(2, 4)):
    """A run folder as a killed ttrl run leaves it: its config, metrics, fingerprint and checkpoint folders."""
    cfg = _resolved([*overrides, f"run_dir={run_dir}"])
    os.makedirs(run_dir, exist_ok=True)
    rundir.write_config(cfg)
    for e in epochs:
        os.makedirs(os.path.join(run_dir, "checkpoints", str(e), "state"))
        with open(os.path.join(run_dir, "checkpoints", str(e), "state", "_METADATA"), "w") as f:
            f.write("{}")
    rundir.write_fingerprint(cfg)
    with open(os.path.join(run_dir, "metrics.jsonl"), "w") as f:
        f.write("".join(json.dumps({"epoch": e, "reward": 0.5}) + "\n" for e in range(1, max(epochs) + 1)))
    return cfg


def _short(stderr, most=3):
    lines = [ln for ln in stderr.strip().splitlines() if ln.strip()]
    assert 1 <= len(lines) <= most, stderr
    return " ".join(lines)


# -------------------------------------------------------------------------------------------------
def test_fresh_run_into_a_folder_with_checkpoints_is_refused_before_any_work(tmp_path, monkeypatch):
    run_dir = tmp_path / "run"
    _earlier_run(str(run_dir))
    before = _snapshot(run_dir)
    # (a base that does not exist: were the refusal missing, the run would stop at loading it, not train)
    r = _cli(run_dir, *TTRL, f"ttrl.base={tmp_path / 'nobase'}")
    assert r.returncode == 2, r.stderr[-2000:]
    msg = _short(r.stderr)
    assert str(run_dir) in msg and "resume=true" in msg and "overwrite=true" in msg and "epochs 2, 4" in msg
    assert _snapshot(run_dir) == before  # config.yaml, metrics and checkpoints untouched, no attempt config
    calls = []
    _stub_stages(monkeypatch, calls)
    with pytest.raises(rundir.RunDirError, match="already holds a run"):
        train.run(load_config(None, [*TTRL, "stage=pipeline", f"run_dir={run_dir}"]))
    assert calls == [] and _snapshot(run_dir) == before


def test_resume_under_another_config_is_refused_naming_each_field(tmp_path):
    run_dir, base = tmp_path / "run", f"ttrl.base={tmp_path / 'nobase'}"
    _earlier_run(str(run_dir), [*TTRL, base])
    before = _snapshot(run_dir)
    r = _cli(run_dir, *TTRL, base, "resume=true", "ttrl.lr=2e-3", "seed=1", "env.max_steps=16")
    assert r.returncode == 2, r.stderr[-2000:]
    msg = _short(r.stderr)
    assert "ttrl.lr: 0.001 -> 0.002" in msg and "seed: 0 -> 1" in msg and "env.max_steps: None -> 16" in msg
    assert str(run_dir / "checkpoints") in msg and "ttrl.epochs" not in msg and "ttrl.base" not in msg
    assert _snapshot(run_dir) == before


def test_fingerprint_lets_a_run_grow_and_ignores_what_does_not_change_it(tmp_path):
    run_dir = str(tmp_path / "run")
    cfg = _earlier_run(run_dir)
    free = ["ttrl.epochs=20", "eval.every=2", "eval.inits=3", "progress=true", "ttrl.checkpoint_every=5",
            "ttrl.keep_checkpoints=9", "ttrl.record_rollouts=true", "sft.steps=7", "demos.per_task=3"]
    again = _resolved([*TTRL, *free, f"run_dir={run_dir}", "resume=true"])
    assert rundir.fingerprint_diff(rundir.read_fingerprint(cfg), rundir.fingerprint(again)) == {}
    rundir.check(again)  # a longer run (and other logging) resumes
    # a run cannot shrink below its last checkpoint
    with pytest.raises(rundir.RunDirError, match="reached epoch 4, past ttrl.epochs=3"):
        rundir.check(_resolved([*TTRL, "ttrl.epochs=3", f"run_dir={run_dir}", "resume=true"]))
    # the length shapes the cosine schedule: there it counts
    cos = _resolved([*TTRL, "ttrl.schedule=cosine"])
    assert "ttrl.epochs" in rundir.fingerprint(cos) and "ttrl.epochs" not in rundir.fingerprint(cfg)
    changed = {"policy.noise_level": 0.3, "env.states": "selection", "reward.fusion": "static",
               "ttrl.groups": 4, "ttrl.base": "bases/x", "seed": 3}
    other = _resolved([*TTRL, *(f"{k}={v}" for k, v in changed.items())])
    diff = rundir.fingerprint_diff(rundir.fingerprint(cfg), rundir.fingerprint(other))
    assert {k: b for k, (a, b) in diff.items()} == changed
    # a run folder made before fingerprints resumes unchecked
    os.remove(os.path.join(run_dir, "checkpoints", rundir.FINGERPRINT))
    rundir.check(_resolved([*TTRL, "seed=5", f"run_dir={run_dir}", "resume=true"]))


def test_overwrite_clears_the_earlier_run_and_keeps_its_inputs(tmp_path):
    run_dir = str(tmp_path / "run")
    _earlier_run(run_dir)
    for rel in ("eval/epoch_0004.json", "eval/base.json", "tb/ttrl/events", "tb/sft/events", "result.json",
                "sft/policy.json", "demos.npz", "sft_metrics.jsonl", "plots/learning_curves.png",
                "plots/sft_loss.png", "config.attempt2.yaml"):
        os.makedirs(os.path.dirname(os.path.join(run_dir, rel)), exist_ok=True)
        open(os.path.join(run_dir, rel), "w").close()
    cfg = load_config(None, [*TTRL, f"run_dir={run_dir}", "overwrite=true"])
    rundir.check(cfg)
    gone = rundir.clear(cfg)
    assert {"checkpoints", "metrics.jsonl", "tb/ttrl", "eval/epoch_0004.json", "result.json",
            "plots/learning_curves.png", "config.yaml", "config.attempt2.yaml"} == set(gone)
    left = set(_snapshot(run_dir))
    assert left == {"eval/base.json", "tb/sft/events", "sft/policy.json", "demos.npz", "sft_metrics.jsonl",
                    "plots/sft_loss.png"}
    assert rundir.checkpoint_epochs(cfg) == [] and os.path.basename(rundir.write_config(cfg)) == "config.yaml"
    # overwrite only concerns runs that train
    assert rundir.clear(load_config(None, ["stage=eval", f"run_dir={run_dir}", "overwrite=true"])) == []


def test_overwrite_and_resume_are_validated():
    assert load_config(None, []).overwrite is False
    with pytest.raises(ConfigError, match="overwrite must be true or false"):
        load_config(None, ["overwrite=1"])
    with pytest.raises(ConfigError, match="pass one of them"):
        load_config(None, ["resume=true", "overwrite=true"])


def test_every_attempt_keeps_its_config(tmp_path):
    run_dir = str(tmp_path)
    names = [os.path.basename(rundir.write_config(load_config(None, [f"run_dir={run_dir}", f"seed={i}"])))
             for i in range(3)]
    assert names == ["config.yaml", "config.attempt2.yaml", "config.attempt3.yaml"]
    for i, name in enumerate(names):
        assert load_config(os.path.join(run_dir, name)).seed == i


# -------------------------------------------------------------------------------------------------
def _sft(run_dir, **sft):
    cfg = load_config(None, [f"run_dir={run_dir}"])
    meta = {"policy": cfg.to_dict()["policy"], "suite": "goal", "image_size": 32,
            "sft": {**cfg.to_dict()["sft"], **sft}, "demos": {"per_task": 50, "seed": 0, "episodes": 100}}
    os.makedirs(os.path.join(run_dir, "sft"))
    with open(os.path.join(run_dir, "sft", "policy.json"), "w") as f:
        json.dump(meta, f)


def _stub_stages(monkeypatch, calls):
    from t2vla_jax import stages, ttrl_loop

    for module, name in ((stages, "run_demos"), (stages, "run_sft"), (ttrl_loop, "run_ttrl"), (stages, "make_env"),
                         (train, "_precompile")):
        monkeypatch.setattr(module, name, lambda *a, name=name, **k: calls.append(name))


def test_pipeline_resume_keeps_the_sft_policy(tmp_path, monkeypatch, capsys):
    run_dir = str(tmp_path)
    _sft(run_dir)
    calls = []
    _stub_stages(monkeypatch, calls)
    train.run(load_config(None, [f"run_dir={run_dir}", "resume=true", "progress=false"]))
    out = capsys.readouterr().out
    assert calls == ["run_ttrl"]
    assert "[demos] resume=true: skipped" in out and f"[sft] resume=true: skipped, keeping the SFT policy in {run_dir}" in out
    # without resume, or without an SFT policy, the pipeline makes them
    calls.clear()
    train.run(load_config(None, [f"run_dir={run_dir}", "progress=false"]))
    assert calls == ["make_env", "run_demos", "_precompile", "run_sft", "run_ttrl"]
    calls.clear()
    train.run(load_config(None, [f"run_dir={tmp_path / 'other'}", "resume=true", "progress=false"]))
    assert calls == ["make_env", "run_demos", "_precompile", "run_sft", "run_ttrl"]


def test_pipeline_keeps_the_programs_compiled_during_the_demos_when_the_layout_holds(monkeypatch, capsys):
    """``train._precompile``: the programs started before the demos existed (for the experts' usual layout)
    are kept when the demos' statistics have it, and started again for theirs when not."""
    import numpy as np

    from t2vla_jax import demos, precompile
    from t2vla_jax.actions import ActionStats

    started = []

    class Started:
        def __init__(self, stats):
            self.stats = stats

        def matches(self, stats):
            return self.stats.same_layout(stats)

    monkeypatch.setattr(precompile, "start", lambda cfg, env, stats, spec: started.append(stats) or Started(stats))
    cfg = load_config(None, [])
    early = train._precompile(cfg, None)
    assert started[0].same_layout(demos.expected_stats())
    usual = {"meta": {"action_stats": demos.expected_stats().to_json()}}
    assert train._precompile(cfg, None, usual, early) is early and len(started) == 1
    varies = np.asarray(demos.expected_stats().varies).copy()
    varies[5] = False  # yaw never turned
    other = {"meta": {"action_stats": ActionStats(low=-np.ones(7), high=np.ones(7), varies=varies).to_json()}}
    again = train._precompile(cfg, None, other, early)
    assert again is not early and len(started) == 2 and not started[1].same_layout(demos.expected_stats())
    assert "another layout" in capsys.readouterr().out


def test_pipeline_resume_refuses_an_sft_policy_made_otherwise(tmp_path, monkeypatch):
    run_dir = str(tmp_path)
    _sft(run_dir, steps=500)
    calls = []
    _stub_stages(monkeypatch, calls)
    with pytest.raises(rundir.RunDirError, match=r"sft.steps: 500 -> 2000; demos.per_task: 50 -> 5"):
        train.run(load_config(None, [f"run_dir={run_dir}", "resume=true", "demos.per_task=5"]))
    with pytest.raises(rundir.RunDirError, match="different policy settings"):
        train.run(load_config(None, [f"run_dir={run_dir}", "resume=true", "sft.steps=500", "policy.size=small"]))
    assert calls == [] and not os.path.exists(os.path.join(run_dir, "config.yaml"))


# -------------------------------------------------------------------------------------------------
def _state(e):
    return {"w": jnp.arange(600.0) * e, "b": {"x": jnp.full((3, 4), e, jnp.int32)}, "epoch": jnp.int32(e)}


def _cut(path):
    with open(path, "r+b") as f:
        f.truncate(os.path.getsize(path) // 2)


def _largest_data_file(step_dir):
    return max(glob.glob(os.path.join(step_dir, "state", "**", "d", "*"), recursive=True), key=os.path.getsize)


DAMAGE = {
    "data file cut in half": lambda d: _cut(_largest_data_file(d)),
    "_METADATA cut short": lambda d: _cut(os.path.join(d, "state", "_METADATA")),
    "host state emptied": lambda d: open(os.path.join(d, "host", "metadata"), "w").close(),
}


@pytest.fixture
def noise(monkeypatch, caplog):
    """What a restore would put on the console besides the warning lines: Orbax's log records, and any
    unraisable exception but the abandoned reads' (muted here from the start, as their reports may come
    from an earlier test; the subprocess test below checks that a failed restore mutes them)."""
    unraisable = []
    monkeypatch.setattr(sys, "unraisablehook", unraisable.append)
    checkpoint._mute_abandoned_reads()
    caplog.set_level(logging.DEBUG)

    def seen():
        gc.collect()  # abandoned coroutines report when collected
        return unraisable + [r.getMessage()[:200] for r in caplog.records if r.levelno >= logging.WARNING]

    yield seen


@pytest.mark.parametrize("damage", list(DAMAGE))
def test_a_damaged_checkpoint_falls_back_to_the_previous_one(tmp_path, damage, noise):
    d = str(tmp_path / "checkpoints")
    ck = TrainCheckpoints(d, keep=3)
    for e in (1, 2, 3):
        ck.save(e, _state(e), {"evals": [e]})
    ck.close()
    DAMAGE[damage](os.path.join(d, "3"))
    warned = []
    ck = TrainCheckpoints(d, keep=3, warn=warned.append)
    state, host = ck.restore(_state(0))
    assert int(state["epoch"]) == 2 and host == {"evals": [2]}
    np.testing.assert_array_equal(np.asarray(state["w"]), np.arange(600.0) * 2)
    assert len(warned) == 2 and "WARNING: epoch 3" in warned[0] and os.path.join(d, "3") in warned[0]
    assert "trying epoch 2" in warned[0] and "\n" not in warned[0] and len(warned[0]) < 400
    assert "See full TensorStore details" not in warned[0]  # the root cause, not Orbax's wrapper
    # the damaged epoch is set aside, not deleted, and the resumed run can save that epoch again
    assert ck.steps() == [1, 2] and os.path.isdir(os.path.join(d, "unrestorable", "3"))
    ck.save(3, _state(3), {"evals": [3]})
    assert ck.latest() == 3 and int(ck.restore(_state(0))[0]["epoch"]) == 3
    ck.close()
    assert noise() == []


def test_damaged_checkpoint_metadata_alone_restores_quietly(tmp_path, noise):
    """Orbax reads _CHECKPOINT_METADATA when it lists the checkpoints (and logs a damaged one at length);
    the state itself restores."""
    d = str(tmp_path / "checkpoints")
    ck = TrainCheckpoints(d, keep=3)
    for e in (1, 2):
        ck.save(e, _state(e), {"evals": [e]})
    ck.close()
    _cut(os.path.join(d, "2", "_CHECKPOINT_METADATA"))
    warned = []
    ck = TrainCheckpoints(d, keep=3, warn=warned.append)
    assert int(ck.restore(_state(0))[0]["epoch"]) == 2 and warned == []
    ck.close()
    assert noise() == []


def test_no_checkpoint_restoring_is_a_clean_error(tmp_path, noise):
    d = str(tmp_path / "checkpoints")
    ck = TrainCheckpoints(d, keep=3)
    for e in (1, 2):
        ck.save(e, _state(e), {"evals": [e]})
    ck.close()
    DAMAGE["data file cut in half"](os.path.join(d, "2"))
    DAMAGE["_METADATA cut short"](os.path.join(d, "1"))
    warned = []
    ck = TrainCheckpoints(d, keep=3, warn=warned.append)
    with pytest.raises(CheckpointError, match=f"no checkpoint in {d} restores") as e:
        ck.restore(_state(0))
    assert isinstance(e.value, ValueError)  # the CLI's "error: ..." path, exit 2
    assert len(warned) == 2 and "no earlier checkpoint is kept" in warned[1]
    assert ck.steps() == [1, 2] and not os.path.exists(os.path.join(d, "unrestorable"))  # nothing moved
    ck.close()
    assert noise() == []


_ALL_DAMAGED = """
import glob, os, sys
import jax.numpy as jnp
import t2vla_jax
from t2vla_jax.checkpoint import CheckpointError, TrainCheckpoints
state = lambda e: {f"w{i}": jnp.arange(1000.0) * e + i for i in range(16)}  # many reads left pending
kept = []
for d in sys.argv[1:]:
    ck = TrainCheckpoints(d)
    for e in (1, 2):
        ck.save(e, state(e), {})
    ck.close()
    for f in glob.glob(os.path.join(d, "*", "state", "**", "d", "*"), recursive=True):
        os.truncate(f, os.path.getsize(f) // 2)
    kept.append(TrainCheckpoints(d))  # still open at exit, as in a run that stops on the error
    try:
        kept[-1].restore(state(0))
    except CheckpointError as e:
        print("refused:", e)
"""


def test_failed_restores_leave_the_console_quiet_to_the_end(tmp_path):
    """Orbax's abandoned reads report themselves as late as interpreter exit, and not every time (three
    folders: without the muting, some report in every run seen): only a new process shows it."""
    dirs = [str(tmp_path / n / "checkpoints") for n in "abc"]
    r = subprocess.run([sys.executable, "-c", _ALL_DAMAGED, *dirs], capture_output=True, text=True, timeout=300,
                       env=dict(os.environ, JAX_PLATFORMS="cpu"), cwd=ROOT)
    assert r.returncode == 0 and r.stdout.count("refused: no checkpoint in") == 3, r.stderr[-2000:]
    assert r.stdout.count("[checkpoint] WARNING") == 6 and r.stderr.strip() == "", r.stderr[-2000:]


# -------------------------------------------------------------------------------------------------
def test_calibrate_refuses_an_unknown_suite_before_opening_its_log(tmp_path):
    env = dict(os.environ, JAX_PLATFORMS="cpu")
    r = subprocess.run([sys.executable, "-m", "t2vla_jax.calibrate", "--suites", "nosuch"], capture_output=True,
                       text=True, timeout=300, cwd=tmp_path, env=env)
    assert r.returncode == 2
    msg = _short(r.stderr, most=1)
    assert "nosuch" in msg and all(s in msg for s in ("spatial", "object", "goal", "long"))
    assert not (tmp_path / "bases").exists()  # the default --out, no calibration.log in it
    r = subprocess.run([sys.executable, "-m", "t2vla_jax.calibrate", "--suites", "goal", "--tasks", "fly",
                        "--out", "o"], capture_output=True, text=True, timeout=300, cwd=tmp_path, env=env)
    assert r.returncode == 2 and "fly" in _short(r.stderr, most=1) and not (tmp_path / "o").exists()

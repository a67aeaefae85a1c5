"""Kill a real ``python -m t2vla_jax.train`` ttrl run with SIGKILL after a checkpoint, resume it, and check
that it ends with the same parameters and metrics as a run that was never interrupted."""

import json
import os
import signal
import subprocess
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import t2vla_jax  # noqa: F401
from t2vla_jax import checkpoint
from t2vla_jax.actions import ActionStats
from t2vla_jax.config import load_config
from t2vla_jax.policies import make_policy
from t2vla_jax.runlog import read_jsonl

EPOCHS = 6
_SPEC = {"image": ((32, 32, 3), jnp.uint8), "proprio": ((6,), jnp.float32), "instruction": ((20,), jnp.int32)}


@pytest.fixture(scope="module")
def setup(tmp_path_factory):
    root = tmp_path_factory.mktemp("resume")
    cfg = load_config(None, [])
    policy = make_policy(cfg.policy)
    params = policy.init(jax.random.PRNGKey(0), _SPEC)
    acts = np.random.default_rng(0).uniform(-1, 1, (256, 7))
    acts[:, 3:5] = 0
    meta = {"policy": cfg.to_dict()["policy"], "action_stats": ActionStats.from_actions(acts).to_json()}
    checkpoint.save_policy(str(root / "base"), params, meta)
    overrides = ["stage=ttrl", "progress=false", "env.tasks=[press_button, open_drawer]", "env.max_steps=16",
                 f"ttrl.epochs={EPOCHS}", "ttrl.groups=2", "ttrl.group_size=2", "ttrl.minibatches=1", "ttrl.checkpoint_every=1",
                 "ttrl.keep_checkpoints=2", "eval.inits=2", "eval.every=3", "eval.videos=0",
                 f"ttrl.base={root / 'base'}", "ttrl.lr=1e-3"]
    # restarts are what these tests exercise, so every process of the module shares one compilation cache
    env = dict(os.environ, JAX_COMPILATION_CACHE_DIR=str(root / "xla_cache"))
    env.pop("T2VLA_NO_COMPILE_CACHE", None)
    return root, overrides, env


def _cmd(overrides, run_dir, *extra):
    return [sys.executable, "-m", "t2vla_jax.train", "--config", "configs/default.yaml", *overrides,
            f"run_dir={run_dir}", *extra]


def _finished_checkpoints(ck_dir):
    if not os.path.isdir(ck_dir):
        return []
    return sorted(int(d) for d in os.listdir(ck_dir) if d.isdigit())


def _rows(run_dir):
    return [{k: v for k, v in r.items() if k != "epoch_s"} for r in read_jsonl(os.path.join(run_dir, "metrics.jsonl"))]


@pytest.fixture(scope="module")
def uninterrupted(setup):
    """The run that is never killed: its folder, and its console."""
    root, overrides, env = setup
    full = root / "full"
    r = subprocess.run(_cmd(overrides, full), env=env, capture_output=True, text=True, timeout=900)
    assert r.returncode == 0, r.stderr[-3000:]
    return full, r.stdout


def _final_states(overrides, *run_dirs):
    """The last TrainState of each run folder, restored into the trainer's own structure, and the base's."""
    from envs.env import make_suite
    from t2vla_jax.ttrl import Trainer

    cfg = load_config("configs/default.yaml", overrides)
    policy = make_policy(cfg.policy)
    meta = checkpoint.load_policy_meta(cfg.base_dir)
    params = checkpoint.load_policy(cfg.base_dir, policy.init(jax.random.PRNGKey(1), _SPEC))
    tr = Trainer(cfg, make_suite("goal", tasks=cfg.env.tasks)[0], policy, ActionStats.from_json(meta["action_stats"]))
    like = tr.init_state(params, cfg.seed)
    out = []
    for d in run_dirs:
        ck = checkpoint.TrainCheckpoints(str(d / "checkpoints"))
        assert ck.latest() == EPOCHS, (d, ck.steps())
        out.append(ck.restore(like))
        ck.close()
    return out, params


def _assert_same_state(a, b):
    for x, y in zip(jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b), strict=True):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))


def test_the_uninterrupted_run_leaves_its_folder_and_refuses_a_fresh_run_into_it(setup, uninterrupted):
    root, overrides, env = setup
    full, stdout = uninterrupted
    # the run folder: resolved config, evaluations, TensorBoard events, plots, the before/after table
    for rel in ("config.yaml", "result.json", "eval/epoch_0000.json", "eval/epoch_0006.md",
                "plots/learning_curves.png", "plots/confidence_vs_success.png", "confidence_vs_success.json",
                "checkpoints/fingerprint.json"):
        assert (full / rel).exists(), rel
    assert any(f.startswith("events.out.tfevents") for f in os.listdir(full / "tb" / "ttrl"))
    assert "| before | 0 |" in stdout and "| after | 6 |" in stdout
    def bare(constant):  # NaN / Infinity are not JSON; an undefined statistic is written as null
        raise AssertionError(f"result.json holds a bare {constant}")

    assert json.loads((full / "result.json").read_text(), parse_constant=bare)["epochs"] == EPOCHS
    # a fresh run into the finished folder is refused before it starts
    r = subprocess.run(_cmd(overrides, full), env=env, capture_output=True, text=True, timeout=900)
    assert r.returncode == 2 and "overwrite=true" in r.stderr, r.stderr[-3000:]


def _tree_digest(folder) -> dict:
    import hashlib

    return {os.path.relpath(os.path.join(d, n), folder): hashlib.sha1(open(os.path.join(d, n), "rb").read()).hexdigest()
            for d, _, names in os.walk(folder) for n in names}


def test_resume_with_every_checkpoint_damaged_stops_naming_the_folder(setup, uninterrupted):
    """Each kept checkpoint's largest data file cut in half: resume=true stops with exit 2 and a short
    message naming the checkpoints folder, and no file of the run is changed."""
    import glob
    import shutil

    root, overrides, env = setup
    run_dir = root / "damaged"
    shutil.copytree(uninterrupted[0], run_dir)
    kept = _finished_checkpoints(run_dir / "checkpoints")
    assert len(kept) == 2
    for e in kept:
        data = glob.glob(str(run_dir / "checkpoints" / str(e) / "state" / "**" / "d" / "*"), recursive=True)
        biggest = max(data, key=os.path.getsize)
        os.truncate(biggest, os.path.getsize(biggest) // 2)
    before = _tree_digest(run_dir)
    r = subprocess.run(_cmd(overrides, run_dir, "resume=true"), env=env, capture_output=True, text=True, timeout=900)
    assert r.returncode == 2, r.stderr[-3000:]
    lines = r.stderr.strip().splitlines()
    assert len(lines) <= 3 and str(run_dir / "checkpoints") in r.stderr and "restores" in r.stderr, r.stderr[-3000:]
    after = _tree_digest(run_dir)
    assert {k: v for k, v in after.items() if k in before} == before  # new files at most (the attempt's config)
    assert all(k.startswith("config.attempt") for k in set(after) - set(before)), set(after) - set(before)


# The trainer's CLI with every checkpoint write held open for a moment (a sleep before Orbax renames the
# finished temporary folder into place), so that a kill can be aimed inside a write. The harness slows
# the save; nothing in the library knows about it.
_SLOW_SAVES = r"""
import asyncio, sys
from orbax.checkpoint._src.path import atomicity
finalize = atomicity.AtomicRenameTemporaryPath.finalize

async def slow_finalize(self, *a, **k):
    await asyncio.sleep(0.4)
    return await finalize(self, *a, **k)

atomicity.AtomicRenameTemporaryPath.finalize = slow_finalize
from t2vla_jax.train import main
sys.exit(main(sys.argv[1:]))
"""


def _temporary(ck_dir) -> set:
    """Orbax writes a checkpoint into a temporary folder ("<epoch>.orbax-checkpoint-tmp-...") first. (Only
    those: the fingerprint's own "fingerprint.json.tmp" lives for a moment at the start, and a kill aimed
    at it would land before any checkpoint write.)"""
    return {n for n in os.listdir(ck_dir) if ".orbax-checkpoint-tmp" in n} if os.path.isdir(ck_dir) else set()


def test_runs_killed_at_random_points_resume_to_the_same_result(setup, uninterrupted):
    """Fault injection: the run is SIGKILLed twice, once inside a checkpoint write and once at a random
    moment after a new checkpoint (compiling, training, evaluating or saving), resumed each time, and ends
    with the uninterrupted run's metrics, line by line, and its TrainState, bit for bit. (Each attempt is a
    new process that traces its programs again, ~30 s on a 2-core CPU, hence two kills, not more.)"""
    import random

    root, overrides, env = setup
    full, _ = uninterrupted
    run_dir, ck_dir = root / "faults", root / "faults" / "checkpoints"
    rng = random.Random(0)
    plan = ["in a write", "at random"]
    kills = []  # (how, finished checkpoints when killed, a temporary folder left behind)
    first_config = None  # the first attempt's config.yaml, read once it exists
    for attempt in range(len(plan) + 1):
        cmd = [sys.executable, "-c", _SLOW_SAVES, *_cmd(overrides, run_dir)[3:]] + (["resume=true"] if attempt else [])
        if attempt == len(plan):
            r = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=900)
            assert r.returncode == 0, r.stderr[-3000:]
            assert f"resumed from epoch {max(kills[-1][1])}" in r.stdout
            break
        p = subprocess.Popen(cmd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
        how, finished, stale = plan[attempt], _finished_checkpoints(ck_dir), _temporary(ck_dir)
        deadline = time.time() + 600
        if how == "in a write":  # a write of this attempt has begun
            while time.time() < deadline and p.poll() is None and not _temporary(ck_dir) - stale:
                time.sleep(0.01)
            time.sleep(rng.uniform(0.0, 0.2))  # inside the 0.4 s hold before the rename
        else:
            while time.time() < deadline and p.poll() is None and _finished_checkpoints(ck_dir) == finished:
                time.sleep(0.01)
            time.sleep(rng.uniform(0.0, 1.0))
        assert p.poll() is None, f"attempt {attempt} ended before its kill ({how}): " + p.stderr.read()[-2000:]
        p.kill()
        p.wait()
        kills.append((how, _finished_checkpoints(ck_dir), bool(_temporary(ck_dir) - stale)))
        assert not (run_dir / "result.json").exists(), kills
        first_config = first_config or (run_dir / "config.yaml").read_text()
    # every planned kill landed before the end, and at least one inside a write (its temporary folder stayed)
    assert len(kills) == len(plan) and all(e < EPOCHS for e in kills[-1][1]), kills
    assert any(how == "in a write" and left for how, _, left in kills), kills
    # the first attempt's config stays; each later attempt's is beside it
    assert (run_dir / "config.yaml").read_text() == first_config
    assert all((run_dir / f"config.attempt{i}.yaml").exists() for i in range(2, len(plan) + 2))
    # the same metrics, line by line, and the same final TrainState (params, optimiser, pool, KL, RNG)
    assert _rows(run_dir) == _rows(full)
    [(sa, ha), (sb, hb)], params = _final_states(overrides, full, run_dir)
    assert ha == hb and int(sa.epoch) == EPOCHS
    _assert_same_state(sa, sb)
    # and training did move the policy away from the base
    assert any(not np.array_equal(np.asarray(x), np.asarray(y))
               for x, y in zip(jax.tree_util.tree_leaves(sa.params), jax.tree_util.tree_leaves(params)))


def test_non_finite_stops_the_run_cleanly(setup):
    """A base policy with NaN weights: the run stops at once with exit code 3, names the cause and saves
    no checkpoint of the bad epoch (same shapes as above, so the compiled programs come from the cache)."""
    root, overrides, env = setup
    base = checkpoint.load_policy(str(root / "base"), make_policy(load_config(None, []).policy).init(
        jax.random.PRNGKey(0), _SPEC))
    meta = checkpoint.load_policy_meta(str(root / "base"))
    checkpoint.save_policy(str(root / "nan_base"), jax.tree_util.tree_map(lambda x: x * np.nan, base), meta)
    over = [o for o in overrides if not o.startswith("ttrl.base=")] + [f"ttrl.base={root / 'nan_base'}"]
    run_dir = root / "nan"
    r = subprocess.run(_cmd(over, run_dir), env=env, capture_output=True, text=True, timeout=900)
    assert r.returncode == 3, r.stderr[-3000:]
    assert "non-finite" in r.stderr and "epoch 0" in r.stderr
    assert _finished_checkpoints(run_dir / "checkpoints") == []


# A process that saves epochs 1 and 2 of a small state, then SIGKILLs itself inside the save of epoch 3:
# "arrays" once the state's array files are committed (before its metadata is written), "finalize" with
# every file of epoch 3 written but not yet renamed into place.
_KILLED_SAVE = r"""
import asyncio, os, signal, sys
import numpy as np
import t2vla_jax
from t2vla_jax.checkpoint import TrainCheckpoints
import orbax.checkpoint as ocp
from orbax.checkpoint._src.path import atomicity
from orbax.checkpoint._src.handlers import base_pytree_checkpoint_handler

directory, where = sys.argv[1], sys.argv[2]
state = lambda e: {"w": np.full((64, 64), float(e), np.float32), "epoch": np.array(e, np.int32)}
ck = TrainCheckpoints(directory, keep=3)
for e in (1, 2):
    ck.save(e, state(e), {"evals": [{"epoch": e}]})

def die(*a, **k):
    os.kill(os.getpid(), signal.SIGKILL)

async def arrays_written(*a, **k):
    # the state's array files are committed; its metadata, the host item and the rename are not
    die()

if where == "arrays":
    base_pytree_checkpoint_handler.BasePyTreeCheckpointHandler._write_metadata_after_commits = arrays_written
else:
    atomicity.AtomicRenameTemporaryPath.finalize = die
print("saving 3", flush=True)
ck.save(3, state(3), {"evals": [{"epoch": 3}]})
print("epoch 3 saved", flush=True)
"""


@pytest.mark.parametrize("where", ["arrays", "finalize"])
def test_kill_during_a_checkpoint_save_keeps_the_last_good_one(tmp_path, where):
    directory = str(tmp_path / "checkpoints")
    r = subprocess.run([sys.executable, "-c", _KILLED_SAVE, directory, where], capture_output=True, text=True,
                       timeout=300, env=dict(os.environ, JAX_PLATFORMS="cpu"))
    assert r.returncode == -signal.SIGKILL, r.stderr[-3000:]
    assert "saving 3" in r.stdout and "epoch 3 saved" not in r.stdout
    left = sorted(os.listdir(directory))
    partial = [n for n in left if n.startswith("3.")]  # epoch 3's unfinished folder, with some files in it
    assert "3" not in left and partial and any(f for _, _, f in os.walk(os.path.join(directory, partial[0]))), left

    like = {"w": np.zeros((64, 64), np.float32), "epoch": np.array(0, np.int32)}
    ck = checkpoint.TrainCheckpoints(directory, keep=3, warn=pytest.fail)  # no fallback is needed
    assert ck.steps() == [1, 2]
    state, host = ck.restore(like)
    assert host == {"evals": [{"epoch": 2}]} and int(state["epoch"]) == 2
    np.testing.assert_array_equal(np.asarray(state["w"]), np.full((64, 64), 2.0, np.float32))
    # the run goes on: epoch 3 saves over the remains of the killed save and restores
    ck.save(3, {"w": np.full((64, 64), 3.0, np.float32), "epoch": np.array(3, np.int32)}, {"evals": [{"epoch": 3}]})
    assert ck.steps() == [1, 2, 3]
    state, host = ck.restore(like)
    assert host == {"evals": [{"epoch": 3}]} and int(state["epoch"]) == 3
    ck.close()

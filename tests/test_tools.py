"""The calibration's selection rules and index, and the run-comparison script (no compilation)."""

import functools
import json
import os
import subprocess
import sys

import pytest

from t2vla_jax.calibrate import _pick, stop_training, write_index

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def test_pick_keeps_first_checkpoint_inside_band_else_closest():
    curve = [{"steps": 500, "success": 0.3}, {"steps": 1000, "success": 0.85}, {"steps": 1500, "success": 0.9}]
    assert _pick(curve, (0.8, 0.92))["steps"] == 1000
    below = [{"steps": 500, "success": 0.3}, {"steps": 1000, "success": 0.6}, {"steps": 1500, "success": 0.5}]
    assert _pick(below, (0.8, 0.92))["steps"] == 1000
    above = [{"steps": 500, "success": 0.99}, {"steps": 1000, "success": 0.95}]
    assert _pick(above, (0.8, 0.92))["steps"] == 1000


@pytest.mark.parametrize("success,n_evals,stop", [
    (0.5, 1, False),   # below the band: keep training
    (0.85, 1, True),   # inside: the pick is fixed
    (0.95, 1, False),  # above at the first evaluation: a later one may fall inside
    (0.95, 2, True),   # above after that: more training moves away
])
def test_stop_training(success, n_evals, stop):
    assert stop_training(success, (0.8, 0.92), n_evals) is stop


def _fake_base(folder, suite, regime, rate, steps, speed_range=None):
    os.makedirs(folder)
    demos = {"per_task": 50, "seed": 0, "episodes": 500}
    if speed_range is not None:
        demos["speed_range"] = speed_range
    with open(os.path.join(folder, "policy.json"), "w") as f:
        json.dump({"suite": suite, "regime": regime, "demos": demos}, f)
    with open(os.path.join(folder, "eval.json"), "w") as f:
        json.dump({"overall": {"rate": rate, "ci95": [rate - 0.04, rate + 0.04]}}, f)
    with open(os.path.join(folder, "calibration.json"), "w") as f:
        json.dump({"chosen_steps": steps, "band": [0.8, 0.92], "curve": [{"steps": steps, "success": rate}]}, f)


def test_write_index_reads_every_base_folder(tmp_path):
    _fake_base(tmp_path / "spatial_discrete_full", "spatial", "discrete_full", 0.666, 5000, [0.9, 1.0])
    _fake_base(tmp_path / "object_discrete_full", "object", "discrete_full", 0.4, 1000)  # before the pace option
    os.makedirs(tmp_path / "not_a_base")
    index = write_index(str(tmp_path))
    with open(tmp_path / "bases.json") as f:
        assert json.load(f) == index
    assert set(index) == {"spatial", "object"}
    assert index["spatial"]["discrete_full"]["success"] == 0.666
    assert index["spatial"]["discrete_full"]["speed_range"] == [0.9, 1.0]
    assert index["object"]["discrete_full"]["speed_range"] == [0.55, 1.0]
    assert index["object"]["discrete_full"]["steps"] == 1000


def test_shipped_bases_index_matches_their_folders(tmp_path):
    with open(os.path.join(ROOT, "bases", "bases.json")) as f:
        shipped = json.load(f)
    folders = [d for d in os.listdir(os.path.join(ROOT, "bases")) if os.path.isdir(os.path.join(ROOT, "bases", d))]
    assert sorted(f"{s}_{r}" for s in shipped for r in shipped[s]) == sorted(folders)


def _fake_run(folder, evals, train_success):
    os.makedirs(os.path.join(folder, "eval"))
    with open(os.path.join(folder, "metrics.jsonl"), "w") as f:
        f.write(json.dumps({"epoch": 0, "eval_success": evals[0]}) + "\n")
        for e, ts in enumerate(train_success, 1):
            f.write(json.dumps({"epoch": e, "loss": 0.1, "train_success": ts, "reward": 0.5, "confidence": -1.3,
                                "kl": 0.001 * e}) + "\n")
    for i, rate in enumerate(evals):
        with open(os.path.join(folder, "eval", f"epoch_{10 * i:04d}.json"), "w") as f:
            json.dump({"overall": {"rate": rate, "ci95": [rate - 0.05, rate + 0.05]}}, f)


def test_compare_runs_plots_and_tabulates(tmp_path):
    _fake_run(tmp_path / "a", [0.6, 0.5], [0.2] * 10 + [0.3] * 10)
    _fake_run(tmp_path / "b", [0.6, 0.7], [0.25] * 20)
    out = tmp_path / "fig.png"
    res = subprocess.run([sys.executable, os.path.join(ROOT, "scripts", "compare_runs.py"), "--out", str(out),
                          f"A={tmp_path / 'a'}", f"B={tmp_path / 'b'}"], capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stderr
    assert out.stat().st_size > 10_000
    assert "| A | 10 | 50.0% | [45.0, 55.0] | 20.0% / 30.0% |" in res.stdout
    assert "| B | 10 | 70.0% |" in res.stdout
    bad = subprocess.run([sys.executable, os.path.join(ROOT, "scripts", "compare_runs.py"), "--out", str(out),
                          str(tmp_path / "a")], capture_output=True, text=True, timeout=120)
    assert bad.returncode != 0 and "LABEL=RUN_FOLDER" in bad.stderr


@functools.lru_cache(maxsize=None)
def _jitted_policy(policy_items: tuple):
    """One policy object and one jitted greedy per policy config, so bases sharing a config (the three
    discrete ones) share one compile."""
    import jax

    from t2vla_jax.config import PolicyConfig
    from t2vla_jax.policies import make_policy

    policy = make_policy(PolicyConfig(**dict(policy_items)))
    return policy, jax.jit(policy.greedy)


@pytest.mark.parametrize("name", sorted(d for d in os.listdir(os.path.join(ROOT, "bases"))
                                        if os.path.isdir(os.path.join(ROOT, "bases", d))))
def test_shipped_base_loads_and_acts(name):
    """A shipped base restores into a freshly initialised policy of its recorded config and its greedy
    chunk is finite and inside the normalised range (no environment, so no MJX compile)."""
    import jax
    import jax.numpy as jnp
    import numpy as np

    from envs.env import observation_spec
    from envs.tokenizer import MAX_TOKENS
    from t2vla_jax import checkpoint
    from t2vla_jax.actions import ActionStats

    path = os.path.join(ROOT, "bases", name)
    meta = checkpoint.load_policy_meta(path)
    assert f"{meta['suite']}_{meta['regime']}" == name
    policy, greedy = _jitted_policy(tuple(sorted(meta["policy"].items())))
    s = meta["image_size"]
    like = policy.init(jax.random.PRNGKey(1), observation_spec(s))
    params = checkpoint.load_policy(path, like)
    assert jax.tree_util.tree_structure(params) == jax.tree_util.tree_structure(like)
    assert any(not np.array_equal(a, b) for a, b in zip(jax.tree_util.tree_leaves(params), jax.tree_util.tree_leaves(like)))
    ActionStats.from_json(meta["action_stats"])
    obs = {"image": jnp.zeros((2, s, s, 3), jnp.uint8), "proprio": jnp.zeros((2, 6)),
           "instruction": jnp.ones((2, MAX_TOKENS), jnp.int32)}
    chunk = np.asarray(greedy(params, obs))
    assert chunk.shape == (2, meta["policy"]["horizon"], 7)
    assert np.isfinite(chunk).all() and np.abs(chunk).max() <= 1.0 + 1e-5

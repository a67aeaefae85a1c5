"""The calibration's selection rules and index, and the run-comparison script (no compilation)."""

import functools
import glob
import json
import os
import subprocess
import sys

import numpy as np
import pytest

from t2vla_jax.bases import write_index
from t2vla_jax.calibrate import _pick, paired_counts, progress_every, stop_reason, stop_training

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
    assert stop_training([success], (0.8, 0.92), n_evals) is stop


@pytest.mark.parametrize("rates,n_evals,stop", [
    ((0.5, 0.85), 1, True),    # one rule inside: the pick is fixed at this checkpoint
    ((0.95, 0.5), 2, False),   # one above, one below: the lower rule may still enter the band
    ((0.95, 0.97), 2, True),   # every rule above
    ((0.5, 0.6), 3, False),
])
def test_stop_training_over_several_decoding_rules(rates, n_evals, stop):
    assert stop_training(rates, (0.8, 0.92), n_evals) is stop


@pytest.mark.parametrize("success, step, now, why", [
    (0.85, 3000, 0.0, "band"),      # inside the band: stop, whatever the clock says
    (0.85, 3000, 99.0, "band"),
    (0.50, 3000, 99.0, "budget"),   # past the deadline before the schedule's end
    (0.50, 3000, 0.0, None),        # go on
    (0.50, 12000, 99.0, None),      # the schedule is done: the caller records "schedule"
])
def test_stop_reason_says_whether_the_budget_cut_the_run(success, step, now, why):
    assert stop_reason([success], (0.8, 0.92), 2, step, 12000, now, deadline=10.0) == why


def test_pick_over_rules_keeps_the_earliest_checkpoint_any_rule_puts_in_band():
    curve = [{"steps": 500, "decode": "argmax", "success": 0.5}, {"steps": 500, "decode": "mean", "success": 0.7},
             {"steps": 1000, "decode": "argmax", "success": 0.6}, {"steps": 1000, "decode": "mean", "success": 0.84},
             {"steps": 1500, "decode": "argmax", "success": 0.81}, {"steps": 1500, "decode": "mean", "success": 0.9}]
    assert _pick(curve, (0.8, 0.92)) == curve[3]


def test_paired_counts_against_the_chosen_rule():
    import numpy as np
    mean = np.array([1, 1, 0, 0, 1], bool)
    argmax = np.array([1, 0, 1, 0, 0], bool)
    assert paired_counts({"argmax": argmax, "mean": mean}, "mean") == {"argmax": {"won": 1, "lost": 2}}


def _fake_base(folder, suite, regime, rate, steps, speed_range=None, policy=None, schedule_steps=None, seed=0):
    os.makedirs(folder)
    demos = {"per_task": 50, "seed": seed, "episodes": 500}
    if speed_range is not None:
        demos["speed_range"] = speed_range
    policy = policy or {"kind": regime.split("_")[0]}
    with open(os.path.join(folder, "policy.json"), "w") as f:
        sft = {"steps": steps} if schedule_steps is None else {"steps": steps, "schedule_steps": schedule_steps}
        json.dump({"suite": suite, "regime": regime, "demos": demos, "policy": policy, "sft": sft}, f)
    with open(os.path.join(folder, "eval.json"), "w") as f:
        json.dump({"overall": {"rate": rate, "ci95": [rate - 0.04, rate + 0.04]}}, f)
    with open(os.path.join(folder, "calibration.json"), "w") as f:
        json.dump({"chosen_steps": steps, "band": [0.8, 0.92], "curve": [{"steps": steps, "success": rate}]}, f)


def test_write_index_reads_every_base_folder(tmp_path):
    _fake_base(tmp_path / "spatial_discrete_full", "spatial", "discrete_full", 0.852, 5000, [0.9, 1.0],
               {"kind": "discrete", "decode": "mean", "size": "base"}, schedule_steps=6000, seed=2)
    _fake_base(tmp_path / "object_discrete_full", "object", "discrete_full", 0.4, 1000)  # before the pace option
    _fake_base(tmp_path / "goal_flow_fewshot", "goal", "flow_fewshot", 0.5, 1000)
    os.makedirs(tmp_path / "not_a_base")
    index = write_index(str(tmp_path))
    with open(tmp_path / "bases.json") as f:
        assert json.load(f) == index
    assert set(index) == {"spatial", "object", "goal"}
    assert index["spatial"]["discrete_full"]["success"] == 0.852
    # the greedy rule each base was evaluated with: argmax before the option existed, none for flow
    assert index["spatial"]["discrete_full"]["decode"] == "mean"
    assert index["object"]["discrete_full"]["decode"] == "argmax"
    assert index["goal"]["flow_fewshot"]["decode"] is None
    # why SFT stopped, where the base records it
    assert index["spatial"]["discrete_full"]["stopped"] is None
    # the backbone size, where the base records it
    assert (index["spatial"]["discrete_full"]["size"], index["object"]["discrete_full"]["size"]) == ("base", None)
    # the seed each base was made with (calibrate's --seed)
    assert (index["spatial"]["discrete_full"]["seed"], index["object"]["discrete_full"]["seed"]) == (2, 0)
    assert index["spatial"]["discrete_full"]["speed_range"] == [0.9, 1.0]
    assert index["object"]["discrete_full"]["speed_range"] == [0.55, 1.0]
    assert index["object"]["discrete_full"]["steps"] == 1000
    # the SFT schedule's length, where the base records it
    assert index["spatial"]["discrete_full"]["schedule_steps"] == 6000
    assert index["object"]["discrete_full"]["schedule_steps"] is None
    # what the policy sees: 32-pixel images without keypoints unless the base records otherwise
    assert (index["object"]["discrete_full"]["image_size"], index["object"]["discrete_full"]["keypoints"]) == (32, 0)
    assert index["object"]["discrete_full"]["augment_px"] == 2  # the shift every base had before the option


def test_write_index_keeps_both_state_sets_of_an_unchanged_base(tmp_path):
    """The selection/evaluation records (experiments.record_base_sets) survive a rebuild of the index, but
    not for a base that was remade since (other steps or success)."""
    _fake_base(tmp_path / "spatial_discrete_1shot", "spatial", "discrete_1shot", 0.25, 1500)
    _fake_base(tmp_path / "goal_discrete_1shot", "goal", "discrete_1shot", 0.28, 1500)
    index = write_index(str(tmp_path))
    sets = {"selection": {"success": 0.26}, "evaluation": {"success": 0.25}}
    index["spatial"]["discrete_1shot"].update(sets)
    index["goal"]["discrete_1shot"].update(sets)
    with open(tmp_path / "bases.json", "w") as f:
        json.dump(index, f)
    with open(tmp_path / "goal_discrete_1shot" / "eval.json", "w") as f:  # goal's base was remade
        json.dump({"overall": {"rate": 0.3, "ci95": [0.26, 0.34]}}, f)
    again = write_index(str(tmp_path))
    assert again["spatial"]["discrete_1shot"]["selection"] == {"success": 0.26}
    assert "selection" not in again["goal"]["discrete_1shot"]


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
    res = subprocess.run([sys.executable, "-m", "experiments.compare_runs", "--out", str(out),
                          f"A={tmp_path / 'a'}", f"B={tmp_path / 'b'}"], capture_output=True, text=True, timeout=120, cwd=ROOT)
    assert res.returncode == 0, res.stderr
    assert out.stat().st_size > 10_000
    assert "| A | 10 | 50.0% | [45.0, 55.0] | 20.0% / 30.0% |" in res.stdout
    assert "| B | 10 | 70.0% |" in res.stdout
    bad = subprocess.run([sys.executable, "-m", "experiments.compare_runs", "--out", str(out),
                          str(tmp_path / "a")], capture_output=True, text=True, timeout=120, cwd=ROOT)
    assert bad.returncode != 0 and "LABEL=RUN_FOLDER" in bad.stderr


def test_arms_report_pairs_arms_episode_by_episode():
    import numpy as np

    from experiments.arms_report import paired, paired_difference, summarize, unpaired_difference, unpaired_from_counts

    rng = np.random.default_rng(0)
    base = rng.random(100) < 0.3
    # the arm succeeds wherever the reference does and on 10 more episodes: a paired difference of exactly
    # +10 points whose interval excludes 0, though the two arms' Wilson intervals would overlap
    ref_last = base | (rng.random(100) < 0.2)
    gain = np.flatnonzero(~ref_last)[:10]
    arm_last = ref_last.copy()
    arm_last[gain] = True
    bits = lambda x: "".join("1" if v else "0" for v in x)  # noqa: E731

    def run(last):  # the sampled outcomes: the greedy ones mirrored, so the sampled difference is their opposite
        evals = [{"epoch": 0, "greedy": base.mean(), "greedy_ci95": [0, 1], "states": "evaluation", "outcomes": bits(base),
                  "sampled_outcomes": bits(~base)},
                 {"epoch": 10, "greedy": last.mean(), "greedy_ci95": [0, 1], "states": "evaluation", "outcomes": bits(last),
                  "sampled_outcomes": bits(~last)}]
        return {"evals": evals, "curves": {}, "epochs_done": 10, "suite": "spatial", "mode": "x", "base": "b"}

    arms = summarize({"ref_s0": run(ref_last), "arm_s0": run(arm_last), "arm_s1": run(arm_last), "ref_s1": run(ref_last)})
    table = paired(arms, "ref")
    vs_ref = table["arm"]["vs_reference"]["pooled"]
    assert vs_ref["diff"] == pytest.approx(0.10) and vs_ref["ci95"][0] > 0 and vs_ref["seeds"] == 2
    assert table["arm"]["vs_base"]["pooled"]["diff"] == pytest.approx(arm_last.mean() - base.mean())
    assert table["ref"]["vs_reference"] is None
    assert paired(arms, "ref", "sampled_outcomes")["arm"]["vs_reference"]["pooled"]["diff"] == pytest.approx(-0.10)
    # a run stopped before any evaluation after epoch 0 has no "after" to compare
    stopped = run(ref_last)
    stopped["evals"] = stopped["evals"][:1]
    assert paired(summarize({"ref_s0": run(ref_last), "cut_s0": stopped}), "ref")["cut"]["vs_base"] is None
    # resampling seeds widens the interval when the seeds disagree
    a, b = np.ones(100), np.zeros(100)
    agree = paired_difference([(a * 0 + (np.arange(100) < 50), b)] * 2)
    disagree = paired_difference([(a, b), (b, b)])
    assert disagree["ci95"][1] - disagree["ci95"][0] > agree["ci95"][1] - agree["ci95"][0]
    with pytest.raises(SystemExit, match="no arm 'nope'"):
        paired(arms, "nope")
    # without the episodes, the counts alone: the same difference, a wider interval (pairing cancels the
    # episodes both arms share)
    pair = [(arm_last.astype(float), ref_last.astype(float))]
    loose, tight = unpaired_difference(pair), paired_difference(pair)
    assert loose["diff"] == pytest.approx(tight["diff"]) and loose["unpaired"]
    assert loose["ci95"][1] - loose["ci95"][0] > 2 * (tight["ci95"][1] - tight["ci95"][0])
    for name, rate in (("arm", 0.5), ("ref", 0.4)):
        for r in arms[name]["seeds"].values():
            r["evals"][-1].update(sampled=rate, episodes=100)
    counted = unpaired_from_counts(arms, "ref")["arm"]
    assert counted["pooled"]["diff"] == pytest.approx(0.10) and set(counted["per_seed"]) == {"0", "1"}
    # the greedy counts the same way: the difference of the two greedy rates
    greedy = unpaired_from_counts(arms, "ref", "greedy")["arm"]["pooled"]
    assert greedy["diff"] == pytest.approx(arm_last.mean() - ref_last.mean()) and greedy["unpaired"]


def test_arms_report_compares_each_seed_with_its_own_base():
    """Runs of one arm can measure the same base a point or two apart (GPU); a seed whose final interval
    clears its own base's counts as above, one that clears only another seed's base does not."""
    from experiments.arms_report import markdown, summarize

    def run(base, base_ci, last, last_ci):
        evals = [{"epoch": 0, "greedy": base, "greedy_ci95": base_ci, "states": "evaluation"},
                 {"epoch": 16, "greedy": last, "greedy_ci95": last_ci, "states": "evaluation"}]
        return {"evals": evals, "curves": {}, "epochs_done": 16, "suite": "spatial", "mode": "x", "base": "b"}

    arms = summarize({"a_s0": run(0.15, [0.10, 0.20], 0.30, [0.25, 0.35]),
                      "a_s1": run(0.35, [0.30, 0.40], 0.30, [0.25, 0.35])})
    a = arms["a"]
    assert a["base_greedy"] == pytest.approx(0.25) and a["base_greedy_per_seed"] == [0.15, 0.35]
    assert a["seeds_above_base_ci"] == 1 and a["seeds_below_base_ci"] == 0
    assert "25.0% (15.0, 35.0)" in markdown(arms)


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
    s, wrist = meta["image_size"], meta.get("wrist_camera", False)
    like = policy.init(jax.random.PRNGKey(1), observation_spec(s, wrist_camera=wrist))
    params = checkpoint.load_policy(path, like)
    assert jax.tree_util.tree_structure(params) == jax.tree_util.tree_structure(like)
    assert any(not np.array_equal(a, b) for a, b in zip(jax.tree_util.tree_leaves(params), jax.tree_util.tree_leaves(like)))
    ActionStats.from_json(meta["action_stats"])
    obs = {"image": jnp.zeros((2, s, s, 3), jnp.uint8), "proprio": jnp.zeros((2, 6)),
           "instruction": jnp.ones((2, MAX_TOKENS), jnp.int32)}
    if wrist:
        obs["wrist_image"] = jnp.zeros((2, s, s, 3), jnp.uint8)
    chunk = np.asarray(greedy(params, obs))
    assert chunk.shape == (2, meta["policy"]["horizon"], 7)
    assert np.isfinite(chunk).all() and np.abs(chunk).max() <= 1.0 + 1e-5


def _measured(path, base, inits, rows):
    with open(path, "w") as f:
        json.dump({"base": str(base), "suite": "spatial", "inits": inits, "device": "cpu",
                   "rows": [{"mode": m, "rate": sum(e) / len(e), "ci95": [0, 1], "per_episode": e}
                            for m, e in rows.items()]}, f)


def test_set_rule_records_the_rule_and_its_table(tmp_path):
    base = tmp_path / "bases" / "spatial_discrete_full"
    _fake_base(base, "spatial", "discrete_full", 0.5, 5000, [0.9, 1.0], {"kind": "discrete", "size": "small"})
    with open(base / "policy.json") as f:
        meta = json.load(f)
    meta.update(tasks=["a", "b"], sft={"steps": 5000})
    with open(base / "policy.json", "w") as f:
        json.dump(meta, f)
    argmax, mean = [1] * 25 + [0] * 25 + [0] * 50, [1] * 50 + [1] * 40 + [0] * 10
    script = [sys.executable, "-m", "t2vla_jax.bases", "set-rule", "--base", str(base)]

    _measured(tmp_path / "few.json", base, 10, {"greedy argmax": argmax[:20], "greedy mean": mean[:20]})
    res = subprocess.run(script + ["--rule", "mean", "--measured", str(tmp_path / "few.json")],
                         capture_output=True, text=True, timeout=120, cwd=ROOT)
    assert res.returncode != 0 and "all 50" in res.stderr  # a base's table is over every evaluation state

    _measured(tmp_path / "m.json", base, 50, {"greedy argmax": argmax, "greedy mean": mean})
    with open(tmp_path / "m.json") as f:
        run = dict(json.load(f), checkpoint="runs/x:20")
    with open(tmp_path / "run.json", "w") as f:
        json.dump(run, f)
    res = subprocess.run(script + ["--rule", "mean", "--measured", str(tmp_path / "run.json")],
                         capture_output=True, text=True, timeout=120, cwd=ROOT)
    assert res.returncode != 0 and "checkpoint" in res.stderr  # a run's policy is not the base's
    res = subprocess.run(script + ["--rule", "smoothed:2", "--measured", str(tmp_path / "m.json")],
                         capture_output=True, text=True, timeout=120, cwd=ROOT)
    assert res.returncode != 0 and "no row 'greedy smoothed:2'" in res.stderr
    with open(base / "policy.json") as f:
        assert "decode" not in json.load(f)["policy"]  # a refused call writes nothing

    res = subprocess.run(script + ["--rule", "mean", "--measured", str(tmp_path / "m.json")],
                         capture_output=True, text=True, timeout=120, cwd=ROOT)
    assert res.returncode == 0, res.stderr
    with open(base / "policy.json") as f:
        assert json.load(f)["policy"] == {"kind": "discrete", "size": "small", "decode": "mean"}
    with open(base / "eval.json") as f:
        ev = json.load(f)
    assert ev["overall"]["rate"] == 0.9 and ev["tasks"]["a"]["rate"] == 1.0 and ev["tasks"]["b"]["rate"] == 0.8
    with open(tmp_path / "bases" / "bases.json") as f:
        entry = json.load(f)["spatial"]["discrete_full"]
    assert entry["decode"] == "mean" and entry["success"] == 0.9
    with open(base / "calibration.json") as f:
        calib = json.load(f)
    assert calib["curve"] == [{"steps": 5000, "success": 0.5}]  # the measured curve is kept as it was
    assert calib["decode_reevaluation"]["rows"]["greedy argmax"]["rate"] == 0.25

    # --execute K takes the row "greedy RULE exec K" and records policy.execute
    exec4 = [1] * 50 + [1] * 45 + [0] * 5
    _measured(tmp_path / "x.json", base, 50, {"greedy mean exec 8": mean, "greedy mean exec 4": exec4})
    res = subprocess.run(script + ["--rule", "mean", "--execute", "2", "--measured", str(tmp_path / "x.json")],
                         capture_output=True, text=True, timeout=120, cwd=ROOT)
    assert res.returncode != 0 and "no row 'greedy mean exec 2'" in res.stderr
    res = subprocess.run(script + ["--rule", "mean", "--execute", "4", "--measured", str(tmp_path / "x.json")],
                         capture_output=True, text=True, timeout=120, cwd=ROOT)
    assert res.returncode == 0, res.stderr
    with open(base / "policy.json") as f:
        assert json.load(f)["policy"]["execute"] == 4
    with open(tmp_path / "bases" / "bases.json") as f:
        entry = json.load(f)["spatial"]["discrete_full"]
    assert entry["execute"] == 4 and entry["success"] == 0.95


def test_null_decode_takes_the_bases_rule(tmp_path):
    from t2vla_jax.bases import with_base_rules
    from t2vla_jax.config import load_config

    def resolve_decode(cfg):
        return with_base_rules(cfg).policy.decode

    base = tmp_path / "b"
    os.makedirs(base)
    with open(base / "policy.json", "w") as f:
        json.dump({"policy": {"kind": "discrete", "decode": "mean"}}, f)
    assert resolve_decode(load_config(None, ["stage=eval", f"ttrl.base={base}"])) == "mean"
    assert resolve_decode(load_config(None, ["stage=ttrl", f"ttrl.base={base}", "policy.decode=argmax"])) == "argmax"
    # a base that records no rule was evaluated by argmax; the pipeline makes its own base
    with open(base / "policy.json", "w") as f:
        json.dump({"policy": {"kind": "discrete"}}, f)
    assert resolve_decode(load_config(None, ["stage=eval", f"ttrl.base={base}"])) == "argmax"
    assert resolve_decode(load_config(None, ["stage=pipeline"])) == "argmax"


def test_null_execute_takes_the_bases_rule(tmp_path):
    from t2vla_jax.bases import with_base_rules
    from t2vla_jax.config import load_config

    def resolve_execute(cfg):
        return with_base_rules(cfg).policy.execute

    base = tmp_path / "b"
    os.makedirs(base)
    with open(base / "policy.json", "w") as f:
        json.dump({"policy": {"kind": "discrete", "execute": 4}}, f)
    assert resolve_execute(load_config(None, ["stage=ttrl", f"ttrl.base={base}"])) == 4
    assert resolve_execute(load_config(None, ["stage=eval", f"ttrl.base={base}", "policy.execute=8"])) == 8
    with open(base / "policy.json", "w") as f:  # made before the option: whole chunks
        json.dump({"policy": {"kind": "discrete"}}, f)
    assert resolve_execute(load_config(None, ["stage=eval", f"ttrl.base={base}"])) == 8
    assert resolve_execute(load_config(None, ["stage=pipeline"])) == 8


def test_calibrate_refuses_a_bad_image_size_size_or_frame_before_any_work(tmp_path):
    out = subprocess.run([sys.executable, "-m", "t2vla_jax.calibrate", "--image-size", "4", "--out", str(tmp_path / "c")],
                         capture_output=True, text=True, cwd=ROOT)
    assert out.returncode == 2 and "--image-size" in out.stderr and "8..256" in out.stderr
    assert not (tmp_path / "c").exists()
    for flag, bad, allowed in (("--size", "huge", "'base'"), ("--object-frame", "camera", "'gripper'")):
        out = subprocess.run([sys.executable, "-m", "t2vla_jax.calibrate", flag, bad, "--out", str(tmp_path / "c")],
                             capture_output=True, text=True, cwd=ROOT)
        assert out.returncode == 2 and flag in out.stderr and allowed in out.stderr
        assert not (tmp_path / "c").exists()


def test_policy_codec_is_what_a_discrete_base_can_emit():
    """expert_tolerance --codec-base: the gripper goes to its sign (the expert's half-open push grip 0.45
    becomes closed), continuous dimensions land within half a bin of themselves inside the statistics'
    range and are clipped outside it, and constant dimensions take their recorded value."""
    import jax.numpy as jnp
    import numpy as np

    sys.path.insert(0, ROOT)
    from experiments.expert_tolerance import policy_codec

    with open(os.path.join(ROOT, "bases", "goal_discrete_full", "policy.json")) as f:
        meta = json.load(f)
    stats = meta["action_stats"]
    low, high, varies = (np.asarray(stats[k]) for k in ("low", "high", "varies"))
    codec = policy_codec(meta)
    mid = np.where(varies, 0.3 * low + 0.7 * high, low)
    a = jnp.asarray(np.concatenate([mid[:6], [0.45]]), jnp.float32)
    out = np.asarray(codec(a))
    assert out[6] == 1.0 and np.asarray(codec(a.at[6].set(-0.2)))[6] == -1.0
    half_bin = (high - low) / meta["policy"]["n_bins"] / 2
    np.testing.assert_array_less(np.abs(out[:6] - mid[:6]), half_bin[:6] + 1e-6)
    beyond = np.asarray(codec(jnp.asarray(np.concatenate([high[:6] + 0.5, [1.0]]), jnp.float32)))
    assert np.all(beyond[:6][varies[:6]] <= high[:6][varies[:6]] + 1e-6)
    assert np.allclose(beyond[:6][~varies[:6]], low[:6][~varies[:6]])


def test_trace_vs_expert_landing_and_refusal(capsys):
    """The landing point is the first step below the height (-1 if none), and an unknown task is refused
    with the suite's task names before anything is compiled."""
    import numpy as np

    sys.path.insert(0, ROOT)
    from experiments import trace_vs_expert

    ee = np.array([[0, 0, 0.2], [0, 0, 0.07], [0.01, 0.02, 0.05], [0, 0, 0.03]])
    assert trace_vs_expert.landing(ee, 0.06) == 2 and trace_vs_expert.landing(ee, 0.01) == -1
    with pytest.raises(SystemExit):
        trace_vs_expert.main(["--base", os.path.join(ROOT, "bases", "goal_flow_fewshot"), "--task", "fly"])
    assert "push_blue_block_left" in capsys.readouterr().err


def test_plan_progress_pairs_steps_with_clauses_and_flags_an_undone_step():
    """Each plan step of a long task is paired with the clause about its object; an episode whose first
    clause held and then stopped holding is 'undone', and the next object's lift counts only after step 1."""
    import numpy as np

    sys.path.insert(0, ROOT)
    from envs.env import make_suite
    from envs.tasks import PREDICATES
    from experiments import plan_progress

    env, _ = make_suite("long", image_size=8, camera_enabled=False)
    ta = env.task_arrays
    names = [t.name for t in env.suite.tasks]
    t = names.index("red_on_plate_press_button")
    clauses = plan_progress.plan_clauses(ta, t)
    assert len(clauses) == 2
    assert PREDICATES[int(ta["clause_type"][t, clauses[0]])] == "on"
    assert PREDICATES[int(ta["clause_type"][t, clauses[1]])] == "pressed"

    holds = np.zeros((10, 2), bool)
    holds[3:6, 0] = True  # step 1 held from step 3 to 5, then undone
    lift = np.zeros(10)
    lift[1] = 0.05  # the next object raised before step 1 was done: not counted
    r = plan_progress.summarise(holds, np.zeros(10, bool), lift, [0, 1])
    assert r["first_step"] == [3, -1] and r["undone"] and not r["next_lifted"] and not r["success"]
    lift[7] = 0.05
    holds[:, 0] = np.arange(10) >= 3  # kept
    holds[8:, 1] = True
    success = holds.all(-1)
    r = plan_progress.summarise(holds, success, lift, [0, 1])
    assert r["first_step"] == [3, 8] and r["success"] and not r["undone"] and r["next_lifted"]
    assert not r["next_reached"] and r["next_closest_mm"] is None  # no approach given


def test_plan_progress_second_pick_reach_counts_only_after_step_one():
    """The gripper's approach to the second object counts from the step the first step was done: a close
    pass before it is not 'reached'; the summary splits unlifted second picks into grasps and aim errors."""
    import numpy as np

    sys.path.insert(0, ROOT)
    from experiments import plan_progress
    from experiments.base_loading import low_xy_distance

    T = 10
    ee = np.zeros((T, 3)); ee[:, 2] = 0.2  # high above the table
    obj = np.zeros((T, 3)); obj[:, 0] = 0.1
    ee[1] = [0.1, 0.0, 0.03]  # down at the object, before step 1
    ee[6] = [0.13, 0.0, 0.03]  # down 3 cm beside it, after step 1
    approach = low_xy_distance(ee, obj)
    assert np.isinf(approach[0]) and approach[1] == 0.0 and np.isclose(approach[6], 0.03)
    holds = np.zeros((T, 2), bool); holds[4:, 0] = True
    r = plan_progress.summarise(holds, np.zeros(T, bool), np.zeros(T), [0, 1], approach, ee[:, :2] - obj[:, :2])
    assert not r["next_reached"] and r["next_closest_mm"] == 30.0 and r["next_offset_mm"] == [30.0, 0.0]
    ee[8] = [0.105, 0.0, 0.04]
    r2 = plan_progress.summarise(holds, np.zeros(T, bool), np.zeros(T), [0, 1], low_xy_distance(ee, obj))
    assert r2["next_reached"] and r2["next_closest_mm"] == 5.0
    tasks = {"a": {"plan": ["pick_place", "pick_place"], "episodes": [r, r2, dict(r2, next_lifted=True)]},
             "b": {"plan": ["press", "open"], "episodes": [r]}}
    sp = plan_progress.second_pick_summary(tasks)
    assert (sp["attempts"], sp["lifted"], sp["reached"], sp["not_reached"]) == (3, 1, 1, 1)
    assert sp["not_reached_closest_mm_median"] == 30.0 and sp["never_low"] == 0
    assert sp["near_miss_offset_mm"] == [[30.0, 0.0]]


def test_plan_progress_refuses_a_suite_without_multi_step_tasks():
    """Goal's tasks are all one plan step: the script says so instead of running an empty table."""
    sys.path.insert(0, ROOT)
    from experiments import plan_progress

    with pytest.raises(SystemExit, match="no task with a plan of two or more steps"):
        plan_progress.main(["--base", os.path.join(ROOT, "bases", "goal_flow_fewshot"), "--inits", "1"])


@pytest.mark.parametrize("kind,steps,message", [
    ("discrete", "10", "--denoise-steps applies to flow policies"),
    ("flow", "1", "--denoise-steps must be integers in [2, 64], got 1"),
])
def test_sampling_gap_refuses_bad_denoise_steps_before_compiling(tmp_path, kind, steps, message):
    base = tmp_path / f"spatial_{kind}"
    _fake_base(base, "spatial", f"{kind}_full", 0.5, 1000, policy={"kind": kind, "size": "tiny"})
    script = [sys.executable, "-m", "experiments.sampling_gap", "--base", str(base),
              "--temperatures", "--denoise-steps", steps]
    res = subprocess.run(script, capture_output=True, text=True, timeout=120, cwd=ROOT)
    assert res.returncode != 0 and message in res.stderr, res.stderr[-500:]


def test_calibrate_progress_lines_divide_the_evaluation_interval():
    """Progress every at most 500 SFT steps, always a divisor of --eval-every (the evaluations stay where
    they were); an interval with no divisor of 50 or more keeps one line per evaluation."""
    assert [progress_every(e) for e in (2000, 3000, 1000, 400, 20, 2003, 700)] == [500, 500, 500, 400, 20, 2003, 350]


def test_plots_leave_the_matplotlib_backend_alone(tmp_path):
    """A notebook's inline backend (here: svg) survives importing the figures module and writing a figure."""
    code = ("import matplotlib; matplotlib.use('svg'); from t2vla_jax import plots; "
            f"plots.loss_curve([3.0, 2.0, 1.5], {str(tmp_path / 'loss.png')!r}, 'loss'); "
            "print(matplotlib.get_backend())")
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, cwd=ROOT,
                         env=dict(os.environ, JAX_PLATFORMS="cpu"))
    assert res.returncode == 0, res.stderr[-2000:]
    assert res.stdout.strip().splitlines()[-1] == "svg"
    assert (tmp_path / "loss.png").read_bytes()[:4] == b"\x89PNG"


@pytest.mark.parametrize("base", sorted(os.path.basename(os.path.dirname(p)) for p in glob.glob(os.path.join(ROOT, "bases", "*", "policy.json"))))
def test_every_shipped_base_has_a_recipe_that_matches_what_it_recorded(base):
    """configs/bases/<base>.yaml read by calibrate's own parser gives the settings the base's policy.json
    records (those it records; older bases do not record every one)."""
    from t2vla_jax import bases
    from t2vla_jax.calibrate import REGIMES, parse_args

    path = os.path.join(ROOT, "configs", "bases", f"{base}.yaml")
    assert os.path.exists(path), f"no recipe for bases/{base}"
    args = parse_args(["--recipe", path])
    meta = bases.read_meta(os.path.join(ROOT, "bases", base))
    with open(os.path.join(ROOT, "bases", base, "calibration.json")) as f:
        calib = json.load(f)
    regime = meta["regime"]
    assert args.suites == [meta["suite"]] and args.regimes == [regime]
    per_task = REGIMES[regime]["per_task"] or args.fewshot
    assert (per_task if regime != "discrete_full" else args.full_demos) == meta["demos"]["per_task"]
    pol, sft, demos = bases.policy_settings(meta), meta["sft"], meta["demos"]
    assert (args.size, args.keypoints, args.object_aux) == (pol["size"], pol["keypoints"], pol["object_aux"])
    assert args.image_size == meta.get("image_size", bases.LEGACY["image_size"])
    assert args.wrist_camera == bool(meta.get("wrist_camera", bases.LEGACY["wrist_camera"]))
    assert args.seed == demos["seed"] and [args.speed_min, args.speed_max] == demos.get("speed_range", bases.LEGACY["speed_range"])
    assert (args.lr, args.batch_size) == (sft["lr"], sft["batch_size"])
    assert args.ema_decay == sft.get("ema_decay", 0.0) and args.augment_px == sft.get("augment_px", bases.LEGACY["augment_px"])
    if sft.get("schedule_steps") is not None:
        assert args.max_steps == sft["schedule_steps"]
    assert sft["steps"] <= args.max_steps and sft["steps"] % args.eval_every == 0  # the kept step was evaluated
    if pol["kind"] == "discrete" and "decode_reevaluation" not in calib:  # else set-rule chose it afterwards
        assert bases.recorded_rules(meta)["decode"] in args.decode


def test_a_recipe_with_an_unknown_option_or_value_is_refused(tmp_path):
    bad = tmp_path / "r.yaml"
    bad.write_text("suites: [spatial]\nlearning_rate: 0.1\n")
    res = subprocess.run([sys.executable, "-m", "t2vla_jax.calibrate", "--recipe", str(bad)], capture_output=True,
                         text=True, cwd=ROOT, timeout=120)
    assert res.returncode == 2 and "unknown option(s) ['learning_rate']" in res.stderr and "'lr'" in res.stderr
    bad.write_text("suites: [mars]\n")
    res = subprocess.run([sys.executable, "-m", "t2vla_jax.calibrate", "--recipe", str(bad)], capture_output=True,
                         text=True, cwd=ROOT, timeout=120)
    assert res.returncode == 2 and "suites: ['mars'] not in" in res.stderr


def test_records_report_separates_length_from_the_rest_of_the_advantage():
    import numpy as np

    from experiments.records_report import epoch_rows

    rng = np.random.default_rng(1)
    n_groups, size = 16, 8
    group = np.repeat(np.arange(n_groups), size)
    success = rng.random(group.size) < 0.4
    # successes stop sooner, and the advantage is length alone: a high AUROC that is all length
    length = np.where(success, 90.0, 130.0) + rng.normal(0, 10, group.size)
    cols = {"epoch": np.ones(group.size, int), "valid": np.ones(group.size, bool), "success": success,
            "group_uid": group, "confidence": -length, "advantage": -length, "length": length,
            "r_local": rng.random(group.size), "r_global": rng.random(group.size), "w": np.full(group.size, 0.5)}
    row = epoch_rows(cols)[0]
    assert row["auroc_advantage"] > 0.9 and abs(row["auroc_advantage_length_neutral"] - 0.5) < 0.15
    assert row["r_within_advantage_length"] == pytest.approx(-1.0) and row["r_within_success_length"] < -0.8
    # where length does not tell success, an advantage that knows success keeps its AUROC without length
    cols["length"] = rng.uniform(60, 160, group.size)
    cols["advantage"] = success - 0.01 * cols["length"]
    assert epoch_rows(cols)[0]["auroc_advantage_length_neutral"] > 0.9


def test_records_report_summary_averages_each_half_and_skips_undefined_epochs():
    from experiments.records_report import summary_row, summary_table

    def row(epoch, auroc, success):
        return {"epoch": epoch, "success": success, "length": 100.0 - epoch, "auroc_confidence": auroc,
                "auroc_advantage": auroc, "auroc_advantage_length_neutral": None, "top1_lift_confidence": 0.1,
                "r_within_confidence": float("nan")}

    rows = [row(1, 0.5, 0.2), row(2, 0.7, 0.3), row(3, float("nan"), 0.3), row(4, 0.9, 0.4)]
    s = summary_row(rows)
    assert s["auroc_advantage_first"] == pytest.approx(0.6) and s["auroc_advantage_second"] == pytest.approx(0.9)
    assert s["auroc_advantage_length_neutral_first"] is None and s["r_within_confidence_second"] is None
    assert (s["success_first"], s["success_last"], s["length_last"]) == (0.2, 0.4, 96.0)
    assert "| r | 4 | 20.0% -> 40.0% | 0.60 -> 0.90 |" in summary_table({"r": s})


def test_records_report_by_task_finds_the_task_whose_advantage_favours_failure(tmp_path):
    """Pooled over tasks the advantage ranks successes well; split by task, the one task where it prefers
    failures shows an AUROC below 0.5, and the names come from the run's evaluation summary."""
    import json

    import numpy as np

    from experiments.records_report import task_names, task_rows

    rng = np.random.default_rng(2)
    n_groups, size, epochs = 24, 8, 4
    group = np.tile(np.repeat(np.arange(n_groups), size), epochs)
    epoch = np.repeat(np.arange(1, epochs + 1), n_groups * size)
    task = group % 3
    success = rng.random(group.size) < 0.5
    advantage = np.where(task == 2, -1.0, 1.0) * (success - 0.5) + rng.normal(0, 0.1, group.size)
    cols = {"epoch": epoch, "valid": np.ones(group.size, bool), "success": success, "task": task,
            "group_uid": group + 100 * epoch, "advantage": advantage, "length": rng.uniform(60, 160, group.size)}
    (tmp_path / "eval").mkdir()
    (tmp_path / "eval" / "epoch_0000.json").write_text(json.dumps({"tasks": {"a": {}, "b": {}, "c": {}}}))
    rows = task_rows(cols, task_names(str(tmp_path), 3))
    assert [r["task"] for r in rows] == ["a", "b", "c"]
    assert all(r["auroc_advantage_first"] > 0.9 and r["auroc_advantage_second"] > 0.9 for r in rows[:2])
    assert rows[2]["auroc_advantage_second"] < 0.1 and rows[2]["auroc_advantage_length_neutral_second"] < 0.1
    assert task_names(str(tmp_path / "none"), 2) == ["task 0", "task 1"]


def test_screen_confidence_summaries_of_the_chunks():
    """The candidate confidences from a record's per-chunk log-probs (nan past the effective horizon)."""
    import numpy as np

    from experiments.screen_confidence import scores, screen

    lp = np.array([[-1.0, -3.0, -2.0, np.nan], [-0.5, -0.5, -4.0, -0.1]])
    s = scores(lp)
    np.testing.assert_allclose(s["mean"], [-2.0, -1.275])
    np.testing.assert_allclose(s["first_3"], [-2.0, -5.0 / 3])
    np.testing.assert_allclose(s["min"], [-3.0, -4.0])
    np.testing.assert_allclose(s["lowest_0.5"], [-2.5, -2.25])
    cols = {"epoch": np.ones(4, int), "valid": np.ones(4, bool), "success": np.array([1, 0, 1, 0], bool),
            "group": np.array([0, 0, 1, 1]), "length": np.array([24, 32, 24, 32]),
            "chunk_logp": np.concatenate([lp, lp])}
    rep = screen(cols)
    assert rep["rollouts"] == 4 and rep["scores"]["mean"]["auroc"] == 0.0 and rep["scores"]["min"]["auroc"] == 1.0


def test_score_alternatives_top_k_and_the_r_each_score_reaches():
    """The top-k indicator marks each group's k highest scores; a score that is success itself reaches r = 1,
    its negation -1, and halves split the epochs."""
    import numpy as np

    from experiments.score_alternatives import run_table, top_k_indicator

    group = np.repeat(np.arange(2), 4)
    score = np.array([0.1, 0.9, 0.5, 0.3, 2.0, 1.0, 3.0, 0.0])
    np.testing.assert_array_equal(top_k_indicator(score, group, 2), [0, 1, 1, 0, 1, 0, 1, 0])
    rng = np.random.default_rng(0)
    n, epochs = 64, 4
    g = np.tile(np.repeat(np.arange(8), 8), epochs)
    success = rng.random(n * epochs) < 0.5
    cols = {"epoch": np.repeat(np.arange(1, epochs + 1), n), "valid": np.ones(n * epochs, bool), "group": g,
            "success": success, "confidence": success + rng.normal(0, 0.01, n * epochs),
            "advantage": -success.astype(float), "length": rng.uniform(60, 160, n * epochs),
            "r_local": rng.random(n * epochs), "r_global": np.full(n * epochs, -np.inf),
            "chunk_logp": rng.normal(-1, 0.1, (n * epochs, 20))}
    out = run_table(cols)
    assert set(out) == {"first", "second"}
    assert out["first"]["confidence"] > 0.99 and out["second"]["advantage"] == pytest.approx(-1.0)
    assert abs(out["first"]["r_global"] or 0.0) < 1e-9  # an empty pool scores every rollout alike
    # per epoch and one task: on task 1 the confidence is success's negation, on task 0 success itself
    cols["task"] = np.tile(np.repeat(np.arange(2), 32), epochs)
    cols["confidence"] = np.where(cols["task"] == 1, -1.0, 1.0) * success + rng.normal(0, 0.01, n * epochs)
    out = run_table(cols, metric="auroc", task=1, per_epoch=True)
    assert list(out) == [f"epoch {e}" for e in range(1, epochs + 1)]
    assert all(row["confidence"] == 0.0 for row in out.values())
    assert run_table(cols, metric="auroc", task=0)["first"]["confidence"] == 1.0
    with pytest.raises(ValueError, match="task 5 has no rollouts"):
        run_table(cols, task=5)
    with pytest.raises(ValueError, match="metric must be one of"):
        run_table(cols, metric="tau")
    # groups with no success: the advantage there ranks by length (here: the shorter, the higher)
    from experiments.score_alternatives import failure_groups

    cols["success"] = np.where(np.tile(np.repeat(np.arange(8), 8), epochs) < 2, success, False)
    cols["advantage"] = -cols["length"]
    rows = failure_groups(cols)
    assert list(rows) == [f"epoch {e}" for e in range(1, epochs + 1)]
    assert all(r["groups"] == 8 and r["all_failure_groups"] >= 6 for r in rows.values())
    assert all(r["r_advantage_length_all_failure"] == pytest.approx(-1.0) for r in rows.values())
    from experiments.score_alternatives import failure_groups_by_task

    summary = failure_groups_by_task([cols, cols])
    assert set(summary) == {0, 1} and summary[1]["epochs_r_negative"] == summary[1]["epochs_with_r"] == 2 * epochs
    assert summary[1]["median_r"] == pytest.approx(-1.0)


def test_film_compare_takes_each_sheets_last_frames_and_refuses_unequal_sheets():
    """film_compare keeps the last of a sheet's frames per episode, labels the columns, and refuses sheets of
    different heights (other episode counts or frame sizes)."""
    import numpy as np

    from experiments.film_checkpoint import MOMENTS, sheet
    from experiments.film_compare import compose, last_column

    # a contact sheet: one row per episode, MOMENTS frames each, the last one the episode's final frame
    frames = np.zeros((10, 2, 8, 8, 3), np.uint8)
    frames[-1] = 255
    labels = np.zeros((10, 2), bool)
    labels[5:, 1] = True
    img = sheet(frames, labels)
    assert img.shape == (2 * 12, MOMENTS * 12, 3)
    assert (last_column(img)[2:10, 2:10] == 255).all() and (img[2:10, 2:10] == 0).all()
    assert tuple(img[12, -1]) == (40, 200, 60) and tuple(img[0, -1]) == (200, 50, 40)  # success borders

    sheet = np.zeros((20, 10 * MOMENTS, 3), np.uint8)
    sheet[:, -10:] = 200  # the last frame's column
    col = last_column(sheet)
    assert col.shape == (20, 10, 3) and (col == 200).all()
    out = compose([("a", col), ("b", col)], header=14)
    assert out.shape == (34, 20, 3) and (out[14:] == 200).all()
    with pytest.raises(ValueError, match="different numbers of episodes"):
        compose([("a", col), ("b", col[:10])])


def test_diagnose_report_names_the_self_reward_that_ranks_higher_at_the_base():
    from experiments.diagnose_report import REWARD_SCORES, recommend_reward

    def rep(t2vla, consensus):
        return {REWARD_SCORES["t2vla"]: {"within_group_auroc": t2vla},
                REWARD_SCORES["consensus"]: {"within_group_auroc": consensus}}

    assert recommend_reward(rep(0.86, 0.53)) == ("t2vla", {"t2vla": 0.86, "consensus": 0.53})
    assert recommend_reward(rep(0.45, 0.68))[0] == "consensus"
    assert recommend_reward({REWARD_SCORES["t2vla"]: {"within_group_auroc": 0.9}}) is None  # a score missing


def test_standardize_within_groups_scales_each_group_and_zeroes_constant_ones():
    import numpy as np

    from t2vla_jax.signal_stats import standardize_within_groups
    z = standardize_within_groups([1.0, 3.0, 10.0, 30.0, 5.0, 5.0], [0, 0, 1, 1, 2, 2])
    np.testing.assert_allclose(z, [-1.0, 1.0, -1.0, 1.0, 0.0, 0.0])


def test_score_alternatives_reward_spread_by_group_kind():
    """Groups with no, some and only successes are told apart, and each group's spread is read against its own
    epoch's batch: a group twice as spread as another gets twice the ratio."""
    import numpy as np

    from experiments.score_alternatives import reward_spread

    success = np.array([0, 0, 1, 0, 1, 1], bool)
    cols = {"epoch": np.ones(6, int), "valid": np.ones(6, bool), "group": np.repeat(np.arange(3), 2),
            "task": np.array([0, 0, 0, 0, 1, 1]), "success": success,
            "reward": np.array([0.0, 1.0, 0.0, 2.0, 5.0, 5.0])}
    sd = cols["reward"].std()
    out = reward_spread(cols)
    assert out["no success"] == {"groups": 1, "median_ratio": pytest.approx(0.5 / sd)}
    assert out["mixed"]["median_ratio"] == pytest.approx(1.0 / sd)
    assert out["all success"]["median_ratio"] == 0.0
    only_task_1 = reward_spread(cols, task=1)
    assert only_task_1["no success"]["groups"] == 0 and only_task_1["all success"]["groups"] == 1


def test_gap_vs_change_finds_greedy_falling_where_samples_fail(tmp_path):
    """Three tasks whose greedy-minus-sampled gap is 0.1, 0.3, 0.5 and whose greedy success then changes by
    +0.1, -0.1, -0.3: r is -1 and the larger-gap task falls more; a run without a sampled block is refused."""
    from experiments import gap_vs_change

    def write(run, epoch, greedy, sampled=None):
        os.makedirs(tmp_path / run / "eval", exist_ok=True)
        rec = {"tasks": {t: {"rate": g} for t, g in greedy.items()}}
        if sampled is not None:
            rec["sampled"] = {"tasks": {t: {"rate": s} for t, s in sampled.items()}}
        (tmp_path / run / "eval" / f"epoch_{epoch:04d}.json").write_text(json.dumps(rec))

    before, sampled = {"a": 0.6, "b": 0.8, "c": 0.9}, {"a": 0.5, "b": 0.5, "c": 0.4}
    write("arm_s0", 0, before, sampled)
    write("arm_s0", 16, {"a": 0.7, "b": 0.7, "c": 0.6}, sampled)
    table = gap_vs_change.arm_table([str(tmp_path / "arm_s0")], n_boot=200)
    assert table["r"] == pytest.approx(-1.0)
    assert table["gap"] == pytest.approx([0.1, 0.3, 0.5]) and table["change"] == pytest.approx([0.1, -0.1, -0.3])
    assert table["change_large_gap"] == pytest.approx(-0.3) and table["change_small_gap"] == pytest.approx(0.0)
    write("greedy_only", 0, before)
    write("greedy_only", 16, before)
    with pytest.raises(SystemExit, match="no sampled evaluation"):
        gap_vs_change.per_task(str(tmp_path / "greedy_only"))
    assert "auroc_first" not in table  # no per-rollout records: no AUROC column

    # records of 2 epochs x 3 tasks x 1 group of 4: the advantage ranks success right on a, wrongly on c,
    # and b never mixes outcomes; a random advantage on the second epoch must not reach the first half
    os.makedirs(tmp_path / "arm_s0" / "rollouts")
    success = np.array([[1, 0, 1, 0], [1, 1, 1, 1], [1, 0, 1, 0]])
    task = np.repeat(np.arange(3), 4)
    rng = np.random.default_rng(0)
    for epoch in (0, 1):
        adv = rng.normal(size=(3, 4)) if epoch else np.where(success, 1.0, -1.0) * np.array([[1], [1], [-1]])
        np.savez(tmp_path / "arm_s0" / "rollouts" / f"epoch_{epoch:04d}.npz", epoch=np.full(12, epoch),
                 group=task, task=task, valid=np.ones(12, int), success=success.ravel(), advantage=adv.ravel(),
                 length=np.full(12, 10), chunk_logp=np.zeros((12, 2)))
    table = gap_vs_change.arm_table([str(tmp_path / "arm_s0")], n_boot=200)
    assert table["auroc_first"] == [pytest.approx(1.0), None, pytest.approx(0.0)]
    assert table["r_gap_auroc"] == pytest.approx(-1.0)  # two finite tasks: gaps 0.1 and 0.5
    assert "10 / +10.0 / 1.00" in gap_vs_change.markdown({"arm": table})

"""The single entrypoint: ``python -m t2vla_jax.train [--config FILE] [key.sub=value ...]``.

Stages (config field ``stage``):
  demos     scripted-expert demonstrations -> <run_dir>/demos.npz (+ demos.json)
  sft       behaviour cloning on them -> <run_dir>/sft (Orbax params + policy.json), loss curve
  eval      the policy at ttrl.base (default <run_dir>/sft) on every task's fixed initial states
  ttrl      T²VLA test-time RL from that policy: metrics, evaluations, checkpoints, plots, videos
  pipeline  demos -> sft -> ttrl (which evaluates before and after), then a before/after table

The default config runs the whole pipeline on two goal-suite tasks at CPU-sized shapes in a few minutes.
Everything a run writes goes to ``run_dir``: config.yaml, *.jsonl, tb/, eval/, plots/, videos/,
checkpoints/. One run_dir holds one run (t2vla_jax/rundir.py):
  resume=true     continues a killed ttrl run from its last checkpoint that restores (a damaged newer one
                  is moved to checkpoints/unrestorable/); refused if the config differs from the one in
                  checkpoints/fingerprint.json in a field that changes the computation (ttrl.epochs may
                  grow). With stage=pipeline it keeps the demos and the SFT policy already in sft/.
  overwrite=true  removes the run already in run_dir (checkpoints, metrics, evaluations, configs) first.
                  A ttrl or pipeline run with neither, into a run_dir holding checkpoints, is refused.
  config.yaml     the first attempt's resolved config; every later attempt in the same run_dir (a resume,
                  another stage) writes config.attempt2.yaml, config.attempt3.yaml, ... beside it.
Exit codes: 0 done, 2 a refused config, run_dir or input (before any work where it can be checked), 3 a
run stopped on a non-finite value.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
import weakref

import t2vla_jax  # noqa: F401  (JAX set-up first)

DEFAULT_CONFIG = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "configs", "default.yaml")


class RunStopped(RuntimeError):
    """The run stopped on a non-finite value; the last good checkpoint is kept."""


# -------------------------------------------------------------------------------------------------
def _say(msg: str) -> None:
    print(msg, flush=True)


def _env(cfg):
    from envs.env import make_suite

    env, _ = make_suite(cfg.env.suite, image_size=cfg.env.image_size, tasks=cfg.env.tasks,
                        wrist_camera=cfg.env.wrist_camera)
    return env


def _obs_spec(cfg):
    from envs.env import observation_spec

    return observation_spec(cfg.env.image_size, cfg.env.wrist_camera)


def _progress(cfg, total, desc):
    from tqdm import tqdm

    return tqdm(total=total, desc=desc, disable=not cfg.progress, dynamic_ncols=True, file=sys.stdout)


# -------------------------------------------------------------------------------------------------
def run_demos(cfg, env=None) -> dict:
    from t2vla_jax import demos

    env = env or _env(cfg)
    meta_want = {"suite": env.suite.name, "tasks": list(env.suite.task_names), "seed": cfg.seed,
                 "per_task": cfg.demos.per_task, "image_size": cfg.env.image_size, "hold_steps": cfg.demos.hold_steps,
                 "speed_range": [float(cfg.demos.speed_min), float(cfg.demos.speed_max)]}
    path = cfg.demos_path
    if os.path.exists(path):
        data = demos.load(path)
        same = all(data["meta"].get(k) == v for k, v in meta_want.items() if k != "per_task")
        # datasets made before these were recorded have no wrist view and no object positions
        same = same and data["meta"].get("wrist_camera", False) == cfg.env.wrist_camera
        same = same and ("objects" in data or cfg.policy.object_aux == 0)
        steps_ok = cfg.env.max_steps is None or data["meta"]["n_steps"] <= cfg.env.max_steps
        if same and steps_ok and data["meta"]["per_task"] >= cfg.demos.per_task:
            if data["meta"]["per_task"] > cfg.demos.per_task:
                data = demos.subset(data, cfg.demos.per_task)
            _say(f"[demos] reusing {path} ({data['meta']['episodes']} episodes)")
            return data
    t0 = time.time()
    _say(f"[demos] {cfg.demos.per_task} per task x {env.n_tasks} tasks of {env.suite.name!r} (seed {cfg.seed}) ...")
    data = demos.generate(env, cfg.demos.per_task, cfg.seed, hold_steps=cfg.demos.hold_steps,
                          max_steps=cfg.env.max_steps, keep_failed=cfg.demos.keep_failed, progress=cfg.progress,
                          speed_range=(cfg.demos.speed_min, cfg.demos.speed_max))
    demos.save(data, path)
    m = data["meta"]
    _say(f"[demos] wrote {path}: {m['episodes']} episodes ({m['attempts']} attempted, missing {m['missing']}), "
         f"mean length {m['mean_length']:.0f} steps, {time.time() - t0:.0f} s")
    return data


def run_sft(cfg, data=None):
    import numpy as np

    from t2vla_jax import checkpoint, demos, plots, sft
    from t2vla_jax.policies import make_policy
    from t2vla_jax.runlog import MetricsLog

    if data is None:
        data = demos.load(cfg.demos_path)
        if data["meta"]["per_task"] > cfg.demos.per_task:
            data = demos.subset(data, cfg.demos.per_task)
    policy = make_policy(cfg.policy)
    s = cfg.sft
    log = MetricsLog(os.path.join(cfg.run_dir, "sft_metrics.jsonl"), os.path.join(cfg.run_dir, "tb", "sft"), key="step")
    bar = _progress(cfg, s.steps, "sft")
    t0 = time.time()

    def on_log(step, loss, rate):
        log.write({"step": step, "loss": loss, "steps_per_s": rate}, step=step, prefix="sft/")
        bar.update(step - bar.n)
        bar.set_postfix(loss=f"{loss:.4f}", rate=f"{rate:.0f}/s")

    params, losses = sft.train(policy, data, steps=s.steps, batch_size=s.batch_size, lr=s.lr,
                               weight_decay=s.weight_decay, warmup=s.warmup, log_every=s.log_every,
                               seed=cfg.seed, on_log=on_log, ema_decay=s.ema_decay, augment_px=s.augment_px,
                               object_frame=cfg.policy.object_frame)
    bar.close()
    log.close()
    meta = {"policy": cfg.to_dict()["policy"], "action_stats": data["meta"]["action_stats"],
            "suite": data["meta"]["suite"], "tasks": data["meta"]["tasks"], "image_size": cfg.env.image_size,
            "wrist_camera": cfg.env.wrist_camera, "demos": {k: data["meta"][k] for k in ("per_task", "seed", "episodes")}, "sft": cfg.to_dict()["sft"],
            "final_loss": float(np.mean(losses[-max(1, len(losses) // 20):])) if len(losses) else None}
    checkpoint.save_policy(cfg.sft_dir, params, meta)
    os.makedirs(os.path.join(cfg.run_dir, "plots"), exist_ok=True)
    if len(losses):
        plots.loss_curve(losses, os.path.join(cfg.run_dir, "plots", "sft_loss.png"),
                         f"SFT loss ({cfg.policy.kind}, {data['meta']['per_task']} demos/task)")
    _say(f"[sft] {s.steps} steps in {time.time() - t0:.0f} s, final loss {meta['final_loss']}; saved {cfg.sft_dir}")
    return params


def check_base_matches(cfg, meta: dict):
    """Raise ValueError, before any compilation, if the base in ``meta`` (its policy.json) cannot be
    loaded under ``cfg``: other policy settings that shape the parameters, or another image size."""
    import dataclasses

    from t2vla_jax.config import PolicyConfig

    # A field a base does not record (one added later, e.g. keypoints) had its default when it was made.
    have = {**dataclasses.asdict(PolicyConfig()), **meta["policy"]}
    want = cfg.to_dict()["policy"]
    diff = {k: (have.get(k), v) for k, v in want.items() if have.get(k) != v}
    # Fields that do not change the parameters may differ (the flow noise level used for RL, the
    # discrete greedy decoding rule used for evaluation, the frame of the SFT-only object target, the
    # actions executed per chunk).
    diff = {k: v for k, v in diff.items()
            if k not in ("noise_level", "decode", "decode_sigma", "object_frame", "execute", "flow_confidence",
                         "flow_confidence_draws", "flow_confidence_bandwidth")}
    if diff:
        raise ValueError(f"the base policy at {cfg.base_dir!r} was trained with different policy settings "
                         f"(field: (base, config)): {diff}")
    if meta.get("suite") not in (None, cfg.env.suite):
        raise ValueError(f"the base policy at {cfg.base_dir!r} was trained on the {meta['suite']!r} suite; set "
                         f"env.suite: {meta['suite']} (the config has {cfg.env.suite!r})")
    if "image_size" in meta and meta["image_size"] != cfg.env.image_size:
        raise ValueError(f"the base policy at {cfg.base_dir!r} sees {meta['image_size']}-pixel images; set "
                         f"env.image_size: {meta['image_size']} (the config has {cfg.env.image_size})")
    if meta.get("wrist_camera", False) != cfg.env.wrist_camera:
        raise ValueError(f"the base policy at {cfg.base_dir!r} was trained {'with' if meta.get('wrist_camera') else 'without'} "
                         f"the wrist camera; set env.wrist_camera: {str(bool(meta.get('wrist_camera'))).lower()}")


def load_base(cfg, policy):
    """The base policy's parameters and action statistics from ``cfg.base_dir``, checked against cfg."""
    from t2vla_jax import checkpoint
    from t2vla_jax.actions import ActionStats

    meta = checkpoint.load_policy_meta(cfg.base_dir)
    check_base_matches(cfg, meta)
    like = checkpoint.params_like(policy, _obs_spec(cfg))
    return checkpoint.load_policy(cfg.base_dir, like), ActionStats.from_json(meta["action_stats"]), meta


def evaluate_policy(cfg, env, policy, stats, params, tag: str, evaluator=None, videos: bool = True,
                    sampler=None) -> dict:
    """Evaluate and write eval/<tag>.json and .md (and a GIF of some episodes); returns the summary, with
    each episode's outcome as ``episodes`` (``episode_outcomes``).
    With ``sampler`` (``_sampler``), also the sampling policy at ``ttrl.temperature`` on the same states, as
    the summary's ``sampled`` entry."""
    import jax
    import numpy as np

    from t2vla_jax import evaluate

    n_videos = cfg.eval.videos if videos else 0
    if evaluator is None:
        evaluator = evaluate.make_evaluator(env, policy, stats, n_inits=cfg.eval.inits, max_steps=cfg.env.max_steps,
                                            n_videos=cfg.eval.videos, states=cfg.env.states)
    compiles = "; its first call compiles it, ~1 min on CPU" if _first_call(evaluator) else ""
    _say(f"[eval] {tag}: evaluating {env.n_tasks * cfg.eval.inits} episodes ({env.n_tasks} tasks x {cfg.eval.inits} "
         f"{cfg.env.states} states, greedy{' and sampled' if sampler is not None else ''}{compiles}) ...")
    t0 = time.time()
    success, first, qpos = evaluator(params)
    success = np.asarray(success)
    names = list(env.suite.task_names)
    summary = evaluate.summarize(success, names, cfg.eval.inits, env.suite.name)
    summary["tag"], summary["states"] = tag, cfg.env.states
    summary["episodes"] = episode_outcomes(success)
    if sampler is not None:  # a fixed key: every evaluation of a run draws the same noise
        sampled = np.asarray(sampler(params, cfg.ttrl.temperature, jax.random.PRNGKey(cfg.seed))[0])
        summary["sampled"] = evaluate.summarize(sampled, names, cfg.eval.inits, env.suite.name)
        summary["sampled"]["temperature"] = cfg.ttrl.temperature
    summary["eval_s"] = round(time.time() - t0, 2)
    out = os.path.join(cfg.run_dir, "eval")
    os.makedirs(out, exist_ok=True)
    with open(os.path.join(out, f"{tag}.json"), "w") as f:
        json.dump(summary, f, indent=1)
    with open(os.path.join(out, f"{tag}.md"), "w") as f:
        f.write(evaluate.markdown_table(summary, f"{tag}: {cfg.policy.kind} policy on {env.suite.name}, greedy, "
                                        f"{cfg.env.states} states") + "\n")
        if "sampled" in summary:
            f.write("\n" + evaluate.markdown_table(summary["sampled"], f"sampled at T = {cfg.ttrl.temperature:g}") + "\n")
    if n_videos and qpos is not None:
        idx = evaluate.video_episodes(env.n_tasks, cfg.eval.inits, n_videos)
        _videos(cfg, env, np.asarray(qpos), np.asarray(first)[idx], success[idx], tag)
    return summary


_CALLED = weakref.WeakSet()  # evaluators called already (compiled) in this process


def _first_call(fn) -> bool:
    if fn in _CALLED:
        return False
    _CALLED.add(fn)
    return True


def episode_outcomes(success) -> str:
    """Each episode's greedy success as one character, "1" or "0", task-major like the evaluator."""
    import numpy as np

    return "".join("1" if x else "0" for x in np.asarray(success, bool).reshape(-1))


def identical_episodes(before: dict, after: dict) -> bool:
    """Whether two evaluations of a run (its ``host["evals"]`` entries) of different epochs had the same
    outcome in every episode; False where either does not record its episodes."""
    a, b = before.get("episodes"), after.get("episodes")
    return before.get("epoch") != after.get("epoch") and bool(a) and a == b


def _sampler(cfg, env, policy, stats):
    """The sampling evaluator on the run's states when ``eval.sampled`` asks for it, else None."""
    if not cfg.eval.sampled:
        return None
    from t2vla_jax import evaluate

    return evaluate.make_evaluator(env, policy, stats, n_inits=cfg.eval.inits, max_steps=cfg.env.max_steps,
                                   sample=True, states=cfg.env.states)


def _videos(cfg, env, qpos, first, success, tag, stride: int = 2):
    import numpy as np

    from envs.render import grid_frames, render_qpos, save_gif

    q = np.swapaxes(qpos[:, ::stride], 0, 1)  # (T, B, nq)
    steps = np.arange(q.shape[0])[:, None] * stride
    labels = (steps >= first[None]) & success[None]
    frames = grid_frames(render_qpos(env, q, cfg.eval.video_size), labels=labels)
    out = os.path.join(cfg.run_dir, "videos")
    os.makedirs(out, exist_ok=True)
    save_gif(frames, os.path.join(out, f"{tag}.gif"), fps=10)


def run_eval(cfg):
    from t2vla_jax.policies import make_policy

    env = _env(cfg)
    policy = make_policy(cfg.policy)
    params, stats, _ = load_base(cfg, policy)
    s = evaluate_policy(cfg, env, policy, stats, params, "base", sampler=_sampler(cfg, env, policy, stats))
    _say(_table_line("base", s))
    from t2vla_jax.evaluate import markdown_table

    _say(markdown_table(s))
    return s


def _table_line(tag, s):
    def part(o):
        return f"{100 * o['rate']:.1f}% ({o['successes']}/{o['episodes']}, 95% CI [{100 * o['ci95'][0]:.1f}, {100 * o['ci95'][1]:.1f}])"

    line = f"[eval] {tag}, {s.get('states', 'evaluation')} states: greedy {part(s['overall'])}"
    if "sampled" in s:
        line += f", sampled at T = {s['sampled']['temperature']:g} {part(s['sampled']['overall'])}"
    return line + f" in {s['eval_s']:.0f} s"


# -------------------------------------------------------------------------------------------------
def run_ttrl(cfg, prepared=None):
    """The TTRL stage; ``prepared`` (``precompile.start``) holds its programs compiled ahead, used when the
    base's action statistics are the ones they were built with."""
    import jax
    import numpy as np

    from t2vla_jax import evaluate, plots, rundir, ttrl
    from t2vla_jax.checkpoint import TrainCheckpoints
    from t2vla_jax.policies import make_policy
    from t2vla_jax.runlog import MetricsLog, read_jsonl, write_rollouts

    env = _env(cfg)
    if cfg.ttrl.horizon == "first_success" and cfg.reward.mode != "env_success":
        _say("[ttrl] WARNING: ttrl.horizon=first_success cuts every rollout at the env's first success: the "
             "self-reward then reads success (a leak, for measuring the paper-literal setup only)")
    policy = prepared.policy if prepared is not None else make_policy(cfg.policy)
    params, stats, _ = load_base(cfg, policy)
    if prepared is not None and not prepared.matches(stats):
        prepared = None
    if prepared is not None:
        trainer, evaluator, sampler = prepared.trainer, prepared.evaluator, prepared.sampler
        _CALLED.add(evaluator)  # compiled ahead: its first call does not compile
    else:
        mesh = ttrl.default_mesh() if len(jax.devices()) > 1 else None
        trainer = ttrl.Trainer(cfg, env, policy, stats, mesh=mesh)
        evaluator = evaluate.make_evaluator(env, policy, stats, n_inits=cfg.eval.inits, max_steps=cfg.env.max_steps,
                                            n_videos=cfg.eval.videos, states=cfg.env.states)
        sampler = _sampler(cfg, env, policy, stats)
    state = trainer.init_state(params, cfg.seed)
    ckpts = TrainCheckpoints(rundir.checkpoints_dir(cfg), keep=cfg.ttrl.keep_checkpoints, warn=_say)
    host = {"evals": []}
    start = 0
    if cfg.resume and ckpts.latest() is not None:
        state, host = ckpts.restore(state)  # the latest that restores; damaged newer ones are set aside
        start = int(state.epoch)
        _say(f"[ttrl] resumed from epoch {start} ({ckpts.directory})")
    elif cfg.resume:
        _say("[ttrl] resume=true but no checkpoint yet: starting from the base policy")
    if _main_process() and (start == 0 or rundir.read_fingerprint(cfg) is None):
        rundir.write_fingerprint(cfg)  # what a later resume=true is checked against
    # on resume the rows up to the checkpoint stay; from the base policy every row is recomputed
    log = MetricsLog(os.path.join(cfg.run_dir, "metrics.jsonl"), os.path.join(cfg.run_dir, "tb", "ttrl"),
                     keep_until=(start + 1 if start else 0) if cfg.resume else None)
    plot_dir = os.path.join(cfg.run_dir, "plots")
    os.makedirs(plot_dir, exist_ok=True)
    epochs = cfg.ttrl.epochs
    every = cfg.eval.every

    def do_eval(epoch, st):
        tag = f"epoch_{epoch:04d}"
        videos = epoch in (0, epochs)
        s = evaluate_policy(cfg, env, policy, stats, st.params, tag, evaluator, videos=videos, sampler=sampler)
        entry = {"epoch": epoch, "success": s["overall"]["rate"], "ci95": s["overall"]["ci95"],
                 "episodes": s["episodes"]}
        row = {"epoch": epoch, "eval_success": s["overall"]["rate"]}
        if "sampled" in s:
            entry.update(sampled=s["sampled"]["overall"]["rate"], sampled_ci95=s["sampled"]["overall"]["ci95"])
            row["eval_sampled_success"] = entry["sampled"]
        host["evals"] = [e for e in host["evals"] if e["epoch"] != epoch] + [entry]
        log.write(row, step=epoch, prefix="eval/")
        if epoch:
            _say(_table_line(f"epoch {epoch}", s))
        return s

    if prepared is not None:
        prepared.wait_evaluators()
    if start == 0:
        before = do_eval(0, state)
        _say(_table_line("before (epoch 0)", before))
    if start < epochs and prepared is not None:
        _say(f"[ttrl] epochs {start + 1}-{epochs} (the epoch compiled while SFT trained) ...")
    elif start < epochs:  # the first call of the jitted epoch compiles it before it runs
        _say(f"[ttrl] compiling the epoch (first call, ~1 min on CPU, less from the compilation cache), then "
             f"epochs {start + 1}-{epochs} ...")
    if prepared is not None:
        prepared.wait_epoch()
    bar = _progress(cfg, epochs, f"ttrl {cfg.reward.mode}")
    bar.update(start)
    scatter = {"confidence": [], "success": []}
    t_compile = None
    for epoch in range(start, epochs):
        t0 = time.time()
        new_state, metrics, extras = trainer.epoch(state, 0)
        metrics = jax.device_get(metrics)
        dt = time.time() - t0
        if t_compile is None:
            t_compile = dt
        if not bool(metrics["finite"]):
            bar.close()
            last = ckpts.latest()
            log.close()
            raise RunStopped(f"non-finite reward, advantage, loss or gradient at epoch {epoch}: the run stopped "
                             f"without saving it; the last good checkpoint is "
                             f"{'epoch ' + str(last) if last is not None else 'none (the base policy)'} in "
                             f"{ckpts.directory}")
        state = new_state
        if cfg.ttrl.record_rollouts:
            write_rollouts(cfg.run_dir, epoch + 1, jax.device_get(extras["rollouts"]))
        row = {"epoch": epoch + 1, **{k: float(v) for k, v in metrics.items() if k != "finite"}, "epoch_s": dt}
        log.write(row, step=epoch + 1, prefix="train/")
        if epoch == start or epoch + 1 == epochs:
            ex = jax.device_get(extras)
            plots.trajectory_projection(ex["actions"], ex["length"], ex["task_id"], ex["success"],
                                        ex["expert_index"], ex["expert_present"],
                                        os.path.join(plot_dir, f"trajectories_epoch_{epoch + 1:04d}.png"))
        if epoch < start + 5:  # the (near-)base policy's rollouts for the confidence-vs-success scatter
            scatter["confidence"] += np.asarray(extras["confidence"]).tolist()
            scatter["success"] += np.asarray(extras["success"]).tolist()
            with open(os.path.join(cfg.run_dir, "confidence_vs_success.json"), "w") as f:
                json.dump({"r": plots.pearson_r(scatter["confidence"], scatter["success"]),
                           "epochs": [start + 1, epoch + 1], **scatter}, f)
        ev = host["evals"][-1]["success"] if host["evals"] else float("nan")
        if (every and (epoch + 1) % every == 0) or epoch + 1 == epochs:
            ev = do_eval(epoch + 1, state)["overall"]["rate"]
        if (epoch + 1) % cfg.ttrl.checkpoint_every == 0 or epoch + 1 == epochs:
            ckpts.save(epoch + 1, state, host)
        if not cfg.progress:  # no bar: one line an epoch, so the run is not silent
            _say(f"[ttrl] epoch {epoch + 1}/{epochs}: train success {metrics['train_success']:.2f}, reward "
                 f"{metrics['reward']:.3f}, confidence {metrics['confidence']:.2f}, {dt:.0f} s")
        bar.update(1)
        bar.set_postfix(train=f"{metrics['train_success']:.2f}", r=f"{metrics['reward']:.3f}",
                        c=f"{metrics['confidence']:.2f}", eval=f"{ev:.2f}", s=f"{dt:.1f}")
    bar.close()
    log.close()
    ckpts.close()
    rows = [r for r in read_jsonl(os.path.join(cfg.run_dir, "metrics.jsonl")) if "reward" in r]
    plots.learning_curves(rows, host["evals"], os.path.join(plot_dir, "learning_curves.png"))
    r = float("nan")
    if scatter["confidence"]:
        r = plots.confidence_scatter(scatter["confidence"], scatter["success"],
                                     os.path.join(plot_dir, "confidence_vs_success.png"), "early rollouts:")
    result = {"before": host["evals"][0] if host["evals"] else None, "after": host["evals"][-1] if host["evals"] else None,
              "confidence_success_r": r, "first_epoch_s": t_compile, "epochs": epochs, "mode": cfg.reward.mode}
    with open(os.path.join(cfg.run_dir, "result.json"), "w") as f:  # an undefined r is null, not a bare NaN
        json.dump({k: (None if isinstance(v, float) and not np.isfinite(v) else v) for k, v in result.items()},
                  f, indent=1)
    _say(_before_after(cfg, host["evals"], r))
    return state, result


def _before_after(cfg, evals, r) -> str:
    import math

    if not evals:
        return "[ttrl] no evaluation was run"
    b, a = evals[0], evals[-1]
    lines = [f"\n{cfg.policy.kind} policy, {cfg.env.suite} ({cfg.env.states} states) ({len(cfg.env.tasks or []) or 'all'} tasks), "
             f"reward {cfg.reward.mode}, {cfg.ttrl.epochs} epochs:",
             "| | epoch | greedy success | 95% CI | sampled success | 95% CI |",
             "| --- | ---: | ---: | --- | ---: | --- |"]
    for name, e in (("before", b), ("after", a)):
        sampled = "| not evaluated | |"
        if e.get("sampled") is not None:
            sampled = f"| {100 * e['sampled']:.1f}% | [{100 * e['sampled_ci95'][0]:.1f}, {100 * e['sampled_ci95'][1]:.1f}] |"
        lines.append(f"| {name} | {e['epoch']} | {100 * e['success']:.1f}% | "
                     f"[{100 * e['ci95'][0]:.1f}, {100 * e['ci95'][1]:.1f}] {sampled}")
    if identical_episodes(b, a):  # a rate that did not move can hide swapped episodes; this says none swapped
        lines.append(f"before and after are identical episode by episode ({len(a['episodes'])} greedy episodes, "
                     "each with the same outcome): training changed the outcome of no greedy episode (e.g. "
                     "ttrl.lr: 0, or updates too small to flip one)")
    if not math.isnan(r):
        lines.append(f"confidence-vs-success correlation of the early rollouts: r = {r:.2f}")
    return "\n".join(lines)


# -------------------------------------------------------------------------------------------------
def _base_policy_field(cfg, name):
    """What the base's policy.json records for ``policy.<name>`` (None without a base to read: the sft
    and pipeline stages make it; or when the base records none)."""
    from t2vla_jax import checkpoint

    if cfg.stage in ("eval", "ttrl") and os.path.exists(os.path.join(cfg.base_dir, "policy.json")):
        return checkpoint.load_policy_meta(cfg.base_dir).get("policy", {}).get(name)
    return None


def resolve_decode(cfg) -> str:
    """``policy.decode: null`` becomes the greedy rule the base was calibrated with, so that a shipped base
    evaluates as its table says; without a base to read, argmax. The resolved rule is what the run
    folder's config.yaml records."""
    if cfg.policy.decode is None:
        cfg.policy.decode = _base_policy_field(cfg, "decode") or "argmax"
    return cfg.policy.decode


def resolve_execute(cfg) -> int:
    """``policy.execute: null`` becomes the number of actions per chunk the base was calibrated with
    (``calibrate --execute``), else the whole chunk; recorded in the run folder's config.yaml."""
    if cfg.policy.execute is None:
        cfg.policy.execute = _base_policy_field(cfg, "execute") or cfg.policy.horizon
    return cfg.policy.execute


def run(cfg):
    from t2vla_jax import rundir

    resolve_decode(cfg)
    resolve_execute(cfg)
    rundir.check(cfg)  # refusals first (on the resolved rules): nothing in the folder changes before they pass
    os.makedirs(cfg.run_dir, exist_ok=True)
    if _main_process():
        gone = rundir.clear(cfg)
        if gone:
            _say(f"[run] overwrite=true: removed the earlier run's {', '.join(gone)} from {cfg.run_dir}")
        path = rundir.write_config(cfg)
        if os.path.basename(path) != "config.yaml":
            _say(f"[run] an earlier attempt's config.yaml is kept; this attempt's config is {path}")
    t0 = time.time()
    if cfg.stage == "demos":
        run_demos(cfg)
    elif cfg.stage == "sft":
        run_sft(cfg)
    elif cfg.stage == "eval":
        run_eval(cfg)
    elif cfg.stage == "ttrl":
        run_ttrl(cfg)
    else:
        prepared = None
        if cfg.resume and rundir.sft_exists(cfg):  # checked against the config by rundir.check
            _say(f"[demos] resume=true: skipped, the SFT policy made from them is kept in {cfg.sft_dir}")
            _say(f"[sft] resume=true: skipped, keeping the SFT policy in {cfg.sft_dir}")
        else:
            env = _env(cfg)
            data = run_demos(cfg, env)
            prepared = _precompile(cfg, env, data)
            run_sft(cfg, data)
        run_ttrl(cfg, prepared)
    _say(f"[{cfg.stage}] done in {time.time() - t0:.0f} s; outputs in {cfg.run_dir}")


def _precompile(cfg, env, data):
    """The TTRL stage's programs, compiling on the idle core while SFT trains (``precompile``)."""
    from t2vla_jax import demos, precompile

    prepared = precompile.start(cfg, env, demos.action_stats(data), _obs_spec(cfg))
    if prepared is not None:
        _say("[ttrl] compiling the evaluation and the epoch in the background while SFT trains")
    return prepared


def _main_process() -> bool:
    """One process writes the run folder's own files (several hosts may share it)."""
    if os.environ.get("T2VLA_DISTRIBUTED") != "1":
        return True
    import jax

    return jax.process_index() == 0


def _compilation_cache() -> None:
    """Keep compiled XLA programs on disk between runs (MJX functions take ~40 s each to compile on CPU);
    JAX_COMPILATION_CACHE_DIR overrides the place, T2VLA_NO_COMPILE_CACHE=1 turns it off."""
    import jax

    if os.environ.get("T2VLA_NO_COMPILE_CACHE") == "1":
        return
    path = os.environ.get("JAX_COMPILATION_CACHE_DIR") or os.path.join(os.path.expanduser("~"), ".cache",
                                                                        "t2vla_jax", "jax")
    jax.config.update("jax_compilation_cache_dir", path)
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 1.0)


def main(argv: list[str] | None = None) -> int:
    from t2vla_jax.config import ConfigError, describe, load_config

    p = argparse.ArgumentParser(prog="python -m t2vla_jax.train", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter,
                                epilog=f"config fields, as a run without overrides sets them ({os.path.relpath(DEFAULT_CONFIG)} over "
                                       "the built-in defaults; override any with key.sub=value):\n"
                                       + describe(DEFAULT_CONFIG if os.path.exists(DEFAULT_CONFIG) else None))
    p.add_argument("--config", default=None, help=f"YAML config (default: {os.path.relpath(DEFAULT_CONFIG)})")
    p.add_argument("overrides", nargs="*", help="key.sub=value overrides, applied after the file")
    args = p.parse_args(argv)
    path = args.config or (DEFAULT_CONFIG if os.path.exists(DEFAULT_CONFIG) else None)
    if path is None:  # e.g. an installed wheel, which carries no configs/ folder
        print(f"[config] {DEFAULT_CONFIG} is not there: running the built-in defaults (the trainer's "
              "full-size settings, meant for a GPU); pass --config FILE for another", file=sys.stderr)
    try:
        cfg = load_config(path, args.overrides)
    except ConfigError as e:
        print(f"config error: {e}", file=sys.stderr)
        return 2
    _compilation_cache()
    if os.environ.get("T2VLA_DISTRIBUTED") == "1":  # multi-host: every host runs the same command
        import jax

        jax.distributed.initialize()
    try:
        run(cfg)
    except RunStopped as e:
        print(f"run stopped: {e}", file=sys.stderr)
        return 3
    except (FileNotFoundError, ValueError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())

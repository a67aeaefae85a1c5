"""The stages before test-time RL, one function each: ``demos`` (scripted experts' demonstrations), ``sft``
(behaviour cloning on them, saved as a base) and ``eval`` (a base on its suite's fixed initial states).
The ``ttrl`` stage is ``ttrl_loop.run_ttrl``; ``train`` dispatches."""

from __future__ import annotations

import os
import sys
import time


def say(msg: str) -> None:
    print(msg, flush=True)


def make_env(cfg):
    """The run's env: ``cfg.env``'s suite and tasks at its image size and cameras."""
    from envs.env import make_suite

    env, _ = make_suite(cfg.env.suite, image_size=cfg.env.image_size, tasks=cfg.env.tasks,
                        wrist_camera=cfg.env.wrist_camera)
    return env


def progress_bar(cfg, total, desc):
    from tqdm import tqdm

    return tqdm(total=total, desc=desc, disable=not cfg.progress, dynamic_ncols=True, file=sys.stdout)


def run_demos(cfg, env=None, on_compiled=None) -> dict:
    """The demonstrations at ``cfg.demos_path``: reused when a dataset there was made with these settings
    (at least as many per task), else generated and saved (``on_compiled``: ``demos.generate``'s)."""
    from t2vla_jax import demos

    env = env or make_env(cfg)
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
            say(f"[demos] reusing {path} ({data['meta']['episodes']} episodes)")
            return data
    t0 = time.time()
    say(f"[demos] {cfg.demos.per_task} per task x {env.n_tasks} tasks of {env.suite.name!r} (seed {cfg.seed}) ...")
    data = demos.generate(env, cfg.demos.per_task, cfg.seed, hold_steps=cfg.demos.hold_steps,
                          max_steps=cfg.env.max_steps, keep_failed=cfg.demos.keep_failed, progress=cfg.progress,
                          speed_range=(cfg.demos.speed_min, cfg.demos.speed_max), on_compiled=on_compiled)
    demos.save(data, path)
    m = data["meta"]
    say(f"[demos] wrote {path}: {m['episodes']} episodes ({m['attempts']} attempted, missing {m['missing']}), "
        f"mean length {m['mean_length']:.0f} steps, {time.time() - t0:.0f} s")
    return data


def run_sft(cfg, data=None):
    """Behaviour cloning on the demonstrations; the policy is saved as a base in ``cfg.sft_dir``."""
    import numpy as np

    from t2vla_jax import bases, demos, plots, sft
    from t2vla_jax.policies import make_policy
    from t2vla_jax.runlog import MetricsLog

    if data is None:
        data = demos.load(cfg.demos_path)
        if data["meta"]["per_task"] > cfg.demos.per_task:
            data = demos.subset(data, cfg.demos.per_task)
    policy = make_policy(cfg.policy)
    s = cfg.sft
    log = MetricsLog(os.path.join(cfg.run_dir, "sft_metrics.jsonl"), os.path.join(cfg.run_dir, "tb", "sft"), key="step")
    bar = progress_bar(cfg, s.steps, "sft")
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
    final = float(np.mean(losses[-max(1, len(losses) // 20):])) if len(losses) else None
    made = data["meta"]
    meta = bases.metadata(cfg.to_dict()["policy"], demos.action_stats(data), suite=made["suite"],
                          tasks=made["tasks"], image_size=cfg.env.image_size, wrist_camera=cfg.env.wrist_camera,
                          demos={k: made[k] for k in ("per_task", "seed", "episodes")}, sft=cfg.to_dict()["sft"],
                          final_loss=final)
    bases.save(cfg.sft_dir, params, meta)
    os.makedirs(os.path.join(cfg.run_dir, "plots"), exist_ok=True)
    if len(losses):
        plots.loss_curve(losses, os.path.join(cfg.run_dir, "plots", "sft_loss.png"),
                         f"SFT loss ({cfg.policy.kind}, {made['per_task']} demos/task)")
    say(f"[sft] {s.steps} steps in {time.time() - t0:.0f} s, final loss {final}; saved {cfg.sft_dir}")
    return params


def run_eval(cfg) -> dict:
    """The base at ``cfg.base_dir`` on the run's states (greedy, and sampled with ``eval.sampled``)."""
    from t2vla_jax import bases, evaluate, reports
    from t2vla_jax.policies import make_policy

    env = make_env(cfg)
    policy = make_policy(cfg.policy)
    params, stats, _ = bases.load(cfg, policy)
    evaluator, sampler = evaluate.run_evaluators(cfg, env, policy, stats)
    s = reports.evaluate_and_write(cfg, env, params, "base", evaluator, sampler=sampler)
    say(reports.eval_line("base", s))
    say(evaluate.markdown_table(s))
    return s

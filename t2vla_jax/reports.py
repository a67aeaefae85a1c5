"""What a run writes about its evaluations: ``eval/<tag>.json`` and ``.md`` (greedy and sampled success
per task with Wilson CIs, each episode's outcome), the GIFs, the console lines and the before/after table."""

from __future__ import annotations

import json
import math
import os
import time
import weakref

from t2vla_jax.stages import say

_CALLED = weakref.WeakSet()  # evaluators called already (compiled) in this process


def mark_compiled(evaluator) -> None:
    """Record that ``evaluator``'s first call will not compile (``precompile`` compiled it ahead)."""
    _CALLED.add(evaluator)


def _first_call(fn) -> bool:
    if fn in _CALLED:
        return False
    _CALLED.add(fn)
    return True


def evaluate_and_write(cfg, env, params, tag: str, evaluator, videos: bool = True, sampler=None) -> dict:
    """Evaluate ``params`` with ``evaluator`` (``evaluate.run_evaluators``) and write eval/<tag>.json and .md
    (and a GIF of some episodes); returns the summary, with each episode's outcome as ``episodes``. With
    ``sampler``, also the sampling policy at ``ttrl.temperature`` on the same states, as ``sampled`` (with its
    own ``episodes``; the key is the run's seed, so two runs of one seed draw the same noise)."""
    import jax
    import numpy as np

    from t2vla_jax import evaluate

    compiles = "; its first call compiles it, ~1 min on CPU" if _first_call(evaluator) else ""
    say(f"[eval] {tag}: evaluating {env.n_tasks * cfg.eval.inits} episodes ({env.n_tasks} tasks x {cfg.eval.inits} "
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
        if cfg.policy.kind == "flow":  # the flow policy ignores the temperature: its Flow-SDE noise explores
            summary["sampled"]["noise_level"] = cfg.policy.noise_level
        summary["sampled"]["episodes"] = episode_outcomes(sampled)  # the same noise in every arm of a seed
    summary["eval_s"] = round(time.time() - t0, 2)
    out = os.path.join(cfg.run_dir, "eval")
    os.makedirs(out, exist_ok=True)
    with open(os.path.join(out, f"{tag}.json"), "w") as f:
        json.dump(summary, f, indent=1)
    with open(os.path.join(out, f"{tag}.md"), "w") as f:
        f.write(evaluate.markdown_table(summary, f"{tag}: {cfg.policy.kind} policy on {env.suite.name}, greedy, "
                                        f"{cfg.env.states} states") + "\n")
        if "sampled" in summary:
            f.write("\n" + evaluate.markdown_table(summary["sampled"], sampling_label(summary["sampled"])) + "\n")
    n_videos = cfg.eval.videos if videos else 0
    if n_videos and qpos is not None:
        idx = evaluate.video_episodes(env.n_tasks, cfg.eval.inits, n_videos)
        write_videos(cfg, env, np.asarray(qpos), np.asarray(first)[idx], success[idx], tag)
    return summary


def episode_outcomes(success) -> str:
    """Each episode's greedy success as one character, "1" or "0", task-major like the evaluator."""
    import numpy as np

    return "".join("1" if x else "0" for x in np.asarray(success, bool).reshape(-1))


def identical_episodes(before: dict, after: dict) -> bool:
    """Whether two evaluations of a run (its ``host["evals"]`` entries) of different epochs had the same
    outcome in every episode; False where either does not record its episodes."""
    a, b = before.get("episodes"), after.get("episodes")
    return before.get("epoch") != after.get("epoch") and bool(a) and a == b


def write_videos(cfg, env, qpos, first, success, tag, stride: int = 2):
    """videos/<tag>.gif: the filmed episodes side by side, each framed once it has succeeded."""
    import numpy as np

    from envs.render import grid_frames, render_qpos, save_gif

    q = np.swapaxes(qpos[:, ::stride], 0, 1)  # (T, B, nq)
    steps = np.arange(q.shape[0])[:, None] * stride
    labels = (steps >= first[None]) & success[None]
    frames = grid_frames(render_qpos(env, q, cfg.eval.video_size), labels=labels)
    out = os.path.join(cfg.run_dir, "videos")
    os.makedirs(out, exist_ok=True)
    save_gif(frames, os.path.join(out, f"{tag}.gif"), fps=10)


def sampling_label(sampled: dict) -> str:
    """How a sampled evaluation drew its actions: the discrete policy at its temperature, the flow policy at
    its Flow-SDE noise level."""
    if "noise_level" in sampled:
        return f"sampled at noise level {sampled['noise_level']:g}"
    return f"sampled at T = {sampled['temperature']:g}"


def eval_line(tag, s) -> str:
    """One console line of an evaluation summary: greedy (and sampled) success with counts and CIs."""
    def part(o):
        return f"{100 * o['rate']:.1f}% ({o['successes']}/{o['episodes']}, 95% CI [{100 * o['ci95'][0]:.1f}, {100 * o['ci95'][1]:.1f}])"

    line = f"[eval] {tag}, {s.get('states', 'evaluation')} states: greedy {part(s['overall'])}"
    if "sampled" in s:
        line += f", {sampling_label(s['sampled'])} {part(s['sampled']['overall'])}"
    return line + f" in {s['eval_s']:.0f} s"


def before_after(cfg, evals, r) -> str:
    """The table a ttrl run ends with: its first and last evaluation, greedy and sampled, with CIs."""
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

"""Evaluation with LIBERO's protocol: every task from each of its fixed initial states (50 by default),
greedy decoding, the episode ends at the first success or the horizon; success rates per task and per
suite with Wilson 95% confidence intervals, as a Markdown table and a JSON-ready dict."""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np

from envs.tasks import state_offset
from t2vla_jax.actions import StatsBound
from t2vla_jax.policies.base import check_execute, executed_actions
from t2vla_jax.rollout import horizon_chunks, rollout, success_within


def wilson_interval(successes: int, n: int, z: float = 1.96) -> tuple[float, float]:
    """Wilson score interval of a binomial proportion (well behaved at 0% and 100%, unlike the normal one)."""
    if n <= 0:
        return 0.0, 1.0
    p = successes / n
    denom = 1.0 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / denom
    return max(0.0, centre - half), min(1.0, centre + half)


def n_chunks_for(env, chunk: int, max_steps: int | None) -> int:
    horizon = int(np.max(env.tasks.horizon))
    steps = horizon if max_steps is None else min(horizon, max_steps)
    return (steps + chunk - 1) // chunk


def video_episodes(n_tasks: int, n_inits: int, n_videos: int) -> list[int]:
    """The episodes filmed: each task's first initial state, up to ``n_videos`` (task-major order)."""
    return [t * n_inits for t in range(n_tasks)][:n_videos]


def make_evaluator(env, policy, stats, *, n_inits: int, max_steps: int | None = None, n_videos: int = 0,
                   sample: bool = False, execute: int | None = None, states: str = "evaluation",
                   film: list[int] | None = None):
    """A jitted ``evaluate(params) -> (success (n_tasks * n_inits,) bool, first_step, qpos of the video
    episodes or None)``; episodes are ordered task-major (task t, init i at t * n_inits + i). ``stats`` is
    the program's argument, not a constant in it: ``evaluate.stats = other`` (same ``varies``) reuses the
    compiled program (``actions.StatsBound``).

    ``states`` names the set of fixed initial states (``envs.tasks.STATE_SET_OFFSETS``): "evaluation"
    for reported numbers, "selection" for everything that chooses; ``evaluate(..., offset=...)`` takes
    another set's offset with the same compiled program.

    ``sample=True`` evaluates the sampling policy instead of the greedy one: ``evaluate(params,
    temperature, key)`` (one compile serves every temperature; the flow policy samples at its noise level).
    ``execute`` runs only the first actions of each chunk before re-planning (``rollout``; default: the
    policy's own rule, ``policy.executed``); the episode keeps its horizon in environment steps.

    ``film`` names the episodes whose joint positions are returned (default: ``video_episodes``)."""
    chunk = executed_actions(policy) if execute is None else check_execute(execute, policy.horizon)
    n_chunks = n_chunks_for(env, chunk, max_steps)
    n_tasks = env.n_tasks
    tasks = jnp.repeat(jnp.arange(n_tasks, dtype=jnp.int32), n_inits)
    inits = jnp.tile(jnp.arange(n_inits, dtype=jnp.int32), n_tasks)
    filmed = video_episodes(n_tasks, n_inits, n_videos) if film is None else list(film)
    if any(not 0 <= i < n_tasks * n_inits for i in filmed):
        raise ValueError(f"film: episodes must lie in [0, {n_tasks * n_inits}), got {filmed}")
    video_idx = jnp.asarray(filmed, jnp.int32)

    @jax.jit
    def evaluate(params, stats, temperature=1.0, key=jax.random.PRNGKey(0), offset=state_offset(states)):
        keys = jax.random.split(jax.random.PRNGKey(0), tasks.shape[0])  # unused: the inits are fixed
        state = jax.vmap(env.reset_to)(keys, tasks, inits + offset)
        _, rec = rollout(env, policy, params, stats, state, key, n_chunks=n_chunks, greedy=not sample,
                         temperature=temperature, record_qpos=bool(filmed), execute=chunk)
        limit = horizon_chunks(state.info["horizon"], chunk, n_chunks) * chunk
        success = success_within(rec["success"], limit)
        t = jnp.arange(rec["success"].shape[1])[None]
        first = jnp.argmax(rec["success"] & (t < limit[:, None]), axis=1)
        first = jnp.where(success, first, limit)
        qpos = rec["qpos"][video_idx] if filmed else None
        return success, first, qpos

    return StatsBound(evaluate, stats)  # the statistics are an argument: see actions.StatsBound


def summarize(success: np.ndarray, task_names, n_inits: int, suite: str) -> dict:
    """Per-task and whole-suite success with 95% CIs."""
    success = np.asarray(success).reshape(len(task_names), n_inits)
    tasks = {}
    for name, row in zip(task_names, success):
        k = int(row.sum())
        lo, hi = wilson_interval(k, n_inits)
        tasks[name] = {"successes": k, "episodes": n_inits, "rate": k / n_inits, "ci95": [lo, hi]}
    k, n = int(success.sum()), success.size
    lo, hi = wilson_interval(k, n)
    return {"suite": suite, "tasks": tasks,
            "overall": {"successes": k, "episodes": n, "rate": k / n, "ci95": [lo, hi]}}


def markdown_table(summary: dict, title: str = "") -> str:
    lines = [f"**{title}**", ""] if title else []
    lines += ["| task | success | rate | 95% CI |", "| --- | ---: | ---: | --- |"]
    rows = list(summary["tasks"].items()) + [(f"**{summary['suite']} (all)**", summary["overall"])]
    for name, r in rows:
        lines.append(f"| {name} | {r['successes']}/{r['episodes']} | {100 * r['rate']:.1f}% | "
                     f"[{100 * r['ci95'][0]:.1f}, {100 * r['ci95'][1]:.1f}] |")
    return "\n".join(lines)


def run_evaluators(cfg, env, policy, stats):
    """A run's two evaluators on ``cfg.env.states``: the greedy one (filming ``eval.videos`` episodes) and,
    with ``eval.sampled``, the sampling one (``evaluate(params, temperature, key)``), else None. The eval
    and ttrl stages and the ahead-of-time compilation (``precompile``) build them here, so the programs
    compiled ahead are the ones the stage calls."""
    kw = dict(n_inits=cfg.eval.inits, max_steps=cfg.env.max_steps, states=cfg.env.states)
    greedy = make_evaluator(env, policy, stats, n_videos=cfg.eval.videos, **kw)
    sampler = make_evaluator(env, policy, stats, sample=True, **kw) if cfg.eval.sampled else None
    return greedy, sampler

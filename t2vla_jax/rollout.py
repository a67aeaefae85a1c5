"""Policy rollouts on MJX: a ``lax.scan`` over policy calls, each sampling (or greedily decoding) an action
chunk of H steps that an inner ``lax.scan`` executes open-loop (all H, or the first ``execute`` of them
before the policy is asked again); the camera renders once per chunk.

Everything is batched over environments on the leading axis and jittable; ``n_chunks`` and the mode are
static. What is recorded:

  per chunk  obs (the observation the chunk was decided from), aux and log_prob (sampling mode; what
             re-scoring needs), kl to the reference policy (if given), motion (end-effector path length
             plus finger travel, metres: the robot-stops rule)
  per step   action (normalised policy-space action executed), success (the env's predicate, for the
             oracle, evaluation and monitoring only), ee (end-effector position), qpos (optional, videos)

Effective horizons are computed from these records by the functions below, not by the env.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from envs.scene import FINGER_OPEN
from t2vla_jax.actions import ActionStats
from t2vla_jax.policies.base import check_execute, executed_actions


def rollout(env, policy, params, stats: ActionStats, state, rng, *, n_chunks: int, greedy: bool = False,
            temperature=1.0, ref_params=None, record_qpos: bool = False, execute: int | None = None):
    """Run ``n_chunks`` chunks from the batched env ``state``; returns (final state, records dict).

    ``execute``: actions of each chunk executed before re-planning (default: the policy's own rule,
    ``policy.executed``, all ``policy.horizon`` unless its ``execute`` says fewer); the per-step records
    then hold ``execute`` steps per chunk. Shorter execution is closed-loop more often (receding horizon)
    at the price of more policy calls and renders. In sampling mode it must be the policy's own rule, whose
    log-probabilities cover exactly the executed actions."""
    own = executed_actions(policy)
    execute = own if execute is None else check_execute(execute, policy.horizon)
    if not greedy and execute != own:
        raise ValueError(f"sampling rollouts execute the policy's own {own} actions per chunk (its log-probs "
                         f"cover those), got execute={execute}; set the policy's execute instead")
    step = jax.vmap(lambda s, a: env.step(s, a, observe=False))
    observe = jax.vmap(env.observe)
    ee_pose = jax.vmap(env.ee_pose)

    def chunk_fn(state, key):
        obs = state.obs
        if greedy:
            chunk = policy.greedy(params, obs)
            aux = None
        else:
            chunk, aux = policy.sample(params, obs, key, temperature)
        env_chunk = stats.denormalize(chunk[:, :execute])
        ee0, _, open0 = ee_pose(state.pipeline_state)

        def inner(s, a):
            s = step(s, a)
            qpos = s.pipeline_state.qpos if record_qpos else None
            return s, (s.info["success"], ee_pose(s.pipeline_state)[0], qpos)

        state, (success, ee, qpos) = jax.lax.scan(inner, state, jnp.swapaxes(env_chunk, 0, 1))
        ee1, _, open1 = ee_pose(state.pipeline_state)
        state = state.replace(obs=observe(state.pipeline_state, state.info["task_id"]))
        out = {"action": chunk[:, :execute], "success": jnp.swapaxes(success, 0, 1), "ee": jnp.swapaxes(ee, 0, 1),
               "motion": jnp.linalg.norm(ee1 - ee0, axis=-1) + FINGER_OPEN * jnp.abs(open1 - open0)}
        if record_qpos:
            out["qpos"] = jnp.swapaxes(qpos, 0, 1)
        if not greedy:
            out["aux"] = aux
            out["log_prob"] = aux.log_prob
            out["obs"] = obs
            if ref_params is not None:
                out["kl"] = jnp.sum(policy.kl(params, ref_params, obs, aux), axis=-1)
        return state, out

    state, rec = jax.lax.scan(chunk_fn, state, jax.random.split(rng, n_chunks))
    # (C, N, ...) -> (N, C, ...); per-step records -> (N, C * H, ...)
    rec = jax.tree_util.tree_map(lambda x: jnp.swapaxes(x, 0, 1), rec)
    for k in ("action", "success", "ee", "qpos"):
        if k not in rec:
            continue
        x = rec[k]
        rec[k] = x.reshape(x.shape[0], -1, *x.shape[3:])
    return state, rec


def horizon_chunks(horizon, chunk: int, n_chunks: int):
    """Chunks that fit within each rollout's task horizon (N,)."""
    return jnp.minimum((horizon + chunk - 1) // chunk, n_chunks).astype(jnp.int32)


def robot_stop_chunks(motion, idle_chunks: int, threshold: float, limit):
    """The robot-stops rule of DESIGN.md: a rollout ends after the first run of ``idle_chunks`` consecutive
    chunks whose motion is below ``threshold`` (those chunks included), or at ``limit`` chunks.

    motion: (N, C) per-chunk motion; limit: (N,) chunks allowed by the horizon. Returns (N,) int32 L_i.
    Reads only what the policy did (its own motion), never the env's success.
    """
    n, c = motion.shape
    idle = (motion < threshold).astype(jnp.int32)
    csum = jnp.cumsum(idle, axis=1)
    prev = jnp.concatenate([jnp.zeros((n, idle_chunks), jnp.int32), csum], axis=1)[:, :c]
    window_full = (csum - prev) >= idle_chunks  # chunks c-k+1..c all idle
    first = jnp.where(window_full.any(1), jnp.argmax(window_full, axis=1) + 1, c)
    return jnp.minimum(first, limit).astype(jnp.int32)


def first_success_chunks(success_steps, chunk: int, limit):
    """LIBERO's rule (oracle mode and evaluation): the episode ends with the chunk of the first success.
    success_steps: (N, C * H) bool. Returns (N,) int32 chunk counts, ``limit`` if never successful."""
    n = success_steps.shape[0]
    per_chunk = success_steps.reshape(n, -1, chunk).any(-1)
    first = jnp.where(per_chunk.any(1), jnp.argmax(per_chunk, axis=1) + 1, per_chunk.shape[1])
    return jnp.minimum(first, limit).astype(jnp.int32)


def success_within(success_steps, n_steps):
    """Whether the task succeeded at any step before ``n_steps`` (N,)."""
    t = jnp.arange(success_steps.shape[1])[None]
    return jnp.any(success_steps & (t < n_steps[:, None]), axis=1)

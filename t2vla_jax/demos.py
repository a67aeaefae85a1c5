"""Demonstration datasets from the scripted experts: generated in jitted batches, stored on disk, sampled
for SFT.

Format (``demos.npz``, NumPy's uncompressed archive, plus the same metadata beside it as ``demos.json``):

    image        (N, T, S, S, 3) uint8    agent-view image *before* each step's action
    wrist_image  (N, T, S, S, 3) uint8    the wrist camera's image, when the env has one (meta
                                          ``wrist_camera``)
    proprio      (N, T, 6)       float32  proprio before each step
    instruction  (N, 20)         int32    word ids of the task's instruction
    action       (N, T, 7)       float32  the expert's environment action (un-normalised)
    objects      (N, T, 2, 3)    float32  world xyz, before each step, of the two objects the expert's
                                          current plan step acts on (A, then B; A again for one-object
                                          skills): the target of ``policy.object_aux`` (absent from
                                          datasets made before it existed)
    length       (N,)            int32    valid steps: until the expert finished, plus ``hold_steps``
    task_id      (N,)            int32    index into ``meta.tasks``
    success      (N,)            bool     the task's success predicate at the last valid step
    meta         ()              str      JSON: format, suite, tasks, seed, per_task, image_size,
                                          hold_steps, action_stats (low/high/varies per dimension), ...

Initial states are *sampled* from the tasks' placement regions with the seed, never the 50 fixed
evaluation states, so evaluation measures generalisation to unseen placements. Failed expert episodes
are dropped unless ``keep_failed`` (the experts succeed >= 96% of the time; see docs/ENVS.md).
"""

from __future__ import annotations

import json
import os
import time

import jax
import jax.numpy as jnp
import numpy as np

from envs.env import ManipulationEnv
from envs.expert import HELD_DIMS, SPEED_RANGE, expert_action, init_expert
from t2vla_jax.actions import GRIPPER_DIM, ActionStats

FORMAT = "t2vla-demos/1"


def _episode(env: ManipulationEnv, rng, task_id, n_steps: int, speed_range=SPEED_RANGE):
    """One expert episode from a sampled initial state, recording the observation before every step."""
    k_reset, k_exp, k_loop = jax.random.split(rng, 3)
    state = env.reset_to(k_reset, task_id, -1)
    es = init_expert(k_exp, speed_range)
    n_plan = jnp.sum(env.task_arrays["plan_skill"][task_id] > 0)

    def body(carry, key):
        state, es = carry
        obs = state.obs
        action, es_next = expert_action(env, state, es, key)
        nxt = env.step(state, action, observe=True)
        out = {"image": obs["image"], "proprio": obs["proprio"], "action": action,
               **({"wrist_image": obs["wrist_image"]} if "wrist_image" in obs else {}),
               "objects": _plan_objects(env, state, es, task_id, n_plan),
               "active": es.step_idx < n_plan, "success": nxt.info["success"]}
        return (nxt, es_next), out

    _, traj = jax.lax.scan(body, (state, es), jax.random.split(k_loop, n_steps))
    return traj


def _plan_objects(env: ManipulationEnv, state, es, task_id, n_plan):
    """(2, 3) world positions of the current plan step's objects A and B (A twice when the skill has no
    B); after the plan's last step, those of the last step."""
    t = env.task_arrays
    s = jnp.clip(jnp.minimum(es.step_idx, n_plan - 1), 0, t["plan_a"].shape[1] - 1)
    a = t["plan_a"][task_id, s]
    b = jnp.where(t["plan_b"][task_id, s] >= 0, t["plan_b"][task_id, s], a)
    pos = env.entity_state(state.pipeline_state)[0]
    return jnp.stack([pos[a], pos[b]]).astype(jnp.float32)


_RUNNERS: dict = {}


def _runner(env: ManipulationEnv, n_steps: int, speed_range=SPEED_RANGE):
    """One jitted batch of episodes per (env, n_steps, speeds), reused across calls (~40 s to compile on CPU)."""
    key = (id(env), n_steps, tuple(speed_range))
    if key not in _RUNNERS:
        _RUNNERS[key] = (env, jax.jit(jax.vmap(lambda k, t: _episode(env, k, t, n_steps, speed_range))))
    return _RUNNERS[key][1]


def generate(env: ManipulationEnv, per_task: int, seed: int, *, hold_steps: int = 16,
             max_steps: int | None = None, batch: int = 512, keep_failed: bool = False,
             progress: bool = False, speed_range: tuple[float, float] = SPEED_RANGE, on_compiled=None) -> dict:
    """``per_task`` successful expert demonstrations of every task of ``env`` (numpy arrays, see module doc).

    Episodes run in jitted, vmapped batches of at most ``batch``; failed ones are replaced by extra
    attempts (up to 3 rounds) so each task gets ``per_task`` demonstrations when the expert allows.
    ``on_compiled()`` is called once the batch's program is compiled, before it first runs (the pipeline
    starts compiling its later programs there: the run itself leaves a core idle on the CPU).
    """
    if not env.camera_enabled:
        raise ValueError("demonstrations need the camera: make the env with camera_enabled=True")
    horizon = int(np.max(env.tasks.horizon))
    n_steps = horizon if max_steps is None else min(horizon, max_steps)
    n_tasks = env.n_tasks
    total = n_tasks * per_task
    size = min(batch, total + max(1, total // 8))  # a little spare for failures
    run = _runner(env, n_steps, tuple(float(x) for x in speed_range))
    kept: dict[int, list] = {t: [] for t in range(n_tasks)}
    key = jax.random.PRNGKey(seed)
    attempts = 0
    t0 = time.time()
    for round_ in range(3 + (total + size - 1) // size):
        need = [t for t in range(n_tasks) for _ in range(per_task - len(kept[t]))]
        if not need:
            break
        tasks = np.resize(np.asarray(need, np.int32), size)  # fill the batch (fixed shape: one compile)
        key, sub = jax.random.split(key)
        args = (jax.random.split(sub, size), jnp.asarray(tasks))
        if on_compiled is not None and attempts == 0:
            run.lower(*args).compile()  # the jit's in-memory caches then serve the call below
            on_compiled()
        traj = jax.device_get(run(*args))
        attempts += size
        active = traj["active"]
        done_at = np.where(active.any(1), active.shape[1] - np.argmax(active[:, ::-1], axis=1), 0)
        length = np.minimum(done_at + hold_steps, n_steps)
        for i, t in enumerate(tasks):
            ok = bool(traj["success"][i, length[i] - 1])
            if (ok or keep_failed) and len(kept[int(t)]) < per_task:
                kept[int(t)].append({k: v[i] for k, v in traj.items()} | {"length": length[i], "ok": ok})
        if progress:
            got = sum(len(v) for v in kept.values())
            print(f"demos: {got}/{total} kept after {attempts} episodes ({time.time() - t0:.0f} s)", flush=True)
    eps = [(t, e) for t in range(n_tasks) for e in kept[t]]
    short = {env.suite.task_names[t]: per_task - len(kept[t]) for t in range(n_tasks) if len(kept[t]) < per_task}
    if not eps:
        raise RuntimeError("the expert produced no successful demonstration")
    data = {
        "image": np.stack([e["image"] for _, e in eps]).astype(np.uint8),
        **({"wrist_image": np.stack([e["wrist_image"] for _, e in eps]).astype(np.uint8)} if env.wrist_camera else {}),
        "proprio": np.stack([e["proprio"] for _, e in eps]).astype(np.float32),
        "instruction": np.asarray(env.instructions)[[t for t, _ in eps]].astype(np.int32),
        "action": np.stack([e["action"] for _, e in eps]).astype(np.float32),
        "objects": np.stack([e["objects"] for _, e in eps]).astype(np.float32),
        "length": np.asarray([e["length"] for _, e in eps], np.int32),
        "task_id": np.asarray([t for t, _ in eps], np.int32),
        "success": np.asarray([e["ok"] for _, e in eps], bool),
    }
    valid = np.arange(n_steps)[None] < data["length"][:, None]
    stats = ActionStats.from_actions(data["action"][valid])
    data["meta"] = {
        "format": FORMAT, "suite": env.suite.name, "tasks": list(env.suite.task_names), "seed": seed,
        "per_task": per_task, "image_size": env.image_size, "wrist_camera": env.wrist_camera, "hold_steps": hold_steps, "n_steps": n_steps,
        "speed_range": [float(x) for x in speed_range],
        "episodes": len(eps), "attempts": attempts, "missing": short, "action_stats": stats.to_json(),
        "mean_length": float(data["length"].mean()), "generation_s": round(time.time() - t0, 2),
    }
    return data


def expected_stats(action_dim: int = 7) -> ActionStats:
    """Action statistics with the layout the experts' demonstrations have (``envs.expert.HELD_DIMS`` and the
    gripper constant, every other dimension varying) and placeholder values: what programs that take the
    statistics as an argument (``actions.StatsBound``) can be compiled against before the demos exist.
    Check the demos' own statistics with ``ActionStats.same_layout`` (a task set that never turns the
    gripper, for example, leaves yaw constant too)."""
    varies = np.ones(action_dim, bool)
    varies[list(HELD_DIMS) + [GRIPPER_DIM]] = False
    return ActionStats(low=-jnp.ones(action_dim), high=jnp.ones(action_dim), varies=jnp.asarray(varies))


def save(data: dict, path: str) -> None:
    """Write ``path`` (.npz) and its metadata as ``.json`` beside it, atomically (tmp file + rename)."""
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    arrays = {k: v for k, v in data.items() if k != "meta"}
    tmp = path + ".tmp.npz"
    np.savez(tmp, meta=np.asarray(json.dumps(data["meta"])), **arrays)
    os.replace(tmp, path)
    with open(os.path.splitext(path)[0] + ".json", "w") as f:
        json.dump(data["meta"], f, indent=1)


def load(path: str) -> dict:
    if not os.path.exists(path):
        raise FileNotFoundError(f"no demonstration dataset at {path!r}; run the 'demos' stage first")
    with np.load(path) as z:
        data = {k: z[k] for k in z.files if k != "meta"}
        data["meta"] = json.loads(str(z["meta"]))
    if data["meta"].get("format") != FORMAT:
        raise ValueError(f"{path!r} is not a {FORMAT} dataset (format {data['meta'].get('format')!r})")
    return data


def subset(data: dict, per_task: int) -> dict:
    """The first ``per_task`` demonstrations of every task (e.g. the 1-shot set from the full one); the
    action statistics are recomputed from what is kept, as if only it had been collected."""
    keep = np.concatenate([np.flatnonzero(data["task_id"] == t)[:per_task] for t in np.unique(data["task_id"])])
    out = {k: v[keep] for k, v in data.items() if k != "meta"}
    valid = np.arange(out["action"].shape[1])[None] < out["length"][:, None]
    meta = dict(data["meta"], per_task=per_task, episodes=int(keep.size), subset_of=data["meta"]["per_task"],
                action_stats=ActionStats.from_actions(out["action"][valid]).to_json())
    out["meta"] = meta
    return out


def action_stats(data: dict) -> ActionStats:
    return ActionStats.from_json(data["meta"]["action_stats"])


# The frame of the auxiliary object target (policy.object_frame): "world" positions, or "gripper"
# offsets (object minus end-effector xyz, proprio[:3]). An action is a gripper motion, so the offset is
# what aiming needs; the world position leaves the subtraction to the action head.
OBJECT_FRAMES = ("world", "gripper")


def object_targets(objects, proprio, frame: str = "world"):
    """The auxiliary target before standardising: (..., 2, 3) positions in ``frame`` (OBJECT_FRAMES)."""
    if frame not in OBJECT_FRAMES:
        raise ValueError(f"policy.object_frame must be one of {list(OBJECT_FRAMES)}, got {frame!r}")
    return objects if frame == "world" else objects - proprio[..., None, :3]


def object_norm(data: dict, frame: str = "world") -> tuple[np.ndarray, np.ndarray]:
    """Per-coordinate mean and std (6,) of the auxiliary target (``objects`` in ``frame``) over the valid
    steps (std floored at 1 cm), which standardise it so its loss weight means the same in every suite."""
    if "objects" not in data:
        raise ValueError("policy.object_aux > 0 needs object positions, which this demonstration dataset "
                         "does not record (made before they were); regenerate it with the 'demos' stage")
    valid = np.arange(data["objects"].shape[1])[None] < data["length"][:, None]
    flat = object_targets(data["objects"], data["proprio"], frame)[valid].reshape(-1, 6)
    return flat.mean(0).astype(np.float32), np.maximum(flat.std(0), 0.01).astype(np.float32)


def sample_batch(dev: dict, stats: ActionStats, rng, batch_size: int, horizon: int, objects_norm=None,
                 object_frame: str = "world") -> dict:
    """A jittable SFT batch: uniform valid (episode, step) pairs; the observation at that step and the
    normalised action chunk that follows (past the episode's end, the last action is repeated). With
    ``objects_norm`` (mean, std), also the standardised positions (B, 6) of the plan step's objects, in
    ``object_frame`` (OBJECT_FRAMES)."""
    k_e, k_t = jax.random.split(rng)
    n = dev["length"].shape[0]
    e = jax.random.randint(k_e, (batch_size,), 0, n)
    length = dev["length"][e]
    t = jnp.floor(jax.random.uniform(k_t, (batch_size,)) * length).astype(jnp.int32)
    idx = jnp.minimum(t[:, None] + jnp.arange(horizon)[None], length[:, None] - 1)
    actions = dev["action"][e[:, None], idx]  # (B, H, A)
    obs = {"image": dev["image"][e, t], "proprio": dev["proprio"][e, t], "instruction": dev["instruction"][e]}
    if "wrist_image" in dev:
        obs["wrist_image"] = dev["wrist_image"][e, t]
    batch = {"obs": obs, "actions": stats.normalize(actions)}
    if objects_norm is not None:
        target = object_targets(dev["objects"][e, t], obs["proprio"], object_frame)
        batch["objects"] = (target.reshape(batch_size, 6) - objects_norm[0]) / objects_norm[1]
    return batch


__all__ = ["generate", "save", "load", "subset", "action_stats", "object_norm", "object_targets", "OBJECT_FRAMES", "sample_batch", "FORMAT"]

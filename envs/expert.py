"""Scripted experts: a jittable, batched waypoint controller that executes a task's plan.

Each plan step is a skill (pick_place, push, open, press) made of phases; every phase has a waypoint
(position, yaw, gripper) computed from the current simulator state, and ends when the waypoint is reached
(and a minimum dwell has passed, or a skill-specific condition holds) or a timeout expires. After the last
step the expert holds still with the gripper open until the horizon, so demonstrations end with the robot
stopped (the trainer's effective-horizon rule relies on it). Timing is randomised per episode (speed
factor, dwell lengths) and actions carry small noise, so demonstrations differ in pace and path.

The expert reads privileged state (object poses); it is a demonstrator, not a policy.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import struct

from envs.env import POS_SCALE, YAW_SCALE, ManipulationEnv
from envs.tasks import SKILLS

N_PHASES = 8
CLEAR_Z = 0.13  # carrying height of the gripper origin
FINGER_HALF_H = 0.035  # fingers reach this far below the gripper origin
OPEN, CLOSE = -1.0, 1.0
PUSH_GRIP = 0.45  # fingers ~12 mm open each


@struct.dataclass
class ExpertState:
    step_idx: jax.Array  # index into the task's plan
    phase: jax.Array
    timer: jax.Array
    speed: jax.Array  # per-episode pace factor
    dwell: jax.Array  # per-episode extra dwell steps at grasp / release
    yaw_goal: jax.Array  # yaw chosen when the skill started (kept fixed through the skill)


SPEED_RANGE = (0.55, 1.0)


def init_expert(rng: jax.Array, speed_range: tuple[float, float] = SPEED_RANGE) -> ExpertState:
    """A fresh expert; its pace factor is drawn from ``speed_range`` (a narrower range gives less
    multi-modal demonstrations)."""
    k1, k2 = jax.random.split(rng)
    return ExpertState(step_idx=jnp.int32(0), phase=jnp.int32(0), timer=jnp.int32(0),
                       speed=jax.random.uniform(k1, (), minval=speed_range[0], maxval=speed_range[1]),
                       dwell=jax.random.randint(k2, (), 0, 4), yaw_goal=jnp.float32(0.0))


def _wrap(angle, period):
    return (angle + period / 2) % period - period / 2


def _grasp_yaw(obj_yaw, half):
    """Gripper yaw that closes the fingers (local y) across the object's narrow side, nearest to 0."""
    square = jnp.abs(half[0] - half[1]) < 1e-3
    return jnp.where(square, _wrap(obj_yaw, jnp.pi / 2), _wrap(obj_yaw, jnp.pi))


class _Phases(struct.PyTreeNode):
    target: jax.Array  # (N_PHASES, 3)
    grip: jax.Array  # (N_PHASES,)
    tol: jax.Array  # (N_PHASES,) reach tolerance (m); inf: counts as reached at once (a dwell),
    #                  -1: never reached (the phase ends by its condition or timeout)
    min_t: jax.Array  # (N_PHASES,) minimum dwell (steps)
    max_t: jax.Array  # (N_PHASES,) timeout (steps)
    extra: jax.Array  # (N_PHASES,) bool, a skill-specific condition that also ends the phase
    pace: jax.Array  # (N_PHASES,) speed multiplier
    n: jax.Array  # number of phases of this skill


def _phases(targets, grips, tols, min_t, max_t, extra=None, pace=None) -> _Phases:
    n = len(targets)
    pad = N_PHASES - n
    t = jnp.stack([jnp.asarray(x, jnp.float32) for x in targets] + [targets[-1]] * pad)
    f = lambda xs, fill: jnp.asarray(list(xs) + [fill] * pad, jnp.float32)  # noqa: E731
    ex = jnp.zeros((N_PHASES,), bool) if extra is None else jnp.asarray(list(extra) + [False] * pad)
    pace = f([1.0] * n if pace is None else pace, 1.0)
    return _Phases(target=t, grip=f(grips, OPEN), tol=f(tols, 1.0), min_t=f(min_t, 0), max_t=f(max_t, 1),
                   extra=ex, pace=pace, n=jnp.int32(n))


def _skill_phases(env: ManipulationEnv, data, task_id, es: ExpertState, ee):
    """Waypoints of the current skill's phases, from the current state."""
    t = env.task_arrays
    s_idx = jnp.minimum(es.step_idx, t["plan_skill"].shape[1] - 1)
    skill = t["plan_skill"][task_id, s_idx]
    a = t["plan_a"][task_id, s_idx]
    b = jnp.maximum(t["plan_b"][task_id, s_idx], 0)
    param = t["plan_param"][task_id, s_idx]
    pos, yaw, floor, joint_q = env.entity_state(data)
    half = jnp.asarray(env.entity_half_sizes)
    pa, ha, pb, hb = pos[a], half[a], pos[b], half[b]
    dw = es.dwell.astype(jnp.float32)
    inf = jnp.inf

    # pick_place: above, down, close, lift, over destination, lower, release, retreat. The fingertips
    # stop 4 mm above the object's bottom, so they never straddle what the object stands on.
    grasp_off = FINGER_HALF_H + 0.004 - ha[2]
    grasp_z = pa[2] + grasp_off
    up = lambda z: jnp.append(ee[:2], z)  # noqa: E731  (straight up from where the gripper is)
    b_kind = jnp.asarray([{"basket": 1, "drawer": 2}.get(o.kind, 0) for o in env.suite.objects])[b]
    drawer_front = jnp.array([0.0, -0.018])  # the drawer's exposed part is its front
    dest_xy = pb[:2] + param + jnp.where(b_kind == 2, drawer_front, 0.0)
    place_z = grasp_off + jnp.select([b_kind == 1, b_kind == 2], [ha[2] + 0.03, floor[b] + ha[2] + 0.02],
                                     pb[2] + hb[2] + ha[2] + 0.005)
    carry_z = jnp.maximum(CLEAR_Z, place_z + 0.04)
    pick = _phases(
        [jnp.append(pa[:2], jnp.maximum(grasp_z + 0.07, carry_z)), jnp.append(pa[:2], grasp_z),
         jnp.append(pa[:2], grasp_z),
         up(carry_z), jnp.append(dest_xy, carry_z), jnp.append(dest_xy, place_z),
         jnp.append(dest_xy, place_z), up(carry_z)],
        [OPEN, OPEN, CLOSE, CLOSE, CLOSE, CLOSE, OPEN, OPEN],
        [0.008, 0.005, inf, 0.02, 0.01, 0.006, inf, 0.02],
        [0, 0, 5 + dw, 0, 0, 0, 4 + dw, 0],
        [60, 30, 12, 40, 70, 16, 10, 30],
    )
    # push A to the target xy `param`: behind it, down, through, up. The fingers are half open, so the
    # object is pushed at two points (a 4.4 cm pad), and the push itself is slow; both keep it straight.
    d = param - pa[:2]
    u = d / jnp.maximum(jnp.linalg.norm(d), 1e-6)
    reach = jnp.max(ha[:2]) + 0.03
    push_z = FINGER_HALF_H + 0.006  # fingertips 6 mm above the table
    end_xy = param - u * (jnp.max(ha[:2]) + 0.012)
    push = _phases(
        [jnp.append(pa[:2] - u * reach, CLEAR_Z * 0.6), jnp.append(pa[:2] - u * reach, push_z),
         jnp.append(end_xy, push_z), up(CLEAR_Z)],
        [PUSH_GRIP] * 4,
        [0.008, 0.006, 0.008, 0.02],
        [0, 0, 0, 0],
        [60, 30, 90, 30],
        pace=[1.0, 1.0, 0.6, 1.0],
    )
    # open the drawer A: over the handle, down, close, pull, release, up
    handle = pa + jnp.array([0.0, -ha[1] - 0.025, ha[2]])
    pull_y = handle[1] - 0.09
    drawer_open = joint_q[a] > 0.072
    open_ = _phases(
        [handle + jnp.array([0, 0, 0.07]), handle, handle, jnp.array([handle[0], pull_y, handle[2]]),
         ee, up(handle[2] + 0.08)],
        [OPEN, OPEN, CLOSE, CLOSE, OPEN, OPEN],
        [0.008, 0.005, inf, -1.0, inf, 0.02],
        [0, 0, 5 + dw, 0, 4 + dw, 0],
        [60, 30, 12, 60, 10, 30],
        extra=[False, False, False, drawer_open, False, False],
    )
    # press the button A with closed fingers
    top = pa[2] + ha[2]
    pressed = joint_q[a] < -0.011
    press = _phases(
        [jnp.append(pa[:2], top + FINGER_HALF_H + 0.05), jnp.append(pa[:2], top + FINGER_HALF_H - 0.014),
         jnp.append(pa[:2], top + FINGER_HALF_H - 0.014), up(top + FINGER_HALF_H + 0.06)],
        [CLOSE, CLOSE, CLOSE, CLOSE],
        [0.008, -1.0, inf, 0.02],
        [0, 0, 3 + dw, 0],
        [60, 30, 6, 30],
        extra=[False, pressed, False, False],
    )
    table = [pick, pick, push, open_, press]  # index = SKILLS ("none" reuses pick; masked by `active`)
    assert len(table) == len(SKILLS)
    phases = jax.tree_util.tree_map(lambda *xs: jnp.stack(xs)[skill], *table)
    yaw_goal = jnp.where(skill == SKILLS.index("pick_place"), _grasp_yaw(yaw[a], ha), 0.0)
    return skill, phases, yaw_goal


# The action dimensions the experts never move (roll and pitch; the action is xyz motion, roll, pitch, yaw,
# gripper): their demonstrations' statistics mark them constant, which fixes the programs' layout before
# any demonstration exists (t2vla_jax.demos.expected_stats).
HELD_DIMS = (3, 4)


def expert_action(env: ManipulationEnv, state, es: ExpertState, rng: jax.Array):
    """(action (7,), next ExpertState) for one env; vmap it over a batch."""
    data = state.pipeline_state
    task_id = state.info["task_id"]
    n_steps = jnp.sum(env.task_arrays["plan_skill"][task_id] > 0)
    active = es.step_idx < n_steps
    ee, ee_yaw, _ = env.ee_pose(data)
    _, ph, yaw_now_goal = _skill_phases(env, data, task_id, es, ee)
    yaw_goal = jnp.where((es.phase == 0) & (es.timer == 0), yaw_now_goal, es.yaw_goal)
    p = jnp.minimum(es.phase, N_PHASES - 1)
    target, grip = ph.target[p], ph.grip[p]
    err = target - ee
    yaw_err = _wrap(yaw_goal - ee_yaw, 2 * jnp.pi)
    reached = (jnp.linalg.norm(err) < ph.tol[p]) & (jnp.abs(yaw_err) < 0.08)
    timer = es.timer + 1
    advance = ((reached | ph.extra[p]) & (timer >= ph.min_t[p])) | (timer >= ph.max_t[p])
    next_phase = jnp.where(advance, es.phase + 1, es.phase)
    skill_done = next_phase >= ph.n
    new = es.replace(
        step_idx=jnp.where(active & skill_done, es.step_idx + 1, es.step_idx),
        phase=jnp.where(skill_done, 0, next_phase),
        timer=jnp.where(advance, 0, timer),
        yaw_goal=yaw_goal,
    )
    # Proportional control, saturated, scaled by the episode's pace, with a little noise.
    noise_key, _ = jax.random.split(rng)  # (kept so the measured expert table stays reproducible)
    move = jnp.clip(err / POS_SCALE, -1.0, 1.0) * es.speed * ph.pace[p]
    move = move + 0.03 * jax.random.normal(noise_key, (3,)) * (jnp.linalg.norm(err) > 0.01)
    turn = jnp.clip(yaw_err / YAW_SCALE, -1.0, 1.0) * es.speed
    action = jnp.concatenate([move, jnp.zeros(len(HELD_DIMS)), turn[None], grip[None]])
    hold = jnp.array([0, 0, 0, 0, 0, 0, OPEN], jnp.float32)
    action = jnp.where(active, action, hold)
    return jnp.clip(action, -1.0, 1.0), new


def rollout_expert(env: ManipulationEnv, rng: jax.Array, task_id, init_index, n_steps: int, observe: bool = False,
                   speed_range: tuple[float, float] = SPEED_RANGE):
    """Run the expert for ``n_steps`` from a reset; returns (final state, trajectory dict of per-step
    ``action``, ``success``, ``qpos``, ``ee`` (gripper origin), ``proprio`` and, with ``observe``, ``image``).
    ``speed_range``: the expert's pace factor range ((p, p) fixes it, to compare paths step by step).

    Jittable (``n_steps`` static) and vmappable over ``rng``, ``task_id``, ``init_index``.
    """
    k_reset, k_exp, k_loop = jax.random.split(rng, 3)
    state = env.reset_to(k_reset, task_id, init_index)
    es = init_expert(k_exp, speed_range)

    def body(carry, key):
        state, es = carry
        action, es = expert_action(env, state, es, key)
        state = env.step(state, action, observe=observe)
        out = {"action": action, "success": state.info["success"], "qpos": state.pipeline_state.qpos,
               "ee": env.ee_pose(state.pipeline_state)[0],
               "proprio": state.obs["proprio"] if observe else env.proprio(state.pipeline_state)}
        if observe and env.camera_enabled:
            out["image"] = state.obs["image"]
        return (state, es), out

    (state, es), traj = jax.lax.scan(body, (state, es), jax.random.split(k_loop, n_steps))
    return state, traj


__all__ = ["ExpertState", "init_expert", "expert_action", "rollout_expert"]

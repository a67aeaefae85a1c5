"""The MJX manipulation environment of one suite, with Brax's ``Env`` interface.

Action (7-D, LIBERO's semantics, clipped to [-1, 1]): delta end-effector position (3, scaled by
``POS_SCALE`` m per control step), delta rotation (3: roll and pitch are accepted and ignored since the
gripper is kept vertical; yaw is scaled by ``YAW_SCALE`` rad), gripper (1: -1 open, +1 closed). Control is
20 Hz with ``SUBSTEPS`` physics steps of 10 ms; position actuators track a target that integrates the
deltas and never leads the measured pose by more than ``MAX_LEAD``.

Observation (a fixed-shape dict): ``image`` (H, W, 3) uint8 from the ray-cast agent-view camera,
optionally ``wrist_image``, ``proprio`` (end-effector xyz, sin/cos yaw, gripper opening in [0, 1]) float32,
``instruction`` (MAX_TOKENS,) int32 word ids.

``State.info`` holds ``task_id``, ``init_index`` (-1 for a freshly sampled initial state), ``step``,
``horizon`` and the actuator target; ``State.metrics['success']`` / ``info['success']`` is the task's
success predicate now. ``done`` is set only at the horizon: success never ends an episode inside the
env, so nothing a policy sees depends on it; evaluation applies LIBERO's first-success rule outside.
"""

from __future__ import annotations

import functools
import warnings

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from brax.envs.base import Env, State
from mujoco import mjx

from envs import camera, scene, tokenizer
from envs.predicates import clauses_hold, yaw_from_quat
from envs.tasks import N_EVAL_INITS, SuiteSpec, TaskArrays, compile_tasks, load_suite

POS_SCALE = 0.02
YAW_SCALE = 0.15
MAX_LEAD = 0.03
ACTION_SIZE = 7
WRIST_CAMERA = ([0.0, 0.0, 0.0], [0.0, 0.001, -1.0], 80)  # looking down, relative to the gripper; fov


def observation_spec(image_size: int, wrist_camera: bool = False) -> dict:
    """{key: (shape, dtype)} of one camera observation, as ``Policy.init`` takes it (no model is built)."""
    spec = {"image": ((image_size, image_size, 3), jnp.uint8), "proprio": ((6,), jnp.float32),
            "instruction": ((tokenizer.MAX_TOKENS,), jnp.int32)}
    if wrist_camera:
        spec["wrist_image"] = ((image_size, image_size, 3), jnp.uint8)
    return spec


class ManipulationEnv(Env):
    """All ten tasks of a suite in one MJX model; the task is chosen per episode (``State.info``)."""

    def __init__(self, suite: str | SuiteSpec, *, image_size: int = 32, camera_enabled: bool = True,
                 wrist_camera: bool = False, tasks: list[str] | None = None, physics: dict | None = None):
        # physics: overrides of scene.PHYSICS_DEFAULTS (solver iterations, substeps, contact caps), for
        # benchmarks/scene_levers.py; the shipped bases and every measurement use the defaults
        self.physics = scene.physics_options(physics)
        if not isinstance(image_size, int) or not 8 <= image_size <= 256:
            raise ValueError(f"image_size must be an int in [8, 256], got {image_size!r}")
        self.suite = load_suite(suite) if isinstance(suite, str) else suite
        if tasks is not None:
            unknown = [t for t in tasks if t not in self.suite.task_names]
            if unknown:
                raise ValueError(f"unknown task(s) {unknown} in suite {self.suite.name!r}; "
                                 f"valid tasks are {list(self.suite.task_names)}")
            keep = [self.suite.task_names.index(t) for t in tasks]
            self.suite = SuiteSpec(self.suite.name, self.suite.objects, self.suite.camera,
                                   tuple(self.suite.tasks[i] for i in keep))
        self.image_size = image_size
        self.camera_enabled = camera_enabled
        self.wrist_camera = wrist_camera
        self.mj_model = mujoco.MjModel.from_xml_string(scene.scene_xml(list(self.suite.objects), self.physics))
        self._sys = mjx.put_model(self.mj_model)
        self.tasks: TaskArrays = compile_tasks(self.suite)
        self._task_arrays = jax.tree_util.tree_map(jnp.asarray, vars(self.tasks))
        self._instructions = jnp.asarray(np.stack([tokenizer.encode(t.instruction) for t in self.suite.tasks]))
        unknown = sorted({w for t in self.suite.tasks for w in tokenizer.unknown_words(t.instruction)})
        if unknown:
            warnings.warn(f"suite {self.suite.name!r}: instruction words {unknown} are not in the tokenizer's "
                          f"vocabulary ({tokenizer.VOCABULARY_FILE}) and read as <unk>", stacklevel=2)
        self._setup_indices()
        cam = self.suite.camera
        self._dirs = jnp.asarray(camera.pinhole_rays(cam["pos"], cam["target"], cam["fov"], image_size, image_size))
        self._cam_pos = jnp.asarray(cam["pos"], jnp.float32)
        self._wrist_dirs = jnp.asarray(camera.pinhole_rays(*WRIST_CAMERA, image_size, image_size))
        self._rgba = jnp.asarray(self.mj_model.geom_rgba)
        # The physics and the camera as jitted functions of this env: a program that contains them (demos,
        # evaluation, the TTRL epoch) reuses their traced jaxpr instead of tracing MJX's Python again
        # (several seconds each on CPU; XLA still compiles each program whole).
        self._physics = jax.jit(self._physics_substeps)
        self._observe = jax.jit(self._observe_now)

    # ----------------------------------------------------------------------------------------------
    def _setup_indices(self):
        m = self.mj_model
        jid = lambda n: mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, n)  # noqa: E731
        bid = lambda n: mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, n)  # noqa: E731
        self._arm_qadr = np.array([m.jnt_qposadr[jid(n)] for n in ("ee_x", "ee_y", "ee_z", "ee_yaw")])
        self._finger_qadr = np.array([m.jnt_qposadr[jid(n)] for n in ("finger_l", "finger_r")])
        self._ee_home = np.asarray(scene.EE_HOME, np.float32)
        self._ctrl_lo = m.actuator_ctrlrange[:, 0].astype(np.float32)
        self._ctrl_hi = m.actuator_ctrlrange[:, 1].astype(np.float32)
        movables = self.suite.movables
        self._free_qadr = np.array([m.jnt_qposadr[jid(o.name)] for o in movables])
        self._free_dofadr = np.array([m.jnt_dofadr[jid(o.name)] for o in movables])
        objs = self.suite.objects
        self.entity_names = tuple(o.name for o in objs)
        self._ent_body = np.array([bid(o.name) for o in objs])
        self._ee_body = int(bid("ee"))
        half, floor, qadr = [], [], []
        for o in objs:
            if o.movable:
                half.append((*o.half_xy, o.half_height))
                floor.append(0.0)
                qadr.append(-1)
            else:
                half.append(tuple(o.size[:3]))
                floor.append(0.009 if o.kind == "drawer" else 0.0)
                qadr.append(m.jnt_qposadr[jid(o.name)] if o.kind in ("drawer", "button") else -1)
        self._ent_half = np.asarray(half, np.float32)
        self._ent_floor = np.asarray(floor, np.float32)
        self._ent_qadr = np.asarray(qadr)
        self.n_tasks = len(self.suite.tasks)

    @property
    def sys(self) -> mjx.Model:
        return self._sys

    @property
    def task_arrays(self) -> dict:
        """The suite's tasks as arrays indexed by task id (``envs.tasks.TaskArrays`` as jnp arrays): plan
        steps (``plan_skill``, ``plan_a``, ``plan_b``), placement ranges, horizons, evaluation seeds."""
        return self._task_arrays

    @property
    def instructions(self) -> jax.Array:
        """(n_tasks, MAX_TOKENS) int32: each task's tokenised language instruction."""
        return self._instructions

    @property
    def movable_qpos_addresses(self) -> np.ndarray:
        """(n_movable,) the qpos address of each movable object's free joint (position at +0..2, quaternion
        at +3..6), in ``suite.movables`` order."""
        return self._free_qadr

    @property
    def entity_half_sizes(self) -> np.ndarray:
        """(n_entities, 3) each entity's half extents (x, y, height), in ``entity_names`` order."""
        return self._ent_half

    def movable_positions(self, qpos: jax.Array) -> jax.Array:
        """(..., n_movable, 3) the movable objects' positions in ``qpos`` (..., nq)."""
        idx = jnp.asarray(self._free_qadr)[:, None] + jnp.arange(3)[None]
        return qpos[..., idx]

    @property
    def backend(self) -> str:
        return "mjx"

    @property
    def action_size(self) -> int:
        return ACTION_SIZE

    @property
    def observation_size(self):
        shapes = {"proprio": (6,), "instruction": (tokenizer.MAX_TOKENS,)}
        if self.camera_enabled:
            shapes["image"] = (self.image_size, self.image_size, 3)
        if self.wrist_camera:
            shapes["wrist_image"] = (self.image_size, self.image_size, 3)
        return shapes

    # ----------------------------------------------------------------------------------------------
    def sample_init(self, rng: jax.Array, task_id: jax.Array):
        """Object poses (n_movable, 3) and yaws (n_movable,) drawn from the task's placement ranges."""
        t = self._task_arrays
        k1, k2 = jax.random.split(rng)
        u = jax.random.uniform(k1, t["init_lo"].shape[1:])
        pos = t["init_lo"][task_id] + u * (t["init_hi"][task_id] - t["init_lo"][task_id])
        v = jax.random.uniform(k2, t["yaw_lo"].shape[1:])
        yaw = t["yaw_lo"][task_id] + v * (t["yaw_hi"][task_id] - t["yaw_lo"][task_id])
        return pos, yaw

    def eval_init_rng(self, task_id: jax.Array, init_index: jax.Array) -> jax.Array:
        """The key of a task's fixed evaluation initial state ``init_index`` (like LIBERO's init files)."""
        seed = self._task_arrays["init_seed"][task_id]
        return jax.random.fold_in(jax.random.PRNGKey(seed), init_index)

    def reset(self, rng: jax.Array) -> State:
        """A uniformly drawn task with an initial state sampled from its regions."""
        k1, k2 = jax.random.split(rng)
        task_id = jax.random.randint(k1, (), 0, self.n_tasks)
        return self.reset_to(k2, task_id, jnp.int32(-1))

    def reset_to(self, rng: jax.Array, task_id, init_index) -> State:
        """Task ``task_id`` at fixed initial state ``init_index`` (0..49 the evaluation set, from
        ``tasks.STATE_SET_OFFSETS['selection']`` the selection set), or sampled from ``rng`` if -1."""
        task_id = jnp.asarray(task_id, jnp.int32)
        init_index = jnp.asarray(init_index, jnp.int32)
        init_rng = jnp.where(init_index >= 0, self.eval_init_rng(task_id, jnp.maximum(init_index, 0)), rng)
        pos, yaw = self.sample_init(init_rng, task_id)
        qpos = jnp.asarray(self.mj_model.qpos0, jnp.float32)
        quat = jnp.stack([jnp.cos(yaw / 2), jnp.zeros_like(yaw), jnp.zeros_like(yaw), jnp.sin(yaw / 2)], -1)
        free = jnp.concatenate([pos, quat], -1)  # (n_movable, 7)
        idx = self._free_qadr[:, None] + np.arange(7)[None]
        qpos = qpos.at[idx].set(free)
        qpos = qpos.at[self._finger_qadr].set(scene.FINGER_OPEN)
        data = mjx.make_data(self._sys).replace(qpos=qpos)
        ctrl = jnp.concatenate([qpos[self._arm_qadr], jnp.full((2,), scene.FINGER_OPEN)])
        data = mjx.forward(self._sys, data.replace(ctrl=ctrl))
        success = self.success(data, task_id)
        info = {
            "task_id": task_id, "init_index": init_index, "step": jnp.int32(0),
            "horizon": self._task_arrays["horizon"][task_id], "success": success,
        }
        obs = self.observe(data, task_id)
        return State(pipeline_state=data, obs=obs, reward=jnp.float32(0.0), done=jnp.float32(0.0),
                     metrics={"success": success.astype(jnp.float32)}, info=info)

    # ----------------------------------------------------------------------------------------------
    def clip_action(self, action: jax.Array) -> jax.Array:
        return jnp.clip(jnp.asarray(action, jnp.float32), -1.0, 1.0)

    def _control(self, data: mjx.Data, action: jax.Array) -> jax.Array:
        q = data.qpos[self._arm_qadr]
        delta = jnp.concatenate([action[:3] * POS_SCALE, action[5:6] * YAW_SCALE])
        lead = jnp.array([MAX_LEAD, MAX_LEAD, MAX_LEAD, 4 * YAW_SCALE])
        target = jnp.clip(data.ctrl[:4] + delta, q - lead, q + lead)
        finger = scene.FINGER_OPEN * (1.0 - action[6]) / 2.0
        ctrl = jnp.concatenate([target, jnp.stack([finger, finger])])
        return jnp.clip(ctrl, self._ctrl_lo, self._ctrl_hi)

    def step(self, state: State, action: jax.Array, observe: bool = True) -> State:
        """One 20 Hz control step. ``observe=False`` skips the camera (for steps inside an action chunk)."""
        action = self.clip_action(action)
        data = state.pipeline_state
        data = data.replace(ctrl=self._control(data, action))
        data = self._physics(data)
        task_id = state.info["task_id"]
        success = self.success(data, task_id)
        step = state.info["step"] + 1
        info = {**state.info, "step": step, "success": success}
        obs = self.observe(data, task_id) if observe else state.obs
        done = (step >= state.info["horizon"]).astype(jnp.float32)
        return state.replace(pipeline_state=data, obs=obs, reward=jnp.float32(0.0), done=done,
                             metrics={**state.metrics, "success": success.astype(jnp.float32)}, info=info)

    def _physics_substeps(self, data: mjx.Data) -> mjx.Data:
        return jax.lax.fori_loop(0, self.physics["substeps"], lambda _, d: mjx.step(self._sys, d), data)

    # ----------------------------------------------------------------------------------------------
    def ee_pose(self, data: mjx.Data):
        """(xyz world position of the gripper's origin between the fingertips, yaw, opening in [0, 1])."""
        q = data.qpos[self._arm_qadr]
        opening = jnp.mean(data.qpos[self._finger_qadr]) / scene.FINGER_OPEN
        return jnp.asarray(self._ee_home) + q[:3], q[3], opening

    def proprio(self, data: mjx.Data) -> jax.Array:
        pos, yaw, opening = self.ee_pose(data)
        return jnp.concatenate([pos, jnp.stack([jnp.sin(yaw), jnp.cos(yaw), opening])]).astype(jnp.float32)

    def render(self, data: mjx.Data, size: int | None = None, wrist: bool = False) -> jax.Array:
        """Ray-cast image; ``size`` overrides the observation resolution (e.g. for videos)."""
        size = size or self.image_size
        if wrist:
            # Inside the palm, looking down between the fingers: the hand's own body (palm, wrist) is
            # invisible to it, the fingers are not; depth is shaded over the wrist view's short range.
            (pos, target, fov), cached = WRIST_CAMERA, self._wrist_dirs
            origin = self.ee_pose(data)[0] + jnp.array([0.0, 0.0, 0.06])
            extra = dict(near=0.0, far=0.35, bodyexclude=self._ee_body)
        else:
            cam = self.suite.camera
            pos, target, fov, cached = cam["pos"], cam["target"], cam["fov"], self._dirs
            origin, extra = self._cam_pos, {}
        dirs = cached if size == self.image_size else jnp.asarray(camera.pinhole_rays(pos, target, fov, size, size))
        return camera.render(self._sys, data, origin, dirs, self._rgba, size, size, **extra)

    def observe(self, data: mjx.Data, task_id: jax.Array) -> dict:
        return self._observe(data, task_id)

    def _observe_now(self, data: mjx.Data, task_id: jax.Array) -> dict:
        obs = {"proprio": self.proprio(data), "instruction": self._instructions[task_id]}
        if self.camera_enabled:
            obs["image"] = self.render(data)
        if self.wrist_camera:
            obs["wrist_image"] = self.render(data, wrist=True)
        return obs

    # ----------------------------------------------------------------------------------------------
    def entity_state(self, data: mjx.Data):
        """Per-entity world position, yaw, container floor height and joint position (drawer, button)."""
        pos = data.xpos[self._ent_body]
        yaw = yaw_from_quat(data.xquat[self._ent_body])
        joint_q = jnp.where(self._ent_qadr >= 0, data.qpos[np.maximum(self._ent_qadr, 0)], 0.0)
        floor = pos[:, 2] + jnp.asarray(self._ent_floor)
        floor = jnp.where(jnp.asarray(self._ent_floor) > 0, floor, 0.0)
        return pos, yaw, floor, joint_q

    def clauses(self, data: mjx.Data, task_id: jax.Array) -> jax.Array:
        """(MAX_CLAUSES,) bool: each success clause of the task (unused ones hold); ``success`` is their
        conjunction, and experiments/plan_progress.py reads them one by one."""
        t = self._task_arrays
        pos, yaw, floor, joint_q = self.entity_state(data)
        return clauses_hold(t["clause_type"][task_id], t["clause_a"][task_id], t["clause_b"][task_id],
                            t["clause_param"][task_id], pos, yaw, jnp.asarray(self._ent_half), floor, joint_q)

    def success(self, data: mjx.Data, task_id: jax.Array) -> jax.Array:
        return jnp.all(self.clauses(data, task_id))


@functools.lru_cache(maxsize=None)
def _cached_env(name: str, image_size: int, camera_enabled: bool, wrist_camera: bool) -> ManipulationEnv:
    return ManipulationEnv(name, image_size=image_size, camera_enabled=camera_enabled, wrist_camera=wrist_camera)


def make_suite(name: str, *, image_size: int = 32, camera_enabled: bool = True, wrist_camera: bool = False,
               tasks: list[str] | None = None, physics: dict | None = None) -> tuple[ManipulationEnv, TaskArrays]:
    """The environment of suite ``name`` and its compiled task table. Unknown names raise with the list."""
    from envs.tasks import suite_file

    suite_file(name)  # an unknown name or a missing file raises here, naming the valid suites
    if tasks is None and physics is None:
        env = _cached_env(name, image_size, camera_enabled, wrist_camera)
    else:
        env = ManipulationEnv(name, image_size=image_size, camera_enabled=camera_enabled,
                              wrist_camera=wrist_camera, tasks=tasks, physics=physics)
    return env, env.tasks


__all__ = ["ManipulationEnv", "make_suite", "N_EVAL_INITS"]

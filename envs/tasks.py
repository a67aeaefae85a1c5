"""Tasks as data: load a suite's YAML file, validate it, and compile its tasks to fixed-shape arrays.

A suite file (``envs/suites/NAME.yaml``) declares the scene's objects, the camera and ten tasks; each task
is an instruction, initial placements (``regions`` ranges shared by the suite, or a per-task ``layout``
of centres with the suite's ``jitter``), a success predicate (a conjunction of clauses) and a plan for the
scripted expert. Adding a task is adding an entry. ``scene_from: goal`` reuses another suite's scene. A suite
kept elsewhere is named by its file's path (``env.suite: path/to/my_suite.yaml``).

Success clauses:  [on, A, B]  [in, A, CONTAINER]  [lifted, A, HEIGHT]  [opened, DRAWER, DIST]
                  [pressed, BUTTON]  [at, A, [X0, X1, Y0, Y1]]
Plan steps:       [pick_place, A, DEST, [DX, DY]?]  [push, A, [X, Y]]  [open, DRAWER]  [press, BUTTON]
"""

from __future__ import annotations

import dataclasses
import os
import zlib

import numpy as np
import yaml

from envs.scene import ObjectSpec, park_positions

SUITE_DIR = os.path.join(os.path.dirname(__file__), "suites")
SUITES = ("spatial", "object", "goal", "long")

PREDICATES = ("on", "in", "lifted", "opened", "pressed", "at")
SKILLS = ("none", "pick_place", "push", "open", "press")
MAX_CLAUSES = 3
MAX_PLAN = 3
N_EVAL_INITS = 50
# Two disjoint sets of fixed initial states per task, each N_EVAL_INITS long: "evaluation" (indices
# 0..49, the states results are reported on) and "selection" (indices from this offset: another seed
# stream of the same placement ranges, for everything that chooses a checkpoint, rule or setting).
STATE_SET_OFFSETS = {"evaluation": 0, "selection": 1_000_000}


def state_offset(states: str) -> int:
    """The first initial-state index of the named set (``STATE_SET_OFFSETS``)."""
    if states not in STATE_SET_OFFSETS:
        raise ValueError(f"states must be one of {list(STATE_SET_OFFSETS)}, got {states!r}")
    return STATE_SET_OFFSETS[states]


@dataclasses.dataclass(frozen=True)
class TaskSpec:
    name: str
    instruction: str
    horizon: int
    success: tuple
    plan: tuple
    placements: dict  # movable name -> (lo[3], hi[3], yaw_lo, yaw_hi)
    init_seed: int


@dataclasses.dataclass(frozen=True)
class SuiteSpec:
    name: str
    objects: tuple[ObjectSpec, ...]
    camera: dict
    tasks: tuple[TaskSpec, ...]

    @property
    def movables(self) -> tuple[ObjectSpec, ...]:
        return tuple(o for o in self.objects if o.movable)

    def entity_index(self, name: str) -> int:
        names = [o.name for o in self.objects]
        if name not in names:
            raise ValueError(f"suite {self.name!r}: unknown object {name!r}; objects are {names}")
        return names.index(name)

    @property
    def task_names(self) -> tuple[str, ...]:
        return tuple(t.name for t in self.tasks)


def is_suite_file(name: str) -> bool:
    """Whether ``name`` names a suite by its YAML file (a path ending in .yaml or .yml) instead of by name."""
    return isinstance(name, str) and name.endswith((".yaml", ".yml"))


def suite_file(name: str, relative_to: str | None = None) -> str:
    """The YAML file of suite ``name``: a shipped suite's file (``SUITES``), or ``name`` itself when it is a
    path to a .yaml file (relative to the folder ``relative_to``, for a ``scene_from`` inside such a file)."""
    if name in SUITES:
        return os.path.join(SUITE_DIR, f"{name}.yaml")
    if is_suite_file(name):
        path = os.path.join(relative_to, name) if relative_to and not os.path.isabs(name) else name
        if not os.path.isfile(path):
            raise ValueError(f"suite file {path!r} does not exist")
        return path
    raise ValueError(f"unknown suite {name!r}; valid suites are {list(SUITES)}, or a path to a suite's .yaml file")


def _load_yaml(name: str, relative_to: str | None = None) -> dict:
    with open(suite_file(name, relative_to)) as f:
        return yaml.safe_load(f)


def _require(cond: bool, where: str, msg: str):
    if not cond:
        raise ValueError(f"{where}: {msg}")


def load_suite(name: str) -> SuiteSpec:
    """Parse and validate ``envs/suites/NAME.yaml`` (or the suite file at the path ``name``, see
    ``suite_file``); errors name the file, the task and the field."""
    raw = _load_yaml(name)
    here = os.path.dirname(suite_file(name))
    scene = _load_yaml(raw["scene_from"], here) if "scene_from" in raw else raw
    objects = tuple(ObjectSpec(name=o["name"], kind=o["kind"], color=o.get("color", "gray"),
                               size=tuple(o.get("size", (0.02, 0.02, 0.02))), pos=tuple(o.get("pos", (0.0, 0.0))))
                    for o in scene["objects"])
    by_name = {o.name: o for o in objects}
    movables = [o for o in objects if o.movable]
    parks = dict(zip([o.name for o in movables], park_positions(len(movables))))
    jitter = scene.get("jitter", {"xy": 0.0, "yaw": 0.0})
    default_horizon = int(raw.get("horizon", scene.get("horizon", 160)))
    tasks = []
    for i, t in enumerate(raw["tasks"]):
        where = f"{name if is_suite_file(name) else f'suites/{name}.yaml'} task {i} ({t.get('name', '?')})"
        for field in ("name", "instruction", "success", "plan"):
            _require(field in t, where, f"missing field {field!r}")
        placements = {}
        if "layout" in t:
            for obj, centre in t["layout"].items():
                _require(obj in by_name and by_name[obj].movable, where,
                         f"layout names {obj!r}, which is not a movable object of the scene "
                         f"({[o.name for o in movables]})")
                o = by_name[obj]
                z = centre[2] if len(centre) > 2 else o.half_height + 0.001
                j = float(jitter.get("xy", 0.0))
                yj = float(jitter.get("yaw", 0.0)) if o.kind != "plate" else 0.0
                placements[obj] = (np.array([centre[0] - j, centre[1] - j, z]),
                                   np.array([centre[0] + j, centre[1] + j, z]), -yj, yj)
        else:
            for obj, reg in scene["regions"].items():
                o = by_name[obj]
                z = o.half_height + 0.001
                placements[obj] = (np.array([reg["x"][0], reg["y"][0], z]), np.array([reg["x"][1], reg["y"][1], z]),
                                   float(reg["yaw"][0]), float(reg["yaw"][1]))
        for o in movables:  # unplaced objects are parked off the table
            if o.name not in placements:
                px, py = parks[o.name]
                p = np.array([px, py, o.half_height + 0.001])
                placements[o.name] = (p, p, 0.0, 0.0)
        # YAML 1.1 reads a bare `on` as True: accept it, so `[on, a, b]` works unquoted too.
        success = tuple(tuple(["on" if c[0] is True else c[0], *c[1:]]) for c in t["success"])
        _require(1 <= len(success) <= MAX_CLAUSES, where, f"success needs 1..{MAX_CLAUSES} clauses")
        for c in success:
            _require(c[0] in PREDICATES, where, f"success predicate must be one of {list(PREDICATES)}, got {c[0]!r}")
            _require(c[1] in by_name, where, f"success names unknown object {c[1]!r}")
            if c[0] in ("on", "in"):
                _require(len(c) == 3 and c[2] in by_name, where, f"{c[0]} needs a second object, got {list(c)}")
        plan = tuple(tuple(s) for s in t["plan"])
        _require(1 <= len(plan) <= MAX_PLAN, where, f"plan needs 1..{MAX_PLAN} steps")
        for s in plan:
            _require(s[0] in SKILLS[1:], where, f"plan skill must be one of {list(SKILLS[1:])}, got {s[0]!r}")
            _require(s[1] in by_name, where, f"plan names unknown object {s[1]!r}")
        tasks.append(TaskSpec(name=t["name"], instruction=t["instruction"].strip().lower(),
                              horizon=int(t.get("horizon", default_horizon)), success=success, plan=plan,
                              placements=placements, init_seed=zlib.crc32(f"{name}/{t['name']}".encode())))
    names = [t.name for t in tasks]
    _require(len(set(names)) == len(names), f"suites/{name}.yaml", f"task names must be unique: {names}")
    camera = scene.get("camera", {"pos": [0.0, -0.62, 0.52], "target": [0.0, 0.05, 0.0], "fov": 58})
    return SuiteSpec(name=name, objects=objects, camera=camera, tasks=tuple(tasks))


@dataclasses.dataclass(frozen=True)
class TaskArrays:
    """A suite's tasks compiled to NumPy arrays (turned into JAX constants by the env)."""

    init_lo: np.ndarray  # (n_tasks, n_movable, 3)
    init_hi: np.ndarray  # (n_tasks, n_movable, 3)
    yaw_lo: np.ndarray  # (n_tasks, n_movable)
    yaw_hi: np.ndarray
    clause_type: np.ndarray  # (n_tasks, MAX_CLAUSES) index into PREDICATES, -1 = unused
    clause_a: np.ndarray  # (n_tasks, MAX_CLAUSES) entity index
    clause_b: np.ndarray  # entity index (or -1)
    clause_param: np.ndarray  # (n_tasks, MAX_CLAUSES, 4)
    plan_skill: np.ndarray  # (n_tasks, MAX_PLAN) index into SKILLS (0 = none)
    plan_a: np.ndarray
    plan_b: np.ndarray  # destination entity (pick_place) or -1
    plan_param: np.ndarray  # (n_tasks, MAX_PLAN, 2) offset (pick_place) or target xy (push)
    horizon: np.ndarray  # (n_tasks,)
    init_seed: np.ndarray  # (n_tasks,) uint32


def compile_tasks(suite: SuiteSpec) -> TaskArrays:
    n_t, n_m = len(suite.tasks), len(suite.movables)
    mov_names = [o.name for o in suite.movables]
    out = dict(
        init_lo=np.zeros((n_t, n_m, 3), np.float32), init_hi=np.zeros((n_t, n_m, 3), np.float32),
        yaw_lo=np.zeros((n_t, n_m), np.float32), yaw_hi=np.zeros((n_t, n_m), np.float32),
        clause_type=np.full((n_t, MAX_CLAUSES), -1, np.int32), clause_a=np.zeros((n_t, MAX_CLAUSES), np.int32),
        clause_b=np.full((n_t, MAX_CLAUSES), -1, np.int32), clause_param=np.zeros((n_t, MAX_CLAUSES, 4), np.float32),
        plan_skill=np.zeros((n_t, MAX_PLAN), np.int32), plan_a=np.zeros((n_t, MAX_PLAN), np.int32),
        plan_b=np.full((n_t, MAX_PLAN), -1, np.int32), plan_param=np.zeros((n_t, MAX_PLAN, 2), np.float32),
        horizon=np.array([t.horizon for t in suite.tasks], np.int32),
        init_seed=np.array([t.init_seed for t in suite.tasks], np.uint32),
    )
    for ti, t in enumerate(suite.tasks):
        for name, (lo, hi, ylo, yhi) in t.placements.items():
            j = mov_names.index(name)
            out["init_lo"][ti, j], out["init_hi"][ti, j] = lo, hi
            out["yaw_lo"][ti, j], out["yaw_hi"][ti, j] = ylo, yhi
        for ci, c in enumerate(t.success):
            out["clause_type"][ti, ci] = PREDICATES.index(c[0])
            out["clause_a"][ti, ci] = suite.entity_index(c[1])
            if c[0] in ("on", "in"):
                out["clause_b"][ti, ci] = suite.entity_index(c[2])
            elif c[0] in ("lifted", "opened"):
                out["clause_param"][ti, ci, 0] = float(c[2]) if len(c) > 2 else 0.05
            elif c[0] == "at":
                out["clause_param"][ti, ci] = np.asarray(c[2], np.float32)
        for si, s in enumerate(t.plan):
            out["plan_skill"][ti, si] = SKILLS.index(s[0])
            out["plan_a"][ti, si] = suite.entity_index(s[1])
            if s[0] == "pick_place":
                out["plan_b"][ti, si] = suite.entity_index(s[2])
                if len(s) > 3:
                    out["plan_param"][ti, si] = np.asarray(s[3], np.float32)
            elif s[0] == "push":
                out["plan_param"][ti, si] = np.asarray(s[2], np.float32)
    return TaskArrays(**out)


def all_instructions() -> list[str]:
    return [t.instruction for s in SUITES for t in load_suite(s).tasks]

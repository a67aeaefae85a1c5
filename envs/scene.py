"""MJCF for a suite's scene: table, a floating parallel-jaw gripper, and the suite's objects.

Every object is built from MJX-supported primitives (box, sphere, capsule, ellipsoid, plane). A suite
has one scene (one MJX model) shared by its ten tasks, so tasks batch together under ``vmap``; objects a
task does not use are parked off the table, outside the camera's view and the gripper's reach.

Coordinates: table top is z = 0, the robot works in x in [-0.3, 0.3], y in [-0.25, 0.25]; +x is the
robot's right, -y is towards the robot (and the camera).

Collision filtering (MJX's run time grows with candidate geom pairs, so only pairs that matter exist):
bit 1 = table, 2 = fingers, 4 = movable objects, 8 = containers (basket walls, drawer box), 16 = what the
fingers operate (drawer handle, button). Objects collide with the table, fingers, each other and
containers; fingers collide with objects and operable parts only; the palm, wrist and cabinet shell are
visual. MJX's broad-phase limits (``max_geom_pairs``, ``max_contact_points``) cap the contact set.
"""

from __future__ import annotations

import dataclasses

COLORS = {
    "red": (0.85, 0.12, 0.10), "green": (0.15, 0.70, 0.20), "blue": (0.12, 0.30, 0.85),
    "yellow": (0.95, 0.85, 0.10), "orange": (0.95, 0.50, 0.08), "purple": (0.55, 0.20, 0.70),
    "white": (0.92, 0.92, 0.92), "black": (0.10, 0.10, 0.10), "cyan": (0.10, 0.80, 0.85),
    "pink": (0.95, 0.45, 0.65), "brown": (0.50, 0.30, 0.15), "gray": (0.50, 0.50, 0.50),
}
MOVABLE_KINDS = ("cube", "block", "sphere", "capsule", "plate")  # MJX 3.17 has no ellipsoid-box collision
FIXTURE_KINDS = ("basket", "drawer", "button")
TABLE_BIT, GRIPPER_BIT, OBJECT_BIT, CONTAINER_BIT, OPERABLE_BIT = 1, 2, 4, 8, 16
MAX_GEOM_PAIRS, MAX_CONTACT_POINTS = 24, 48
CONTROL_DT = 0.05  # 20 Hz
PHYSICS_DT = 0.01
SUBSTEPS = round(CONTROL_DT / PHYSICS_DT)
FINGER_OPEN = 0.035  # per-finger opening (m): fingers 8 cm apart, 7 cm between their inner faces
EE_HOME = (0.0, -0.15, 0.25)
# The solver and broad-phase settings of every scene, and the levers a benchmark may change one by one
# (benchmarks/scene_levers.py): Newton iterations, line-search iterations, physics substeps per 50 ms control
# step (the timestep is CONTROL_DT / substeps), and MJX's caps on candidate geom pairs and contact points.
PHYSICS_DEFAULTS = {"iterations": 4, "ls_iterations": 8, "substeps": SUBSTEPS,
                    "max_geom_pairs": MAX_GEOM_PAIRS, "max_contact_points": MAX_CONTACT_POINTS}


def physics_options(overrides: dict | None = None) -> dict:
    """PHYSICS_DEFAULTS with ``overrides`` applied; an unknown key or a non-positive int raises, naming it."""
    out = dict(PHYSICS_DEFAULTS)
    for key, value in (overrides or {}).items():
        if key not in PHYSICS_DEFAULTS:
            raise ValueError(f"unknown physics option {key!r}; valid options are {list(PHYSICS_DEFAULTS)}")
        if isinstance(value, bool) or not isinstance(value, int) or value < 1:
            raise ValueError(f"physics option {key!r} must be a positive int, got {value!r}")
        out[key] = value
    return out


@dataclasses.dataclass(frozen=True)
class ObjectSpec:
    """One object of a scene. ``size`` is the half-extent (box), radius (sphere), ... as in MJCF."""

    name: str
    kind: str
    color: str = "gray"
    size: tuple[float, ...] = (0.02, 0.02, 0.02)
    pos: tuple[float, float] = (0.0, 0.0)  # fixtures only: fixed table position

    def __post_init__(self):
        if self.kind not in MOVABLE_KINDS + FIXTURE_KINDS:
            raise ValueError(f"object {self.name!r}: kind must be one of {list(MOVABLE_KINDS + FIXTURE_KINDS)}, "
                             f"got {self.kind!r}")
        if self.color not in COLORS:
            raise ValueError(f"object {self.name!r}: color must be one of {sorted(COLORS)}, got {self.color!r}")

    @property
    def movable(self) -> bool:
        return self.kind in MOVABLE_KINDS

    @property
    def half_height(self) -> float:
        """Height of the object's centre above the surface it rests on."""
        if self.kind in ("cube", "block", "plate"):
            return self.size[2]
        if self.kind == "sphere":
            return self.size[0]
        if self.kind == "capsule":  # lying along x: radius
            return self.size[0]
        if self.kind == "ellipsoid":
            return self.size[2]
        raise ValueError(self.kind)

    @property
    def half_xy(self) -> tuple[float, float]:
        if self.kind in ("cube", "block", "plate", "ellipsoid"):
            return self.size[0], self.size[1]
        if self.kind == "sphere":
            return self.size[0], self.size[0]
        if self.kind == "capsule":
            return self.size[1] + self.size[0], self.size[0]
        return self.size[0], self.size[1]


def _rgba(color: str, alpha: float = 1.0) -> str:
    r, g, b = COLORS[color]
    return f"{r} {g} {b} {alpha}"


def _movable_xml(o: ObjectSpec, park_xy: tuple[float, float]) -> str:
    col = f'contype="{OBJECT_BIT}" conaffinity="{TABLE_BIT | GRIPPER_BIT | OBJECT_BIT | CONTAINER_BIT}"'
    common = f'name="{o.name}" rgba="{_rgba(o.color)}" material="matte" {col} friction="1.2 0.01 0.001" condim="3"'
    s = o.size
    if o.kind in ("cube", "block"):
        geom = f'<geom type="box" size="{s[0]} {s[1]} {s[2]}" mass="0.05" {common}/>'
    elif o.kind == "plate":
        geom = f'<geom type="box" size="{s[0]} {s[1]} {s[2]}" mass="0.2" {common}/>'
    elif o.kind == "sphere":
        geom = f'<geom type="sphere" size="{s[0]}" mass="0.04" {common}/>'
    elif o.kind == "capsule":
        geom = f'<geom type="capsule" size="{s[0]} {s[1]}" euler="0 1.5708 0" mass="0.04" {common}/>'
    else:
        geom = f'<geom type="ellipsoid" size="{s[0]} {s[1]} {s[2]}" mass="0.04" {common}/>'
    z = o.half_height + 0.001
    return (f'<body name="{o.name}" pos="{park_xy[0]} {park_xy[1]} {z}"><freejoint name="{o.name}"/>'
            f'{geom}</body>')


def _fixture_xml(o: ObjectSpec) -> str:
    col = f'contype="{CONTAINER_BIT}" conaffinity="0"'
    visual = 'contype="0" conaffinity="0"'
    operable = f'contype="{OPERABLE_BIT}" conaffinity="0"'
    x, y = o.pos
    rgba = _rgba(o.color)
    if o.kind == "basket":
        hx, hy, hz = o.size  # inner half extents; walls 5 mm thick
        t = 0.005
        walls = [  # no floor: the table is the basket's floor
            (hx + t, 0, hz, t, hy + t, hz), (-hx - t, 0, hz, t, hy + t, hz),
            (0, hy + t, hz, hx, t, hz), (0, -hy - t, hz, hx, t, hz),
        ]
        geoms = "".join(f'<geom type="box" pos="{px} {py} {pz}" size="{sx} {sy} {sz}" rgba="{rgba}" '
                        f'material="matte" {col}/>' for px, py, pz, sx, sy, sz in walls)
        return f'<body name="{o.name}" pos="{x} {y} 0">{geoms}</body>'
    if o.kind == "drawer":
        # A cabinet (fixed shell) with one drawer sliding along -y (towards the robot) and a handle bar.
        hx, hy, hz = o.size  # drawer inner half extents
        t = 0.006
        shell = [
            (0, 0, 2 * hz + 3 * t, hx + 2 * t, hy + 2 * t, t),  # top
            (hx + 1.5 * t, 0, hz + t, t / 2, hy + 2 * t, hz + 2 * t),  # sides
            (-hx - 1.5 * t, 0, hz + t, t / 2, hy + 2 * t, hz + 2 * t),
            (0, hy + 1.5 * t, hz + t, hx + 2 * t, t / 2, hz + 2 * t),  # back
        ]
        shell_xml = "".join(f'<geom type="box" pos="{px} {py} {pz}" size="{sx} {sy} {sz}" rgba="{rgba}" '
                            f'material="matte" {visual}/>' for px, py, pz, sx, sy, sz in shell)
        box = [
            (0, 0, t, hx, hy, t / 2),  # floor
            (hx - t / 2, 0, hz, t / 2, hy, hz * 0.8), (-hx + t / 2, 0, hz, t / 2, hy, hz * 0.8),
            (0, hy - t / 2, hz, hx, t / 2, hz * 0.8),
            (0, -hy + t / 2, hz, hx, t / 2, hz * 0.8),  # front panel
        ]
        box_xml = "".join(f'<geom type="box" pos="{px} {py} {pz}" size="{sx} {sy} {sz}" rgba="{_rgba("white")}" '
                          f'material="matte" {col}/>' for px, py, pz, sx, sy, sz in box)
        handle = (f'<geom name="{o.name}_handle" type="box" pos="0 {-hy - 0.025} {hz}" size="0.04 0.006 0.006" '
                  f'rgba="{_rgba("black")}" material="matte" {operable}/>'
                  f'<geom type="box" pos="0.035 {-hy - 0.012} {hz}" size="0.005 0.013 0.006" '
                  f'rgba="{_rgba("black")}" material="matte" {visual}/>'
                  f'<geom type="box" pos="-0.035 {-hy - 0.012} {hz}" size="0.005 0.013 0.006" '
                  f'rgba="{_rgba("black")}" material="matte" {visual}/>')
        return (f'<body name="{o.name}_cabinet" pos="{x} {y} 0">{shell_xml}'
                f'<body name="{o.name}" pos="0 0 {t}"><joint name="{o.name}" type="slide" axis="0 -1 0" '
                f'range="0 {1.6 * hy:.3f}" damping="8" frictionloss="0.2"/>'
                f'<inertial pos="0 0 {hz}" mass="0.3" diaginertia="0.002 0.002 0.002"/>{box_xml}{handle}</body></body>')
    if o.kind == "button":
        hx, hy, hz = o.size
        base = (f'<geom type="box" pos="0 0 0.01" size="{hx + 0.015} {hy + 0.015} 0.01" rgba="{_rgba("gray")}" '
                f'material="matte" {visual}/>')
        return (f'<body name="{o.name}_base" pos="{x} {y} 0">{base}'
                f'<body name="{o.name}" pos="0 0 {0.02 + hz}" gravcomp="1"><joint name="{o.name}" type="slide" axis="0 0 1" '
                f'range="-0.015 0" damping="3"/>'  # no spring + gravcomp: it stays down once pressed (a latch)
                f'<geom type="box" size="{hx} {hy} {hz}" mass="0.02" rgba="{rgba}" material="matte" {operable}/>'
                f'</body></body>')
    raise ValueError(o.kind)


def gripper_xml() -> str:
    """A floating end effector: slide x/y/z and hinge yaw, two fingers on slides closing along local y."""
    hx, hy, hz = EE_HOME
    g = f'contype="{GRIPPER_BIT}" conaffinity="{OBJECT_BIT | OPERABLE_BIT}" material="matte"'
    visual = 'contype="0" conaffinity="0" material="matte"'
    finger = 'type="box" size="0.012 0.005 0.035" pos="0 0 0.0" rgba="0.25 0.25 0.28 1" friction="2 0.02 0.002" condim="4"'
    return f"""
    <body name="ee" pos="{hx} {hy} {hz}" gravcomp="1">
      <joint name="ee_x" type="slide" axis="1 0 0" range="-0.45 0.45" damping="30"/>
      <joint name="ee_y" type="slide" axis="0 1 0" range="-0.2 0.45" damping="30"/>
      <joint name="ee_z" type="slide" axis="0 0 1" range="{0.012 - hz:.3f} 0.2" damping="30"/>
      <joint name="ee_yaw" type="hinge" axis="0 0 1" range="-3.1416 3.1416" damping="1"/>
      <inertial pos="0 0 0.05" mass="1.0" diaginertia="0.01 0.01 0.01"/>
      <site name="ee" pos="0 0 0" size="0.005"/>
      <geom name="palm" type="box" size="0.015 0.075 0.01" pos="0 0 0.047" rgba="0.3 0.3 0.33 1" {visual}/>
      <geom name="wrist" type="capsule" size="0.012 0.04" pos="0 0 0.1" rgba="0.3 0.3 0.33 1" {visual}/>
      <body name="finger_l" pos="0 0.005 0" gravcomp="1">
        <joint name="finger_l" type="slide" axis="0 1 0" range="0 {FINGER_OPEN}" damping="4"/>
        <geom name="finger_l" {finger} mass="0.03" {g}/>
      </body>
      <body name="finger_r" pos="0 -0.005 0" gravcomp="1">
        <joint name="finger_r" type="slide" axis="0 -1 0" range="0 {FINGER_OPEN}" damping="4"/>
        <geom name="finger_r" {finger} mass="0.03" {g}/>
      </body>
    </body>"""


def actuators_xml() -> str:
    return f"""
  <actuator>
    <position name="ee_x" joint="ee_x" kp="2500" kv="120" ctrlrange="-0.45 0.45" forcerange="-40 40"/>
    <position name="ee_y" joint="ee_y" kp="2500" kv="120" ctrlrange="-0.2 0.45" forcerange="-40 40"/>
    <position name="ee_z" joint="ee_z" kp="2500" kv="120" ctrlrange="-0.3 0.2" forcerange="-40 40"/>
    <position name="ee_yaw" joint="ee_yaw" kp="40" kv="4" ctrlrange="-3.1416 3.1416"/>
    <position name="finger_l" joint="finger_l" kp="250" kv="5" ctrlrange="0 {FINGER_OPEN}" forcerange="-12 12"/>
    <position name="finger_r" joint="finger_r" kp="250" kv="5" ctrlrange="0 {FINGER_OPEN}" forcerange="-12 12"/>
  </actuator>"""


def park_positions(n: int) -> list[tuple[float, float]]:
    """Off-table resting places for unused objects: a row far beyond the camera's view."""
    return [(-1.2 + 0.12 * i, 2.0) for i in range(n)]


def scene_xml(objects: list[ObjectSpec], physics: dict | None = None) -> str:
    opt = physics_options(physics)
    names = [o.name for o in objects]
    if len(set(names)) != len(names):
        raise ValueError(f"object names must be unique, got {names}")
    movables = [o for o in objects if o.movable]
    parks = park_positions(len(movables))
    bodies = "".join(_movable_xml(o, p) for o, p in zip(movables, parks))
    fixtures = "".join(_fixture_xml(o) for o in objects if not o.movable)
    return f"""<mujoco model="t2vla_scene">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="{round(CONTROL_DT / opt['substeps'], 12)}" iterations="{opt['iterations']}" ls_iterations="{opt['ls_iterations']}" integrator="implicitfast" cone="pyramidal">
    <flag eulerdamp="disable"/>
  </option>
  <asset><material name="matte" rgba="1 1 1 1"/></asset>
  <default><geom solref="0.01 1" solimp="0.95 0.99 0.001"/></default>
  <custom>
    <numeric name="max_geom_pairs" data="{opt['max_geom_pairs']}"/>
    <numeric name="max_contact_points" data="{opt['max_contact_points']}"/>
  </custom>
  <worldbody>
    <light pos="0 -0.3 1.5" dir="0 0.2 -1"/>
    <geom name="table" type="plane" size="2 3 0.01" rgba="0.62 0.52 0.40 1" material="matte"
          contype="{TABLE_BIT}" conaffinity="0"/>
    {gripper_xml()}
    {fixtures}
    {bodies}
  </worldbody>
  {actuators_xml()}
</mujoco>"""

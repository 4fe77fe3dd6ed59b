"""The MuJoCo scene, written as MJCF text: UR5e arm, parallel gripper, table and task objects.

Nothing is downloaded: every body is a primitive shape sized from public data.

Frames. The world frame is the robot base frame: origin at the centre of the base flange on the
table top, z up, x pointing into the workspace in front of the robot. The tool centre point (the
``tcp`` site) sits between the fingertip pads; its z axis points out of the gripper (approach
direction) and the fingers close along its y axis. Lengths in metres, masses in kilograms, angles in
radians.
"""

from __future__ import annotations

from collections.abc import Mapping

import mujoco
import numpy as np

from ..errors import SimulationError
from ..robot import Symmetry

# Universal Robots' published DH parameters of the UR5e (m, rad).
UR5E_D = (0.1625, 0.0, 0.0, 0.1333, 0.0997, 0.0996)
UR5E_A = (0.0, -0.425, -0.3922, 0.0, 0.0, 0.0)
UR5E_ALPHA = (np.pi / 2, 0.0, 0.0, np.pi / 2, -np.pi / 2, 0.0)
# Link masses (kg) from the UR5e dynamics data: shoulder, upper arm, forearm, wrist 1, 2, 3.
UR5E_MASS = (3.761, 8.058, 2.846, 1.37, 1.3, 0.365)

JOINT_NAMES = (
    "shoulder_pan",
    "shoulder_lift",
    "elbow",
    "wrist_1",
    "wrist_2",
    "wrist_3",
)
JOINT_LIMITS = (2 * np.pi, 2 * np.pi, np.pi, 2 * np.pi, 2 * np.pi, 2 * np.pi)  # ± rad
JOINT_SPEED_LIMIT = np.pi  # rad/s: 180 °/s on every UR5e joint
JOINT_TORQUE_LIMIT = (150.0, 150.0, 150.0, 28.0, 28.0, 28.0)  # N·m, size-3 and size-1 drives

# Joint servo: force = kp (q* − q) + kv (q̇* − q̇). Stiff enough that the TCP stays within a
# fraction of a millimetre of the IK solution at hand-guiding accelerations. The −kv q̇ part is
# joint damping; the actuator input carries q* + (kv/kp) q̇*.
JOINT_KP = (20000.0, 20000.0, 10000.0, 2000.0, 2000.0, 2000.0)  # N·m/rad
JOINT_KV = (600.0, 600.0, 300.0, 30.0, 30.0, 30.0)  # N·m·s/rad
JOINT_ARMATURE = 0.1  # kg·m², reflected rotor inertia of the harmonic drives

# Gripper (a 2F-85-like parallel gripper).
GRIPPER_STROKE = 0.085  # m between the pads, fully open
FINGER_TRAVEL = GRIPPER_STROKE / 2  # m, each finger
FINGER_FORCE = 30.0  # N, force limit of each finger
FINGER_KP = 2000.0  # N/m: saturates at FINGER_FORCE once the pads are 15 mm short of target
FINGER_KV = 40.0  # N·s/m, joint damping
PAD_SOLREF = (0.004, 1.0)  # stiffer than the default 0.02 s: the pads sink < 1 mm into the cube
# The fingers' linkage keeps them symmetric about the TCP: a stiff servo on their difference,
# so a side load moves neither (two force-limited fingers alone would float as a pair).
SYNC_KP = 5000.0  # N/m
SYNC_KV = 50.0  # N·s/m
FINGER_SPEED = 0.085  # m/s, each finger: a full close takes 0.5 s
TCP_OFFSET = 0.14  # m, flange to TCP (pad centre) along the flange z axis
PAD_HALF = (0.011, 0.005, 0.0125)  # m, half sizes of a fingertip pad (x, y thickness, z height)
PAD_BUMP_RADIUS = 0.004  # m, the pad's four contact bumps
PAD_BUMP_SPREAD = (0.007, 0.0085)  # m, bump centres at ±x, ±z from the pad centre

TABLE_TOP_Z = 0.0  # m, the robot stands on the table
TABLE_HALF = (0.65, 0.8, 0.02)  # m, half sizes of the table top
TABLE_CENTRE_X = 0.35  # m

CUBE_HALF = 0.02  # m
CUBE_MASS = 0.07  # kg
# m, half sizes of the tray's inner floor (x, y in its frame): open fingers (53.6 mm from the TCP
# to a pad's outer corner) clear its walls at any heading with 16 mm to spare.
TRAY_INNER_HALF = (0.08, 0.07)
TRAY_WALL = 0.01  # m, wall thickness
TRAY_WALL_HEIGHT = 0.03  # m, above the tray floor
TRAY_BASE_THICKNESS = 0.01  # m
TRAY_MASS = 1.6  # kg: heavy, so that a placed cube or a brushing finger does not push it

# Height of each kind's frame above the table top when it rests flat on it (kinds of other tasks
# are added by ``register_kind``).
REST_HEIGHT = {"cube": CUBE_HALF, "tray": TRAY_BASE_THICKNESS}

# Collision classes: the table and objects collide with each other and with the gripper;
# the arm links are visual only, and gripper parts never collide with each other.
_WORLD = 'contype="1" conaffinity="1"'
_GRIPPER = 'contype="2" conaffinity="1"'
_VISUAL = 'contype="0" conaffinity="0"'


def _f(values) -> str:
    return " ".join(f"{float(v):.6g}" for v in np.atleast_1d(values))


def _rot_x(angle: float) -> str:
    return _f([np.cos(angle / 2), np.sin(angle / 2), 0.0, 0.0])


def _gripper_xml() -> str:
    """Palm and two fingers, in the flange frame (z out of the flange)."""
    fingers = []
    for side, sign in (("left", 1.0), ("right", -1.0)):
        inner = FINGER_TRAVEL  # inner pad face |y| when open
        pad_y = sign * (inner + PAD_HALF[1])
        link_top, link_bottom = 0.07, TCP_OFFSET - PAD_HALF[2]
        link_half_z = (link_bottom - link_top) / 2
        # The link is recessed 3 mm behind the pad so that only the pads touch a grasped object.
        link_y = sign * (inner + 0.003 + PAD_HALF[1])
        # The pad touches through four rubber bumps rather than its flat face. A sphere's contact
        # normal is the grasped face's normal; box-on-box contacts take theirs from either box,
        # and with flat pads a carried cube slid 1.7 times as far along the pads (5.8 vs 3.4 mm
        # over a 60 cm carry).
        r = PAD_BUMP_RADIUS
        bumps = "".join(
            f"""
          <geom name="{side}_pad_{k}" type="sphere" size="{r:g}"
                pos="{bx:.6g} {sign * (inner + r):.6g} {TCP_OFFSET + bz:.6g}" mass="0.002"
                material="pad" friction="1.5 0.02 0.0001" condim="4" solref="{PAD_SOLREF[0]:g} {PAD_SOLREF[1]:g}" {_GRIPPER}/>"""
            for k, (bx, bz) in enumerate(
                (bx, bz)
                for bx in (-PAD_BUMP_SPREAD[0], PAD_BUMP_SPREAD[0])
                for bz in (-PAD_BUMP_SPREAD[1], PAD_BUMP_SPREAD[1])
            )
        )
        fingers.append(
            f"""
        <body name="{side}_finger" gravcomp="1">
          <joint name="{side}_finger" type="slide" axis="0 {-sign:g} 0" range="0 {FINGER_TRAVEL:.6g}"
                 armature="0.2" damping="{FINGER_KV:g}" actuatorgravcomp="true"/>
          <geom name="{side}_finger_link" type="box" size="{_f([PAD_HALF[0], PAD_HALF[1], link_half_z])}"
                pos="0 {link_y:.6g} {link_top + link_half_z:.6g}" mass="0.04" material="dark" {_GRIPPER}/>
          <geom name="{side}_pad" type="box" size="{_f(PAD_HALF)}" pos="0 {pad_y + sign * 0.001:.6g} {TCP_OFFSET:.6g}"
                mass="0.01" material="pad" {_VISUAL}/>{bumps}
        </body>"""
        )
    return f"""
      <body name="gripper" gravcomp="1">
        <geom name="coupling" type="cylinder" size="0.038 0.01" pos="0 0 0.01" mass="0.15" material="dark" {_GRIPPER}/>
        <geom name="palm" type="box" size="0.03 0.055 0.025" pos="0 0 0.045" mass="0.6" material="grey" {_GRIPPER}/>
        <site name="tcp" pos="0 0 {TCP_OFFSET:.6g}" size="0.004" rgba="1 0.2 0.2 1" group="2"/>
        {"".join(fingers)}
      </body>"""


def _arm_xml(with_gripper: bool) -> str:
    """The UR5e chain built from its DH table: joint i turns about z of frame i−1; the fixed
    transform Tz(d) Tx(a) Rx(alpha) of each row places the next joint."""
    # Visual shapes per link, in that link's joint frame (the frame turning with the joint).
    radius = (0.06, 0.054, 0.04, 0.038, 0.038, 0.032)
    shapes = [
        f'<geom type="cylinder" size="{radius[0]} {UR5E_D[0] / 2:.6g}" pos="0 0 {UR5E_D[0] / 2:.6g}"',
        f'<geom type="capsule" fromto="0 0 0 {UR5E_A[1]} 0 0" size="{radius[1]}"',
        f'<geom type="capsule" fromto="0 0 0 {UR5E_A[2]} 0 0" size="{radius[2]}"',
        f'<geom type="cylinder" size="{radius[3]} {UR5E_D[3] / 2:.6g}" pos="0 0 {UR5E_D[3] / 2:.6g}"',
        f'<geom type="cylinder" size="{radius[4]} {UR5E_D[4] / 2:.6g}" pos="0 0 {UR5E_D[4] / 2:.6g}"',
        f'<geom type="cylinder" size="{radius[5]} {UR5E_D[5] / 2:.6g}" pos="0 0 {UR5E_D[5] / 2:.6g}"',
    ]
    flange = f"""
      <body name="flange" pos="0 0 {UR5E_D[5]:.6g}">
        {_gripper_xml() if with_gripper else f'<site name="tcp" pos="0 0 {TCP_OFFSET:.6g}" size="0.004"/>'}
      </body>"""
    inner = flange
    for i in reversed(range(6)):
        if i == 0:
            placement = 'pos="0 0 0"'
        else:
            placement = f'pos="{UR5E_A[i - 1]:.6g} 0 {UR5E_D[i - 1]:.6g}" quat="{_rot_x(UR5E_ALPHA[i - 1])}"'
        lim = JOINT_LIMITS[i]
        # The servo's damping acts as joint damping, outside the actuator; the actuator's range
        # covers the drive torque plus the damping it cancels at full speed.
        drive_limit = JOINT_TORQUE_LIMIT[i] + JOINT_KV[i] * JOINT_SPEED_LIMIT
        housing = ""
        if i in (1, 2):  # shoulder-lift and elbow drives sit across their link
            housing = (
                f'<geom type="cylinder" size="{radius[i] + 0.005:.6g} 0.06" material="grey" {_VISUAL}'
                ' mass="0"/>'
            )
        inner = f"""
    <body name="{JOINT_NAMES[i]}_link" {placement} gravcomp="1">
      <joint name="{JOINT_NAMES[i]}" axis="0 0 1" range="{-lim:.6g} {lim:.6g}" armature="{JOINT_ARMATURE}"
             damping="{JOINT_KV[i]:g}"
             actuatorfrcrange="{-drive_limit:g} {drive_limit:g}" actuatorgravcomp="true"/>
      {shapes[i]} mass="{UR5E_MASS[i]}" material="{"blue" if i % 2 else "grey"}" {_VISUAL}/>
      {housing}
      {inner}
    </body>"""
    return f"""
    <body name="base" pos="0 0 {TABLE_TOP_Z:.6g}">
      <geom name="base" type="cylinder" size="0.075 0.01" pos="0 0 -0.01" material="grey" {_VISUAL}/>
      {inner}
    </body>"""


def free_body_xml(name: str, x: float, y: float, half_height: float, geom: str) -> str:
    """The MJCF of a free body ``name`` resting on the table at (``x``, ``y``) m, its centre
    ``half_height`` m up: one geom, ``geom`` its type, size, mass and look attributes."""
    return f"""
    <body name="{name}" pos="{x} {y} {TABLE_TOP_Z + half_height:.6g}">
      <freejoint name="{name}"/>
      <geom name="{name}" {geom} friction="0.8 0.01 0.0001" {_WORLD}/>
    </body>"""


def _cube_xml(name: str) -> str:
    return free_body_xml(
        name,
        0.4,
        0.2,
        CUBE_HALF,
        f'type="box" size="{CUBE_HALF} {CUBE_HALF} {CUBE_HALF}" mass="{CUBE_MASS}" material="red"',
    )


def open_box_xml(
    name: str,
    inner_half,
    wall: float,
    wall_height: float,
    base: float,
    mass: float,
    wall_mass: float,
    pos,
    centre_x: float = 0.0,
) -> str:
    """A free open-topped box (tray, bowl): a base plate ``base`` m thick whose top is the body
    frame's z = 0, inner floor half sizes ``inner_half`` (x, y) centred at ``centre_x`` along the
    frame's x, four walls ``wall`` thick and ``wall_height`` tall; ``mass`` kg in all, of which
    ``wall_mass`` per wall; initially at ``pos``."""
    hx, hy = inner_half
    w, h, c = wall, wall_height, centre_x
    walls = [
        ("wall_px", (w / 2, hy + w, h / 2), (c + hx + w / 2, 0, h / 2)),
        ("wall_nx", (w / 2, hy + w, h / 2), (c - hx - w / 2, 0, h / 2)),
        ("wall_py", (hx, w / 2, h / 2), (c, hy + w / 2, h / 2)),
        ("wall_ny", (hx, w / 2, h / 2), (c, -hy - w / 2, h / 2)),
    ]
    geoms = "".join(
        f"""
      <geom name="{name}_{side}" type="box" size="{_f(size)}" pos="{_f(at)}" mass="{wall_mass}"
            material="wood" {_WORLD}/>"""
        for side, size, at in walls
    )
    return f"""
    <body name="{name}" pos="{_f(pos)}">
      <freejoint name="{name}"/>
      <geom name="{name}_base" type="box" size="{_f([hx + w, hy + w, base / 2])}" pos="{c:g} 0 {-base / 2:.6g}"
            mass="{mass - 4 * wall_mass:.6g}" material="wood" friction="1.0 0.01 0.0001" {_WORLD}/>{geoms}
    </body>"""


def _tray_xml(name: str) -> str:
    return open_box_xml(
        name,
        TRAY_INNER_HALF,
        TRAY_WALL,
        TRAY_WALL_HEIGHT,
        TRAY_BASE_THICKNESS,
        TRAY_MASS,
        0.1,
        (0.4, -0.2, TABLE_TOP_Z + TRAY_BASE_THICKNESS),
    )


# kind -> MJCF builder of a body with that name: a free body (``<freejoint name=NAME/>``) whose
# frame rests REST_HEIGHT[kind] above the table top; it may hold inner bodies and joints.
_OBJECT_BUILDERS = {"cube": _cube_xml, "tray": _tray_xml}


# kind -> its symmetry (kinds that declare one), what the cell tells the tree of its shape
SYMMETRY: dict[str, Symmetry] = {}


def register_kind(kind: str, builder, rest_height: float, symmetry: Symmetry | None = None) -> None:
    """Add an object kind: ``builder(name) -> MJCF body text`` (see _OBJECT_BUILDERS), resting
    ``rest_height`` above the table, with a ``symmetry`` the robot declares (cobt.robot)."""
    _OBJECT_BUILDERS[kind] = builder
    REST_HEIGHT[kind] = float(rest_height)
    if symmetry is not None:
        SYMMETRY[kind] = symmetry


def object_kinds() -> tuple[str, ...]:
    """Every object kind a scene can hold."""
    return tuple(_OBJECT_BUILDERS)


_ASSETS = """
  <asset>
    <texture name="grid" type="2d" builtin="checker" rgb1="0.25 0.27 0.3" rgb2="0.2 0.22 0.25"
             width="256" height="256"/>
    <material name="floor" texture="grid" texrepeat="8 8"/>
    <material name="table" rgba="0.75 0.72 0.66 1"/>
    <material name="grey" rgba="0.7 0.72 0.75 1"/>
    <material name="blue" rgba="0.35 0.55 0.8 1"/>
    <material name="dark" rgba="0.15 0.15 0.17 1"/>
    <material name="pad" rgba="0.05 0.05 0.05 1"/>
    <material name="red" rgba="0.85 0.2 0.15 1"/>
    <material name="wood" rgba="0.55 0.4 0.25 1"/>
  </asset>"""

# Elliptic friction cones with impratio 10 are MuJoCo's advice for grasping: with pyramidal
# cones and impratio 1 a held cube sinks through the pads under its own weight (here 10 times
# faster). The servo damping is joint damping, which the Euler integrator treats implicitly, so
# the stiff servos are stable at 2 ms. With that damping in the actuators instead, under the
# implicitfast integrator, a carried cube slid along the pads ~1.5 cm per metre carried; now it
# slides ~0.6 cm per metre.
_OPTIONS = """
  <compiler angle="radian" autolimits="true"/>
  <option timestep="0.002" integrator="Euler" cone="elliptic" impratio="10"/>"""


def scene_xml(objects: Mapping[str, str]) -> str:
    """The full scene: table, arm with gripper and servos, and ``objects`` (name -> kind).

    Raises SimulationError for an unknown kind (valid kinds: object_kinds()).
    """
    bodies = []
    for name, kind in objects.items():
        if kind not in _OBJECT_BUILDERS:
            raise SimulationError(
                f"object {name!r} has unknown kind {kind!r}; valid kinds: {', '.join(_OBJECT_BUILDERS)}"
            )
        bodies.append(_OBJECT_BUILDERS[kind](name))
    table_z = TABLE_TOP_Z - TABLE_HALF[2]
    actuators = "".join(
        f"""
    <general name="{j}" joint="{j}" gainprm="{kp:g}" biastype="affine" biasprm="0 {-kp:g} 0"/>"""
        for j, kp in zip(JOINT_NAMES, JOINT_KP, strict=True)
    )
    fingers = "".join(
        f"""
    <position name="{side}_finger" joint="{side}_finger" kp="{FINGER_KP:g}"
              ctrlrange="0 {FINGER_TRAVEL:.6g}" forcerange="{-FINGER_FORCE:g} {FINGER_FORCE:g}"/>"""
        for side in ("left", "right")
    )
    return f"""<mujoco model="cobt_ur5e">
  {_OPTIONS}
  {_ASSETS}
  <worldbody>
    <light pos="0.3 0 2.0" dir="0 0 -1" directional="true"/>
    <geom name="floor" type="plane" size="3 3 0.1" pos="0 0 {TABLE_TOP_Z - 0.75:.6g}" material="floor" {_WORLD}/>
    <geom name="table" type="box" size="{_f(TABLE_HALF)}" pos="{TABLE_CENTRE_X} 0 {table_z:.6g}"
          material="table" friction="0.8 0.01 0.0001" {_WORLD}/>
    {_arm_xml(with_gripper=True)}
    {"".join(bodies)}
  </worldbody>
  <tendon>
    <fixed name="finger_sync"><joint joint="left_finger" coef="1"/><joint joint="right_finger" coef="-1"/></fixed>
  </tendon>
  <actuator>{actuators}{fingers}
    <position name="finger_sync" tendon="finger_sync" kp="{SYNC_KP:g}" kv="{SYNC_KV:g}"/>
  </actuator>
</mujoco>
"""


def scaled_scene(xml: str, sizes: Mapping[str, float]) -> mujoco.MjModel:
    """The scene ``xml`` compiled with each free body named in ``sizes`` (and its loose bodies,
    named "NAME/...") scaled by its factor about the body's frame: geom sizes and positions,
    inner bodies' positions, sites, and the travel (range, spring reference) of slide joints.
    Masses stay as given; MuJoCo derives the inertias from the scaled shapes. Raises
    SimulationError for a name the scene lacks or a factor that is not positive."""
    spec = mujoco.MjSpec.from_string(xml)
    for name, factor in sizes.items():
        body = spec.body(name)
        if body is None or not np.isfinite(factor) or factor <= 0:
            raise SimulationError(
                f"cannot scale object {name!r} by {factor!r}: it must be a body of the scene "
                "and the factor a positive number"
            )
        _scale_body(body, factor)
        origin = np.array(body.pos)
        for loose in spec.worldbody.bodies:
            if loose.name.startswith(f"{name}/"):
                loose.pos = origin + (np.array(loose.pos) - origin) * factor
                _scale_body(loose, factor)
    try:
        return spec.compile()
    except ValueError as exc:  # MuJoCo reports compile errors as ValueError
        raise SimulationError(f"scaled scene does not compile: {exc}") from exc


def _scale_body(body, factor: float) -> None:
    """Scale what ``body`` (an MjsBody) holds about its own frame; its own position stays."""
    for geom in body.geoms:
        geom.size = np.array(geom.size) * factor
        geom.pos = np.array(geom.pos) * factor
    for site in body.sites:
        site.size = np.array(site.size) * factor
        site.pos = np.array(site.pos) * factor
    for joint in body.joints:
        if joint.type == mujoco.mjtJoint.mjJNT_SLIDE:
            joint.range = np.array(joint.range) * factor
            joint.springref = joint.springref * factor
    for child in body.bodies:
        child.pos = np.array(child.pos) * factor
        _scale_body(child, factor)


def arm_xml() -> str:
    """The arm alone (no gripper joints, no objects): the kinematic model the IK solves on."""
    return f"""<mujoco model="ur5e_kinematics">
  {_OPTIONS}
  {_ASSETS}
  <worldbody>
    {_arm_xml(with_gripper=False)}
  </worldbody>
</mujoco>
"""

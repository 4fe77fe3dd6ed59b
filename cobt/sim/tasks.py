"""Task registry: each task's scene objects, layouts, random trial placements and success check,
registered by its scene module under ``cobt.sim.scenes`` (pick-and-place like every other).

Placements are (x, y, yaw) of an object resting on the table: metres and radians in the robot base
frame. Success is judged from the physics state only (design §10).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from ..composition.scene import GoalScene, SceneObject
from ..errors import SimulationError
from ..geometry import Pose

if TYPE_CHECKING:
    from .robot import SimRobot

# The trial workspace: an 80 cm wide (y) × 40 cm deep (x) area of the table in front of the robot,
# where object frames are placed. Its far corners stay inside the UR5e's reach with the gripper
# pointing down, even when lifted 15 cm.
WORKSPACE_X = (0.25, 0.65)  # m
WORKSPACE_Y = (-0.40, 0.40)  # m
MAX_YAW = np.radians(30.0)  # rad, placements turn objects by at most this much
# Target and goal frames at least this far apart: a cube next to the tray is then clear of its
# walls by more than an open finger (the tray's half diagonal is 12 cm, an open finger reaches
# 5.4 cm from the TCP).
MIN_SEPARATION = 0.19  # m
# A layout's target→goal direction counts as "along" or "against" y only with at least this |Δy|.
MIN_DIRECTION_DY = 0.10  # m

Placement = tuple[float, float, float]
Region = tuple[tuple[float, float], tuple[float, float]]  # ((x min, x max), (y min, y max)), m


@dataclass(frozen=True)
class StartArea:
    """Where trials put objects: frames inside ``x`` × ``y`` (m, base frame) and, when ``reach``
    is set, within ``reach`` m of the base's axis; yaws within ±``max_yaw`` rad. ``WORKSPACE``
    is the area of the demonstrations' trials (level ``none``); a cell's perturbation level
    widens it (:func:`StartArea.widened`)."""

    x: tuple[float, float]
    y: tuple[float, float]
    max_yaw: float
    reach: float | None = None

    @property
    def lower(self) -> tuple[float, float]:
        return (self.x[0], self.y[0])

    @property
    def upper(self) -> tuple[float, float]:
        return (self.x[1], self.y[1])

    def reachable(self, x: float, y: float) -> bool:
        """Whether a frame at (x, y) m is within ``reach`` (always, without one)."""
        return self.reach is None or float(np.hypot(x, y)) <= self.reach

    def widened(self, margin_x: float, margin_y: float, max_yaw: float) -> StartArea:
        """This area grown by ``margin_x`` (towards the robot only: the far edge is already at
        the arm's reach) and ``margin_y`` m on either side, yaws up to ±``max_yaw`` rad, kept
        within REACH of the base's axis."""
        return StartArea(
            (self.x[0] - margin_x, self.x[1]),
            (self.y[0] - margin_y, self.y[1] + margin_y),
            max_yaw,
            REACH,
        )


WORKSPACE = StartArea(WORKSPACE_X, WORKSPACE_Y, MAX_YAW)
# m from the base's axis: the workspace's far corners, which the UR5e reaches with the gripper
# pointing down (a wider area keeps every frame this close).
REACH = float(np.hypot(WORKSPACE_X[1], WORKSPACE_Y[1]))

# (rng, reverse, reference layout, start area) -> placements of the task's free objects; see
# TaskSpec.sampler.
Sampler = Callable[
    [np.random.Generator, bool, Mapping[str, Placement], StartArea], dict[str, Placement]
]


@dataclass(frozen=True)
class TaskSpec:
    """A task's scene. ``objects``: (name, kind) pairs, kinds from ``model.object_kinds()``, each a
    free body resting on the table; ``default_layout``: (name, placement) pairs, the demonstrator's
    layout; ``target`` is the object carried, ``goal`` the object it ends up at. ``reactive_moves``:
    what a reactive trial moves, (action label, "target" | "goal", fraction of the action) triples;
    None for the evaluation's default.

    ``tracked``: bodies inside the objects (a drawer on its slide) whose pose is tracked, recorded
    and read like an object's, but which are never placed or moved on their own. ``sampler``: when
    set, ``sample_placements`` calls it instead of placing target and goal independently (for a
    target that is part of the goal). ``regions``: (name, ((x0, x1), (y0, y1))) pairs, where an
    object's frame may be put (trials, reactive moves); others go anywhere in the workspace."""

    name: str
    target: str
    goal: str
    objects: tuple[tuple[str, str], ...]
    default_layout: tuple[tuple[str, Placement], ...]
    description: str = ""
    reactive_moves: tuple[tuple[str, str, float], ...] | None = None
    tracked: tuple[str, ...] = ()
    sampler: Sampler | None = None
    regions: tuple[tuple[str, Region], ...] = ()
    # Metres between the target's and the goal's frames in trial placements and reactive moves
    # (None: MIN_SEPARATION); a task with larger objects keeps them from overlapping with more.
    min_separation: float | None = None
    # (name, factory) pairs: each SimRobot of the task calls factory(robot) once and keeps the
    # returned callable in robot.observers[name], called after every physics step (for success
    # checks that need the history of the physics, not only its final state).
    observers: tuple[tuple[str, Callable[[SimRobot], Callable[[], None]]], ...] = ()
    # The objects the robot carries, whose size a cell varies (``--perturb``); None: the target,
    # when it is a free object.
    carried: tuple[str, ...] | None = None
    # (name, scale) pairs: the largest size scale at which a carried object still does its task
    # (insert: the peg must fit its hole); a cell's size draws are clipped to it.
    max_size: tuple[tuple[str, float], ...] = ()

    @property
    def object_names(self) -> tuple[str, ...]:
        """The free objects (placed on the table), without the tracked inner bodies."""
        return tuple(name for name, _ in self.objects)

    def layout(self) -> dict[str, Placement]:
        return dict(self.default_layout)

    def region(self, name: str) -> Region:
        """Where ``name``'s frame may be placed: its entry in ``regions``, else the workspace."""
        return dict(self.regions).get(name, (WORKSPACE_X, WORKSPACE_Y))

    @property
    def carried_objects(self) -> tuple[str, ...]:
        """The objects the robot carries (``carried``, else the target if it is free)."""
        if self.carried is not None:
            return self.carried
        return (self.target,) if self.target in self.object_names else ()

    @property
    def separation(self) -> float:
        """Metres kept between the target's and the goal's frames (``min_separation``)."""
        return MIN_SEPARATION if self.min_separation is None else self.min_separation


def carry_task(
    name: str,
    target: tuple[str, str],
    goal: tuple[str, str],
    description: str,
    target_y: float = 0.22,
    **more,
) -> TaskSpec:
    """The spec of a task that carries ``target`` to ``goal`` ((name, kind) pairs), more fields in
    ``more``. The demonstrator's layout puts the target on the left (+y, ``target_y`` m) and the
    goal on the right, both 45 cm out: the demonstration carries towards −y."""
    return TaskSpec(
        name=name,
        target=target[0],
        goal=goal[0],
        objects=(target, goal),
        default_layout=((target[0], (0.45, target_y, 0.0)), (goal[0], (0.45, -0.2, 0.0))),
        description=description,
        **more,
    )


TASKS: dict[str, TaskSpec] = {}
"""Every registered task by name; the scene modules under ``cobt.sim.scenes`` fill it."""


def get_task(task: str) -> TaskSpec:
    if task not in TASKS:
        raise SimulationError(f"unknown task {task!r}; valid tasks: {', '.join(TASKS)}")
    return TASKS[task]


def sample_placements(
    task: str,
    rng: np.random.Generator,
    reverse: bool = False,
    reference: Mapping[str, Placement] | None = None,
    area: StartArea = WORKSPACE,
) -> dict[str, Placement]:
    """Random placements of the task's target and goal inside ``area`` (or those of the task's
    own ``TaskSpec.sampler``, when it has one).

    The two are at least TaskSpec.separation apart, yaws within ±area.max_yaw. The target→goal direction in y
    follows that of ``reference`` (the demonstration's layout; default: the task's default layout),
    or opposes it when ``reverse``.
    """
    spec = get_task(task)
    reference = dict(spec.layout()) if reference is None else dict(reference)
    if spec.sampler is not None:
        return spec.sampler(rng, reverse, reference, area)
    for name in (spec.target, spec.goal):
        if name not in reference:
            raise SimulationError(
                f"reference layout lacks {name!r}; it names {sorted(reference)}, "
                f"task {task!r} needs {spec.target!r} and {spec.goal!r}"
            )
    demo_dy = reference[spec.goal][1] - reference[spec.target][1]
    if abs(demo_dy) < 1e-9:
        raise SimulationError(
            f"reference layout has target and goal at the same y ({reference[spec.goal][1]}); "
            "its direction is undefined"
        )
    sign = -np.sign(demo_dy) if reverse else np.sign(demo_dy)
    for _ in range(10_000):
        xy = rng.uniform(area.lower, area.upper, (2, 2))
        dy = xy[1, 1] - xy[0, 1]
        apart = np.hypot(*(xy[1] - xy[0])) >= spec.separation and sign * dy >= MIN_DIRECTION_DY
        if apart and area.reachable(*xy[0]) and area.reachable(*xy[1]):
            yaw = rng.uniform(-area.max_yaw, area.max_yaw, 2)
            return {
                spec.target: (float(xy[0, 0]), float(xy[0, 1]), float(yaw[0])),
                spec.goal: (float(xy[1, 0]), float(xy[1, 1]), float(yaw[1])),
            }
    raise SimulationError(f"could not sample placements for task {task!r}")  # pragma: no cover


# Success thresholds shared by the tasks' checks.
REST_SPEED = 0.02  # m/s: the cube counts as resting below this speed
REST_ANGULAR_SPEED = 0.2  # rad/s
OPEN_BELOW = 0.2  # measured closedness under which the gripper counts as open
TCP_CLEARANCE = 0.03  # m between TCP and cube centre
FLOOR_TOLERANCE = 0.005  # m: the cube centre within this of CUBE_HALF above the tray floor


def release_problems(
    robot: SimRobot, clear_of, tilted=None, moving=(), also=(), clearance: float = TCP_CLEARANCE
) -> list[str]:
    """What the success checks find wrong at the end of a task, in this order: ``tilted``
    (label, wxyz quaternion), an object tilted by more than 10°; each of ``moving`` (object
    names) not at rest; the gripper not open; ``also`` (more problems, as they are); the TCP
    within ``clearance`` m of each of ``clear_of`` ((distance m, label) pairs)."""
    from ..geometry import quat_to_matrix

    problems = []
    if tilted is not None and quat_to_matrix(tilted[1])[2, 2] < np.cos(np.radians(10)):
        problems.append(f"{tilted[0]} is tilted by more than 10°")
    problems += [p for p in (moving_problem(robot, n) for n in moving) if p]
    if robot.gripper() > OPEN_BELOW:
        problems.append(f"gripper not open (closedness {robot.gripper():.2f})")
    problems += also
    for distance, label in clear_of:
        if distance <= clearance:
            problems.append(f"TCP only {distance * 100:.1f} cm from {label}")
    return problems


def moving_problem(robot: SimRobot, name: str) -> str | None:
    """What is wrong when object ``name`` is not at rest, else None."""
    speed, spin = (float(np.linalg.norm(v)) for v in robot.object_velocity(name))
    if speed > REST_SPEED or spin > REST_ANGULAR_SPEED:
        return f"{name} still moving ({speed:.3f} m/s, {spin:.2f} rad/s)"
    return None


def put_in_verdict(
    robot: SimRobot, held: str, goal: str, problems: list[str], done: str
) -> tuple[bool, str]:
    """The verdict on ``held`` put into ``goal`` and let go: the placement's ``problems``, then the
    :func:`release_problems` (``goal`` tilted, ``held`` moving, the gripper, the TCP too near
    ``held``); else ``done``, followed by the gripper open and the TCP's distance."""
    tcp_distance = float(
        np.linalg.norm(robot.ee_pose().position - robot.object_pose(held).position)
    )
    problems = problems + release_problems(
        robot,
        [(tcp_distance, f"the {held}")],
        tilted=(f"the {goal}", robot.object_pose(goal).quaternion),
        moving=(held,),
    )
    return verdict(problems, f"{done}, gripper open, TCP {tcp_distance * 100:.1f} cm away")


def verdict(problems: list[str], done: str) -> tuple[bool, str]:
    """A success check's answer: False and the ``problems`` when there are any, else True and
    ``done``."""
    if problems:
        return False, "; ".join(problems)
    return True, done


def set_free_pose(robot: SimRobot, body: str, pose: Pose) -> None:
    """Put ``body``'s free joint at ``pose`` (the world frame is the robot base frame), at rest."""
    m, d = robot.model, robot.data
    joint = m.body_jntadr[m.body(body).id]
    adr, dof = m.jnt_qposadr[joint], m.jnt_dofadr[joint]
    d.qpos[adr : adr + 3] = pose.position
    d.qpos[adr + 3 : adr + 7] = pose.quaternion
    d.qvel[dof : dof + 6] = 0.0


def settled_poses(robot: SimRobot, seconds: float) -> dict[str, Pose]:
    """Every object's pose after ``seconds`` of physics from the state as set."""
    import mujoco

    mujoco.mj_forward(robot.model, robot.data)
    robot.step(int(round(seconds / robot.dt)))
    return {n: robot.object_pose(n) for n in robot.object_names}


SuccessCheck = Callable[["SimRobot"], tuple[bool, str]]
_SUCCESS: dict[str, SuccessCheck] = {}


def register_task(spec: TaskSpec, check: SuccessCheck) -> None:
    """Add a task (the scene modules under ``cobt.sim.scenes`` call this)."""
    TASKS[spec.name] = spec
    _SUCCESS[spec.name] = check


def success(robot: SimRobot, task: str) -> tuple[bool, str]:
    """Whether ``task`` is accomplished in the robot's current physics state, and why (text)."""
    get_task(task)
    if task not in _SUCCESS:  # pragma: no cover - every registered task has a check
        raise SimulationError(f"task {task!r} has no success check")
    return _SUCCESS[task](robot)


# task -> (rng) -> every object's pose (base frame) once arranged as the task's goal and settled:
# what ``cobt scene capture TASK`` saves as a goal scene.
GoalArrangement = Callable[[np.random.Generator], dict[str, Pose]]
_ARRANGEMENTS: dict[str, GoalArrangement] = {}


def register_goal_arrangement(task: str, arrange: GoalArrangement) -> None:
    """Give ``task`` a goal arrangement (scene modules call this)."""
    _ARRANGEMENTS[task] = arrange


def goal_arrangement(task: str, rng: np.random.Generator) -> dict[str, Pose]:
    """The poses of ``task``'s objects arranged as its goal (seeded by ``rng``), after physics
    settled. Raises SimulationError for a task without a goal arrangement."""
    get_task(task)
    if task not in _ARRANGEMENTS:
        raise SimulationError(
            f"task {task!r} has no goal arrangement; tasks with one: "
            f"{', '.join(sorted(_ARRANGEMENTS)) or 'none'}"
        )
    return _ARRANGEMENTS[task](rng)


def goal_scene(task: str, seed: int = 0) -> GoalScene:
    """A goal scene from ``task``'s goal arrangement (seeded), after physics settled: what
    ``cobt scene capture TASK`` saves."""
    poses = goal_arrangement(task, np.random.default_rng(seed))
    return GoalScene(
        tuple(SceneObject(n, Pose.of(p.position, p.quaternion)) for n, p in poses.items()),
        source=f"{task} (seed {seed})",
    )

"""What a real cell brings that the simulator's exact state does not (``--perturb LEVEL``).

A tree runs against what a cell *observes*: a motion-capture tracker reports object poses with
noise, late, now and then not at all (a dropped frame repeats the last report), and in whatever
axis convention its rigid bodies were defined with. The objects themselves are not the ones of
the demonstration: heavier or lighter, more or less slippery. :class:`TrackedRobot` puts the
tracker between the tree and a :class:`~cobt.sim.robot.SimRobot`; :func:`vary_objects` changes
the objects' masses and friction (:func:`observed_robot` does both for a trial),
:func:`object_sizes` the size of the objects the robot carries (``SimRobot(sizes=...)`` builds
them so), and :attr:`CellModel.start_area` widens where trials put the objects. The success
checks keep judging the true simulated state, measuring a scaled object by its actual size.

Levels (``LEVELS``), each value the standard deviation of a normal draw or the half-width of a
uniform one:

=============  ========  =====  =======  =======  ==========  ==========  ===========  ==========  ====
level          position  angle  latency  dropped  mass        friction    size         area        yaw
=============  ========  =====  =======  =======  ==========  ==========  ===========  ==========  ====
``none``       0         0      0        0        ×1          ×1          ×1           workspace   ±30°
``realistic``  1 mm      0.5°   20 ms    2 %      ×(1 ± 0.2)  ×(1 ± 0.2)  ×(1 ± 0.05)  +2 / +4 cm  ±45°
``hard``       3 mm      2°     50 ms    10 %     ×(1 ± 0.5)  ×(1 ± 0.4)  ×(1 ± 0.15)  +4 / +8 cm  ±60°
=============  ========  =====  =======  =======  ==========  ==========  ===========  ==========  ====

*size* scales each object the robot carries (``TaskSpec.carried_objects``), clipped to its
``TaskSpec.max_size`` (the insert's peg must fit its hole). *area*: the workspace
(``tasks.WORKSPACE``) grown towards the robot / on either side, every frame within ``tasks.REACH``
of the base's axis (the workspace's far corners, which the arm reaches pointing down); yaws up to
the value given. The drawer's cabinet keeps its region; its yaw widens.

"realistic" is a good optical tracker (OptiTrack, Vicon: sub-millimetre noise, one or two frames
of latency at 100–240 Hz, occasional occlusion) and hand-made parts; "hard" a poor one. Every draw
comes from the trial's seed on its own stream (tracker, masses and friction on one, sizes on
another; placements on the trial's own, so that a level without a wider area places objects as
``none`` does) and the same seed gives the same trial.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import mujoco
import numpy as np

from ..errors import ExecutionError
from ..geometry import Pose, quat_multiply, quat_normalize, quat_to_matrix
from ..robot import Symmetry
from . import tasks
from .robot import SimRobot


@dataclass(frozen=True)
class CellModel:
    """One perturbation level; see the module's table."""

    name: str
    position_noise_m: float = 0.0
    angle_noise_rad: float = 0.0
    latency_s: float = 0.0
    drop_rate: float = 0.0
    mass_spread: float = 0.0
    friction_spread: float = 0.0
    size_spread: float = 0.0
    wider_x_m: float = 0.0
    wider_y_m: float = 0.0
    max_yaw_rad: float = tasks.MAX_YAW

    @property
    def tracks_exactly(self) -> bool:
        return not (
            self.position_noise_m or self.angle_noise_rad or self.latency_s or self.drop_rate
        )

    @property
    def start_area(self) -> tasks.StartArea:
        """Where this level's trials place objects: the workspace, or wider."""
        if not (self.wider_x_m or self.wider_y_m) and self.max_yaw_rad == tasks.MAX_YAW:
            return tasks.WORKSPACE
        return tasks.WORKSPACE.widened(self.wider_x_m, self.wider_y_m, self.max_yaw_rad)


LEVELS: dict[str, CellModel] = {
    "none": CellModel("none"),
    "realistic": CellModel(
        "realistic",
        position_noise_m=0.001,
        angle_noise_rad=np.radians(0.5),
        latency_s=0.020,
        drop_rate=0.02,
        mass_spread=0.2,
        friction_spread=0.2,
        size_spread=0.05,
        wider_x_m=0.02,
        wider_y_m=0.04,
        max_yaw_rad=np.radians(45.0),
    ),
    "hard": CellModel(
        "hard",
        position_noise_m=0.003,
        angle_noise_rad=np.radians(2.0),
        latency_s=0.050,
        drop_rate=0.10,
        mass_spread=0.5,
        friction_spread=0.4,
        size_spread=0.15,
        wider_x_m=0.04,
        wider_y_m=0.08,
        max_yaw_rad=np.radians(60.0),
    ),
}


def cell_model(level: str) -> CellModel:
    """The level named ``level``, or an error naming the levels there are."""
    try:
        return LEVELS[level]
    except KeyError:
        raise ExecutionError(
            f"unknown perturbation level {level!r}; the levels are {', '.join(LEVELS)}"
        ) from None


def cell_rng(seed: int) -> np.random.Generator:
    """The perturbations' own random stream for trial ``seed`` (apart from the placements')."""
    return np.random.default_rng([seed, 0xCE11])


def size_rng(seed: int) -> np.random.Generator:
    """The object sizes' own random stream for trial ``seed``."""
    return np.random.default_rng([seed, 0xCE11, 0x5])


def object_sizes(task: str, model: CellModel, rng: np.random.Generator) -> dict[str, float]:
    """A size factor for each object the robot carries in ``task`` (``TaskSpec.carried_objects``),
    uniform in 1 ± the level's spread and clipped to the object's ``TaskSpec.max_size``; empty
    when the level keeps sizes. For ``SimRobot(sizes=...)``."""
    if not model.size_spread:
        return {}
    spec = tasks.get_task(task)
    caps, spread = dict(spec.max_size), model.size_spread
    return {
        name: round(min(1.0 + float(rng.uniform(-spread, spread)), caps.get(name, np.inf)), 4)
        for name in spec.carried_objects
    }


def vary_objects(robot: SimRobot, model: CellModel, rng: np.random.Generator) -> dict[str, dict]:
    """Scale each free object's mass (and inertia) and its geoms' sliding friction by factors
    drawn from the level's spreads; returns the factors by object, for the trial record."""
    factors: dict[str, dict] = {}
    if not (model.mass_spread or model.friction_spread):
        return factors
    m = robot.model
    for name in robot.free_objects:
        body = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, name)
        mass = 1.0 + rng.uniform(-model.mass_spread, model.mass_spread)
        friction = 1.0 + rng.uniform(-model.friction_spread, model.friction_spread)
        for b in range(m.nbody):
            if b == body or _descends(m, b, body):
                m.body_mass[b] *= mass
                m.body_inertia[b] *= mass
        for g in range(m.ngeom):
            b = int(m.geom_bodyid[g])
            if b == body or _descends(m, b, body):
                m.geom_friction[g, 0] *= friction
        factors[name] = {"mass": round(float(mass), 3), "friction": round(float(friction), 3)}
    # mj_setConst recomputes the model's constants at qpos0 and leaves the data there: the arm at
    # zero joint angles and every object at its MJCF default pose. The scene as placed is kept.
    d = robot.data
    qpos, qvel, ctrl = d.qpos.copy(), d.qvel.copy(), d.ctrl.copy()
    mujoco.mj_setConst(m, d)
    d.qpos[:], d.qvel[:], d.ctrl[:] = qpos, qvel, ctrl
    mujoco.mj_forward(m, d)
    return factors


def _descends(m: mujoco.MjModel, body: int, ancestor: int) -> bool:
    while body > 0:
        body = int(m.body_parentid[body])
        if body == ancestor:
            return True
    return False


class TrackedRobot:
    """A :class:`SimRobot` seen through a tracker: object poses noisy, ``latency_s`` late,
    dropped with probability ``drop_rate`` per control period, and each object's frame turned by
    a constant rotation ``frames[name]`` (wxyz, the tracker's axis convention for that rigid
    body). Everything else (arm, gripper, time, commands) passes through."""

    def __init__(
        self,
        robot: SimRobot,
        model: CellModel,
        rng: np.random.Generator,
        frames: Mapping[str, np.ndarray] | None = None,
    ):
        self.robot = robot
        self.model = model
        self.rng = rng
        self.frames = {k: quat_normalize(np.asarray(v, float)) for k, v in (frames or {}).items()}
        unknown = sorted(set(self.frames) - set(robot.object_names))
        if unknown:
            raise ExecutionError(f"tracker frames for unknown object(s): {', '.join(unknown)}")
        self.dt = robot.dt
        self.object_names = robot.object_names
        keep = int(np.ceil(model.latency_s / robot.dt)) + 2
        self._reports: deque[tuple[float, dict[str, Pose]]] = deque(maxlen=max(keep, 2))
        self._record()

    @property
    def time(self) -> float:
        return self.robot.time

    def ee_pose(self) -> Pose:
        return self.robot.ee_pose()

    def gripper(self) -> float:
        return self.robot.gripper()

    def command(self, pose: Pose | None = None, gripper: float | None = None) -> None:
        self.robot.command(pose, gripper)

    def step(self, n: int = 1) -> None:
        for _ in range(n):
            self.robot.step(1)
            self._record()

    def object_symmetry(self, name: str) -> Symmetry | None:
        """The robot's, its centre in the frame this tracker reports (``frames``)."""
        symmetry = self.robot.object_symmetry(name)
        if symmetry is None or name not in self.frames:
            return symmetry
        centre = quat_to_matrix(self.frames[name]).T @ np.asarray(symmetry.centre)
        return Symmetry(symmetry.order, centre)

    def path_error(self, poses: Sequence[Pose], dt: float) -> float:
        return self.robot.path_error(poses, dt)

    def object_pose(self, name: str) -> Pose:
        """The newest report at least ``latency_s`` old (the oldest kept one early on)."""
        now = self.robot.time - self.model.latency_s + 1e-9
        chosen = self._reports[0][1]
        for t, poses in self._reports:
            if t > now:
                break
            chosen = poses
        return chosen[name]

    def _record(self) -> None:
        if self._reports and self.model.drop_rate and self.rng.random() < self.model.drop_rate:
            t_last, last = self._reports[-1]
            self._reports.append((self.robot.time, last))  # a dropped frame: the last report again
            return
        self._reports.append((self.robot.time, {n: self._observe(n) for n in self.object_names}))

    def _observe(self, name: str) -> Pose:
        true = self.robot.object_pose(name)
        q = true.quaternion
        if name in self.frames:
            q = quat_multiply(q, self.frames[name])
        if self.model.tracks_exactly:
            return Pose(true.position, quat_normalize(q))
        p = true.position + self.rng.normal(0.0, self.model.position_noise_m, 3)
        axis = self.rng.normal(size=3)
        angle = self.rng.normal(0.0, self.model.angle_noise_rad)
        axis = axis / (np.linalg.norm(axis) or 1.0)
        turn = np.concatenate([[np.cos(angle / 2)], np.sin(angle / 2) * axis])
        return Pose(p, quat_normalize(quat_multiply(turn, q)))


def observed_robot(
    robot: SimRobot,
    model: CellModel,
    seed: int,
    frames: Mapping[str, np.ndarray] | None = None,
) -> SimRobot | TrackedRobot:
    """What the tree of trial ``seed`` observes: ``robot`` itself at level ``none`` with no
    frame turned; else a :class:`TrackedRobot` of it, its objects' masses and friction varied
    first (both on :func:`cell_rng`)."""
    if model == LEVELS["none"] and not frames:
        return robot
    rng = cell_rng(seed)
    vary_objects(robot, model, rng)
    return TrackedRobot(robot, model, rng, frames)

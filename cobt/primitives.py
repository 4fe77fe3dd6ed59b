"""Primitives (design §7): per action a Cartesian DMP, its gripper command, its relative object and
the end-effector pose at the segment end in that object's frame.

A DMP is learned in a *task frame*: origin at the motion's start, x axis along the horizontal
start→goal direction. At run time the same frame is laid along the new start→goal direction, so a
motion demonstrated left-to-right runs right-to-left unchanged in shape (the reverse trials) instead
of mirroring the demonstrated detour. Orientation turns with the same frame: a tilt demonstrated
towards the goal's side (the pour of a cup over the bowl, towards where it is set down) tilts
towards it from any direction of approach, while turns about the vertical are the same in either
frame. (Skills stored before this was so keep their base-frame orientation:
``Primitive.orientation_frame``.)

Along that x axis a motion that goes from its start to its goal without turning back (a reach, a
carry; ``Primitive.travel``) stretches with the distance: its forcing term is scaled by the new
horizontal travel over the demonstrated one (the amplitude scaling of Ijspeert et al. 2013, on x
only; height and sideways detours keep their demonstrated size). Unscaled, the forcing term still
holds back the spring's pull over the demonstrated distance, and the spring's fast step response to
the new goal ran ahead of the demonstrated shape: a carry 22 cm shorter than demonstrated first went
11 cm *away* from the tray (out of the arm's reach: seed 31337, trial 31337500), one 19 cm longer
rushed 11 cm forwards before it had lifted and swept a finger through a piece in its way (seed
2026, trial 2026012). A motion that turns back along x (an erasing stroke, a pour beyond the
set-down spot) keeps its demonstrated size, as before.

A longer run stretches all but its approach: the last APPROACH_M of travel, where the hand comes
down onto its goal, keeps its demonstrated size (the transit stretches, the approach does not, as
a planner keeps a pre-grasp approach). Stretched evenly, the descent onto the goal flattened with
the travel, its height being kept: a reach 1.9 times as long as demonstrated was down to the height
the demonstration had 5.4 cm from the cube already 9.6 cm from it, and pushed a finger 15–20 mm
into the top of the cabinet beside the cube (drawer_pick_place, seed 78075, trial 78075010, which
knocked the cabinet off the table). The approach is kept by a warp of x, not of the forcing term:
the DMP runs at the demonstrated size along x (the even stretch is the warp x ↦ scale · x, the same
as the forcing term scaled by ``scale``) and the x of its output is mapped with a constant slope up
to the approach and slope 1 over it (:meth:`PrimitiveRunner._warp`). A shorter run shrinks evenly:
that steepens the descent, it never brings the hand lower near its goal.

An action gets one forcing-term weight per dimension for every WEIGHT_PERIOD of its duration and at
least N_WEIGHTS: the 12 of a short reach reproduce it within a few millimetres, and a 12 s pour,
set-down included, gets 50 (43 mm off its demonstrated path with 12, 12 mm with 50).
"""

from __future__ import annotations

import functools
import importlib
import importlib.util
import sys
from dataclasses import dataclass

import numpy as np

from .demonstration import Demonstration
from .geometry import Pose, quat_from_yaw, quat_multiply, quat_normalize
from .grounding import NEAR_THRESHOLD_M

DMP_DT = 0.01  # s; the tree ticks and the DMP advances at 100 Hz, the servo runs at 500 Hz
FIT_DT = 0.04  # s; the forcing term lives on the phase, so a coarse fitting grid loses nothing
N_WEIGHTS = 12
WEIGHT_PERIOD = 0.25  # s of an action's duration per forcing-term weight, beyond N_WEIGHTS
REGULARIZATION = 1e-6  # ridge coefficient of the forcing-term regression
MIN_HEADING_TRAVEL_M = 0.02
# m: a demonstrated motion whose task-frame x leaves [0, travel] by more than this turns back (or
# is no motion from start to goal), so its shape is not scaled with the distance.
TURN_BACK_M = 0.02
DECREASE_M = 0.025  # the end effector "approaches" an object when its distance falls by this much
# m of travel before a stretched motion's goal kept at its demonstrated size: about an open hand's
# reach from the TCP (the UR5e model's: 5.4 cm to a pad's outer corner, 6.3 cm to the palm's), the
# part of a reach or a carry where the hand is over or beside the object it comes down onto.
APPROACH_M = 0.06
MAX_APPROACH_FRACTION = 0.25  # of the demonstrated travel: the rest of a short motion stretches


@dataclass(frozen=True)
class Primitive:
    """The motion of one action.

    ``weights`` (6 * n_weights,) the DMP forcing-term weights (position in the task frame, then
    orientation); ``duration`` s; ``heading`` rad, the demonstrated horizontal start→goal direction
    in the base frame; ``relative_object`` name; ``goal_offset`` the end-effector pose at the segment
    end in the relative object's frame (metres, wxyz); gripper command ``gripper_before`` until
    ``switch_fraction`` of the duration, ``gripper_after`` from then on (closedness 0/1);
    ``orientation_frame`` "task" (orientation learned and run in the task frame) or "base" (skills
    stored before the orientation turned with the task frame); ``travel`` m, the demonstrated
    horizontal start→goal distance when the motion goes along it without turning back (within
    TURN_BACK_M), else 0: a motion with a travel stretches along x with the distance it runs over
    (see the module), one without (and skills stored before this was so) keeps its size.
    """

    action: int
    relative_object: str
    goal_offset: Pose
    duration: float
    heading: float
    weights: np.ndarray
    n_weights: int
    gripper_before: float
    gripper_after: float
    switch_fraction: float
    orientation_frame: str = "task"
    travel: float = 0.0

    def gripper_at(self, fraction: float) -> float:
        return self.gripper_after if fraction >= self.switch_fraction else self.gripper_before


def held_object(demo: Demonstration, index: int, gripper_closed: np.ndarray) -> str | None:
    """The object in the hand at sample ``index``: with the gripper closed there, the object
    nearest the end effector if it lies within grounding.NEAR_THRESHOLD_M of it; else None."""
    if not gripper_closed[index] or not demo.objects:
        return None
    gaps = {
        o.name: float(np.linalg.norm(demo.ee_positions[index] - o.positions[index]))
        for o in demo.objects
    }
    nearest = min(gaps, key=gaps.__getitem__)
    return nearest if gaps[nearest] <= NEAR_THRESHOLD_M else None


def relative_object(demo: Demonstration, start: int, end: int, held: str | None = None) -> str:
    """Design §7: the nearest (at the end) object the end effector approached during the action,
    else the nearest object at its end. An object ``held`` in the hand at the action's start is
    no candidate (unless it is the only object): it moves with the hand, so a goal relative to it
    runs ahead of the hand wherever the object sits in the grasp otherwise than demonstrated (a
    release relative to the held piece carried it up to 2.5 cm off its place before the fingers
    opened)."""
    ee = demo.ee_positions
    dist = {
        o.name: np.linalg.norm(ee[start : end + 1] - o.positions[start : end + 1], axis=1)
        for o in demo.objects
        if o.name != held or len(demo.objects) == 1
    }
    approached = [
        n for n, d in dist.items() if d[0] - d.min() >= DECREASE_M and d[-1] < d[0] - DECREASE_M
    ]
    pool = approached or list(dist)
    return min(pool, key=lambda n: dist[n][-1])


BUMP_M = 0.01  # m an action's relative object may move, unheld, before its goal is in doubt


def moved_unheld(
    demo: Demonstration, primitive: Primitive, start: int, end: int, gripper_closed: np.ndarray
) -> str | None:
    """A warning when the relative object of ``primitive`` (samples ``start..end``) moved more
    than BUMP_M during the action without being in the hand: bumped, most likely, so the goal
    learned relative to where it ended is not where the action was aimed. None otherwise."""
    name = primitive.relative_object
    if name == held_object(demo, start, gripper_closed):
        return None
    p = demo.object(name).positions[start : end + 1]
    moved = float(np.linalg.norm(p - p[0], axis=1).max())
    if moved <= BUMP_M:
        return None
    return (
        f"{name} moved {moved * 100:.1f} cm during action {primitive.action} (rows {start + 2}–"
        f"{end + 2}) without being held: was it bumped? Action {primitive.action}'s goal is "
        f"learned relative to where {name} ended"
    )


def learn_primitive(
    demo: Demonstration,
    action: int,
    start: int,
    end: int,
    gripper_closed: np.ndarray,
    fit_dt: float = FIT_DT,
) -> Primitive:
    """Fit the DMP of action ``action`` over samples ``start..end`` on a ``fit_dt`` (s) grid;
    ``gripper_closed`` (N,) bool."""
    t0, t1 = demo.t[start], demo.t[end]
    duration = max(float(t1 - t0), 4 * FIT_DT)
    grid = np.linspace(0.0, duration, max(int(round(duration / fit_dt)), 4) + 1)
    ts = demo.t[start : end + 1] - t0
    ts, uniq = np.unique(ts, return_index=True)
    pos = demo.ee_positions[start : end + 1][uniq]
    quat = demo.ee_quaternions[start : end + 1][uniq]
    if ts.shape[0] < 2:
        ts = np.array([0.0, duration])
        pos = np.vstack([pos[0], pos[0]])
        quat = np.vstack([quat[0], quat[0]])
    p = np.column_stack([np.interp(grid, ts, pos[:, i]) for i in range(3)])
    nearest = np.clip(np.searchsorted(ts, grid), 0, ts.shape[0] - 1)
    heading = _heading(p[-1] - p[0])
    p_task = (p - p[0]) @ _rot_z(heading)  # row vectors: R(-heading) applied to each
    travel = float(np.linalg.norm(p[-1, :2] - p[0, :2]))
    along = p_task[:, 0]
    if (
        travel < MIN_HEADING_TRAVEL_M
        or along.min() < -TURN_BACK_M
        or along.max() > travel + TURN_BACK_M
    ):
        travel = 0.0  # no start→goal motion to stretch (see Primitive.travel)
    q_task = _continuous(quat_multiply(quat_from_yaw(-heading), quat[nearest]))
    n_weights = max(N_WEIGHTS, int(np.ceil(duration / WEIGHT_PERIOD)))
    weights = _imitate(grid, np.hstack([p_task, q_task]), n_weights, REGULARIZATION)

    rel = relative_object(demo, start, end, held_object(demo, start, gripper_closed))
    obj = demo.object(rel)
    ee_end = Pose(demo.ee_positions[end], demo.ee_quaternions[end])
    offset = ee_end.relative_to(Pose(obj.positions[end], obj.quaternions[end]).upright())

    closed = gripper_closed[start : end + 1]
    before, after = float(closed[0]), float(closed[-1])
    switch = 0.0
    if before != after:
        switch = _command_index(demo.gripper[start : end + 1], int(np.argmax(closed != closed[0])))
        switch /= max(len(closed) - 1, 1)
    return Primitive(
        action,
        rel,
        offset,
        float(grid[-1]),
        heading,
        weights,
        n_weights,
        before,
        after,
        switch,
        travel=travel,
    )


ALPHA_Y, BETA_Y, OVERLAP = 25.0, 6.25, 0.8
"""movement_primitives' CartesianDMP defaults: its transformation system's gains and the overlap of
its forcing terms' basis functions (tests/test_bench_equivalence.py checks them against it)."""


def _imitate(grid: np.ndarray, y: np.ndarray, n_weights: int, regularization: float) -> np.ndarray:
    """The forcing-term weights (6 * ``n_weights``,) that movement_primitives' ``CartesianDMP(
    execution_time=grid[-1], n_weights_per_dim=n_weights).imitate(grid, y, regularization)``
    fits, to rounding (tests/test_bench_equivalence.py): the same position forces (its
    ``determine_forces``), the same orientation forces computed for all samples at once instead of
    sample by sample (the per-sample loop was most of the learning time), and the same ridge
    regression. ``y`` (M, 7): task-frame position, metres, then the unit
    quaternion (w, x, y, z). Built from the library's forcing term and regression without its
    CartesianDMP class, whose package loads scipy.interpolate and pytransform3d for the coupling
    terms (the largest import of a ``cobt learn`` process)."""
    with _one_blas_thread():
        return _imitated(grid, y, n_weights, regularization)


@functools.cache
def _blas_threads():
    """threadpoolctl's controller of the BLAS numpy calls (made once: it looks through the
    loaded libraries)."""
    from threadpoolctl import ThreadpoolController

    return ThreadpoolController()


def _one_blas_thread():
    """A block in which BLAS runs on one thread. The products of a fit are small (tens of
    weights by hundreds of grid points): a second BLAS thread only waits on a shared machine's
    other work (measured on 2 loaded cores: a 60 × 400 product 28 ms with two threads, 0.07 ms
    with one, the same numbers). The earlier limit is restored after the block."""
    return _blas_threads().limit(limits=1, user_api="blas")


def _imitated(grid: np.ndarray, y: np.ndarray, n_weights: int, regularization: float) -> np.ndarray:
    """:func:`_imitate`'s fit."""
    determine_forces = _dmp_module("_dmp").determine_forces
    forcing_term = _dmp_module("_forcing_term").ForcingTerm
    alpha_z = _dmp_module("_canonical_system").canonical_system_alpha(0.01, float(grid[-1]), 0.0)
    alpha_y, beta_y = np.full(3, ALPHA_Y), np.full(3, BETA_Y)
    forces_pos = determine_forces(grid, y[:, :3], alpha_y, beta_y, alpha_z, False, False)[0]
    quat = y[:, 3:] / np.linalg.norm(y[:, 3:], axis=1)[:, None]  # pytransform3d normalises
    steps = np.gradient(grid)
    velocity = np.empty((quat.shape[0], 3))
    velocity[0] = _rotation_vector(quat[1:2], quat[0:1])[0]
    velocity[1:-1] = _rotation_vector(quat[2:], quat[:-2]) / 2.0
    velocity[-1] = _rotation_vector(quat[-1:], quat[-2:-1])[0]
    velocity /= steps[:, None]
    velocity[-1] = 0.0  # no final velocity
    acceleration = np.gradient(velocity, axis=0) / steps[:, None]
    acceleration[-1] = 0.0
    duration = grid[-1] - grid[0]
    to_goal = _rotation_vector(np.broadcast_to(y[-1, 3:], quat.shape), y[:, 3:])
    forces_rot = duration**2 * acceleration - alpha_y * (beta_y * to_goal - duration * velocity)
    x = forcing_term(3, n_weights, grid[-1], grid[0], OVERLAP, alpha_z).design_matrix(grid)
    # The library's ridge regression, pinv((X Xᵀ + λI)) X F, for all six dimensions at once and
    # with a linear solve: its SVD of a 50 × 50 matrix costs milliseconds once BLAS threads
    # compete for a loaded machine's cores.
    gram = x.dot(x.T) + regularization * np.eye(x.shape[0])
    weights = np.linalg.solve(gram, x.dot(np.hstack([forces_pos, forces_rot]))).T
    return weights.ravel()


_DMP = "movement_primitives.dmp"


def _dmp_module(name: str):
    """Module ``name`` of movement_primitives.dmp. Where the package is not loaded yet, its
    modules are loaded without running its ``__init__`` (the coupling terms it imports load
    scipy.interpolate); a later ``import movement_primitives.dmp`` runs it as usual and reuses
    them. Any other layout: through the package after all."""
    full = f"{_DMP}.{name}"
    if full in sys.modules or _DMP in sys.modules:
        return importlib.import_module(full)
    spec = importlib.util.find_spec(_DMP)
    if spec is None or spec.submodule_search_locations is None:
        return importlib.import_module(full)
    sys.modules[_DMP] = importlib.util.module_from_spec(spec)  # the package, not run
    try:
        return importlib.import_module(full)
    finally:
        del sys.modules[_DMP]


def _rotation_vector(q1: np.ndarray, q2: np.ndarray) -> np.ndarray:
    """Row by row, the compact axis-angle (rad, (M, 3)) of ``q1 ∘ conj(q2)`` for unit quaternions
    (M, 4) wxyz, as pytransform3d's compact_axis_angle_from_quaternion(concatenate_quaternions(
    q1, q_conj(q2))) computes it: angles in [0, π], the axis of a π turn with its first non-zero
    component positive."""
    w1, v1, w2, v2 = q1[:, :1], q1[:, 1:], q2[:, :1], -q2[:, 1:]
    w = w1[:, 0] * w2[:, 0] - np.einsum("ij,ij->i", v1, v2)
    v = w1 * v2 + w2 * v1 + np.cross(v1, v2)
    q = np.column_stack([w, v])
    q /= np.linalg.norm(q, axis=1)[:, None]
    p = q[:, 1:]
    p_norm = np.linalg.norm(p, axis=1)
    out = np.zeros((q.shape[0], 3))
    ok = p_norm >= np.finfo(float).eps
    axis = p[ok] / p_norm[ok][:, None]
    angle = 2.0 * np.arctan2(p_norm[ok], q[ok, 0])
    for _ in range(2):  # axis_angle_from_quaternion normalises it, compact_axis_angle again
        axis, angle, zero = _normalized_axis_angle(axis, angle)
    out[ok] = np.where(zero[:, None], 0.0, axis * angle[:, None])
    return out


def _normalized_axis_angle(axis: np.ndarray, angle: np.ndarray):
    """pytransform3d's norm_axis_angle, row by row: (unit axis, angle in [0, π], zero rotation)."""
    norm = np.linalg.norm(axis, axis=1)
    zero = (angle == 0.0) | (norm == 0.0)
    axis = np.where(zero[:, None], [1.0, 0.0, 0.0], axis / np.where(zero, 1.0, norm)[:, None])
    two_pi = 2.0 * np.pi
    angle = np.where(zero, 0.0, angle - (np.ceil((angle + np.pi) / two_pi) - 1.0) * two_pi)
    flip = angle < 0.0
    axis = np.where(flip[:, None], -axis, axis)
    angle = np.where(flip, -angle, angle)
    first = axis[np.arange(axis.shape[0]), np.argmax(axis != 0.0, axis=1)]
    axis = np.where(((angle == np.pi) & (first < 0.0))[:, None], -axis, axis)
    return axis, angle, zero


@functools.cache
def cartesian_dmp():
    """movement_primitives' ``CartesianDMP`` class, which runs every primitive. Its package loads
    scipy.interpolate and pytransform3d (0.15 s): :func:`cobt.tree.connect` calls this before a
    tree's first tick, so that the tick that starts the first action does not wait for them."""
    from movement_primitives.dmp import CartesianDMP

    return CartesianDMP


class PrimitiveRunner:
    """Runs a primitive from the current end-effector pose towards a goal that may move.

    Call :meth:`step` once per tick (``DMP_DT``); it returns the next commanded pose. The task frame
    is fixed when the run starts; goal updates move the DMP's goal within that frame.
    """

    def __init__(self, primitive: Primitive, start: Pose, goal: Pose):
        self.primitive = primitive
        self.start = start
        travel = goal.position - start.position
        self.heading_ = (
            _heading(travel)
            if np.linalg.norm(travel[:2]) >= MIN_HEADING_TRAVEL_M
            else primitive.heading
        )
        self._rot = _rot_z(self.heading_)
        # The orientation's frame: turned by the heading (task) or not (base, older skills).
        turn = self.heading_ if primitive.orientation_frame == "task" else 0.0
        self._to_task, self._from_task = quat_from_yaw(-turn), quat_from_yaw(turn)
        self.scale = self._stretch(travel)
        # The fraction of the demonstrated travel before the goal kept unstretched (the approach,
        # see the module), and the stretch of the rest, the warp's slope there.
        self._approach = 0.0
        if self.scale > 1.0:
            self._approach = min(APPROACH_M / primitive.travel, MAX_APPROACH_FRACTION)
        self.peak_stretch = 1.0 + (self.scale - 1.0) / self._warp_length()
        # A stretched motion longer than demonstrated takes longer in proportion to its most
        # stretched part: its speeds stay the demonstrated ones (a carry 1.5 times as long at the
        # demonstrated duration ran 1.5 times as fast, and a cylinder slid 2 cm along the finger
        # pads: kitting, seed 41110); the unstretched approach runs slower than demonstrated.
        self.duration = primitive.duration * max(1.0, self.peak_stretch)
        self._dmp = cartesian_dmp()(
            execution_time=self.duration,
            dt=DMP_DT,
            n_weights_per_dim=primitive.n_weights,
            int_dt=DMP_DT,
        )
        self._dmp.set_weights(primitive.weights)  # at the demonstrated size; x warped in current()
        self._y = np.concatenate([np.zeros(3), quat_multiply(self._to_task, start.quaternion)])
        self._yd = np.zeros(6)
        self._dmp.configure(start_y=self._y.copy(), goal_y=self._goal_vector(goal))
        self.elapsed = 0.0

    def _stretch(self, travel: np.ndarray) -> float:
        """The factor along x: this run's horizontal travel over the demonstrated one, for a
        motion with a travel (``Primitive.travel``) that runs along a heading of its own; else 1.
        Fixed when the run starts, as the task frame is."""
        distance = float(np.linalg.norm(travel[:2]))
        if self.primitive.travel <= 0.0 or distance < MIN_HEADING_TRAVEL_M:
            return 1.0
        return distance / self.primitive.travel

    def _goal_vector(self, goal: Pose) -> np.ndarray:
        """The DMP's goal: in the task frame, x at the demonstrated size (divided by the
        stretch, which :meth:`_warp` undoes), and the orientation."""
        g = self._rot.T @ (goal.position - self.start.position)
        g[0] /= self.scale
        q = quat_multiply(self._to_task, goal.quaternion)
        q = q if np.dot(q, self._y[3:]) >= 0 else -q
        return np.concatenate([g, q])

    def set_goal(self, goal: Pose) -> None:
        self._dmp.configure(goal_y=self._goal_vector(goal))

    @property
    def fraction(self) -> float:
        return min(1.0, self.elapsed / max(self.duration, 1e-9))

    @property
    def finished(self) -> bool:
        return self.elapsed >= self.duration - 1e-9

    def step(self) -> Pose:
        if not self.finished:
            self._y, self._yd = self._dmp.step(self._y, self._yd)
            self.elapsed += DMP_DT
        return self.current()

    def _warp_length(self) -> float:
        """The integral of W′ over the way (see :meth:`_warp`): 1 when evenly stretched."""
        return 1.0 - 1.25 * self._approach

    def _warp(self, x: float) -> float:
        """Task-frame x of the run for the DMP's ``x`` (at the demonstrated size): x plus
        (scale − 1) · length · W(x / length), length the DMP's goal x. W′ is 1/``_warp_length``
        up to the approach, 0 over its ``_approach`` of the way (the run moves as demonstrated:
        W stays 1) and the two are joined by a linear fall of W′ over half an approach before it,
        so that the speed does not jump. Evenly stretched (no approach kept) W(u) = u: x ↦
        scale · x. Beyond the goal (a reach that overshoots) the run is shifted, not stretched.
        """
        length, approach = float(self._dmp.goal_y[0]), self._approach
        if not approach or length <= 0.0:
            return self.scale * x
        u, blend = x / length, approach / 2
        knee = 1.0 - approach - blend  # W′ starts to fall here
        if u <= knee:
            w = u
        elif u < 1.0 - approach:
            w = knee + blend / 2 - (1.0 - approach - u) ** 2 / (2 * blend)
        else:
            w = knee + blend / 2
        return x + (self.scale - 1.0) * length * w / self._warp_length()

    def current(self) -> Pose:
        y = self._y[:3].copy()
        y[0] = self._warp(float(y[0]))
        return Pose(
            self.start.position + self._rot @ y,
            quat_normalize(quat_multiply(self._from_task, self._y[3:])),
        )


def _heading(v: np.ndarray) -> float:
    if np.linalg.norm(v[:2]) < MIN_HEADING_TRAVEL_M:
        return 0.0
    return float(np.arctan2(v[1], v[0]))


def _rot_z(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _continuous(q: np.ndarray) -> np.ndarray:
    q = quat_normalize(q).copy()
    for i in range(1, q.shape[0]):
        if np.dot(q[i], q[i - 1]) < 0:
            q[i] = -q[i]
    return q


COMMAND_ONSET = 0.05  # of the gripper's swing: it has left its level, so it was commanded


def _command_index(gripper: np.ndarray, crossing: int) -> int:
    """Where the gripper was commanded: the last sample before ``crossing`` (where the measured
    closedness passes the event threshold) at which it had not yet left its level. The fingers
    take a while to reach the threshold; replaying the command at the crossing would let a motion
    that follows it (a release merged into the retreat) start before the fingers let go."""
    swing = float(np.ptp(gripper)) if gripper.size else 0.0
    if swing <= 0.0:
        return crossing
    moved = np.abs(gripper[: crossing + 1] - gripper[0]) > COMMAND_ONSET * swing
    still = np.flatnonzero(~moved)
    return int(still[-1]) if still.size else 0

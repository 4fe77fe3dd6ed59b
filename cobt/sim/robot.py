"""SimRobot: the simulated UR5e with its gripper in a task scene, driven like RTDE at 500 Hz.

Each control step: mink's differential IK (a QP on the arm's kinematic model with joint position
and 180 °/s speed limits, solved by daqp) gives joint velocities towards the commanded TCP pose;
they are integrated into joint position targets, which stiff joint servos track in MuJoCo; then
physics advances one 2 ms step. Objects move only through contact.

Long because the robot is one boundary (observe, command, step) with everything behind it: the
scene model, the IK and its QP, the gripper, the tracker, the object variations and the
physics-fault watch.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence

import daqp
import mink
import mujoco
import numpy as np

from ..errors import SimulationError
from ..geometry import Pose, length, quat_from_yaw, quat_multiply
from ..robot import Symmetry
from . import model as mdl
from .tasks import TASKS, TaskSpec

# Home: TCP 27 cm above the table over the middle of the workspace, pointing down, fingers closing
# along the base y axis (TCP axes: x = base x, y = −base y, z = −base z).
HOME_TCP = Pose.of((0.4, 0.0, mdl.TABLE_TOP_Z + 0.27), (0.0, 1.0, 0.0, 0.0))
# A joint configuration near home (elbow up, wrist over the table) that the IK refines to HOME_TCP.
_HOME_SEED = np.array([np.pi, -1.9, 1.9, -1.57, -1.57, -1.57])

_HOME_Q: np.ndarray | None = None


def _compile(task: TaskSpec, sizes: Mapping[str, float]) -> mujoco.MjModel:
    xml = mdl.scene_xml(dict(task.objects))
    if sizes:
        return mdl.scaled_scene(xml, sizes)
    try:
        return mujoco.MjModel.from_xml_string(xml)
    except ValueError as exc:  # MuJoCo reports compile errors as ValueError
        raise SimulationError(f"scene of task {task.name!r} does not compile: {exc}") from exc


# The IK tracks a reference pose that follows the commanded pose within these TCP limits, so that
# a jump of the command becomes a smooth move (the servos would overshoot the joint speed limit
# on a one-step velocity jump). Streamed hand-speed commands pass through unchanged.
TCP_SPEED_LIMIT = 1.0  # m/s
TCP_ACCEL_LIMIT = 10.0  # m/s²
TCP_ANGULAR_SPEED_LIMIT = 3.0  # rad/s
TCP_ANGULAR_ACCEL_LIMIT = 30.0  # rad/s²
# The IK plans joint speeds up to this fraction of the 180 °/s limit: when a planned speed runs
# into its bound the servos overshoot it by up to ~5 %, and the measured speed must stay within.
IK_SPEED_MARGIN = 0.95


def _norm(v: np.ndarray) -> float:
    return math.sqrt(float(v @ v))


def _limited_velocity(
    error: np.ndarray,
    goal_velocity: np.ndarray,
    velocity: np.ndarray,
    v_max: float,
    a_max: float,
    dt: float,
) -> np.ndarray:
    """Velocity for the next ``dt`` towards a goal ``error`` away that moves at ``goal_velocity``:
    the goal's own velocity plus a braking-distance approach (reaching it this step when the
    limits allow), with speed ≤ v_max and acceleration ≤ a_max."""
    distance = _norm(error)
    desired = goal_velocity.copy()
    if distance > 1e-12:
        speed = min(v_max, math.sqrt(2.0 * a_max * distance), distance / dt)
        desired += error * (speed / distance)
    norm = _norm(desired)
    if norm > v_max:
        desired *= v_max / norm
    change = desired - velocity
    norm = _norm(change)
    if norm > a_max * dt:
        change *= a_max * dt / norm
    return velocity + change


# Small-vector helpers on MuJoCo's C routines: this runs every 2 ms, where numpy's per-call
# overhead on 4-vectors would dominate.
def _qmul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    out = np.empty(4)
    mujoco.mju_mulQuat(out, a, b)
    return out


def _qconj(q: np.ndarray) -> np.ndarray:
    out = np.empty(4)
    mujoco.mju_negQuat(out, q)
    return out


def _rotate(q: np.ndarray, v: np.ndarray) -> np.ndarray:
    out = np.empty(3)
    mujoco.mju_rotVecQuat(out, v, q)
    return out


def _pose(position: np.ndarray, quaternion: np.ndarray) -> Pose:
    """A Pose of a unit quaternion, with the w ≥ 0 sign convention of ``Pose.of``."""
    q = quaternion if quaternion[0] >= 0 else -quaternion
    return Pose(np.array(position, dtype=float), np.array(q, dtype=float))


def _rotation_vector(q: np.ndarray) -> np.ndarray:
    """Axis × angle (rad) of a unit wxyz quaternion, shortest way round."""
    q = q if q[0] >= 0 else -q
    s = _norm(q[1:])
    if s < 1e-12:
        return np.zeros(3)
    return q[1:] * (2.0 * math.atan2(s, q[0]) / s)


def _quat_from_rotation_vector(r: np.ndarray) -> np.ndarray:
    angle = _norm(r)
    if angle < 1e-12:
        return np.array([1.0, 0.0, 0.0, 0.0])
    k = math.sin(angle / 2) / angle
    return np.array([math.cos(angle / 2), r[0] * k, r[1] * k, r[2] * k])


class _Reference:
    """The TCP pose the IK tracks, in the base frame: it follows the commanded pose under the TCP
    speed and acceleration limits. A command that moves faster than the speed limit between two
    steps counts as a jump, and its motion is not fed forward."""

    def __init__(self, pose: Pose):
        self.position = pose.position.copy()
        self.quaternion = pose.quaternion.copy()
        self.velocity = np.zeros(3)
        self.angular_velocity = np.zeros(3)  # base frame
        self._goal = pose

    def advance(self, goal: Pose, dt: float) -> Pose:
        goal_velocity = (goal.position - self._goal.position) / dt
        if _norm(goal_velocity) > TCP_SPEED_LIMIT:
            goal_velocity[:] = 0.0
        goal_turn = _rotation_vector(_qmul(goal.quaternion, _qconj(self._goal.quaternion)))
        goal_angular_velocity = goal_turn / dt
        if _norm(goal_angular_velocity) > TCP_ANGULAR_SPEED_LIMIT:
            goal_angular_velocity[:] = 0.0
        self._goal = goal

        self.velocity = _limited_velocity(
            goal.position - self.position,
            goal_velocity,
            self.velocity,
            TCP_SPEED_LIMIT,
            TCP_ACCEL_LIMIT,
            dt,
        )
        self.position = self.position + self.velocity * dt
        turn = _rotation_vector(_qmul(goal.quaternion, _qconj(self.quaternion)))
        self.angular_velocity = _limited_velocity(
            turn,
            goal_angular_velocity,
            self.angular_velocity,
            TCP_ANGULAR_SPEED_LIMIT,
            TCP_ANGULAR_ACCEL_LIMIT,
            dt,
        )
        q = _qmul(_quat_from_rotation_vector(self.angular_velocity * dt), self.quaternion)
        self.quaternion = q / _norm(q)
        return Pose(self.position, self.quaternion)


# rad: the IK's elbow stays bent at least this much, on the elbow-up side it starts on. At a
# straight elbow the arm is singular; a differential IK that passes it flips the arm into elbow-down
# (pours at the reach's edge did: the elbow went through 0 and on to -1.6 rad while the TCP stood
# still, and the turning arm flung the cup, seeds 78075500 and 15292003). A real arm's Cartesian
# servo stops there instead; here the arm stays stretched and the TCP lags its command.
ELBOW_MIN_BEND = 0.1
# IK steps of 0.05 s that bring path_error's arm from its present target onto a plan's first pose
# (where the action before the plan ends: within a carry of where the arm is)
CHECK_CONVERGE_STEPS = 100
IK_DAMPING = 1e-6  # mink's Levenberg-Marquardt damping of the IK's QP


class _FastQP:
    """mink's QP of :class:`_DifferentialIK` (``mink.build_ik`` of its one frame task and its
    configuration and velocity limits), by the same floating-point operations, bit for bit, with
    what does not change from step to step computed once: the frame's id, the task's cost
    weights, the constraint matrix G (the limits' projection rows, stacked) and the velocity
    limit's rows of h. Every 2 ms mink re-stacked those, resolved names and made SE3 objects
    around its native Lie operations. Pinned to mink's own build_ik by tests/test_sim.py."""

    def __init__(self, ik: _DifferentialIK, native):
        task, position_limit, velocity_limit = ik.task, ik.position_limit, ik.velocity_limit
        assert task.transform_target_to_world is not None  # set by _DifferentialIK
        model, data = ik.model, ik.configuration.data
        self.native, self.model, self.data = native, model, data
        self.site = model.site(task.frame_name).id
        self.jac = np.empty((6, model.nv))
        self.target = task.transform_target_to_world.wxyz_xyz.copy()
        self.cost, self.gain, self.lm_damping = task.cost, task.gain, task.lm_damping
        self.cost_column = task.cost[:, None]
        self.nv = model.nv
        # ConfigurationLimit's rows, then VelocityLimit's, as mink stacks them
        self.position_limit = position_limit
        projection = position_limit.projection_matrix
        velocity_projection = velocity_limit.projection_matrix
        assert projection is not None and velocity_projection is not None  # checked by of()
        self.G = np.vstack(
            [
                np.vstack([projection, -projection]),
                np.vstack([velocity_projection, -velocity_projection]),
            ]
        )
        self.velocity_limit = velocity_limit.limit
        self.delta_max = np.empty(model.nv)
        self.delta_min = np.empty(model.nv)
        self.h = np.empty(self.G.shape[0])
        self.lower_bounds = np.full(self.h.size, -1e30)  # no lower bounds: G x <= h only
        self._horizon: float | None = None

    @staticmethod
    def of(ik: _DifferentialIK) -> _FastQP | None:
        """The fast QP of ``ik``, or None where its shape is not the one this reproduces."""
        from mink.tasks import frame_task

        native = frame_task._native
        position_limit, velocity_limit = ik.position_limit, ik.velocity_limit
        if (
            native is None
            or ik.model.neq > 0
            or ik.task.frame_type != "site"
            or position_limit.projection_matrix is None
            or len(position_limit._ball_qposadr) > 0
            or not np.array_equal(position_limit.indices, np.arange(ik.model.nv))
            or velocity_limit.projection_matrix is None
        ):
            return None
        return _FastQP(ik, native)

    def problem(self, horizon: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(P, q, G, h) of mink's QP at the configuration's current (updated) state."""
        native, data, site = self.native, self.data, self.site
        xmat, xpos = data.site_xmat[site], data.site_xpos[site]
        # FrameTask._error_and_jacobian
        frame = native.xmat_xpos_to_wxyz_xyz(xmat, xpos)
        jac = self.jac
        mujoco.mj_jacSite(self.model, data, jac[:3], jac[3:], site)
        jac = native.se3_rotation_adjoint_from_xmat(xmat) @ jac
        target = self.target
        error = native.se3_rminus(target, frame)
        jacobian = -native.se3_jlog(native.se3_inverse_multiply(target, frame)) @ jac
        # Task._weighted_residual
        weighted_error = self.cost * (-self.gain * error)
        weighted_jacobian = self.cost_column * jacobian
        mu = self.lm_damping * float(weighted_error @ weighted_error)
        # _compute_qp_objective with one task (np.vstack of one array: a copy of it)
        H = weighted_jacobian.T @ weighted_jacobian
        c = -(weighted_error @ weighted_jacobian)
        H.ravel()[:: self.nv + 1] += IK_DAMPING + (0.0 + mu)  # H.flat[::nv + 1], a view
        # ConfigurationLimit.compute_qp_inequalities (every joint limited in order, no ball
        # joints: its indices pick all of Δq), then VelocityLimit's rows, computed once
        limit, q, h = self.position_limit, data.qpos, self.h
        mujoco.mj_differentiatePos(self.model, self.delta_max, 1.0, q, limit.upper)
        mujoco.mj_differentiatePos(self.model, self.delta_min, 1.0, limit.lower, q)
        nv = self.nv
        np.multiply(limit.gain, self.delta_max, out=h[:nv])
        np.multiply(limit.gain, self.delta_min, out=h[nv : 2 * nv])
        if horizon != self._horizon:
            self._horizon = horizon
            h[2 * nv :] = np.hstack([horizon * self.velocity_limit, horizon * self.velocity_limit])
        return H, c, self.G, h


class _DifferentialIK:
    """mink IK on the arm-only kinematic model; owns the integrated joint position target."""

    def __init__(self, q0: np.ndarray):
        self.model = mujoco.MjModel.from_xml_string(mdl.arm_xml())
        # The IK keeps the elbow bent to its starting (elbow-up) side: see ELBOW_MIN_BEND.
        self.model.jnt_range[self.model.joint("elbow").id] = (ELBOW_MIN_BEND, np.pi)
        self.configuration = mink.Configuration(self.model, q0)
        self.task = mink.FrameTask("tcp", "site", position_cost=1.0, orientation_cost=0.5)
        self.position_limit = mink.ConfigurationLimit(self.model)
        self.velocity_limit = mink.VelocityLimit(
            self.model, {j: IK_SPEED_MARGIN * mdl.JOINT_SPEED_LIMIT for j in mdl.JOINT_NAMES}
        )
        self.limits: list[mink.Limit] = [self.position_limit, self.velocity_limit]
        self.task.set_target_from_configuration(self.configuration)
        self._fast = _FastQP.of(self)

    @property
    def q(self) -> np.ndarray:
        return self.configuration.data.qpos

    def set_target(self, position: np.ndarray, quaternion: np.ndarray) -> None:
        """Target TCP pose in the world frame: position (3,) m, unit quaternion (4,) wxyz."""
        if self._fast is not None:
            # what mink.SE3(wxyz_xyz) and FrameTask.set_target keep: the array, copied
            self._fast.target[:4] = quaternion
            self._fast.target[4:] = position
            return
        self.task.set_target(mink.SE3(np.concatenate([quaternion, position])))

    def velocity(self, horizon: float) -> np.ndarray:
        """Joint velocities (rad/s) that move the TCP towards the target over ``horizon`` s.

        What ``mink.solve_ik(configuration, [task], horizon, "daqp", damping=1e-6, limits=...)``
        returns, bit for bit: mink's QP, handed to DAQP as qpsolvers' DAQP interface hands it.
        Called directly, because around the QP itself those layers (a joint-limit check that only
        logs at debug level, the problem and solution objects) took as long as the solve, every
        2 ms; and the QP is built by :class:`_FastQP` (mink's arithmetic, without its per-call
        stacking of the constant rows) when mink's native Lie operations are there."""
        self.configuration.update()
        if self._fast is not None:
            p, c, g, h = self._fast.problem(horizon)
            lower = self._fast.lower_bounds
        else:
            p, c, g, h, lower = self._mink_problem(horizon)
        # all inequalities (np.intc is ctypes.c_int, without its dtype conversion); DAQP writes
        # into it, and reads the other arrays only
        x, _, exitflag, _ = daqp.solve(p, c, g, h, lower, np.zeros(h.size, dtype=np.intc))
        if exitflag <= 0:
            raise SimulationError(
                f"the IK has no solution within the joint limits at q = {np.round(self.q, 3)} rad"
            )
        return x / horizon

    def _mink_problem(self, horizon: float) -> tuple[np.ndarray, ...]:
        """(P, q, G, h, lower bounds) of ``mink.build_ik``, the QP :class:`_FastQP` builds."""
        problem = mink.build_ik(
            self.configuration, [self.task], horizon, damping=IK_DAMPING, limits=self.limits
        )
        g, h = problem.G, problem.h
        if g is None or h is None:  # no limit active
            g, h = np.zeros((0, problem.q.size)), np.zeros(0)
        return problem.P, problem.q, g, h, np.full(h.size, -1e30)  # no lower bounds: G x <= h

    def integrate(self, v: np.ndarray, dt: float) -> None:
        self.q[:] += v * dt

    def tcp_pose_world(self) -> Pose:
        self.configuration.update()
        return _site_pose(self.configuration.data, 0)

    def converge(self, iterations: int = 400) -> None:
        """Drive the target configuration onto the target pose (used once, for home)."""
        for _ in range(iterations):
            self.integrate(self.velocity(0.05), 0.05)


def _site_pose(data: mujoco.MjData, site: int) -> Pose:
    quat = np.empty(4)
    mujoco.mju_mat2Quat(quat, data.site_xmat[site])
    return _pose(data.site_xpos[site], quat)


def home_configuration() -> np.ndarray:
    """Arm joint angles (6,), rad, that put the TCP on HOME_TCP (solved once, then cached)."""
    global _HOME_Q
    if _HOME_Q is None:
        ik = _DifferentialIK(_HOME_SEED)
        ik.set_target(HOME_TCP.position, HOME_TCP.quaternion)
        ik.converge()
        _HOME_Q = ik.q.copy()
    return _HOME_Q.copy()


class SimRobot:
    """The simulated robot and scene of one task.

    ``placements`` maps object names to (x, y, yaw) on the table (m, m, rad, base frame); objects not
    named keep the task's default layout. ``seed`` is reserved for randomised scene details; the
    pick-and-place scene has none. Poses are in the robot base frame; the end-effector pose is the
    ``tcp`` site pose. The robot starts at home (HOME_TCP), gripper open. ``object_names`` lists
    every body whose pose is tracked (``sizes``: name → factor, objects built that much larger
    or smaller than their kind, see ``model.scaled_scene``): the task's free objects (``free_objects``, the ones that can be
    placed) and its tracked inner bodies (``TaskSpec.tracked``).

    ``command`` sets the TCP target and the gripper command; ``step`` runs control and physics.
    The TCP follows the target within the TCP speed/acceleration limits of this module, and the
    joints within their position and 180 °/s speed limits. ``model`` and ``data`` are MuJoCo's.
    ``observers``: name → callable, each called without arguments after every physics step (the
    task's own, from TaskSpec.observers, are made with the robot).
    """

    dt: float = 0.002

    def __init__(
        self,
        task: str = "pick_place",
        placements: Mapping[str, tuple[float, float, float]] | None = None,
        seed: int = 0,
        sizes: Mapping[str, float] | None = None,
    ):
        if task not in TASKS:
            raise SimulationError(f"unknown task {task!r}; valid tasks: {', '.join(TASKS)}")
        self.task = TASKS[task]
        self.seed = seed
        unknown = sorted(set(sizes or {}) - set(self.task.object_names))
        if unknown:
            raise SimulationError(
                f"sizes name unknown objects {unknown}; objects of task {task!r}: "
                f"{', '.join(self.task.object_names)}"
            )
        self.sizes: dict[str, float] = {n: float(f) for n, f in (sizes or {}).items() if f != 1.0}
        self.model = _compile(self.task, self.sizes)
        self.data = mujoco.MjData(self.model)
        self.free_objects: tuple[str, ...] = self.task.object_names
        self.object_names: tuple[str, ...] = self.free_objects + tuple(self.task.tracked)
        for name in self.task.tracked:
            if mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_BODY, name) < 0:
                raise SimulationError(f"task {task!r} tracks body {name!r}, which its scene lacks")

        m = self.model
        self._body_ids = {name: m.body(name).id for name in self.object_names}
        self._arm_qpos = np.array([m.jnt_qposadr[m.joint(j).id] for j in mdl.JOINT_NAMES])
        self._arm_dof = np.array([m.jnt_dofadr[m.joint(j).id] for j in mdl.JOINT_NAMES])
        self._arm_act = np.array([m.actuator(j).id for j in mdl.JOINT_NAMES])
        fingers = ("left_finger", "right_finger")
        self._finger_qpos = np.array([m.jnt_qposadr[m.joint(f).id] for f in fingers])
        self._finger_qpos_list = self._finger_qpos.tolist()
        self._finger_act = np.array([m.actuator(f).id for f in fingers])
        self._tcp = m.site("tcp").id
        self._base = m.body("base").id
        self._kv_over_kp = np.array(mdl.JOINT_KV) / np.array(mdl.JOINT_KP)
        # An object's loose bodies (contents such as balls in a cup: free bodies named
        # "OBJECT/..."), which move with it when it is placed.
        self._loose = {
            name: [
                b
                for b in range(m.nbody)
                if m.body(b).name.startswith(f"{name}/")
                and m.body_jntnum[b] == 1
                and m.jnt_type[m.body_jntadr[b]] == mujoco.mjtJoint.mjJNT_FREE
            ]
            for name in self.object_names
        }

        layout = dict(self.task.default_layout)
        if placements is not None:
            unknown = sorted(set(placements) - set(self.free_objects))
            if unknown:
                raise SimulationError(
                    f"placements name unknown objects {unknown}; "
                    f"objects of task {task!r} that can be placed: {', '.join(self.free_objects)}"
                )
            layout.update(placements)
        for name, (x, y, yaw) in layout.items():
            self._check_on_table(name, x, y, yaw)
            self._place(name, x, y, yaw)

        home_q = home_configuration()
        self.data.qpos[self._arm_qpos] = home_q
        self._ik = _DifferentialIK(home_q)
        self._checker: _DifferentialIK | None = None  # path_error's own IK, made when first asked
        self._v = np.zeros(6)  # rad/s, planned joint velocity of this step
        self._a = np.zeros(6)  # rad/s², planned joint acceleration of this step
        self._qacc_ff = np.zeros(self.model.nv)
        self._torque_ff = np.zeros(self.model.nv)
        self._kp = np.array(mdl.JOINT_KP)
        self._gripper_command = 0.0
        self._finger_target = 0.0
        self._apply_controls()
        mujoco.mj_forward(self.model, self.data)
        # The base is fixed to the world: its pose is read once.
        self._base_position = self.data.xpos[self._base].copy()
        self._base_quaternion = self.data.xquat[self._base].copy()
        self._base_inverse = _qconj(self._base_quaternion)
        self._target = self._ik.tcp_pose_world().relative_to(self._world_base_pose())
        self._reference = _Reference(self._target)
        self.observers: dict[str, Callable[[], None]] = {}
        for name, make in self.task.observers:
            self.observers[name] = make(self)

    # --- state -------------------------------------------------------------------------------

    @property
    def time(self) -> float:
        """Simulated seconds since start."""
        return float(self.data.time)

    def _world_base_pose(self) -> Pose:
        return _pose(self._base_position, self._base_quaternion)

    def _in_base(self, position: np.ndarray, quaternion: np.ndarray) -> Pose:
        """A world-frame pose expressed in the base frame."""
        # _pose of two new arrays, which need no copy
        q = _qmul(self._base_inverse, quaternion)
        return Pose(
            _rotate(self._base_inverse, position - self._base_position), q if q[0] >= 0 else -q
        )

    def ee_pose(self) -> Pose:
        """The TCP pose in the base frame (measured, from physics)."""
        quat = np.empty(4)
        mujoco.mju_mat2Quat(quat, self.data.site_xmat[self._tcp])
        return self._in_base(self.data.site_xpos[self._tcp], quat)

    def target_pose(self) -> Pose:
        """The commanded TCP pose in the base frame."""
        return self._target

    def gripper(self) -> float:
        """Measured closedness from the finger positions: 0 fully open … 1 fully closed."""
        # the mean and the clip of numpy, on two floats: (a + b) / 2 is numpy's mean of two
        qpos, (left, right) = self.data.qpos, self._finger_qpos_list
        travel = (float(qpos[left]) + float(qpos[right])) / 2
        return min(max(travel / mdl.FINGER_TRAVEL, 0.0), 1.0)

    def _body(self, name: str) -> int:
        body = self._body_ids.get(name)
        if body is None:
            raise SimulationError(
                f"unknown object {name!r}; objects of task {self.task.name!r}: "
                f"{', '.join(self.object_names)}"
            )
        return body

    def object_pose(self, name: str) -> Pose:
        """Pose of an object's frame in the base frame (cube: its centre; tray: its floor centre)."""
        body = self._body(name)
        return self._in_base(self.data.xpos[body], self.data.xquat[body])

    def object_velocity(self, name: str) -> tuple[np.ndarray, np.ndarray]:
        """(linear m/s in the world frame, angular rad/s in the object's frame) of an object."""
        body = self._body(name)
        if name in self.free_objects:
            dof = self.model.jnt_dofadr[self.model.body_jntadr[body]]
            qvel = self.data.qvel[dof : dof + 6]
            return qvel[:3].copy(), qvel[3:].copy()
        # A tracked inner body: its frame's velocity, (angular, linear) in its own frame.
        twist = np.empty(6)
        mujoco.mj_objectVelocity(self.model, self.data, mujoco.mjtObj.mjOBJ_XBODY, body, twist, 1)
        return _rotate(self.data.xquat[body], twist[3:]), twist[:3].copy()

    def size(self, name: str) -> float:
        """Object ``name``'s size as a factor of its kind's nominal size (``sizes``; 1 unless
        scaled): the success checks measure a scaled object with it."""
        return self.sizes.get(name, 1.0)

    def joint_positions(self) -> np.ndarray:
        """Arm joint angles (6,), rad, measured."""
        return self.data.qpos[self._arm_qpos].copy()

    def joint_velocities(self) -> np.ndarray:
        """Arm joint speeds (6,), rad/s, measured."""
        return self.data.qvel[self._arm_dof].copy()

    def object_symmetry(self, name: str) -> Symmetry | None:
        """The symmetry of object ``name``'s kind, if it declares one (its centre scaled with
        the object), in the object's frame; None for the others (cobt.robot)."""
        kind = dict(self.task.objects).get(name)
        symmetry = mdl.SYMMETRY.get(kind) if kind is not None else None
        if symmetry is None:
            return None
        return Symmetry(symmetry.order, np.asarray(symmetry.centre) * self.size(name))

    def path_error(self, poses: Sequence[Pose], dt: float) -> float:
        """How far (m) the arm strays from the path of ``poses`` (base frame, ``dt`` s apart)
        following it with its IK alone, joint position and speed limits included: from its
        present joint target, brought onto the first pose, then one IK step per pose, each step's
        TCP measured to the nearest pose of the path so far. An arm that falls behind on the path
        (a quick turn of the hand) can follow it; one that leaves it (a stretched elbow) cannot.
        Physics, the objects and the TCP's speed limits are left out; the arm does not move
        (cobt.robot)."""
        if not poses:
            return 0.0
        if self._checker is None:
            self._checker = _DifferentialIK(self._ik.q.copy())
        checker = self._checker
        checker.q[:] = self._ik.q

        def aim(pose: Pose) -> np.ndarray:
            position = self._base_position + _rotate(self._base_quaternion, pose.position)
            checker.set_target(position, _qmul(self._base_quaternion, pose.quaternion))
            return position

        aim(poses[0])
        checker.converge(CHECK_CONVERGE_STEPS)
        worst = 0.0
        plan = np.empty((len(poses), 3))  # the path's positions in the world, as aimed at
        for j, pose in enumerate(poses):
            plan[j] = aim(pose)
            checker.integrate(checker.velocity(dt), dt)
            tcp = checker.tcp_pose_world().position
            off = float(np.sqrt(np.min(np.sum((plan[: j + 1] - tcp) ** 2, axis=1))))
            worst = max(worst, off)
        return worst

    # --- control -----------------------------------------------------------------------------

    def command(self, pose: Pose | None = None, gripper: float | None = None) -> None:
        """Set the TCP target pose (base frame) and/or the gripper command (0 open … 1 closed).

        Each is kept until changed; None leaves it as it is.
        """
        if pose is not None:
            values = np.concatenate([pose.position, pose.quaternion]).tolist()
            if not all(map(math.isfinite, values)) or length(np.asarray(pose.quaternion)) < 1e-9:
                raise SimulationError(
                    f"commanded pose must be finite with a non-zero quaternion, got {pose}"
                )
            self._target = Pose.of(pose.position, pose.quaternion)
        if gripper is not None:
            if not 0.0 <= gripper <= 1.0:
                raise SimulationError(f"gripper command {gripper!r} is outside [0, 1]")
            self._gripper_command = float(gripper)

    def step(self, n: int = 1) -> None:
        """Advance ``n`` control steps of ``dt``: IK towards the commanded pose, then physics."""
        for _ in range(n):
            reference = self._reference.advance(self._target, self.dt)
            self._ik.set_target(
                self._base_position + _rotate(self._base_quaternion, reference.position),
                _qmul(self._base_quaternion, reference.quaternion),
            )
            v_prev = self._v
            self._v = self._ik.velocity(self.dt)
            self._a = (self._v - v_prev) / self.dt
            self._ik.integrate(self._v, self.dt)
            self._apply_controls()
            mujoco.mj_step(self.model, self.data)
            for observe in self.observers.values():
                observe()
        if not np.isfinite(self.data.qpos).all():
            raise SimulationError(f"physics diverged at t = {self.time:.3f} s")

    def _apply_controls(self) -> None:
        ctrl = self.data.ctrl
        # Position target plus velocity and inertia feed-forward, folded into one affine servo
        # input: kp·(q* − q) + kv·(q̇* − q̇) + M·q̈*. M is the joint-space inertia of the last step.
        self._qacc_ff[self._arm_dof] = self._a
        mujoco.mj_mulM(self.model, self.data, self._torque_ff, self._qacc_ff)
        ctrl[self._arm_act] = (
            self._ik.q + self._kv_over_kp * self._v + self._torque_ff[self._arm_dof] / self._kp
        )
        goal = self._gripper_command * mdl.FINGER_TRAVEL
        step = mdl.FINGER_SPEED * self.dt
        # np.clip of one float: min(max(.)) (the same float, NaN included), without numpy's call
        self._finger_target += min(max(goal - self._finger_target, -step), step)
        ctrl[self._finger_act] = self._finger_target

    # --- harness -----------------------------------------------------------------------------

    def _free_pose(self, body: int) -> tuple[int, int, Pose]:
        """(qpos address, dof address, pose in the world frame from qpos) of a free body."""
        joint = self.model.body_jntadr[body]
        adr = self.model.jnt_qposadr[joint]
        qpos = self.data.qpos
        return (
            adr,
            self.model.jnt_dofadr[joint],
            Pose(qpos[adr : adr + 3].copy(), qpos[adr + 3 : adr + 7].copy()),
        )

    def _place(self, name: str, x: float, y: float, yaw: float) -> None:
        """Put an object at rest on the table; its loose bodies keep their pose relative to it."""
        if name not in self.free_objects:
            raise SimulationError(
                f"cannot place {name!r}: it is part of another object; objects that can be placed: "
                f"{', '.join(self.free_objects)}"
            )
        kind = dict(self.task.objects)[name]
        rest = mdl.REST_HEIGHT[kind] * self.size(name)
        self._place_pose(name, Pose.of((x, y, mdl.TABLE_TOP_Z + rest), quat_from_yaw(yaw)))

    def _check_on_table(self, name: str, x: float, y: float, yaw: float | None) -> None:
        x_range = (mdl.TABLE_CENTRE_X - mdl.TABLE_HALF[0], mdl.TABLE_CENTRE_X + mdl.TABLE_HALF[0])
        values = (x, y) if yaw is None else (x, y, yaw)
        on_table = x_range[0] <= x <= x_range[1] and abs(y) <= mdl.TABLE_HALF[1]
        if not (all(np.isfinite(values)) and on_table):
            raise SimulationError(
                f"cannot place {name!r} at (x, y) = ({x}, {y}), yaw {yaw}: it must be finite and on "
                f"the table, x in [{x_range[0]:.2f}, {x_range[1]:.2f}] m, |y| <= {mdl.TABLE_HALF[1]} m"
            )

    def move_object(
        self, name: str, x: float, y: float, yaw: float | None = None, carry: Sequence[str] = ()
    ) -> None:
        """Relocate an object to rest flat on the table at (x, y), base frame; ``yaw`` None keeps
        its current heading; the free objects ``carry`` (what lies in it: :meth:`resting_on`) keep
        their pose relative to it. For the evaluation harness (reactive trials) only."""
        self._check_on_table(name, x, y, yaw)
        if yaw is None:
            q = self.object_pose(name).quaternion
            x_axis = quat_multiply(quat_multiply(q, [0.0, 1.0, 0.0, 0.0]), q * [1, -1, -1, -1])
            yaw = float(np.arctan2(x_axis[2], x_axis[1]))
        held = [(self._free_pose(self._body(o)), o) for o in carry]
        before = self._free_pose(self._body(name))[2]
        self._place(name, x, y, yaw)
        after = self._free_pose(self._body(name))[2]
        for (_, _, pose), other in held:
            moved = after.compose(pose.relative_to(before))
            self._place_pose(other, moved)
        mujoco.mj_forward(self.model, self.data)

    def _place_pose(self, name: str, pose: Pose) -> None:
        """Set a free object (and its loose bodies, rigidly) to ``pose``, at rest."""
        adr, dof, before = self._free_pose(self._body(name))
        loose = [self._free_pose(b) for b in self._loose[name]]
        self.data.qpos[adr : adr + 3] = pose.position
        self.data.qpos[adr + 3 : adr + 7] = pose.quaternion
        self.data.qvel[dof : dof + 6] = 0.0
        after = self._free_pose(self._body(name))[2]  # as stored
        for b_adr, b_dof, b_pose in loose:
            moved = after.compose(b_pose.relative_to(before))
            self.data.qpos[b_adr : b_adr + 3] = moved.position
            self.data.qpos[b_adr + 3 : b_adr + 7] = moved.quaternion
            self.data.qvel[b_dof : b_dof + 6] = 0.0

    def resting_on(self, name: str) -> tuple[str, ...]:
        """The free objects touching object ``name`` with their frame above its frame: what lies
        on it or in it (a piece in a tray)."""
        m, d = self.model, self.data
        root = int(m.body_rootid[self._body(name)])
        roots = {int(m.body_rootid[self._body(o)]): o for o in self.free_objects if o != name}
        z = self.object_pose(name).position[2]
        found = set()
        for c in d.contact[: d.ncon]:
            a, b = (int(m.body_rootid[m.geom_bodyid[g]]) for g in (c.geom1, c.geom2))
            other = roots.get(b if a == root else a if b == root else -1)
            if other is not None and self.object_pose(other).position[2] > z:
                found.add(other)
        return tuple(o for o in self.free_objects if o in found)

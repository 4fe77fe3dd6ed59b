"""Tracker-to-base calibration (design §2): object poses recorded in a tracker's frame (a
motion-capture system) mapped into the robot base frame.

The transform is either given — ``x,y,z,qw,qx,qy,qz`` or a JSON/YAML file — or estimated from the
demonstration itself (``held``): while the gripper is closed on the target, the target moves
rigidly with the end effector, so for every held sample i

    T_base_tracker · T_tracker_target(i) = T_base_tcp(i) · G

with G the (constant) pose of the target in the TCP frame. The positions give, for the unknown
rotation R and translation t of T_base_tracker and the grasp offset g (TCP frame, metres),

    R p_target(i) + t = p_tcp(i) + R_tcp(i) g,

solved by least squares (a Kabsch fit for the start, then scipy's ``least_squares`` over R, t, g),
dropping samples far off the fit (the gripper still closing, the object settling on release) once.
R is fixed by the held object's path as long as it is not a straight line. The end effector barely
turns while carrying, which leaves g nearly unobservable along the TCP axes, so g is pulled weakly
towards zero (the tracked origin between the fingers): 1 cm of g costs as much as 0.5 mm of residual
at every sample. A fit whose RMS position residual exceeds 10 mm is refused with the reason.

The objects' own frames keep whatever axis convention the tracker gives them: only the frame
they are expressed in changes.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from .demonstration import Demonstration, ObjectTrack, gripper_events
from .errors import CobtError
from .geometry import Pose, quat_normalize
from .importers.streams import compose
from .kinematics import matrix_to_quat, quat_to_matrices

MAX_RESIDUAL_MM = 10.0
MIN_HELD_SAMPLES = 20
MIN_HELD_SPREAD_M = 0.005  # RMS spread of the held path across its main direction
MIN_HELD_TRAVEL_M = 0.03
GRASP_PRIOR = 0.05  # residual metres per metre of grasp offset, at every sample
FIT_SAMPLES = 1500  # held samples the fit uses at most (evenly spaced)
TRIM_FACTOR = 3.0  # samples whose residual exceeds this × the median (and 2 mm) are dropped once
TRIM_FLOOR_M = 0.002


class CalibrationError(CobtError):
    """A tracker-to-base transform cannot be read or estimated: names the input and the reason."""


@dataclass(frozen=True)
class Calibration:
    """A tracker-to-base calibration.

    ``tracker_to_base`` the tracker frame's pose in the robot base frame (T_base_tracker: maps
    tracker coordinates into base coordinates); ``method`` "given" or "held"; for "held":
    ``target`` the held object, ``grasp`` its pose in the TCP frame, ``residual_mm`` the RMS and
    ``max_residual_mm`` the largest position residual (mm) over the ``n_samples`` held samples
    kept of ``n_held``.
    """

    tracker_to_base: Pose
    method: str
    target: str | None = None
    grasp: Pose | None = None
    residual_mm: float = 0.0
    max_residual_mm: float = 0.0
    n_samples: int = 0
    n_held: int = 0


def parse_pose(text: str) -> Pose:
    """A pose from ``x,y,z,qw,qx,qy,qz`` (m, unit quaternion scalar first) or a JSON/YAML file
    holding ``{"position": [x, y, z], "quaternion": [w, x, y, z]}``, a list of those seven numbers,
    or ROS style ``{"translation": {x, y, z}, "rotation": {x, y, z, w}}`` (optionally under
    ``transform``)."""
    path = Path(text)
    if "," not in text and path.exists():
        return _pose_from_file(path)
    parts = text.split(",")
    try:
        values = [float(v) for v in parts]
    except ValueError:
        values = []
    if len(values) != 7:
        raise CalibrationError(
            f"tracker-to-base pose {text!r} is neither x,y,z,qw,qx,qy,qz (seven numbers, metres and "
            "a unit quaternion scalar first) nor an existing JSON/YAML file"
        )
    return _pose_from_values(values, text)


def _pose_from_values(values, source: str) -> Pose:
    a = np.asarray(values, float)
    if not np.isfinite(a).all():
        raise CalibrationError(f"{source}: pose values {list(values)} must be finite")
    norm = float(np.linalg.norm(a[3:]))
    if abs(norm - 1.0) > 0.01:
        raise CalibrationError(
            f"{source}: quaternion {list(a[3:])} has norm {norm:.4f}; a unit quaternion "
            "(w, x, y, z, norm 1 ± 0.01) is required"
        )
    return Pose.of(a[:3], a[3:])


def _pose_from_file(path: Path) -> Pose:
    text = path.read_text()
    try:
        if path.suffix.lower() == ".json":
            data = json.loads(text)
        else:
            from ruamel.yaml import YAML, YAMLError

            try:
                data = YAML(typ="safe").load(text)
            except YAMLError as exc:
                raise CalibrationError(f"{path}: not valid YAML ({exc})") from None
    except json.JSONDecodeError as exc:
        raise CalibrationError(f"{path}: not valid JSON ({exc})") from None
    if isinstance(data, dict) and "transform" in data:
        data = data["transform"]
    try:
        if isinstance(data, list):
            values = [float(v) for v in data]
        elif "position" in data:
            values = [*map(float, data["position"]), *map(float, data["quaternion"])]
        else:
            tr, rot = data["translation"], data["rotation"]
            values = [tr["x"], tr["y"], tr["z"], rot["w"], rot["x"], rot["y"], rot["z"]]
            values = [float(v) for v in values]
    except (KeyError, TypeError, ValueError):
        values = []
    if len(values) != 7:
        raise CalibrationError(
            f"{path}: expected a pose: {{position: [x, y, z], quaternion: [w, x, y, z]}}, "
            "[x, y, z, qw, qx, qy, qz], or {translation: {x, y, z}, rotation: {x, y, z, w}}"
        )
    return _pose_from_values(values, str(path))


def given(tracker_to_base: Pose) -> Calibration:
    return Calibration(tracker_to_base, "given")


def apply(demo: Demonstration, tracker_to_base: Pose) -> Demonstration:
    """The demonstration with every object pose mapped from the tracker frame into the base frame."""
    n = demo.n_samples
    base = (
        np.repeat(tracker_to_base.position[None], n, 0),
        np.repeat(tracker_to_base.quaternion[None], n, 0),
    )
    objects = []
    for o in demo.objects:
        p, q = compose(base, (o.positions, o.quaternions))
        objects.append(ObjectTrack(o.name, p, quat_normalize(q)))
    return replace(demo, objects=tuple(objects))


def calibrate_held(
    demo: Demonstration,
    target: str | None = None,
    gripper_threshold: float | None = None,
    max_residual_mm: float = MAX_RESIDUAL_MM,
) -> Calibration:
    """Estimate T_base_tracker from the samples where ``target`` (default: the object that travels
    furthest while the gripper is closed) is held; the demonstration's objects are in the tracker
    frame, its end effector in the base frame. Raises CalibrationError when the gripper never
    closes, the held path is too short or straight to fix the rotation, or the fit is poor."""
    src = demo.source or "demonstration"
    events = gripper_events(demo.gripper, gripper_threshold, demo.t)
    closed = demo.gripper > events.threshold_
    if not closed.any():
        raise CalibrationError(
            f"{src}: the gripper never closes (signal {demo.gripper.min():.3f}–{demo.gripper.max():.3f}, "
            f"threshold {events.threshold_:.3f}), so no object is held to calibrate from; give the "
            "tracker-to-base transform instead"
        )
    runs = _runs(closed)
    best = None
    for o in demo.objects:
        if target is not None and o.name != target:
            continue
        for a, b in runs:
            travel = float(np.max(np.linalg.norm(o.positions[a:b] - o.positions[a], axis=1)))
            if best is None or travel > best[0]:
                best = (travel, o, a, b)
    if best is None:
        raise CalibrationError(
            f"{src}: no object {target!r} to calibrate from; the objects are {', '.join(demo.object_names)}"
        )
    travel, obj, a, b = best
    if travel < MIN_HELD_TRAVEL_M or b - a < MIN_HELD_SAMPLES:
        raise CalibrationError(
            f"{src}: while the gripper is closed no object travels {MIN_HELD_TRAVEL_M * 100:.0f} cm "
            f"(furthest: {obj.name} {travel * 100:.1f} cm over {b - a} samples); a held object must be "
            "carried to calibrate from it"
        )
    p_obj, p_tcp, q_tcp = obj.positions[a:b], demo.ee_positions[a:b], demo.ee_quaternions[a:b]
    spread = np.linalg.svd(p_tcp - p_tcp.mean(0), compute_uv=False) / np.sqrt(len(p_tcp))
    if spread[1] < MIN_HELD_SPREAD_M:
        raise CalibrationError(
            f"{src}: {obj.name} is carried along a straight line (RMS {spread[1] * 1000:.1f} mm off "
            f"it, at least {MIN_HELD_SPREAD_M * 1000:.0f} mm needed): the rotation about that line is "
            "not determined; give the tracker-to-base transform instead"
        )
    pick = np.unique(np.linspace(0, len(p_obj) - 1, min(FIT_SAMPLES, len(p_obj))).astype(int))
    p_obj, p_tcp, r_tcp = p_obj[pick], p_tcp[pick], quat_to_matrices(q_tcp[pick])
    keep = np.ones(len(pick), bool)
    rot, trans, grasp = _kabsch(p_obj, p_tcp)[0], None, np.zeros(3)
    for _ in range(2):
        rot, trans, grasp = _fit(p_obj[keep], p_tcp[keep], r_tcp[keep], rot, grasp)
        err = np.linalg.norm(_residual(rot, trans, grasp, p_obj, p_tcp, r_tcp), axis=1)
        keep = err <= max(TRIM_FACTOR * np.median(err), TRIM_FLOOR_M)
    rms = float(np.sqrt(np.mean(err[keep] ** 2))) * 1000
    if rms > max_residual_mm:
        raise CalibrationError(
            f"{src}: {obj.name} does not move rigidly with the end effector while held: the best "
            f"tracker-to-base fit leaves {rms:.1f} mm RMS (limit {max_residual_mm:g} mm) over "
            f"{int(keep.sum())} samples; check that {obj.name} is the carried object, that the "
            "tracker and the robot streams share one clock, and that the tracker reports metres"
        )
    x = Pose.of(trans, matrix_to_quat(rot[None])[0])
    r_grasp = rot @ quat_to_matrices(obj.quaternions[a:b][pick][keep])
    # G's rotation: R_tcp(i)ᵀ R R_obj(i), averaged over the kept samples.
    rel = np.einsum("nji,njk->nik", r_tcp[keep], r_grasp)
    q_rel = matrix_to_quat(rel)
    q_rel = q_rel * np.sign(q_rel @ q_rel[0])[:, None]
    g = Pose.of(grasp, quat_normalize(q_rel.mean(0)))
    return Calibration(
        x, "held", obj.name, g, rms, float(err[keep].max()) * 1000, int(keep.sum()), b - a
    )


def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """[start, end) index ranges where ``mask`` is true."""
    edges = np.diff(np.concatenate([[0], mask.astype(int), [0]]))
    return list(zip(np.flatnonzero(edges == 1), np.flatnonzero(edges == -1), strict=True))


def _kabsch(a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Rotation R and translation t minimising Σ |R a_i + t − b_i|²."""
    ca, cb = a.mean(0), b.mean(0)
    u, _, vt = np.linalg.svd((a - ca).T @ (b - cb))
    d = np.sign(np.linalg.det(vt.T @ u.T))
    rot = vt.T @ np.diag([1.0, 1.0, d]) @ u.T
    return rot, cb - rot @ ca


def _residual(rot, trans, grasp, p_obj, p_tcp, r_tcp) -> np.ndarray:
    return p_obj @ rot.T + trans - p_tcp - r_tcp @ grasp


def _fit(p_obj, p_tcp, r_tcp, rot0, grasp0):
    """Least squares over (rotation vector relative to rot0, t, g) with the weak prior on g."""
    from scipy.optimize import least_squares
    from scipy.spatial.transform import Rotation

    n = len(p_obj)
    prior = GRASP_PRIOR * np.sqrt(n)

    def unpack(x):
        return Rotation.from_rotvec(x[:3]).as_matrix() @ rot0, x[3:6], x[6:9]

    def fun(x):
        rot, trans, grasp = unpack(x)
        return np.concatenate(
            [_residual(rot, trans, grasp, p_obj, p_tcp, r_tcp).ravel(), prior * grasp]
        )

    trans0 = np.mean(p_tcp + r_tcp @ grasp0 - p_obj @ rot0.T, axis=0)
    sol = least_squares(
        fun, np.concatenate([np.zeros(3), trans0, grasp0]), method="lm", x_scale="jac"
    )
    return unpack(sol.x)

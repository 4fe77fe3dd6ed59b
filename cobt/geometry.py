"""Rigid transforms. Positions in metres, unit quaternions scalar first (w, x, y, z), robot base frame."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt


def length(v: np.ndarray) -> float:
    """The Euclidean length of one float vector (n,): ``np.linalg.norm(v)`` bit for bit (numpy
    takes the square root of ``v.dot(v)``), without numpy's per-call checks."""
    return math.sqrt(v.dot(v))


def quat_normalize(q: np.ndarray) -> np.ndarray:
    """Unit quaternion(s), sign chosen with w >= 0. q: (..., 4) wxyz."""
    q = np.asarray(q, dtype=float)
    if q.shape == (4,):
        w, x, y, z = q.tolist()
        # numpy's norm along an axis sums the squares left to right, as these Python floats do
        n = math.sqrt(w * w + x * x + y * y + z * z)
        if n > 0.0:
            w, x, y, z = w / n, x / n, y / n, z / n
            return np.array([-w, -x, -y, -z] if w < 0 else [w, x, y, z])
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    return np.where(q[..., :1] < 0, -q, q)


def quat_multiply(a: npt.ArrayLike, b: npt.ArrayLike) -> np.ndarray:
    """Hamilton product a ⊗ b of wxyz quaternions (broadcasts over leading axes)."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    if a.shape == b.shape == (4,):  # one product: the same arithmetic on Python floats
        aw, ax, ay, az = a.tolist()
        bw, bx, by, bz = b.tolist()
        return np.array(
            [
                aw * bw - ax * bx - ay * by - az * bz,
                aw * bx + ax * bw + ay * bz - az * by,
                aw * by - ax * bz + ay * bw + az * bx,
                aw * bz + ax * by - ay * bx + az * bw,
            ]
        )
    aw, ax, ay, az = np.moveaxis(a, -1, 0)
    bw, bx, by, bz = np.moveaxis(b, -1, 0)
    return np.stack(
        [
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ],
        axis=-1,
    )


def quat_conjugate(q: np.ndarray) -> np.ndarray:
    q = np.asarray(q, float)
    return q * np.array([1.0, -1.0, -1.0, -1.0])


def quat_to_matrix(q: np.ndarray) -> np.ndarray:
    """Rotation matrix (3, 3) of a unit wxyz quaternion."""
    w, x, y, z = quat_normalize(q).tolist()
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def quat_from_yaw(yaw: float) -> np.ndarray:
    """Rotation about the base z axis by ``yaw`` radians, as wxyz."""
    return np.array([np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)])


def upright_yaw(q: npt.ArrayLike) -> np.ndarray:
    """The heading (radians about the base z axis) of tracked orientation(s) q (..., 4) wxyz, the
    same whatever axis convention the tracker's rigid body was defined with (design §7).

    An object's *upright frame* is its tracked position with this heading and z up. The heading is
    that of the first body axis, in the order x, y, z, that lies within 45° of the horizontal
    plane (one always does: the vertical components of the three axes square-sum to 1). A body
    frame turned upside down or made Y-up (a rotation about its x axis) keeps its x axis and so
    its heading; any other constant rotation shifts every heading of that object by the same
    angle, which cancels between learning and running on the same tracker."""
    q = np.asarray(q, float)
    if q.shape == (4,):
        return _upright_yaw_one(*q.tolist())
    w, x, y, z = np.moveaxis(q, -1, 0)
    n = w * w + x * x + y * y + z * z
    s = 2.0 / np.where(n > 0, n, 1.0)
    # World directions of the body axes: columns of the rotation matrix.
    axes = np.stack(
        [
            [1 - s * (y * y + z * z), s * (x * y + z * w), s * (x * z - y * w)],
            [s * (x * y - z * w), 1 - s * (x * x + z * z), s * (y * z + x * w)],
            [s * (x * z + y * w), s * (y * z - x * w), 1 - s * (x * x + y * y)],
        ]
    )  # (axis, component, ...)
    level = axes[:, 2] ** 2 <= 0.5
    first = np.where(level[0], 0, np.where(level[1], 1, 2))
    chosen = np.take_along_axis(axes, first[None, None, ...], axis=0)[0]
    return np.arctan2(chosen[1], chosen[0])


def _upright_yaw_one(w: float, x: float, y: float, z: float) -> np.ndarray:
    """:func:`upright_yaw` of one quaternion, by the same floating-point operations in the same
    order on Python floats (the executor asks every tick; numpy's per-call cost on 4-vectors was
    most of a condition check)."""
    n = w * w + x * x + y * y + z * z
    s = 2.0 / (n if n > 0 else 1.0)
    # the horizontal components and the squared vertical component of each body axis
    axes = (
        (1 - s * (y * y + z * z), s * (x * y + z * w), s * (x * z - y * w)),
        (s * (x * y - z * w), 1 - s * (x * x + z * z), s * (y * z + x * w)),
        (s * (x * z + y * w), s * (y * z - x * w), 1 - s * (x * x + y * y)),
    )
    chosen = next((a for a in axes[:2] if a[2] * a[2] <= 0.5), axes[2])
    return np.arctan2(
        chosen[1], chosen[0]
    )  # numpy's arctan2, not math's: they differ in the last bit


def quat_angle(a: np.ndarray, b: np.ndarray) -> float:
    """Angle in radians between two orientations."""
    d = abs(float(np.dot(quat_normalize(a), quat_normalize(b))))
    return 2.0 * float(np.arccos(min(1.0, d)))


@dataclass(frozen=True)
class Pose:
    """A rigid pose: ``position`` (3,) metres and ``quaternion`` (4,) wxyz, in some parent frame."""

    position: np.ndarray
    quaternion: np.ndarray

    @staticmethod
    def identity() -> Pose:
        return Pose(np.zeros(3), np.array([1.0, 0.0, 0.0, 0.0]))

    @staticmethod
    def of(position, quaternion=(1.0, 0.0, 0.0, 0.0)) -> Pose:
        return Pose(
            np.asarray(position, float).copy(), quat_normalize(np.asarray(quaternion, float))
        )

    def compose(self, other: Pose) -> Pose:
        """self ∘ other: ``other`` expressed in self's frame, returned in self's parent frame."""
        rot = quat_to_matrix(self.quaternion)
        return Pose(
            self.position + rot @ other.position,
            quat_normalize(quat_multiply(self.quaternion, other.quaternion)),
        )

    def inverse(self) -> Pose:
        qi = quat_conjugate(self.quaternion)
        rot_t = quat_to_matrix(self.quaternion).T
        return Pose(-(rot_t @ self.position), quat_normalize(qi))

    def relative_to(self, frame: Pose) -> Pose:
        """This pose expressed in ``frame`` (both given in the same parent frame)."""
        return frame.inverse().compose(self)

    def upright(self) -> Pose:
        """The upright frame at this pose: same position, z up, heading :func:`upright_yaw`.
        Relative motions and goal offsets are expressed in it, so nothing learned depends on
        the tracker's axis convention."""
        return Pose(self.position.copy(), quat_from_yaw(float(upright_yaw(self.quaternion))))

    def as_array(self) -> np.ndarray:
        """(7,) array: x, y, z, qw, qx, qy, qz."""
        return np.concatenate([self.position, self.quaternion])

    @staticmethod
    def from_array(a) -> Pose:
        a = np.asarray(a, float)
        return Pose.of(a[:3], a[3:7])

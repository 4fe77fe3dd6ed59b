"""Rigid transforms. Positions in metres, unit quaternions scalar first (w, x, y, z), robot base frame."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt


def quat_normalize(q: np.ndarray) -> np.ndarray:
    """Unit quaternion(s), sign chosen with w >= 0. q: (..., 4) wxyz."""
    q = np.asarray(q, dtype=float)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    return np.where(q[..., :1] < 0, -q, q)


def quat_multiply(a: npt.ArrayLike, b: npt.ArrayLike) -> np.ndarray:
    """Hamilton product a ⊗ b of wxyz quaternions (broadcasts over leading axes)."""
    aw, ax, ay, az = np.moveaxis(np.asarray(a, float), -1, 0)
    bw, bx, by, bz = np.moveaxis(np.asarray(b, float), -1, 0)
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
    w, x, y, z = quat_normalize(q)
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

    def as_array(self) -> np.ndarray:
        """(7,) array: x, y, z, qw, qx, qy, qz."""
        return np.concatenate([self.position, self.quaternion])

    @staticmethod
    def from_array(a) -> Pose:
        a = np.asarray(a, float)
        return Pose.of(a[:3], a[3:7])

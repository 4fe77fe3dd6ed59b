"""Timed streams of poses and numbers as a recording file delivers them, and their resampling onto
one clock (the end effector's).

Positions are interpolated linearly, orientations by slerp (shortest way round), numbers linearly
or by the nearest sample. Outside a stream's time span its first or last sample is held.
Poses are x, y, z (m) and unit quaternions w, x, y, z; frames are whatever the file says.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..geometry import Pose, quat_multiply
from ..kinematics import quat_to_matrices

INTERPOLATIONS = ("linear", "nearest")


@dataclass(frozen=True)
class PoseStream:
    """Poses of one frame over time: ``t`` (N,) s, increasing; ``positions`` (N, 3) m;
    ``quaternions`` (N, 4) unit wxyz, sign-continuous. N = 1 is a constant (a static transform)."""

    t: np.ndarray
    positions: np.ndarray
    quaternions: np.ndarray

    @staticmethod
    def build(t, positions, quaternions) -> PoseStream:
        """Sort by time, keep the last of repeated stamps, normalise and unflip the quaternions."""
        t = np.asarray(t, float)
        p = np.asarray(positions, float).reshape(-1, 3)
        q = np.asarray(quaternions, float).reshape(-1, 4)
        order = np.argsort(t, kind="stable")
        t, p, q = t[order], p[order], q[order]
        keep = np.append(np.diff(t) > 0, True)
        t, p, q = t[keep], p[keep], q[keep]
        q = q / np.linalg.norm(q, axis=1, keepdims=True)
        return PoseStream(t, p, sign_continuous(q))

    @staticmethod
    def constant(pose: Pose) -> PoseStream:
        return PoseStream(np.zeros(1), pose.position[None].copy(), pose.quaternion[None].copy())

    @property
    def static(self) -> bool:
        return len(self.t) == 1

    def at(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Positions (M, 3) and quaternions (M, 4) at times ``t`` (M,) s."""
        t = np.asarray(t, float)
        if self.static:
            return (np.repeat(self.positions, len(t), 0), np.repeat(self.quaternions, len(t), 0))
        i = np.clip(np.searchsorted(self.t, t, side="right") - 1, 0, len(self.t) - 2)
        u = np.clip((t - self.t[i]) / (self.t[i + 1] - self.t[i]), 0.0, 1.0)
        p = self.positions[i] + u[:, None] * (self.positions[i + 1] - self.positions[i])
        return p, slerp(self.quaternions[i], self.quaternions[i + 1], u)

    def resampled(self, t: np.ndarray) -> PoseStream:
        p, q = self.at(t)
        return PoseStream(np.asarray(t, float), p, q)


def slerp(q0: np.ndarray, q1: np.ndarray, u: np.ndarray) -> np.ndarray:
    """Spherical interpolation between unit quaternions (M, 4) at fractions ``u`` (M,), the short way."""
    dot = np.sum(q0 * q1, axis=1)
    q1 = np.where(dot[:, None] < 0, -q1, q1)
    dot = np.abs(dot)
    angle = np.arccos(np.clip(dot, -1.0, 1.0))
    sin = np.sin(angle)
    small = sin < 1e-6
    safe = np.where(small, 1.0, sin)
    w0 = np.where(small, 1.0 - u, np.sin((1.0 - u) * angle) / safe)
    w1 = np.where(small, u, np.sin(u * angle) / safe)
    q = w0[:, None] * q0 + w1[:, None] * q1
    return q / np.linalg.norm(q, axis=1, keepdims=True)


def sign_continuous(q: np.ndarray) -> np.ndarray:
    """Quaternions (N, 4) with signs flipped so that consecutive ones have a non-negative dot."""
    q = np.asarray(q, float).copy()
    if len(q) < 2:
        return q
    flips = np.sum(q[1:] * q[:-1], axis=1) < 0
    sign = np.cumprod(np.where(flips, -1.0, 1.0))
    q[1:] *= sign[:, None]
    return q


def compose(a: tuple[np.ndarray, np.ndarray], b: tuple[np.ndarray, np.ndarray]):
    """a ∘ b for pose arrays (positions (M, 3), quaternions (M, 4)) broadcast row by row: ``b``
    expressed in a's frame, returned in a's parent frame."""
    (pa, qa), (pb, qb) = a, b
    p = pa + np.einsum("nij,nj->ni", quat_to_matrices(qa), pb)
    q = quat_multiply(qa, qb)
    return p, q / np.linalg.norm(q, axis=1, keepdims=True)


def invert(a: tuple[np.ndarray, np.ndarray]):
    """The inverse of each pose of ``a`` (positions (M, 3), quaternions (M, 4))."""
    p, q = a
    qi = q * np.array([1.0, -1.0, -1.0, -1.0])
    return -np.einsum("nij,nj->ni", quat_to_matrices(qi), p), qi


def resample_numbers(
    t: np.ndarray, values: np.ndarray, at: np.ndarray, how: str = "linear"
) -> np.ndarray:
    """Values (N,) sampled at ``t`` (N,) s, read at times ``at`` (M,) s, linearly or by the nearest
    sample; the ends are held."""
    t = np.asarray(t, float)
    v = np.asarray(values, float)
    order = np.argsort(t, kind="stable")
    t, v = t[order], v[order]
    keep = np.append(np.diff(t) > 0, True)
    t, v = t[keep], v[keep]
    if how == "linear" or len(t) == 1:
        return np.interp(at, t, v)
    i = np.clip(np.searchsorted(t, at), 1, len(t) - 1)
    nearer_left = (at - t[i - 1]) <= (t[i] - at)
    return np.where(nearer_left, v[i - 1], v[i])

"""UR5e forward kinematics: joint angles to the tool centre point's pose in the robot base frame.

The arm is the DH chain of ``cobt.sim.model`` (the same table builds the simulated arm): joint i
turns about z of frame i−1, then the fixed transform Tz(d_i) Tx(a_i) Rx(alpha_i) places frame i.
Frame 6 is the tool flange; the TCP sits at a fixed transform from it, by default ``TCP_OFFSET``
metres along the flange's z axis (the simulated gripper's pad centre).

The base frame is the DH base frame: z up through the shoulder joint, x such that all-zero joint
angles stretch the arm along −x. (On a real UR this is the controller's ``base`` frame, which the
ROS driver's ``base_link`` has turned 180° about z.)
"""

from __future__ import annotations

import numpy as np

from .geometry import Pose, quat_normalize
from .sim.model import TCP_OFFSET, UR5E_A, UR5E_ALPHA, UR5E_D

N_JOINTS = 6


def tcp_transform(tcp_offset: float | Pose = TCP_OFFSET) -> Pose:
    """The flange-to-TCP transform: ``tcp_offset`` metres along the flange z axis, or a full pose."""
    if isinstance(tcp_offset, Pose):
        return tcp_offset
    return Pose.of([0.0, 0.0, float(tcp_offset)])


def fk_matrices(joints: np.ndarray, tcp_offset: float | Pose = TCP_OFFSET) -> np.ndarray:
    """Homogeneous TCP transforms (N, 4, 4) in the base frame for joint angles ``joints`` (N, 6) rad."""
    q = np.atleast_2d(np.asarray(joints, float))
    if q.shape[-1] != N_JOINTS:
        raise ValueError(f"joint angles must have {N_JOINTS} columns, got shape {q.shape}")
    n = q.shape[0]
    out = np.broadcast_to(np.eye(4), (n, 4, 4)).copy()
    for i in range(N_JOINTS):
        c, s = np.cos(q[:, i]), np.sin(q[:, i])
        ca, sa = np.cos(UR5E_ALPHA[i]), np.sin(UR5E_ALPHA[i])
        link = np.zeros((n, 4, 4))
        # Rz(q) Tz(d) Tx(a) Rx(alpha), written out.
        link[:, 0, 0], link[:, 0, 1], link[:, 0, 2], link[:, 0, 3] = (
            c,
            -s * ca,
            s * sa,
            UR5E_A[i] * c,
        )
        link[:, 1, 0], link[:, 1, 1], link[:, 1, 2], link[:, 1, 3] = (
            s,
            c * ca,
            -c * sa,
            UR5E_A[i] * s,
        )
        link[:, 2, 1], link[:, 2, 2], link[:, 2, 3] = sa, ca, UR5E_D[i]
        link[:, 3, 3] = 1.0
        out = out @ link
    tcp = tcp_transform(tcp_offset)
    flange_tcp = np.eye(4)
    flange_tcp[:3, :3] = quat_to_matrices(tcp.quaternion[None])[0]
    flange_tcp[:3, 3] = tcp.position
    return out @ flange_tcp


def fk(joints: np.ndarray, tcp_offset: float | Pose = TCP_OFFSET) -> np.ndarray:
    """TCP poses (N, 7) x, y, z (m), qw, qx, qy, qz in the base frame for ``joints`` (N, 6) rad.

    A single (6,) vector gives a (7,) pose. Quaternions have w ≥ 0.
    """
    single = np.ndim(joints) == 1
    m = fk_matrices(joints, tcp_offset)
    out = np.concatenate([m[:, :3, 3], matrix_to_quat(m[:, :3, :3])], axis=1)
    return out[0] if single else out


def matrix_to_quat(r: np.ndarray) -> np.ndarray:
    """Unit wxyz quaternions (N, 4), w ≥ 0, of rotation matrices (N, 3, 3)."""
    r = np.asarray(r, float)
    tr = np.trace(r, axis1=1, axis2=2)
    # Four candidate formulas; each is exact, the largest denominator is the well-conditioned one.
    cands = np.stack(
        [
            np.stack(
                [1 + tr, r[:, 2, 1] - r[:, 1, 2], r[:, 0, 2] - r[:, 2, 0], r[:, 1, 0] - r[:, 0, 1]],
                1,
            ),
            np.stack(
                [
                    r[:, 2, 1] - r[:, 1, 2],
                    1 + 2 * r[:, 0, 0] - tr,
                    r[:, 0, 1] + r[:, 1, 0],
                    r[:, 0, 2] + r[:, 2, 0],
                ],
                1,
            ),
            np.stack(
                [
                    r[:, 0, 2] - r[:, 2, 0],
                    r[:, 0, 1] + r[:, 1, 0],
                    1 + 2 * r[:, 1, 1] - tr,
                    r[:, 1, 2] + r[:, 2, 1],
                ],
                1,
            ),
            np.stack(
                [
                    r[:, 1, 0] - r[:, 0, 1],
                    r[:, 0, 2] + r[:, 2, 0],
                    r[:, 1, 2] + r[:, 2, 1],
                    1 + 2 * r[:, 2, 2] - tr,
                ],
                1,
            ),
        ],
        axis=1,
    )
    best = np.argmax(np.stack([tr, r[:, 0, 0], r[:, 1, 1], r[:, 2, 2]], 1), axis=1)
    q = cands[np.arange(len(r)), best]
    return quat_normalize(q)


def quat_to_matrices(q: np.ndarray) -> np.ndarray:
    """Rotation matrices (N, 3, 3) of unit wxyz quaternions (N, 4)."""
    q = quat_normalize(q)
    w, x, y, z = q[:, 0], q[:, 1], q[:, 2], q[:, 3]
    return np.stack(
        [
            np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)], 1),
            np.stack([2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)], 1),
            np.stack([2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)], 1),
        ],
        axis=1,
    )

"""Pose arithmetic for the policy's 6-D pose: position plus rotation vector, relative to a reference frame.

Quaternions are (w, x, y, z) like everywhere in the project. The policy's proprioception is
`[p_ref, r_ref, gripper]` with p_ref = R_ref^T (p - p_ref0) and r_ref = log(R_ref^T R), and its motion
action is the dataset's base-frame command rotated into the reference frame. In interaction mode the
reference is the tcp pose at handover; in full mode it is the base origin with a fixed reference
orientation (the demonstrations' mean), which keeps the rotation vector far from its wrap-around at pi.
"""

from __future__ import annotations

import numpy as np


def quat_to_matrix(quat: np.ndarray) -> np.ndarray:
    """(..., 4) w, x, y, z -> (..., 3, 3); the quaternions need not be unit."""
    q = np.asarray(quat, dtype=np.float64)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    w, x, y, z = np.moveaxis(q, -1, 0)
    return np.stack(
        [
            np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)], -1),
            np.stack([2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)], -1),
            np.stack([2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)], -1),
        ],
        -2,
    )


def matrix_to_quat(rotation: np.ndarray) -> np.ndarray:
    """(..., 3, 3) -> (..., 4) unit w, x, y, z with w >= 0 (Shepperd's method, vectorised)."""
    m = np.asarray(rotation, dtype=np.float64)
    m00, m11, m22 = m[..., 0, 0], m[..., 1, 1], m[..., 2, 2]
    # Four candidate solutions, each well conditioned where its diagonal term is the largest.
    candidates = np.stack(
        [
            np.stack(
                [
                    1 + m00 + m11 + m22,
                    m[..., 2, 1] - m[..., 1, 2],
                    m[..., 0, 2] - m[..., 2, 0],
                    m[..., 1, 0] - m[..., 0, 1],
                ],
                -1,
            ),
            np.stack(
                [
                    m[..., 2, 1] - m[..., 1, 2],
                    1 + m00 - m11 - m22,
                    m[..., 0, 1] + m[..., 1, 0],
                    m[..., 0, 2] + m[..., 2, 0],
                ],
                -1,
            ),
            np.stack(
                [
                    m[..., 0, 2] - m[..., 2, 0],
                    m[..., 0, 1] + m[..., 1, 0],
                    1 - m00 + m11 - m22,
                    m[..., 1, 2] + m[..., 2, 1],
                ],
                -1,
            ),
            np.stack(
                [
                    m[..., 1, 0] - m[..., 0, 1],
                    m[..., 0, 2] + m[..., 2, 0],
                    m[..., 1, 2] + m[..., 2, 1],
                    1 - m00 - m11 + m22,
                ],
                -1,
            ),
        ],
        -2,
    )
    best = np.argmax(np.stack([m00 + m11 + m22, m00, m11, m22], -1), axis=-1)
    q = np.take_along_axis(candidates, best[..., None, None], axis=-2)[..., 0, :]
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    return np.where(q[..., :1] < 0, -q, q)


def matrix_to_rotvec(rotation: np.ndarray) -> np.ndarray:
    """(..., 3, 3) -> (..., 3) axis * angle, angle in [0, pi]."""
    q = matrix_to_quat(rotation)
    w = np.clip(q[..., 0], -1.0, 1.0)
    xyz = q[..., 1:]
    sin_half = np.linalg.norm(xyz, axis=-1)
    angle = 2.0 * np.arctan2(sin_half, w)
    # angle / sin(angle / 2) tends to 2 as the angle goes to zero.
    factor = np.where(sin_half > 1e-12, angle / np.maximum(sin_half, 1e-12), 2.0)
    return xyz * factor[..., None]


def rotvec_to_matrix(rotvec: np.ndarray) -> np.ndarray:
    """(..., 3) axis * angle -> (..., 3, 3) (Rodrigues)."""
    v = np.asarray(rotvec, dtype=np.float64)
    angle = np.linalg.norm(v, axis=-1, keepdims=True)
    axis = np.where(angle > 1e-12, v / np.maximum(angle, 1e-12), 0.0)
    x, y, z = np.moveaxis(axis, -1, 0)
    zero = np.zeros_like(x)
    skew = np.stack([np.stack([zero, -z, y], -1), np.stack([z, zero, -x], -1), np.stack([-y, x, zero], -1)], -2)
    a = angle[..., None]
    eye = np.broadcast_to(np.eye(3), skew.shape)
    return eye + np.sin(a) * skew + (1 - np.cos(a)) * (skew @ skew)


def mean_orientation(quats: np.ndarray) -> np.ndarray:
    """Chordal mean of (N, 4) quaternions (w, x, y, z), signs aligned to the first; returns a unit quaternion."""
    q = np.asarray(quats, dtype=np.float64).reshape(-1, 4)
    q = q / np.linalg.norm(q, axis=1, keepdims=True)
    q = np.where((q @ q[0])[:, None] < 0, -q, q)
    mean = q.mean(axis=0)
    return mean / np.linalg.norm(mean)


def pose_in_frame(tcp_pose: np.ndarray, ref_position: np.ndarray, ref_rotation: np.ndarray) -> np.ndarray:
    """(..., 7) base-frame poses (position, wxyz) -> (..., 6) position and rotation vector in the reference frame.

    `ref_position` (..., 3) and `ref_rotation` (..., 3, 3) broadcast against the poses.
    """
    pose = np.asarray(tcp_pose, dtype=np.float64)
    r_t = np.swapaxes(ref_rotation, -1, -2)
    position = (r_t @ (pose[..., :3] - ref_position)[..., None])[..., 0]
    rotation = matrix_to_rotvec(r_t @ quat_to_matrix(pose[..., 3:]))
    return np.concatenate([position, rotation], axis=-1)


def motion_to_frame(action: np.ndarray, ref_rotation: np.ndarray) -> np.ndarray:
    """(..., 7) base-frame commands (dp, rotvec, gripper) -> the same command expressed in the reference frame.

    A rotation vector turns like a vector: R^T (exp(w) ) R = exp(R^T w).
    """
    a = np.asarray(action, dtype=np.float64)
    r_t = np.swapaxes(ref_rotation, -1, -2)
    dp = (r_t @ a[..., 0:3, None])[..., 0]
    dr = (r_t @ a[..., 3:6, None])[..., 0]
    return np.concatenate([dp, dr, a[..., 6:7]], axis=-1)


def motion_to_base(action: np.ndarray, ref_rotation: np.ndarray) -> np.ndarray:
    """Inverse of `motion_to_frame`: reference-frame commands back to the base frame."""
    a = np.asarray(action, dtype=np.float64)
    r = np.asarray(ref_rotation, dtype=np.float64)
    dp = (r @ a[..., 0:3, None])[..., 0]
    dr = (r @ a[..., 3:6, None])[..., 0]
    return np.concatenate([dp, dr, a[..., 6:7]], axis=-1)

"""Rigid-body poses and rotations in the project's conventions (quaternions are w, x, y, z).

Plain numpy, so that the runtime (which must run beside a real arm without a simulator installed)
imports no MuJoCo. The conversions follow MuJoCo's own formulas and branch choices (`mju_mat2Quat`,
`mju_quat2Vel`, ...) so that poses recorded in simulation and poses computed here agree to the
last bits: the datasets and the policies trained on them store these quaternions.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Pose:
    """A frame's pose: position in metres and orientation as a unit quaternion (w, x, y, z)."""

    position: np.ndarray  # (3,) metres
    quaternion: np.ndarray  # (4,) unit, w first (MuJoCo's convention)

    @staticmethod
    def from_matrix(transform: np.ndarray) -> Pose:
        return Pose(np.array(transform[:3, 3], dtype=float), quat_from_matrix(transform[:3, :3]))

    @staticmethod
    def from_rotation(position: np.ndarray, rotation: np.ndarray) -> Pose:
        return Pose(np.asarray(position, dtype=float).copy(), quat_from_matrix(rotation))

    @property
    def rotation(self) -> np.ndarray:
        return quat_to_matrix(self.quaternion)

    def as_matrix(self) -> np.ndarray:
        transform = np.eye(4)
        transform[:3, :3] = self.rotation
        transform[:3, 3] = self.position
        return transform

    def as_vector(self) -> np.ndarray:
        """(7,) position then quaternion, the layout stored in datasets."""
        return np.concatenate([self.position, self.quaternion])


def quat_from_matrix(rotation: np.ndarray) -> np.ndarray:
    """Unit quaternion of a rotation matrix, by MuJoCo's `mju_mat2Quat` branches (the largest component first)."""
    m = np.asarray(rotation, dtype=float).reshape(9)
    quat = np.empty(4)
    if m[0] + m[4] + m[8] > 0:
        quat[0] = 0.5 * np.sqrt(1 + m[0] + m[4] + m[8])
        quat[1:] = 0.25 * np.array([m[7] - m[5], m[2] - m[6], m[3] - m[1]]) / quat[0]
    elif m[0] > m[4] and m[0] > m[8]:
        quat[1] = 0.5 * np.sqrt(1 + m[0] - m[4] - m[8])
        quat[[0, 2, 3]] = 0.25 * np.array([m[7] - m[5], m[1] + m[3], m[2] + m[6]]) / quat[1]
    elif m[4] > m[8]:
        quat[2] = 0.5 * np.sqrt(1 - m[0] + m[4] - m[8])
        quat[[0, 1, 3]] = 0.25 * np.array([m[2] - m[6], m[1] + m[3], m[5] + m[7]]) / quat[2]
    else:
        quat[3] = 0.5 * np.sqrt(1 - m[0] - m[4] + m[8])
        quat[[0, 1, 2]] = 0.25 * np.array([m[3] - m[1], m[2] + m[6], m[5] + m[7]]) / quat[3]
    return quat / np.linalg.norm(quat)


def quat_to_matrix(quat: np.ndarray) -> np.ndarray:
    w, x, y, z = np.asarray(quat, dtype=float) / np.linalg.norm(quat)
    return np.array(
        [
            [w * w + x * x - y * y - z * z, 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), w * w - x * x + y * y - z * z, 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), w * w - x * x - y * y + z * z],
        ]
    )


def quat_multiply(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product a * b (apply b, then a)."""
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return np.array(
        [
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ]
    )


def quat_from_axis_angle(axis: np.ndarray, angle: float) -> np.ndarray:
    axis = np.asarray(axis, dtype=float)
    return np.concatenate([[np.cos(angle / 2)], np.sin(angle / 2) * axis])


def quat_from_rotation_vector(vector: np.ndarray) -> np.ndarray:
    """Quaternion of a rotation vector (axis * angle); the identity for a zero vector."""
    vector = np.asarray(vector, dtype=float)
    angle = float(np.linalg.norm(vector))
    axis = vector / angle if angle > 1e-12 else np.array([1.0, 0.0, 0.0])
    return quat_from_axis_angle(axis, angle)


def quat_to_rotation_vector(quat: np.ndarray) -> np.ndarray:
    """Rotation vector (axis * angle, angle wrapped into [-pi, pi]) of a unit quaternion, as `mju_quat2Vel`."""
    quat = np.asarray(quat, dtype=float)
    sin_half = float(np.linalg.norm(quat[1:]))
    angle = 2 * np.arctan2(sin_half, quat[0])
    if angle > np.pi:
        angle -= 2 * np.pi
    return quat[1:] * (angle / sin_half) if sin_half > 0 else np.zeros(3)


def rotation_error(target: np.ndarray, current: np.ndarray) -> np.ndarray:
    """Rotation vector (axis * angle, world frame) that turns `current` into `target` (matrices)."""
    quat = quat_from_matrix(target @ current.T)
    if quat[0] < 0:  # shortest way round
        quat = -quat
    return quat_to_rotation_vector(quat)


def tool_orientation(normal: np.ndarray, yaw: float) -> np.ndarray:
    """Quaternion of a tcp whose z axis points into the surface (along -normal) and whose x axis is
    turned by `yaw` counter-clockwise about the normal (for an upward normal: the world yaw)."""
    n = np.asarray(normal, float) / np.linalg.norm(normal)
    z = -n
    reference = np.array([1.0, 0.0, 0.0]) if abs(z[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    x = reference - z * (reference @ z)
    x /= np.linalg.norm(x)
    x = np.cos(yaw) * x + np.sin(yaw) * np.cross(n, x)
    return quat_from_matrix(np.stack([x, np.cross(z, x), z], axis=1))


def look_at(eye: np.ndarray, target: np.ndarray, up: tuple[float, float, float] = (0.0, 0.0, 1.0)) -> np.ndarray:
    """Rotation of an OpenCV camera (x right, y down, z forward) at `eye` looking at `target`."""
    forward = np.asarray(target, float) - np.asarray(eye, float)
    forward /= np.linalg.norm(forward)
    right = np.cross(forward, np.asarray(up, float))
    right /= np.linalg.norm(right)
    down = np.cross(forward, right)
    return np.stack([right, down, forward], axis=1)


# MuJoCo cameras look along -z with +y up; OpenCV looks along +z with +y down.
MUJOCO_TO_OPENCV_CAMERA = np.diag([1.0, -1.0, -1.0])

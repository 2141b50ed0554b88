"""Rigid-body poses and rotations in the project's conventions (quaternions are w, x, y, z)."""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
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
    quat = np.empty(4)
    mujoco.mju_mat2Quat(quat, np.ascontiguousarray(rotation, dtype=float).reshape(9))
    return quat


def quat_to_matrix(quat: np.ndarray) -> np.ndarray:
    rotation = np.empty(9)
    mujoco.mju_quat2Mat(rotation, np.asarray(quat, dtype=float) / np.linalg.norm(quat))
    return rotation.reshape(3, 3)


def rotation_error(target: np.ndarray, current: np.ndarray) -> np.ndarray:
    """Rotation vector (axis * angle, world frame) that turns `current` into `target` (matrices)."""
    delta = target @ current.T
    quat = quat_from_matrix(delta)
    if quat[0] < 0:  # shortest way round
        quat = -quat
    vec = np.empty(3)
    mujoco.mju_quat2Vel(vec, quat, 1.0)
    return vec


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

"""The UFACTORY xArm6's published joint table and its forward kinematics, independent of MuJoCo.

This is the reference the MJCF model is checked against (`v2f sim check`, tests): a plain chain of
homogeneous transforms built from the manufacturer's numbers, with nothing shared with the model
file but the numbers themselves.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

TAU = 2 * np.pi


@dataclass(frozen=True)
class PublishedJoint:
    xyz: tuple[float, float, float]  # origin in the parent link, metres
    rpy: tuple[float, float, float]  # fixed-axis roll, pitch, yaw, radians
    lower: float
    upper: float
    effort: float  # N m


XARM6_JOINTS = (
    PublishedJoint((0.0, 0.0, 0.267), (0.0, 0.0, 0.0), -TAU, TAU, 50.0),
    PublishedJoint((0.0, 0.0, 0.0), (-1.5708, 0.0, 0.0), -2.059, 2.0944, 50.0),
    PublishedJoint((0.0535, -0.2845, 0.0), (0.0, 0.0, 0.0), -3.927, 0.19198, 32.0),
    PublishedJoint((0.0775, 0.3425, 0.0), (-1.5708, 0.0, 0.0), -TAU, TAU, 32.0),
    PublishedJoint((0.0, 0.0, 0.0), (1.5708, 0.0, 0.0), -1.69297, np.pi, 32.0),
    PublishedJoint((0.076, 0.097, 0.0), (-1.5708, 0.0, 0.0), -TAU, TAU, 20.0),
)
JOINT_SPEED_LIMIT = 3.14  # rad/s, every joint
LOWER = np.array([j.lower for j in XARM6_JOINTS])
UPPER = np.array([j.upper for j in XARM6_JOINTS])
EFFORT = np.array([j.effort for j in XARM6_JOINTS])


def rpy_matrix(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """R = Rz(yaw) Ry(pitch) Rx(roll): URDF's fixed-axis rpy, also the xArm SDK's."""
    cr, sr, cp, sp, cy, sy = np.cos(roll), np.sin(roll), np.cos(pitch), np.sin(pitch), np.cos(yaw), np.sin(yaw)
    rx = np.array([[1, 0, 0], [0, cr, -sr], [0, sr, cr]])
    ry = np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
    rz = np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]])
    return rz @ ry @ rx  # URDF convention


def flange_transform(joints: np.ndarray) -> np.ndarray:
    """Base-to-flange (link6) transform for joint angles `joints` (6,), radians."""
    transform = np.eye(4)
    for joint, angle in zip(XARM6_JOINTS, np.asarray(joints, dtype=float), strict=True):
        origin = np.eye(4)
        origin[:3, :3] = rpy_matrix(*joint.rpy)
        origin[:3, 3] = joint.xyz
        c, s = np.cos(angle), np.sin(angle)
        about_z = np.array([[c, -s, 0, 0], [s, c, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]])
        transform = transform @ origin @ about_z
    return transform


def random_joints(rng: np.random.Generator, n: int) -> np.ndarray:
    """`n` joint configurations uniformly inside the published limits, (n, 6)."""
    return rng.uniform(LOWER, UPPER, size=(n, 6))

"""The robot interface that the simulator and real hardware both implement.

Everything above this protocol (experts, the handover, policies, evaluation) talks to a `Robot`
and never to MuJoCo or a vendor SDK, so swapping the simulated xArm6 for the real one changes
one constructor call.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np

from v2f.geometry import Pose


@dataclass(frozen=True)
class CameraInfo:
    """A pinhole camera in the OpenCV convention (x right, y down, z forward)."""

    name: str
    width: int
    height: int
    intrinsics: np.ndarray  # (3, 3) K, pixels
    base_from_camera: np.ndarray  # (4, 4) camera-to-base transform, metres

    def to_json(self) -> dict:
        return {
            "name": self.name,
            "width": self.width,
            "height": self.height,
            "intrinsics": self.intrinsics.tolist(),
            "base_from_camera": self.base_from_camera.tolist(),
        }


@dataclass(frozen=True)
class Observation:
    """What the robot reports at one control step. Arrays are owned copies."""

    time_s: float
    rgb_fixed: np.ndarray  # (H, W, 3) uint8, global camera
    depth_fixed: np.ndarray  # (H, W) float32 metres along the optical axis, 0 where invalid
    rgb_wrist: np.ndarray  # (H, W, 3) uint8, wrist camera
    tcp_pose: Pose  # tcp in the base frame
    tcp_velocity: np.ndarray  # (6,) linear m/s then angular rad/s, base frame
    gripper: float  # 0 open .. 1 closed (measured opening, normalised)
    wrench_tcp: np.ndarray  # (6,) force N then torque N m on the tool, tcp frame, tared
    joints: np.ndarray  # (6,) rad
    fixed_camera: CameraInfo
    wrist_camera: CameraInfo


@runtime_checkable
class Robot(Protocol):
    """A 6-DoF arm with a wrist F/T sensor, a tool, a fixed RGB-D camera and a wrist camera."""

    control_hz: float

    def reset(self, seed: int | None = None) -> Observation:
        """Return to the home configuration; `seed` fixes every random source of the episode."""
        ...

    def observe(self) -> Observation: ...

    def command_tcp_pose(self, target: Pose) -> None:
        """Track `target` (tcp, base frame) with the Cartesian impedance controller."""
        ...

    def command_joints(self, joints: np.ndarray) -> None:
        """Track joint positions (rad) with the joint-space controller."""
        ...

    def command_gripper(self, closure: float) -> None:
        """0 fully open .. 1 fully closed."""
        ...

    def tare(self) -> None:
        """Zero the force/torque sensor at the current load."""
        ...

    def step(self) -> None:
        """Advance one control period (1 / control_hz seconds)."""
        ...

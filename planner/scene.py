"""Obstacles as the planner takes them: rigid primitives in the robot base frame, MuJoCo's size convention."""

from __future__ import annotations

from dataclasses import dataclass

import coal
import numpy as np
import pinocchio as pin

from planner.errors import PlannerError

# Number of MuJoCo half-size values each shape reads.
SHAPE_SIZES = {"box": 3, "cylinder": 2, "sphere": 1, "capsule": 2}


@dataclass(frozen=True)
class Obstacle:
    """A static primitive the arm must not touch (table, task object, distractor)."""

    name: str
    shape: str  # "box" | "cylinder" | "sphere" | "capsule"
    # MuJoCo half-sizes: box (x, y, z); cylinder and capsule (radius, half length along z); sphere (radius,)
    size: tuple[float, ...]
    position: tuple[float, float, float]  # metres, base frame
    quaternion: tuple[float, float, float, float] = (1.0, 0.0, 0.0, 0.0)  # w first, base frame

    def __post_init__(self) -> None:
        if self.shape not in SHAPE_SIZES:
            shapes = ", ".join(SHAPE_SIZES)
            raise PlannerError(f"obstacle {self.name!r}: unknown shape {self.shape!r}; use one of {shapes}")
        needed = SHAPE_SIZES[self.shape]
        if len(self.size) < needed or any(not np.isfinite(v) or v <= 0 for v in self.size[:needed]):
            raise PlannerError(
                f"obstacle {self.name!r}: a {self.shape} needs {needed} positive half-size(s), got {self.size}"
            )
        if abs(np.linalg.norm(self.quaternion) - 1.0) > 1e-3:
            raise PlannerError(f"obstacle {self.name!r}: quaternion {self.quaternion} is not unit length (w, x, y, z)")

    def collision_geometry(self) -> coal.CollisionGeometry:
        s = self.size
        if self.shape == "box":
            return coal.Box(2 * s[0], 2 * s[1], 2 * s[2])  # coal takes full side lengths
        if self.shape == "cylinder":
            return coal.Cylinder(s[0], 2 * s[1])
        if self.shape == "capsule":
            return coal.Capsule(s[0], 2 * s[1])
        return coal.Sphere(s[0])

    def placement(self) -> pin.SE3:
        w, x, y, z = np.asarray(self.quaternion, dtype=float) / np.linalg.norm(self.quaternion)
        return pin.SE3(pin.Quaternion(w, x, y, z).matrix(), np.asarray(self.position, dtype=float))

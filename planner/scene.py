"""Obstacles as the planner takes them, in the robot base frame: rigid primitives (MuJoCo's size
convention) and height fields (a grid of column heights, such as a depth camera gives)."""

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


@dataclass(frozen=True, eq=False)
class HeightField:
    """Columns standing on an axis-aligned grid of square cells: nothing in a cell rises above its height.

    Cell (row j, column i) covers x in origin[0] + [i, i + 1] * cell_m and y in origin[1] + [j, j + 1] * cell_m;
    its column is solid from `min_height` up to `heights[j, i]` (a cell at `min_height` holds nothing).
    """

    name: str
    cell_m: float  # side of a cell, metres
    heights: np.ndarray  # (ny, nx) metres, base-frame z of each cell's top; rows along +y, columns along +x
    origin: tuple[float, float]  # metres, base-frame xy of the corner of cell (0, 0) (its lowest x and y)
    min_height: float  # metres, base-frame z of the columns' bottom

    def __post_init__(self) -> None:
        heights = np.array(self.heights, dtype=float)  # an owned copy, read-only below
        if heights.ndim != 2 or min(heights.shape) < 1:
            raise PlannerError(
                f"height field {self.name!r}: heights must be a (ny, nx) array, got shape {heights.shape}"
            )
        if not np.isfinite(heights).all():
            raise PlannerError(f"height field {self.name!r}: heights must be finite (fill unknown cells first)")
        if not (np.isfinite(self.cell_m) and self.cell_m > 0):
            raise PlannerError(f"height field {self.name!r}: cell_m must be a positive length, got {self.cell_m}")
        if len(self.origin) != 2 or not np.isfinite(self.origin).all() or not np.isfinite(self.min_height):
            raise PlannerError(
                f"height field {self.name!r}: origin must be finite (x, y) and min_height a finite z, "
                f"got {self.origin} and {self.min_height}"
            )
        if heights.min() < self.min_height - 1e-9:
            raise PlannerError(
                f"height field {self.name!r}: a cell is {self.min_height - heights.min():.4f} m below min_height "
                f"{self.min_height}; lower min_height or raise the cell to it"
            )
        heights.setflags(write=False)
        object.__setattr__(self, "heights", heights)
        object.__setattr__(self, "origin", (float(self.origin[0]), float(self.origin[1])))

    @property
    def size_xy(self) -> tuple[float, float]:
        """Extent of the grid along x and y, metres."""
        ny, nx = self.heights.shape
        return nx * self.cell_m, ny * self.cell_m

    def collision_geometry(self) -> coal.HeightFieldOBBRSS:
        # coal's field is a surface through heights given at the grid's vertices, linear over each
        # cell (two triangles). A vertex gets the highest of the (up to four) cells that share it, so
        # the surface is on or above every cell's top: conservative by at most one cell sideways.
        padded = np.pad(self.heights, 1, constant_values=self.min_height)
        vertices = np.maximum.reduce([padded[:-1, :-1], padded[:-1, 1:], padded[1:, :-1], padded[1:, 1:]])
        size_x, size_y = self.size_xy
        # coal centres the field on its placement, columns along +x and row 0 at +y: flip the rows.
        return coal.HeightFieldOBBRSS(size_x, size_y, np.ascontiguousarray(vertices[::-1]), self.min_height)

    def placement(self) -> pin.SE3:
        size_x, size_y = self.size_xy
        centre = np.array([self.origin[0] + size_x / 2, self.origin[1] + size_y / 2, 0.0])
        return pin.SE3(np.eye(3), centre)


# What the collision checker accepts: both kinds have a unique name, a coal geometry and a placement.
SceneObstacle = Obstacle | HeightField

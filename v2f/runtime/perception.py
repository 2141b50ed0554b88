"""The planner's obstacles perceived from the fixed RGB-D camera: a height field of what stands on the
table, with the target apart so that it gets the planner's smaller target margin.

From one frame (the first, with the arm at home): deproject the depth image to base-frame points;
drop the points on the robot itself (the arm stands in the camera's view: its collision geometry at
the observed joints, each piece's bounding box grown by a margin); bin the rest over the workspace
into cells, each as high as its highest point; fill the cells the camera did not see; split the
field into the cells near the target point and the rest. The table is a known fact of the
installation and comes in as a box.

Unseen cells lie in the shadows that objects (and the arm) cast away from the camera, which is the
side the arm comes from. The rays bound them soundly: a hidden column holds nothing above its lowest
point a ray went past (`PerceivedScene._columns`), so a shadow is at most a ramp down from its
occluder's top edge. Filled to that bound (`occlusion_fill="visibility"`), shadows block much free
space behind tall objects. So by default ("nearby") an unseen cell holds no more than the highest
seen cell within `occlusion_radius_m`, and never more than the bound: an object's hidden back is
taken to stand under its seen outline, and an object wholly hidden in a shadow is not seen. A round
object's back bulges past its seen outline (seen from 45 degrees above, a ball's outline ends 0.7 of
its radius behind its centre); what the radius and the field's one-cell conservatism do not cover
eats into the planner's safety margin. Use "visibility" where things may hide.

Imports neither MuJoCo nor the simulator: the same code perceives a real arm's scene.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from planner import HeightField, Obstacle, RobotModel
from pointing.deprojection import depth_to_points
from v2f.errors import ConfigError, PerceptionError, TargetOutsideWorkspaceError
from v2f.runtime.robot import CameraInfo, Observation
from v2f.runtime.scene import PlanningScene

# The xArm6's table: top at z = 0 in the base frame, the base standing on it.
TABLE = Obstacle("table", "box", (0.6, 0.6, 0.02), (0.35, 0.0, -0.02))
SCENE_FIELD = "perceived"  # the height field of everything but the target
TARGET_FIELD = "target"  # the height field of the cells around the target point
# Columns reach this far down into the table, so that an empty cell is a thin slab inside the
# table (which the table box already covers) rather than a flat, degenerate prism.
FIELD_FOOTING_M = 0.01
OCCLUSION_FILLS = ("nearby", "visibility")  # how cells the camera did not see are filled (PerceptionConfig)


@dataclass(frozen=True)
class PerceptionConfig:
    cell_m: float = 0.005  # side of a height-field cell (about a depth pixel's footprint on the table)
    workspace_x: tuple[float, float] = (-0.05, 0.90)  # base-frame x range the field covers (where objects stand), m
    workspace_y: tuple[float, float] = (-0.55, 0.55)  # base-frame y range, m
    max_height_m: float = 0.60  # above the table top; taller columns are clipped, unknown ones filled to it
    table: Obstacle = TABLE  # the support surface (an axis-aligned box); its top is the field's floor
    table_tolerance_m: float = 0.005  # points up to this far above the table top are the table itself
    self_filter_margin_m: float = 0.03  # robot geometry boxes grow by this; depth points inside are the robot's
    target_radius_m: float = 0.06  # cells whose centre is this close to the target point (xy) form the target
    column_step_m: float = 0.005  # height step of the evidence walked along each cell's column
    depth_tolerance_m: float = 0.005  # a ray passed (or stopped short of) a point when the depths differ by this
    # Unseen cells (module notes): "nearby" holds each to the highest seen cell within
    # `occlusion_radius_m`, within what the rays allow; "visibility" to what the rays allow.
    occlusion_fill: str = "nearby"
    occlusion_radius_m: float = 0.01  # about a pixel's footprint on the far table: the seen outline's accuracy
    overhang_tolerance_m: float = 0.02  # a point hidden this far above a seen or free one marks an overhang

    def __post_init__(self) -> None:
        lengths = {
            "cell_m": self.cell_m,
            "max_height_m": self.max_height_m,
            "column_step_m": self.column_step_m,
            "target_radius_m": self.target_radius_m,
        }
        bad = {name: value for name, value in lengths.items() if not (np.isfinite(value) and value > 0)}
        if bad:
            raise ConfigError(f"perception config: {bad} must be positive lengths (metres)")
        non_negative = (
            "table_tolerance_m",
            "self_filter_margin_m",
            "depth_tolerance_m",
            "occlusion_radius_m",
            "overhang_tolerance_m",
        )
        for name in non_negative:
            if not (np.isfinite(getattr(self, name)) and getattr(self, name) >= 0):
                raise ConfigError(f"perception config: {name} must be >= 0, got {getattr(self, name)}")
        for name in ("workspace_x", "workspace_y"):
            low, high = getattr(self, name)
            if not high - low >= self.cell_m:
                raise ConfigError(f"perception config: {name} = {(low, high)} must span at least one cell")
        if self.occlusion_fill not in OCCLUSION_FILLS:
            raise ConfigError(
                f"perception config: occlusion_fill {self.occlusion_fill!r} is unknown; use one of {OCCLUSION_FILLS}"
            )
        if self.table.shape != "box" or self.table.quaternion != (1.0, 0.0, 0.0, 0.0):
            raise ConfigError(f"perception config: the table must be an axis-aligned box, got {self.table}")

    @property
    def table_top_z(self) -> float:
        return self.table.position[2] + self.table.size[2]

    @property
    def grid_shape(self) -> tuple[int, int]:
        """(ny, nx) cells over the workspace."""
        (x0, x1), (y0, y1) = self.workspace_x, self.workspace_y
        return int(round((y1 - y0) / self.cell_m)), int(round((x1 - x0) / self.cell_m))


@dataclass(frozen=True, eq=False)
class HeightMap:
    """What stands on the table in one camera frame, before the split into target and surroundings."""

    heights: np.ndarray  # (ny, nx) m, base-frame z of each cell's top; the table top where nothing stands
    observed: np.ndarray  # (ny, nx) bool: the cell's height is its highest depth point (else it is filled)
    origin: tuple[float, float]  # base-frame xy of the corner of cell (0, 0), m; rows along +y, columns along +x
    cell_m: float
    table_top_z: float
    robot_points: int  # depth points dropped as the robot's own

    def cell_centres(self) -> np.ndarray:
        """(ny, nx, 2) base-frame xy of every cell's centre."""
        return _cell_centres(self.heights.shape, self.origin, self.cell_m)

    def height_at(self, xy: np.ndarray) -> float:
        """Height of the cell holding base-frame point `xy` (the table top outside the map)."""
        col = int(np.floor((xy[0] - self.origin[0]) / self.cell_m))
        row = int(np.floor((xy[1] - self.origin[1]) / self.cell_m))
        ny, nx = self.heights.shape
        return float(self.heights[row, col]) if 0 <= row < ny and 0 <= col < nx else self.table_top_z


class PerceivedScene:
    """`SceneModel` from the fixed camera's depth: the table, a height field of the scene and one of the target."""

    name = "perceived"

    def __init__(self, config: PerceptionConfig | None = None) -> None:
        self.config = config or PerceptionConfig()

    def planning_scene(self, obs: Observation, target_point: np.ndarray, kinematics: RobotModel) -> PlanningScene:
        return self.scene_from(self.height_map(obs, kinematics), target_point)

    def scene_from(self, height_map: HeightMap, target_point: np.ndarray | None) -> PlanningScene:
        """The table and the field split at `target_point` (base frame, m); None: no target, one field."""
        cfg = self.config
        footing = cfg.table_top_z - FIELD_FOOTING_M
        heights = height_map.heights
        if target_point is None:
            scene = HeightField(SCENE_FIELD, height_map.cell_m, heights, height_map.origin, footing)
            return PlanningScene((cfg.table, scene), None, self.name)
        point = np.asarray(target_point, dtype=float)
        if point.shape != (3,) or not np.isfinite(point).all():
            raise PerceptionError(f"target point must be 3 finite base-frame coordinates (m), got {target_point}")
        centres = height_map.cell_centres()
        near = np.linalg.norm(centres - point[:2], axis=-1) <= cfg.target_radius_m
        if not near.any():
            raise TargetOutsideWorkspaceError(
                f"target point {np.round(point, 3).tolist()} m is outside the perceived workspace "
                f"x {cfg.workspace_x}, y {cfg.workspace_y}; point at something on the table or widen the workspace"
            )
        rows, cols = np.flatnonzero(near.any(axis=1)), np.flatnonzero(near.any(axis=0))
        crop = (slice(rows[0], rows[-1] + 1), slice(cols[0], cols[-1] + 1))
        target_origin = (
            height_map.origin[0] + cols[0] * height_map.cell_m,
            height_map.origin[1] + rows[0] * height_map.cell_m,
        )
        target_heights = np.where(near, heights, height_map.table_top_z)[crop]
        surroundings = np.where(near, height_map.table_top_z, heights)
        target = HeightField(TARGET_FIELD, height_map.cell_m, target_heights, target_origin, footing)
        scene = HeightField(SCENE_FIELD, height_map.cell_m, surroundings, height_map.origin, footing)
        return PlanningScene((cfg.table, scene, target), TARGET_FIELD, self.name)

    def height_map(self, obs: Observation, kinematics: RobotModel) -> HeightMap:
        """Bin the fixed camera's depth (robot points dropped) into cells and bound the unseen ones."""
        cfg = self.config
        camera, depth = obs.fixed_camera, np.asarray(obs.depth_fixed, dtype=float)
        if camera is None:
            raise PerceptionError("the observation has no fixed camera; the perceived scene needs its RGB-D frame")
        if depth.shape != (camera.height, camera.width):
            raise PerceptionError(
                f"depth image is {depth.shape}, but the fixed camera {camera.name!r} is "
                f"{camera.height} x {camera.width}; pass the frame that camera took"
            )
        valid = np.isfinite(depth) & (depth > 0)
        if not valid.any():
            raise PerceptionError(
                "the fixed camera's depth image has no valid pixel (all 0 or NaN): no scene can be perceived; "
                "check that the depth stream is on (a render=False simulator gives blank frames)"
            )
        robot = _RobotBoxes(kinematics, obs.joints, cfg.self_filter_margin_m)
        points = depth_to_points(depth, camera.intrinsics, camera.base_from_camera)[valid]
        on_robot = robot.contain(points)
        robot_pixels = np.zeros_like(valid)
        robot_pixels[valid] = on_robot
        points = points[~on_robot]

        x0, y0 = cfg.workspace_x[0], cfg.workspace_y[0]
        ny, nx = cfg.grid_shape
        top = cfg.table_top_z
        col = np.floor((points[:, 0] - x0) / cfg.cell_m).astype(int)
        row = np.floor((points[:, 1] - y0) / cfg.cell_m).astype(int)
        inside = (col >= 0) & (col < nx) & (row >= 0) & (row < ny) & (points[:, 2] >= top - cfg.table_tolerance_m)
        if not inside.any():
            raise PerceptionError(
                f"no depth point falls on the table's workspace x {cfg.workspace_x}, y {cfg.workspace_y}: "
                "the camera looks elsewhere or its base_from_camera calibration is wrong"
            )
        highest = np.full(ny * nx, -np.inf)
        np.maximum.at(highest, row[inside] * nx + col[inside], points[inside, 2])
        highest = highest.reshape(ny, nx)
        observed = np.isfinite(highest)
        seen = self._on_table(np.where(observed, highest, top))
        view = _View(camera, depth, valid, robot_pixels, robot, cfg.depth_tolerance_m)
        centres = _cell_centres((ny, nx), (x0, y0), cfg.cell_m).reshape(-1, 2)
        first_free, overhang_top = self._columns(
            centres, seen.reshape(-1), observed.reshape(-1), points[:, 2].max(), view
        )
        first_free, overhang_top = first_free.reshape(ny, nx), overhang_top.reshape(ny, nx)
        # What the rays allow: a seen cell's highest point, an unseen cell's lowest free point (full
        # height if none), either raised to an overhang hidden above.
        covered = observed | np.isfinite(first_free)
        allowed = np.maximum(
            np.where(observed, seen, np.nan_to_num(first_free, nan=top + cfg.max_height_m)), overhang_top
        )
        if cfg.occlusion_fill == "nearby":  # and no more than what was seen around it
            nearby = _nearby_max(seen, observed, int(round(cfg.occlusion_radius_m / cfg.cell_m)))
            allowed = np.where(covered, np.minimum(allowed, np.maximum(nearby, seen)), allowed)
        heights = self._on_table(allowed)
        return HeightMap(heights, observed & (heights <= seen), (x0, y0), cfg.cell_m, top, int(on_robot.sum()))

    def _on_table(self, heights: np.ndarray) -> np.ndarray:
        """Heights clipped to the field's range; those within the table tolerance are the table top."""
        top = self.config.table_top_z
        heights = np.clip(heights, top, top + self.config.max_height_m)
        return np.where(heights <= top + self.config.table_tolerance_m, top, heights)

    def _columns(
        self, centres: np.ndarray, seen: np.ndarray, observed: np.ndarray, highest_seen: float, view: _View
    ) -> tuple[np.ndarray, np.ndarray]:
        """What the rays say about each cell's column (centres (m, 2) base-frame xy): the lowest point
        proven free above the table, for unseen cells (NaN if none), and the top of anything hidden
        over a point seen or proven free (the table top if nothing).

        A point is free when the ray through its pixel went on past it, or when it lies in the robot's
        grown boxes (the self-filter already takes that space as the robot's). On a table of objects
        without overhangs whatever an unseen column holds stays below its lowest free point: behind an
        object that is the ray grazing the object's top edge, so a shadow is at most a ramp down from
        that edge. The same table has every point above a seen or free one in view too, so a point
        hidden by the scene (a ray stopped well short of it on something not the robot) above one is
        an overhang's underside, such as a vase's lower bulge with the table seen beneath it: the
        column is filled up to the top of what hides. Rays fall away from the camera, so hidden points
        lie below `highest_seen` (the highest scene point in the frame), which ends that search early.
        Pixels without depth prove nothing.
        """
        cfg = self.config
        top = cfg.table_top_z
        first_free = np.full(len(centres), np.nan)
        overhang_top = np.full(len(centres), top)
        for level in top + cfg.table_tolerance_m + np.arange(0.0, cfg.max_height_m, cfg.column_step_m):
            searching = ~observed & np.isnan(first_free)
            active = np.flatnonzero(searching | (level <= highest_seen))
            if active.size == 0:
                break
            free, hidden = view.probe(np.column_stack([centres[active], np.full(active.size, level)]))
            first_free[active[free & searching[active]]] = level
            reference = np.where(observed[active], seen[active], first_free[active])  # NaN: still searching
            over = hidden & (level > reference + cfg.overhang_tolerance_m)
            overhang_top[active[over]] = level + cfg.column_step_m
        return first_free, overhang_top


class _View:
    """One depth frame as evidence about points in space: seen past (free), or hidden by the scene."""

    def __init__(
        self,
        camera: CameraInfo,
        depth: np.ndarray,
        valid: np.ndarray,
        robot_pixels: np.ndarray,
        robot: _RobotBoxes,
        tolerance_m: float,
    ) -> None:
        self.camera, self.depth, self.valid, self.robot_pixels, self.robot = camera, depth, valid, robot_pixels, robot
        self.tolerance_m = tolerance_m
        self.camera_from_base = np.linalg.inv(camera.base_from_camera)

    def probe(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(free, hidden) for base-frame points (n, 3), from the 2 x 2 pixels around each point's image.

        Free: the depth interpolated there is beyond the point (the ray went past it) and no pixel's
        ray stopped well short of it (it is not at an edge just behind something), or the point is in
        the robot's boxes. Hidden: every pixel's ray stopped short of it, on the scene (not the arm).
        Four pixels, not the nearest one: where the table is seen at a grazing angle, half a pixel
        moves the depth by more than the tolerance.
        """
        camera = self.camera
        in_camera = points @ self.camera_from_base[:3, :3].T + self.camera_from_base[:3, 3]
        ahead = np.flatnonzero(in_camera[:, 2] > 1e-6)
        uv = (in_camera[ahead] @ camera.intrinsics.T)[:, :2] / in_camera[ahead, 2:3]
        corner = np.floor(uv)
        in_image = ((corner >= 0) & (corner < [camera.width - 1, camera.height - 1])).all(axis=1)
        looked, corner, (fu, fv) = ahead[in_image], corner[in_image].astype(int), (uv[in_image] - corner[in_image]).T
        cols = corner[:, :1] + np.array([0, 1, 0, 1])  # (k, 4): the 2 x 2 pixels
        rows = corner[:, 1:] + np.array([0, 0, 1, 1])
        weights = np.stack([(1 - fu) * (1 - fv), fu * (1 - fv), (1 - fu) * fv, fu * fv], axis=1)
        measured, expected = self.depth[rows, cols], in_camera[looked, 2:3]
        usable = self.valid[rows, cols].all(axis=1)
        interpolated = (weights * measured).sum(axis=1, keepdims=True)
        passed, hidden = np.zeros(len(points), dtype=bool), np.zeros(len(points), dtype=bool)
        passed[looked] = (
            usable
            & (interpolated > expected + self.tolerance_m)[:, 0]
            & (measured > expected - self.tolerance_m).all(axis=1)
        )
        by_scene = usable & ~self.robot_pixels[rows, cols].any(axis=1)
        hidden[looked] = by_scene & (measured < expected - self.tolerance_m).all(axis=1)
        return passed | self.robot.contain(points), hidden


def _nearby_max(heights: np.ndarray, known: np.ndarray, radius_cells: int) -> np.ndarray:
    """Per cell, the highest known cell whose centre is within `radius_cells` of it (-inf where none is)."""
    known_heights = np.where(known, heights, -np.inf)
    ny, nx = heights.shape
    r = radius_cells
    padded = np.pad(known_heights, r, constant_values=-np.inf)
    offsets = [(dy, dx) for dy in range(-r, r + 1) for dx in range(-r, r + 1) if dy * dy + dx * dx <= r * r]
    return np.max([padded[r + dy : r + dy + ny, r + dx : r + dx + nx] for dy, dx in offsets], axis=0)


def _cell_centres(shape: tuple[int, int], origin: tuple[float, float], cell_m: float) -> np.ndarray:
    """(ny, nx, 2) base-frame xy of the centres of a grid's cells (rows along +y, columns along +x)."""
    rows, cols = np.mgrid[0 : shape[0], 0 : shape[1]]
    return np.stack([origin[0] + (cols + 0.5) * cell_m, origin[1] + (rows + 0.5) * cell_m], axis=-1)


class _RobotBoxes:
    """The robot's collision geometry at `joints` as oriented boxes (each piece's bounding box), grown by `margin_m`.

    Boxes, not the shapes themselves: a point test against a dozen boxes is a few array operations
    for a whole depth image, and the margin swallows the boxes' slack around capsules and cylinders.
    """

    def __init__(self, kinematics: RobotModel, joints: np.ndarray, margin_m: float) -> None:
        model, geometry = kinematics.model, kinematics.collision_model
        q = np.asarray(joints, dtype=float)
        if q.shape != (model.nq,) or not np.isfinite(q).all():
            raise PerceptionError(f"observed joints must be {model.nq} finite values (rad), got {joints}")
        data, geometry_data = model.createData(), pin.GeometryData(geometry)
        pin.updateGeometryPlacements(model, data, geometry, geometry_data, q)
        rotations, centres, half_sizes = [], [], []
        for index, obj in enumerate(geometry.geometryObjects):
            obj.geometry.computeLocalAABB()
            low, high = np.asarray(obj.geometry.aabb_local.min_), np.asarray(obj.geometry.aabb_local.max_)
            placement = geometry_data.oMg[index]
            rotations.append(placement.rotation)
            centres.append(placement.rotation @ ((low + high) / 2) + placement.translation)
            half_sizes.append((high - low) / 2 + margin_m)
        self.rotations = np.array(rotations)  # (g, 3, 3) box axes (columns), base frame
        self.centres = np.array(centres)  # (g, 3) m, base frame
        self.half_sizes = np.array(half_sizes)  # (g, 3) m
        reach = np.abs(self.rotations) @ self.half_sizes[:, :, None]  # (g, 3, 1) axis-aligned half extents
        self.low, self.high = (self.centres - reach[..., 0]).min(0), (self.centres + reach[..., 0]).max(0)

    def contain(self, points: np.ndarray) -> np.ndarray:
        """(n,) bool: which base-frame points (n, 3) lie inside any box."""
        inside = np.zeros(len(points), dtype=bool)
        near = np.flatnonzero(((points >= self.low) & (points <= self.high)).all(axis=1))  # a quick cull first
        for rotation, centre, half in zip(self.rotations, self.centres, self.half_sizes, strict=True):
            local = (points[near] - centre) @ rotation  # coordinates along the box axes
            inside[near] |= (np.abs(local) <= half).all(axis=1)
        return inside

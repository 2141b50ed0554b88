"""Collision checking with coal through Pinocchio: arm and tool against themselves and the scene.

Pairs: every moving robot geometry against every obstacle, and robot geometries against each
other unless they hang on the same joint or on adjacent joints (those touch by construction).
Geometry fixed to the base is never paired with obstacles: neither moves, so the answer would not
depend on the configuration (the base stands on the table).

Margins: a pair is in collision when its distance is below its margin: `safety_margin_m` for
obstacles, `self_margin_m` between robot parts, and `target_margin_m` for the obstacles named as
targets (the one being approached: the tool must reach its standoff distance from it; and one
the arm is leaving, which it may be closer to than the safety margin).

Motions are checked at discrete configurations spaced so that no point of the robot moves more
than twice the smallest margin between checks. Each check proves a distance of at least the
margin, so the whole motion stays at least margin - step/2 >= 0 away: the check is conservative,
not sampled-and-hoped. The displacement bound per joint is `displacement_radii` (m/rad).
"""

from __future__ import annotations

import itertools
from collections.abc import Iterable, Sequence
from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from planner.errors import PlannerError
from planner.robot import RobotModel
from planner.scene import SceneObstacle


@dataclass(frozen=True)
class CollisionMargins:
    safety_margin_m: float = 0.01  # arm and tool vs obstacles
    self_margin_m: float = 0.01  # robot part vs robot part
    target_margin_m: float = 0.005  # arm and tool vs the obstacle being approached

    def __post_init__(self) -> None:
        if min(self.safety_margin_m, self.self_margin_m, self.target_margin_m) <= 0:
            raise PlannerError(
                f"collision margins must be > 0 (the motion check's guarantee needs them), got {self}; "
                "use a small value such as 0.002 instead of 0"
            )


class CollisionChecker:
    """Answers "is this configuration / straight joint motion free?" for one robot and one scene."""

    def __init__(
        self, robot: RobotModel, obstacles: Sequence[SceneObstacle], margins: CollisionMargins | None = None
    ) -> None:
        self.robot = robot
        self.margins = margins or CollisionMargins()
        self.model = robot.model
        self.data = robot.model.createData()
        self.geometry = pin.GeometryModel(robot.collision_model)  # a copy: obstacles are added to it
        names = [obstacle.name for obstacle in obstacles]
        robot_names = {g.name for g in self.geometry.geometryObjects}
        clashes = sorted({n for n in names if names.count(n) > 1} | (robot_names & set(names)))
        if clashes:
            raise PlannerError(f"obstacle names must be unique and differ from robot geometry names: {clashes}")
        self.obstacles = tuple(obstacles)
        self.robot_geometries = list(range(self.geometry.ngeoms))
        self.obstacle_geometries = {}
        for obstacle in self.obstacles:
            geometry = pin.GeometryObject(obstacle.name, 0, 0, obstacle.placement(), obstacle.collision_geometry())
            self.obstacle_geometries[obstacle.name] = self.geometry.addGeometryObject(geometry)
        self._pair_kind: list[str] = []  # "self" or the obstacle's name
        self._add_pairs()
        self.geometry_data = pin.GeometryData(self.geometry)
        self.targets: frozenset[str] = frozenset()
        self._apply_margins()
        self.displacement_radii = self._displacement_radii()

    # -- set-up --------------------------------------------------------------------------------

    def _add_pairs(self) -> None:
        parents = self.model.parents
        joint_of = [self.geometry.geometryObjects[i].parentJoint for i in self.robot_geometries]
        for a in self.robot_geometries:
            for b in self.robot_geometries[a + 1 :]:
                ja, jb = joint_of[a], joint_of[b]
                if ja == jb or parents[ja] == jb or parents[jb] == ja:
                    continue
                self.geometry.addCollisionPair(pin.CollisionPair(a, b))
                self._pair_kind.append("self")
        for name, index in self.obstacle_geometries.items():
            for a in self.robot_geometries:
                if joint_of[a] == 0:
                    continue
                self.geometry.addCollisionPair(pin.CollisionPair(a, index))
                self._pair_kind.append(name)

    def _apply_margins(self) -> None:
        m = self.margins
        for k, kind in enumerate(self._pair_kind):
            if kind == "self":
                margin = m.self_margin_m
            elif kind in self.targets:
                margin = m.target_margin_m
            else:
                margin = m.safety_margin_m
            self.geometry_data.collisionRequests[k].security_margin = margin

    def _displacement_radii(self) -> np.ndarray:
        """Per joint i, a bound on the distance from joint i of any robot point it moves (m/rad).

        A joint-space step dq moves no robot point further than sum_i |dq_i| radii_i (a rotation
        by dq about an axis moves a point at distance r along an arc of length r |dq|).
        """
        model = self.model
        radii = np.zeros(model.nq)
        for index in self.robot_geometries:
            obj = self.geometry.geometryObjects[index]
            if obj.parentJoint == 0:
                continue
            shape = obj.geometry
            shape.computeLocalAABB()
            reach = np.linalg.norm(obj.placement.translation) + np.linalg.norm(shape.aabb_center) + shape.aabb_radius
            joint = obj.parentJoint
            while joint > 0:  # walk up the chain, adding each link's length
                radii[model.joints[joint].idx_q] = max(radii[model.joints[joint].idx_q], reach)
                reach += np.linalg.norm(model.jointPlacements[joint].translation)
                joint = model.parents[joint]
        return radii

    # -- queries ---------------------------------------------------------------------------------

    def set_target(self, names: Iterable[str] = ()) -> None:
        """Name the obstacles being approached or left (they get `target_margin_m`); () for none."""
        names = frozenset(names)
        unknown = sorted(names - set(self.obstacle_geometries))
        if unknown:
            scene = ", ".join(self.obstacle_geometries)
            raise PlannerError(f"target object(s) {', '.join(unknown)} not in the scene; obstacles: {scene}")
        if names != self.targets:
            self.targets = names
            self._apply_margins()

    @property
    def motion_step_m(self) -> float:
        """Largest robot-point displacement between two checks of a motion (2x the smallest margin in use)."""
        m = self.margins
        in_use = [m.safety_margin_m, m.self_margin_m] + ([m.target_margin_m] if self.targets else [])
        return 2.0 * min(in_use)

    def is_free(self, q: np.ndarray) -> bool:
        return not pin.computeCollisions(self.model, self.data, self.geometry, self.geometry_data, q, True)

    def colliding_pairs(self, q: np.ndarray) -> list[tuple[str, str]]:
        """Names of every pair closer than its margin at `q` (robot part first)."""
        pin.computeCollisions(self.model, self.data, self.geometry, self.geometry_data, q, False)
        objects = self.geometry.geometryObjects
        return [
            (objects[pair.first].name, objects[pair.second].name)
            for pair, result in zip(self.geometry.collisionPairs, self.geometry_data.collisionResults, strict=True)
            if result.isCollision()
        ]

    def describe_collisions(self, q: np.ndarray) -> str:
        pairs = self.colliding_pairs(q)
        shown = ", ".join(f"{a} with {b}" for a, b in pairs[:4])
        return shown + (f" and {len(pairs) - 4} more" if len(pairs) > 4 else "")

    def motion_checks(self, qa: np.ndarray, qb: np.ndarray, step_m: float | None = None) -> int:
        """How many configurations `motion_is_free` checks for the straight motion qa -> qb."""
        length = float(np.abs(np.asarray(qb) - np.asarray(qa)) @ self.displacement_radii)
        return max(1, int(np.ceil(length / (step_m or self.motion_step_m))))

    def motion_is_free(self, qa: np.ndarray, qb: np.ndarray, step_m: float | None = None) -> bool:
        """Whether the straight joint motion from `qa` (assumed free) to `qb` keeps every margin.

        With the default `step_m` (`motion_step_m`) the answer is conservative (see the module
        notes); a larger step is a quicker, sampled check that can miss thin obstacles.
        """
        qa, qb = np.asarray(qa, dtype=float), np.asarray(qb, dtype=float)
        n = self.motion_checks(qa, qb, step_m)
        if not self.is_free(qb):
            return False
        # Coarse to fine (bisection order) so a blocked motion is usually rejected in a few checks.
        return all(self.is_free(qa + (qb - qa) * (k / n)) for k in _bisection_order(n))

    def path_is_free(self, waypoints: np.ndarray) -> bool:
        return self.is_free(waypoints[0]) and all(self.motion_is_free(a, b) for a, b in itertools.pairwise(waypoints))


def _bisection_order(n: int) -> list[int]:
    """1 .. n-1 ordered midpoint first, then quarter points, ... (every index exactly once)."""
    order, seen, queue = [], set(), [(0, n)]
    while queue:
        next_queue = []
        for lo, hi in queue:
            mid = (lo + hi) // 2
            if lo < mid < hi and mid not in seen:
                seen.add(mid)
                order.append(mid)
            if hi - lo > 1:
                next_queue += [(lo, mid), (mid, hi)]
        queue = next_queue
    return order

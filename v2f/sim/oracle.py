"""What only the simulator knows, offered to the runtime by name: the ground-truth pointer, the exact
scene for the planner, and the task monitor as the episode's judge.

None of these is used unless asked for: `v2f run --pointer oracle`, `--scene oracle`; the judge is
how simulated episodes are scored (a real run has a person or a sensor for that).
"""

from __future__ import annotations

import mujoco
import numpy as np

from planner import Obstacle, RobotModel
from pointing.deprojection import project_points
from pointing.records import Pixel
from v2f.runtime.robot import CameraInfo, Observation
from v2f.runtime.scene import PlanningScene
from v2f.sim.model import SceneObject
from v2f.sim.planning import scene_obstacles
from v2f.sim.robot import SimRobot
from v2f.sim.tasks import Monitor, TaskInstance


class OraclePointer:
    """Points at the ground-truth keypoint of a simulated scene: the pointing upper bound, for
    evaluating the rest of the system apart from pointing errors."""

    def __init__(self, instance: TaskInstance, camera: CameraInfo) -> None:
        ((self.u, self.v),) = project_points(instance.keypoint[None], camera.intrinsics, camera.base_from_camera)

    def point(self, image: np.ndarray, instruction: str) -> list[Pixel]:
        return [Pixel(float(self.u), float(self.v))]


def scene_objects(robot: SimRobot) -> tuple[SceneObject, ...]:
    """Every colliding scene primitive of the compiled world (hook-built parts included), where it is now."""
    model, data = robot.model, robot.data
    shapes = {
        int(mujoco.mjtGeom.mjGEOM_BOX): "box",
        int(mujoco.mjtGeom.mjGEOM_CYLINDER): "cylinder",
        int(mujoco.mjtGeom.mjGEOM_SPHERE): "sphere",
        int(mujoco.mjtGeom.mjGEOM_CAPSULE): "capsule",
    }
    objects = []
    for g in range(model.ngeom):
        kind = int(model.geom_type[g])
        if model.geom_contype[g] != 1 or kind not in shapes or model.geom(g).name == "table":
            continue
        size = {"box": 3, "cylinder": 2, "sphere": 1, "capsule": 2}[shapes[kind]]
        quat = np.empty(4)
        mujoco.mju_mat2Quat(quat, data.geom_xmat[g])
        objects.append(
            SceneObject(
                model.geom(g).name or f"geom{g}",
                shapes[kind],
                tuple(float(s) for s in model.geom_size[g][:size]),
                tuple(float(p) for p in data.geom_xpos[g]),
                tuple(float(q) for q in quat),
            )
        )
    return tuple(objects)


class OracleScene:
    """The simulator's exact obstacle geometry (and the table); the target is the primitive nearest
    the target point. An upper bound for the perceived scene."""

    name = "oracle"

    def __init__(self, robot: SimRobot) -> None:
        self.robot = robot

    def planning_scene(self, obs: Observation, target_point: np.ndarray, kinematics: RobotModel) -> PlanningScene:
        objects = scene_objects(self.robot)
        obstacles: tuple[Obstacle, ...] = scene_obstacles(objects)
        target = min(objects, key=lambda o: np.linalg.norm(np.array(o.position) - target_point)).name
        return PlanningScene(obstacles, target, self.name)


class MonitorJudge:
    """A task's `Monitor` (which reads MuJoCo's state) as the runtime's `Judge`."""

    def __init__(self, monitor: Monitor, robot: SimRobot) -> None:
        self.monitor, self.robot = monitor, robot

    def update(self, obs: Observation) -> None:
        self.monitor.update(self.robot.data, obs.wrench_tcp)

    def success(self) -> bool:
        return bool(self.monitor.success())

    def summary(self) -> dict[str, float]:
        return self.monitor.summary()

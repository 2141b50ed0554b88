"""The Vision-to-Force handover: point, deproject, plan, approach; hand over; let the policy feel.

Stages: Approach (the pointer finds the contact keypoint in the fixed camera image, the pixel is
deprojected to a base-frame waypoint and surface normal, the planner brings the tool to a standoff
pose along the normal) -> Handover (strictly positional: pose error under thresholds and speed
near zero; the F/T sensor is re-tared and the handover frame fixed) -> Interaction (the contact
policy closed loop in that frame, 32 of every 64 predicted steps executed) -> Done or Failed,
with the reason. A force guard stops and retreats within one control step when the measured
force exceeds the task's limit; a watchdog compares predicted and measured force.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from enum import StrEnum
from pathlib import Path

import numpy as np

from planner.errors import NoPathError, PlannerError, StartInCollisionError, TargetInCollisionError
from pointing.deprojection import deproject_waypoint, flat_top
from pointing.errors import PointingError
from v2f.errors import CommandError, ConfigError
from v2f.geometry import Pose, rotation_error
from v2f.sim.planning import motion_planner
from v2f.evaluation.policy_eval import chunk_command, to_policy_observation
from v2f.runtime.recording import EpisodeRecorder
from v2f.runtime.robot import Observation
from v2f.sim.episode import TIMEOUT_REASON, force_statistic
from v2f.sim.model import SceneObject
from v2f.sim.robot import SimConfig, SimRobot
from v2f.sim.tasks import Task, TaskInstance
from v2f.sim.tasks.expert import tool_orientation

# Words that name a task, checked in this order ("plug the usb into the port" is `insert`).
TASK_WORDS = (
    ("insert", ("usb",)),
    ("plug", ("plug", "socket", "outlet")),
    ("stamp", ("stamp",)),
    ("press", ("press", "pump", "bottle")),
    ("clean_vase", ("vase",)),
    ("clean_whiteboard", ("whiteboard", "board")),
)


class Stage(StrEnum):
    APPROACH = "approach"
    HANDOVER = "handover"
    INTERACTION = "interaction"
    DONE = "done"
    FAILED = "failed"


@dataclass(frozen=True)
class V2FConfig:
    standoff_m: float = 0.035  # approach pose distance from the waypoint along the normal
    position_tolerance_m: float = 0.004  # handover criterion
    orientation_tolerance_rad: float = 0.05
    speed_tolerance_m_s: float = 0.01
    settle_timeout_s: float = 3.0
    interaction_timeout_s: float | None = None  # default: the task's episode time
    force_limit_n: float | None = None  # default: the task's limit
    retreat_m: float = 0.03
    watchdog_error_n: float = 20.0  # |predicted - measured| force that is logged as a warning
    watchdog_stops: bool = False  # ... and, if set, ends the episode


@dataclass
class RunResult:
    success: bool
    reason: str
    stage: str
    pixel: tuple[float, float] | None = None
    waypoint: list[float] | None = None
    normal: list[float] | None = None
    approach_yaw_rad: float | None = None  # tool yaw of the approach pose about the normal
    stage_seconds: dict[str, float] = field(default_factory=dict)
    planning_ms: float | None = None
    peak_force_n: float = 0.0
    force_statistic_n: float = 0.0
    rrd: str | None = None
    watchdog_warnings: int = 0
    task_summary: dict[str, float] = field(default_factory=dict)  # the task monitor's figures at the end

    def to_json(self) -> dict:
        return {
            "success": self.success,
            "reason": self.reason,
            "stage": self.stage,
            "pixel": self.pixel,
            "waypoint": self.waypoint,
            "normal": self.normal,
            "approach_yaw_rad": self.approach_yaw_rad,
            "stage_seconds": self.stage_seconds,
            "planning_ms": self.planning_ms,
            "peak_force_n": self.peak_force_n,
            "force_statistic_n": self.force_statistic_n,
            "rrd": self.rrd,
            "watchdog_warnings": self.watchdog_warnings,
            "task_summary": self.task_summary,
        }


def task_from_instruction(instruction: str) -> str:
    words = instruction.lower().replace(",", " ").replace("'", " ").split()
    for task, keys in TASK_WORDS:
        if any(key in words or f"{key}s" in words for key in keys):
            return task
    raise ConfigError(
        f"cannot tell the task from {instruction!r}: name the object (bottle, stamp, plug, usb, whiteboard, vase) "
        "or pass --task"
    )


class OraclePointer:
    """Points at the ground-truth keypoint of a simulated scene: the pointing upper bound, for
    evaluating the rest of the system apart from pointing errors."""

    def __init__(self, instance: TaskInstance, camera) -> None:
        from pointing.deprojection import project_points

        ((self.u, self.v),) = project_points(instance.keypoint[None], camera.intrinsics, camera.base_from_camera)

    def point(self, image: np.ndarray, instruction: str):
        from pointing.records import Pixel

        return [Pixel(float(self.u), float(self.v))]


def scene_objects(robot: SimRobot) -> tuple[SceneObject, ...]:
    """Every colliding scene primitive of the compiled world (hook-built parts included), for the planner."""
    import mujoco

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


class V2FEpisode:
    """One episode of the full system on the simulated robot."""

    def __init__(
        self,
        task: Task,
        instance: TaskInstance,
        pointer,
        policy,
        config: V2FConfig | None = None,
        rrd: str | Path | None = None,
        seed: int = 0,
    ) -> None:
        self.task, self.instance, self.pointer, self.policy = task, instance, pointer, policy
        self.config = config or V2FConfig()
        self.rrd = Path(rrd) if rrd else None
        self.seed = seed

    def run(self, instruction: str | None = None) -> RunResult:
        instruction = instruction or self.instance.instruction
        sim = SimConfig(world=self.instance.world(), scene_hook=lambda spec: self.task.build(spec, self.instance))
        robot = SimRobot(sim)
        recorder = EpisodeRecorder(self.rrd) if self.rrd else None
        self._robot, self._recorder, self._step = robot, recorder, 0
        self._monitor = self.task.monitor(robot.model, self.instance)
        self._wrenches: list[np.ndarray] = []
        result = RunResult(False, "", Stage.APPROACH.value, rrd=str(self.rrd) if self.rrd else None)
        try:
            obs = robot.reset(seed=self.seed)
            self._log(obs)
            self._stage(f"instruction: {instruction!r}; task {self.task.name}")
            obs = self._approach(obs, instruction, result)
            if obs is not None:
                obs = self._handover(obs, result)
            if obs is not None:
                self._interaction(obs, result)
        finally:
            result.peak_force_n = float(max((np.linalg.norm(w[:3]) for w in self._wrenches), default=0.0))
            result.force_statistic_n = force_statistic(self.task, np.array(self._wrenches)) if self._wrenches else 0.0
            result.task_summary = self._monitor.summary()
            self._stage(f"{result.stage}: {result.reason}", level="INFO" if result.success else "WARN")
            if recorder:
                recorder.close()
            robot.close()
        return result

    # -- stages ----------------------------------------------------------------------------------

    def _approach(self, obs: Observation, instruction: str, result: RunResult) -> Observation | None:
        began = time.perf_counter()
        camera = obs.fixed_camera
        pointer = self.pointer or OraclePointer(self.instance, camera)
        try:
            pixel = pointer.point(obs.rgb_fixed, instruction)[0]
        except PointingError as error:
            return self._fail(result, f"no point found: {error}", began, Stage.APPROACH)
        yaw_offset = self.task.flat_top_yaw_offset_rad
        try:
            if yaw_offset is None:
                waypoint = deproject_waypoint(pixel, obs.depth_fixed, camera.intrinsics, camera.base_from_camera)
                position, normal, yaw = waypoint.position, waypoint.normal, 0.0
            else:  # the tool lines up with the target's top face, read from depth
                top = flat_top(obs.depth_fixed, pixel.u, pixel.v, camera.intrinsics, camera.base_from_camera)
                position, normal, yaw = top.position, top.normal, top.yaw + yaw_offset
        except PointingError as error:
            return self._fail(result, f"no point found: {error}", began, Stage.APPROACH)
        normal = normal if normal[2] > 0.5 else np.array([0.0, 0.0, 1.0])
        result.pixel, result.waypoint, result.normal = (pixel.u, pixel.v), position.tolist(), normal.tolist()
        result.approach_yaw_rad = float(yaw)
        if self._recorder:
            self._recorder.scene(obs)
            self._recorder.pointing((pixel.u, pixel.v), position, normal)
        self._stage(
            f"pointed at pixel ({pixel.u:.1f}, {pixel.v:.1f}) -> waypoint {np.round(position, 3).tolist()} m, "
            f"tool yaw {np.degrees(yaw):.1f} deg"
        )
        goal = Pose(position + normal * self.config.standoff_m, tool_orientation(normal, yaw))
        objects = scene_objects(self._robot)
        target = min(objects, key=lambda o: np.linalg.norm(np.array(o.position) - position)).name
        try:
            planner = motion_planner(self.instance.tool, objects)
            plan = planner.plan(self._robot.joints, goal.as_matrix(), seed=self.seed, target_object=target)
        except (TargetInCollisionError, StartInCollisionError, NoPathError) as error:
            return self._fail(result, f"planning failure: {error}", began, Stage.APPROACH)
        except PlannerError as error:
            return self._fail(result, f"unreachable waypoint: {error}", began, Stage.APPROACH)
        result.planning_ms = plan.timings.total_ms
        if self._recorder:
            tcp = np.array([planner.robot.frame_pose(q)[:3, 3] for q in plan.trajectory.positions])
            self._recorder.planned_path(tcp)
        self._stage(f"planned {plan.trajectory.duration_s:.2f} s in {plan.timings.total_ms:.0f} ms")
        self._robot.command_gripper(self.task.approach_gripper)
        for q in plan.trajectory.positions[1:]:
            self._robot.command_joints(q)
            obs = self._advance()
            if self._guard(obs, result, normal):
                return None
        result.stage_seconds["approach"] = time.perf_counter() - began
        self._goal, self._normal = goal, normal
        return obs

    def _handover(self, obs: Observation, result: RunResult) -> Observation | None:
        began = time.perf_counter()
        cfg = self.config
        self._robot.command_tcp_pose(self._goal)
        for _ in range(int(cfg.settle_timeout_s * self._robot.control_hz)):
            position_error = np.linalg.norm(obs.tcp_pose.position - self._goal.position)
            angle_error = np.linalg.norm(rotation_error(self._goal.rotation, obs.tcp_pose.rotation))
            speed = np.linalg.norm(obs.tcp_velocity[:3])
            if (
                position_error < cfg.position_tolerance_m
                and angle_error < cfg.orientation_tolerance_rad
                and (speed < cfg.speed_tolerance_m_s)
            ):
                # Re-tare at handover: the policy was trained on signals tared at this moment.
                self._robot.tare()
                obs = self._advance()
                result.stage_seconds["handover"] = time.perf_counter() - began
                self._stage(
                    f"handover at {np.round(obs.tcp_pose.position, 3).tolist()} m "
                    f"(error {1000 * position_error:.1f} mm, {np.degrees(angle_error):.1f} deg)"
                )
                return obs
            obs = self._advance()
        return self._fail(result, "timeout: the arm did not settle at the approach pose", began, Stage.HANDOVER)

    def _interaction(self, obs: Observation, result: RunResult) -> None:
        began = time.perf_counter()
        cfg = self.config
        limit_s = cfg.interaction_timeout_s or self.task.episode_seconds
        steps_left = int(limit_s * self._robot.control_hz)
        self.policy.reset(handover_pose=obs.tcp_pose.as_vector())
        execute = self.policy.config.action_execute
        while steps_left > 0:
            chunk = self.policy.predict_chunk(to_policy_observation(obs))
            for k in range(min(execute, steps_left)):
                if k:
                    self.policy.observe(to_policy_observation(obs))
                predicted = chunk.forces[k] if chunk.forces is not None else None
                command = chunk_command(chunk, k, obs)
                try:
                    self._robot.command_tcp_pose(command.target)
                    self._robot.command_gripper(command.gripper)
                except CommandError as error:
                    self._fail(result, f"policy command rejected: {error}", began, Stage.INTERACTION)
                    return
                obs = self._advance(predicted)
                steps_left -= 1
                if self._guard(obs, result, self._normal):
                    result.stage_seconds["interaction"] = time.perf_counter() - began
                    return
                if predicted is not None and np.linalg.norm(predicted[:3] - obs.wrench_tcp[:3]) > cfg.watchdog_error_n:
                    result.watchdog_warnings += 1
                    self._stage(
                        f"watchdog: predicted {np.round(predicted[:3], 1).tolist()} N vs measured "
                        f"{np.round(obs.wrench_tcp[:3], 1).tolist()} N",
                        level="WARN",
                    )
                    if cfg.watchdog_stops:
                        self._fail(
                            result, "force watchdog: prediction and measurement disagree", began, Stage.INTERACTION
                        )
                        return
                if self._monitor.success():
                    result.success, result.stage, result.reason = True, Stage.DONE.value, "task completed"
                    result.stage_seconds["interaction"] = time.perf_counter() - began
                    return
        self._fail(result, TIMEOUT_REASON, began, Stage.INTERACTION)

    # -- plumbing ----------------------------------------------------------------------------------

    def _guard(self, obs: Observation, result: RunResult, normal: np.ndarray) -> bool:
        """Force guard: beyond the limit, retreat along the normal at once and fail."""
        limit = self.config.force_limit_n or self.task.force_limit_n
        force = float(np.linalg.norm(obs.wrench_tcp[:3]))
        if force <= limit:
            return False
        retreat = Pose(obs.tcp_pose.position + normal * self.config.retreat_m, obs.tcp_pose.quaternion)
        self._robot.command_tcp_pose(retreat)
        for _ in range(10):
            self._advance()
        result.success, result.stage = False, Stage.FAILED.value
        retreat_cm = 100 * self.config.retreat_m
        result.reason = f"force limit: {force:.1f} N exceeded {limit:.0f} N; retreated {retreat_cm:.0f} cm"
        return True

    def _advance(self, predicted_force: np.ndarray | None = None) -> Observation:
        self._robot.step()
        self._step += 1
        self._monitor.update(self._robot.data, self._robot.ft.read())
        obs = self._robot.observe()
        self._log(obs, predicted_force)
        return obs

    def _log(self, obs: Observation, predicted_force: np.ndarray | None = None) -> None:
        self._wrenches.append(obs.wrench_tcp)
        if self._recorder:
            self._recorder.set_step(self._step, obs.time_s)
            self._recorder.observation(obs, predicted_force)

    def _stage(self, text: str, level: str = "INFO") -> None:
        if self._recorder:
            self._recorder.stage(text, level)

    def _fail(self, result: RunResult, reason: str, began: float, stage: Stage) -> None:
        result.success, result.reason, result.stage = False, reason, Stage.FAILED.value
        result.stage_seconds[stage.value] = time.perf_counter() - began
        return None

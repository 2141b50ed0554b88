"""The Vision-to-Force handover: point, deproject, plan, approach; hand over; let the policy feel.

Stages: Approach (the pointer finds the contact keypoint in the fixed camera image, the pixel is
deprojected to a base-frame waypoint and surface normal, the planner brings the tool to a standoff
pose along the normal among the obstacles the scene model gives) -> Handover (strictly
positional: pose error under thresholds and speed near zero; the F/T sensor is re-tared and the
handover frame fixed) -> Interaction (the contact policy closed loop in that frame) -> Done or
Failed, with the reason. Every stage runs through the one `ControlLoop`; a force guard stops and
retreats within one control step when the measured force exceeds the task's limit; a watchdog
compares predicted and measured force.

`V2FEpisode` talks to a `Robot` only: what only a simulator knows (the success judge, the exact
scene, the ground-truth pointer) comes in through its arguments.
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass, field
from enum import StrEnum
from pathlib import Path

import numpy as np

from planner import MotionPlanner, PlannerConfig
from planner.errors import NoPathError, PlannerError, StartInCollisionError, TargetInCollisionError
from pointing.deprojection import deproject_waypoint, flat_top
from pointing.errors import BackendError, NoPointError, PointingError
from v2f.errors import ConfigError, TargetOutsideWorkspaceError, V2FError
from v2f.geometry import Pose, tool_orientation
from v2f.runtime.controllers import JointTrajectoryController, SettleController, SettleTolerances
from v2f.runtime.loop import ControlLoop, ForceGuard, Judge, force_statistic
from v2f.runtime.policy import Execution, PolicyController
from v2f.runtime.recording import EpisodeRecorder
from v2f.runtime.robot import Observation, Robot
from v2f.runtime.scene import SceneModel
from v2f.runtime.task import TaskSpec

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
    planner: PlannerConfig = field(default_factory=PlannerConfig)
    execution: Execution = field(default_factory=Execution)  # how the policy's prediction time is spent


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
    task_summary: dict[str, float] = field(default_factory=dict)  # the judge's figures at the end
    scene: str | None = None  # where the planner's obstacles came from: "perceived" or "oracle"
    execution: dict = field(default_factory=dict)  # how the policy's chunks ran (`ExecutionStats.to_json`)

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
            "scene": self.scene,
            "execution": self.execution,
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


class V2FEpisode:
    """One episode of the full system on any `Robot`.

    `pointer` finds the contact pixel (`point(image, instruction) -> [Pixel, ...]`), `policy` is
    the interaction-mode contact policy, `scene` gives the planner's obstacles, `judge` says
    whether the task succeeded, `task` holds the task's tool, limits and approach. The robot is
    reset (to its home pose) at the start of `run` and left open: its owner closes it.
    """

    def __init__(
        self,
        robot: Robot,
        pointer,
        policy,
        scene: SceneModel,
        judge: Judge,
        task: TaskSpec,
        config: V2FConfig | None = None,
        rrd: str | Path | None = None,
        seed: int = 0,
    ) -> None:
        if pointer is None:
            raise ConfigError(
                "V2FEpisode needs a pointer: a keypoint head, a VLM backend, or (in simulation) the oracle asked "
                "for by name (v2f.sim.oracle.OraclePointer, `--pointer oracle`)"
            )
        self.robot, self.pointer, self.policy, self.scene, self.judge = robot, pointer, policy, scene, judge
        self.task = task
        self.config = config or V2FConfig()
        self.rrd = Path(rrd) if rrd else None
        self.seed = seed

    def run(self, instruction: str) -> RunResult:
        recorder = EpisodeRecorder(self.rrd, arm=self.robot.kinematic_model()) if self.rrd else None
        self._recorder, self._policy_controller = recorder, None
        loop = ControlLoop(self.robot, self.judge, on_observation=[self._log])
        self._loop = loop
        result = RunResult(False, "", Stage.APPROACH.value, rrd=str(self.rrd) if self.rrd else None)
        result.scene = self.scene.name
        try:
            obs = loop.start(self.robot.reset(seed=self.seed))
            self._stage(f"instruction: {instruction!r}; task {self.task.name}; scene {self.scene.name}")
            obs = self._approach(obs, instruction, result)
            if obs is not None:
                obs = self._handover(obs, result)
            if obs is not None:
                self._interaction(obs, result)
        finally:
            wrenches = np.array(loop.wrenches)
            result.peak_force_n = float(np.linalg.norm(wrenches[:, :3], axis=1).max()) if len(wrenches) else 0.0
            result.force_statistic_n = force_statistic(self.task.force_statistic, wrenches)
            result.task_summary = self.judge.summary()
            self._stage(f"{result.stage}: {result.reason}", level="INFO" if result.success else "WARN")
            if recorder:
                recorder.close()
        return result

    # -- stages ----------------------------------------------------------------------------------

    def _guard(self, direction: np.ndarray | None) -> ForceGuard:
        limit = self.config.force_limit_n or self.task.force_limit_n
        return ForceGuard(limit, self.config.retreat_m, direction=direction)

    def _approach(self, obs: Observation, instruction: str, result: RunResult) -> Observation | None:
        began = time.perf_counter()
        camera = obs.fixed_camera
        try:
            pixel = self.pointer.point(obs.rgb_fixed, instruction)[0]
        except NoPointError as error:  # a well-formed answer with no point: the pointer sees no such object
            return self._fail(result, f"no such object: {error}", began, Stage.APPROACH)
        except BackendError:  # a pointer server that refuses or went away: the setup's fault, not this episode's
            raise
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
        kinematics = self.robot.kinematic_model()
        try:
            scene = self.scene.planning_scene(obs, position, kinematics)
        except TargetOutsideWorkspaceError as error:
            return self._fail(result, f"unreachable waypoint: {error}", began, Stage.APPROACH)
        except V2FError as error:
            return self._fail(result, f"no scene: {error}", began, Stage.APPROACH)
        try:
            planner = MotionPlanner(kinematics, scene.obstacles, self.config.planner)
            plan = planner.plan(obs.joints, goal.as_matrix(), seed=self.seed, target_object=scene.target)
        except (TargetInCollisionError, StartInCollisionError, NoPathError) as error:
            return self._fail(result, f"planning failure: {error}", began, Stage.APPROACH)
        except PlannerError as error:
            return self._fail(result, f"unreachable waypoint: {error}", began, Stage.APPROACH)
        result.planning_ms = plan.timings.total_ms
        if self._recorder:
            tcp = np.array([planner.robot.frame_pose(q)[:3, 3] for q in plan.trajectory.positions])
            self._recorder.planned_path(tcp)
        self._stage(
            f"planned {plan.trajectory.duration_s:.2f} s in {plan.timings.total_ms:.0f} ms among "
            f"{len(scene.obstacles)} {scene.source} obstacles"
        )
        trajectory = JointTrajectoryController(plan.trajectory.positions[1:], self.task.approach_gripper)
        outcome = self._loop.run(trajectory, obs, len(trajectory.positions), guard=self._guard(normal))
        if outcome.failed:
            return self._fail(result, outcome.reason, began, Stage.APPROACH)
        result.stage_seconds["approach"] = time.perf_counter() - began
        self._goal, self._normal = goal, normal
        return outcome.obs

    def _handover(self, obs: Observation, result: RunResult) -> Observation | None:
        began = time.perf_counter()
        cfg = self.config
        tolerances = SettleTolerances(cfg.position_tolerance_m, cfg.orientation_tolerance_rad, cfg.speed_tolerance_m_s)
        # Re-tare at handover: the policy was trained on signals tared at this moment.
        settle = SettleController(
            self._goal, tolerances, self.task.approach_gripper, on_settled=lambda _: self.robot.tare()
        )
        steps = int(cfg.settle_timeout_s * self.robot.control_hz)
        outcome = self._loop.run(settle, obs, steps, guard=self._guard(self._normal))
        if outcome.ending == "timeout":
            return self._fail(result, "timeout: the arm did not settle at the approach pose", began, Stage.HANDOVER)
        if outcome.failed:
            return self._fail(result, outcome.reason, began, Stage.HANDOVER)
        result.stage_seconds["handover"] = time.perf_counter() - began
        position_error, angle_error = settle.errors
        self._stage(
            f"handover at {np.round(outcome.obs.tcp_pose.position, 3).tolist()} m "
            f"(error {1000 * position_error:.1f} mm, {np.degrees(angle_error):.1f} deg)"
        )
        return outcome.obs

    def _interaction(self, obs: Observation, result: RunResult) -> None:
        began = time.perf_counter()
        limit_s = self.config.interaction_timeout_s or self.task.episode_seconds
        self.policy.reset(handover_pose=obs.tcp_pose.as_vector())
        # Delays are charged in this robot's control periods, whatever rate the config was written for.
        execution = dataclasses.replace(self.config.execution, control_hz=self.robot.control_hz)
        controller = PolicyController(self.policy, execution=execution)
        self._policy_controller = controller
        outcome = self._loop.run(
            controller,
            obs,
            int(limit_s * self.robot.control_hz),
            guard=self._guard(self._normal),
            stop_on_success=True,
            checks=[lambda obs: self._watchdog(obs, controller, result)],
        )
        result.execution = controller.stats.to_json(execution.control_hz)
        if outcome.ending == "success":
            result.success, result.stage, result.reason = True, Stage.DONE.value, "task completed"
            result.stage_seconds["interaction"] = time.perf_counter() - began
            return
        if outcome.ending == "rejected":
            outcome.reason = f"policy {outcome.reason}"
        self._fail(result, outcome.reason, began, Stage.INTERACTION)

    def _watchdog(self, obs: Observation, controller: PolicyController, result: RunResult) -> str | None:
        predicted = controller.last_predicted_force
        if predicted is None or np.linalg.norm(predicted[:3] - obs.wrench_tcp[:3]) <= self.config.watchdog_error_n:
            return None
        result.watchdog_warnings += 1
        self._stage(
            f"watchdog: predicted {np.round(predicted[:3], 1).tolist()} N vs measured "
            f"{np.round(obs.wrench_tcp[:3], 1).tolist()} N",
            level="WARN",
        )
        return "force watchdog: prediction and measurement disagree" if self.config.watchdog_stops else None

    # -- plumbing ----------------------------------------------------------------------------------

    def _log(self, obs: Observation) -> None:
        if self._recorder:
            controller = self._policy_controller
            self._recorder.set_step(self._loop.step_index, obs.time_s)
            self._recorder.observation(obs, controller.last_predicted_force if controller else None)

    def _stage(self, text: str, level: str = "INFO") -> None:
        if self._recorder:
            self._recorder.stage(text, level)

    def _fail(self, result: RunResult, reason: str, began: float, stage: Stage) -> None:
        result.success, result.reason, result.stage = False, reason, Stage.FAILED.value
        result.stage_seconds[stage.value] = time.perf_counter() - began
        return None

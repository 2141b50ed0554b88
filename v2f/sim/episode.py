"""Runs one seeded task episode on the simulated robot with any controller, and records it."""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Protocol

import numpy as np

from pointing.deprojection import project_points
from v2f.errors import CommandError
from v2f.geometry import rotation_error
from v2f.runtime.robot import Observation
from v2f.sim.robot import SimConfig, SimRobot
from v2f.sim.tasks import Task, TaskInstance
from v2f.sim.tasks.expert import Command

TIMEOUT_REASON = "timeout: the task was not completed in time"
CONTACT_FORCE_N = 5.0  # the paper's threshold for "in contact" in the mean-force statistic


class Controller(Protocol):
    """Anything that drives an episode: a scripted expert or a learned policy."""

    done: bool
    handover_step: int | None

    def act(self, obs: Observation) -> Command: ...


@dataclass
class EpisodeRecord:
    """One episode: per-step arrays (the dataset's `data/` rows) and per-episode facts."""

    instance: TaskInstance
    steps: dict[str, list[np.ndarray]] = field(default_factory=dict)
    handover_index: int = 0
    success: bool = False
    force_statistic: float = 0.0
    summary: dict[str, float] = field(default_factory=dict)
    keypoint_pixel: np.ndarray | None = None
    target_mask: np.ndarray | None = None
    first_depth: np.ndarray | None = None
    stop_reason: str | None = None  # why the episode ended early on a rejected command, else None
    fixed_intrinsics: np.ndarray | None = None
    fixed_extrinsics: np.ndarray | None = None

    @property
    def reason(self) -> str:
        """Why the episode ended, in the words of `v2f eval` and `v2f run`."""
        if self.success:
            return "task completed"
        return self.stop_reason or TIMEOUT_REASON

    @property
    def length(self) -> int:
        return len(self.steps.get("time", []))

    def array(self, key: str) -> np.ndarray:
        return np.asarray(self.steps[key])


def force_statistic(task: Task, wrench: np.ndarray, start: int = 0) -> float:
    """The paper's force figure: peak |f| (short-horizon tasks) or mean |f| over |f| > 5 N."""
    magnitude = np.linalg.norm(np.asarray(wrench)[start:, :3], axis=1)
    if magnitude.size == 0:
        return 0.0
    if task.force_statistic == "peak":
        return float(magnitude.max())
    in_contact = magnitude[magnitude > CONTACT_FORCE_N]
    return float(in_contact.mean()) if in_contact.size else 0.0


def run_episode(
    task: Task,
    instance: TaskInstance,
    controller: Controller,
    sim_config: SimConfig | None = None,
    max_seconds: float | None = None,
    record: bool = True,
    stop_on_success: bool = False,
) -> EpisodeRecord:
    """Reset a world for `instance`, run `controller` until it is done or the task's time is up."""
    base = sim_config or SimConfig()
    config = replace(
        base,
        world=replace(instance.world(), physics_hz=base.world.physics_hz),
        scene_hook=lambda spec: task.build(spec, instance),
    )
    robot = SimRobot(config)
    try:
        obs = robot.reset(seed=instance.seed)
        monitor = task.monitor(robot.model, instance)
        episode = EpisodeRecord(instance)
        if config.render:
            _first_frame(robot, instance, obs, episode)
        wrenches = []
        for _ in range(int((max_seconds or task.episode_seconds) * robot.control_hz)):
            command = controller.act(obs)
            if record:
                _record_step(episode, obs, command, record_images=config.render)
            wrenches.append(obs.wrench_tcp)
            try:
                robot.command_tcp_pose(command.target)
                robot.command_gripper(command.gripper)
            except CommandError as error:  # a learned controller can ask for the impossible: end this episode
                episode.stop_reason = f"command rejected: {error}"
                break
            robot.step()
            monitor.update(robot.data, robot.ft.read())
            if controller.done or (stop_on_success and monitor.success()):
                break
            obs = robot.observe() if config.render else robot.observe_state()
        episode.handover_index = controller.handover_step if controller.handover_step is not None else 0
        episode.success = monitor.success() and episode.stop_reason is None
        episode.summary = monitor.summary()
        episode.force_statistic = force_statistic(task, np.array(wrenches), episode.handover_index)
        return episode
    finally:
        robot.close()


def _record_step(episode: EpisodeRecord, obs: Observation, command: Command, record_images: bool) -> None:
    steps = episode.steps
    rotation_delta = rotation_error(command.target.rotation, obs.tcp_pose.rotation)
    row = {
        "tcp_pose": obs.tcp_pose.as_vector(),
        "gripper": np.float32(obs.gripper),
        "wrench": obs.wrench_tcp,
        "joints": obs.joints,
        "action": np.concatenate([command.target.position - obs.tcp_pose.position, rotation_delta, [command.gripper]]),
        "target_pose": command.target.as_vector(),
        "time": np.float32(obs.time_s),
    }
    if record_images:
        row["rgb_fixed"] = obs.rgb_fixed
        row["rgb_wrist"] = obs.rgb_wrist
    for key, value in row.items():
        steps.setdefault(key, []).append(np.asarray(value))


def _first_frame(robot: SimRobot, instance: TaskInstance, obs: Observation, episode: EpisodeRecord) -> None:
    camera = obs.fixed_camera
    segmentation = robot.cameras.segmentation(robot.data, "fixed")
    target_ids = [robot.model.geom(name).id for name in instance.target_geoms]
    episode.target_mask = np.isin(segmentation, target_ids)
    episode.first_depth = obs.depth_fixed
    episode.fixed_intrinsics = camera.intrinsics
    episode.fixed_extrinsics = camera.base_from_camera
    episode.keypoint_pixel = project_points(instance.keypoint[None], camera.intrinsics, camera.base_from_camera)[0]

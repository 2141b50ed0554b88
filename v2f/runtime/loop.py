"""The one control loop: any controller on any `Robot`, with a force guard and a judge.

Every episode in the project runs through `ControlLoop.run`: a scripted expert collecting
demonstrations, a policy under `v2f eval policy`, and each stage of the V2F handover (the planned
approach, the settle, the contact policy). One control period is:

    command = controller.act(obs)      # the controller sees the latest observation
    robot.command_...(command)         # a rejected command ends the episode, with the reason
    robot.step(); obs = robot.observe()
    judge.update(obs)                  # what the task's success criterion watches
    guard -> observers -> success -> controller.done

The judge is the only part that may know more than the robot reports (in simulation it reads
the ground truth); controllers see observations only.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Literal, Protocol

import numpy as np

from v2f.errors import CommandError
from v2f.geometry import Pose
from v2f.runtime.robot import Command, Observation, Robot

TIMEOUT_REASON = "timeout: the task was not completed in time"
CONTACT_FORCE_N = 5.0  # the paper's threshold for "in contact" in the mean-force statistic


class Controller(Protocol):
    """Anything that drives the robot one control period at a time."""

    done: bool  # set once the controller has nothing more to do (the loop then stops)

    def act(self, obs: Observation) -> Command: ...


class Judge(Protocol):
    """Watches an episode and says whether the task succeeded (in simulation: from the ground truth)."""

    def update(self, obs: Observation) -> None: ...

    def success(self) -> bool: ...

    def summary(self) -> dict[str, float]:
        """Task figures for logs (cleaned fraction, insertion depth, ...)."""
        ...


class NoJudge:
    """For runs nobody can judge automatically (a real robot without sensors on the task): never succeeds."""

    def update(self, obs: Observation) -> None:
        pass

    def success(self) -> bool:
        return False

    def summary(self) -> dict[str, float]:
        return {}


@dataclass(frozen=True)
class ForceGuard:
    """Beyond `limit_n`, command a retreat of `retreat_m` at once, hold it `retreat_steps`, and end the episode.

    The retreat is along `direction` (the surface normal, when the caller knows it) or else back
    along the tool axis (the tcp z axis points into the work).
    """

    limit_n: float
    retreat_m: float = 0.03
    retreat_steps: int = 10
    direction: np.ndarray | None = None

    def exceeded(self, obs: Observation) -> float | None:
        force = float(np.linalg.norm(obs.wrench_tcp[:3]))
        return force if force > self.limit_n else None

    def retreat_pose(self, obs: Observation) -> Pose:
        direction = self.direction if self.direction is not None else -obs.tcp_pose.rotation[:, 2]
        return Pose(obs.tcp_pose.position + np.asarray(direction) * self.retreat_m, obs.tcp_pose.quaternion)


Ending = Literal["success", "done", "timeout", "force_limit", "rejected", "stopped"]
StepCheck = Callable[[Observation], "str | None"]  # after a step: a reason to stop the run, or None


@dataclass
class LoopOutcome:
    """How one `ControlLoop.run` ended, and the last observation."""

    ending: Ending
    reason: str
    obs: Observation

    @property
    def failed(self) -> bool:
        return self.ending in ("timeout", "force_limit", "rejected", "stopped")


@dataclass
class ControlLoop:
    """One episode's loop on `robot`: keeps the step count and every observed wrench across the
    stages run through it (the episode's force statistic covers them all)."""

    robot: Robot
    judge: Judge
    before_step: Sequence[Callable[[Observation, Command], None]] = ()  # e.g. record a dataset row
    on_observation: Sequence[Callable[[Observation], None]] = ()  # every observation, e.g. log to Rerun
    step_index: int = 0
    wrenches: list[np.ndarray] = field(default_factory=list)

    def start(self, obs: Observation) -> Observation:
        """Count the episode's first observation (the one before any command)."""
        self.wrenches.append(obs.wrench_tcp)
        for hook in self.on_observation:
            hook(obs)
        return obs

    def run(
        self,
        controller: Controller,
        obs: Observation,
        max_steps: int,
        guard: ForceGuard | None = None,
        stop_on_success: bool = False,
        checks: Sequence[StepCheck] = (),
    ) -> LoopOutcome:
        """Drive `controller` from `obs` for at most `max_steps` control periods.

        Ends early when a command is rejected, the guard trips, a check returns a reason, the judge
        reports success (with `stop_on_success`) or the controller is done, in that order.
        """
        for _ in range(max_steps):
            command = controller.act(obs)
            for hook in self.before_step:
                hook(obs, command)
            try:
                self._send(command)
            except CommandError as error:  # a learned controller can ask for the impossible: end here
                return LoopOutcome("rejected", f"command rejected: {error}", obs)
            obs = self._advance()
            if guard is not None and (force := guard.exceeded(obs)) is not None:
                obs = self._retreat(guard, obs)
                retreat_cm = 100 * guard.retreat_m
                reason = f"force limit: {force:.1f} N exceeded {guard.limit_n:.0f} N; retreated {retreat_cm:.0f} cm"
                return LoopOutcome("force_limit", reason, obs)
            for check in checks:
                if (stop := check(obs)) is not None:
                    return LoopOutcome("stopped", stop, obs)
            if stop_on_success and self.judge.success():
                return LoopOutcome("success", "task completed", obs)
            if controller.done:
                return LoopOutcome("done", "controller finished", obs)
        return LoopOutcome("timeout", TIMEOUT_REASON, obs)

    def _send(self, command: Command) -> None:
        if command.joints is not None:
            self.robot.command_joints(command.joints)
        else:
            self.robot.command_tcp_pose(command.target)
        self.robot.command_gripper(command.gripper)

    def _advance(self) -> Observation:
        self.robot.step()
        self.step_index += 1
        obs = self.robot.observe()
        self.judge.update(obs)
        self.wrenches.append(obs.wrench_tcp)
        for hook in self.on_observation:
            hook(obs)
        return obs

    def _retreat(self, guard: ForceGuard, obs: Observation) -> Observation:
        self.robot.command_tcp_pose(guard.retreat_pose(obs))  # the gripper keeps its last command
        for _ in range(guard.retreat_steps):
            obs = self._advance()
        return obs


def force_statistic(kind: str, wrench: np.ndarray, start: int = 0) -> float:
    """The paper's force figure: peak |f| (`kind` "peak", short-horizon tasks) or mean |f| over |f| > 5 N."""
    magnitude = np.linalg.norm(np.asarray(wrench)[start:, :3], axis=1) if len(wrench) else np.zeros(0)
    if magnitude.size == 0:
        return 0.0
    if kind == "peak":
        return float(magnitude.max())
    in_contact = magnitude[magnitude > CONTACT_FORCE_N]
    return float(in_contact.mean()) if in_contact.size else 0.0

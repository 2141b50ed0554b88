"""The contact policy as a controller: observation in, command out, chunks executed as the paper does.

`PolicyController` asks the policy for a 64-step chunk, executes its first `action_execute` rows
(feeding every observation in between to the policy's history), then predicts again. A row of
`data/action` (position delta, rotation-vector delta, gripper) becomes a tcp target relative to
the pose the chunk's rows are anchored to (the pose measured at each step, or the one measured
when the chunk was predicted: `ForceFlowConfig.action_anchor`).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from v2f.errors import ConfigError
from v2f.geometry import Pose, quat_from_rotation_vector, quat_multiply
from v2f.runtime.robot import Command, Observation


def to_policy_observation(obs: Observation):
    """The fields of an `Observation` the policy reads."""
    from contact_policy.policy import PolicyObservation

    return PolicyObservation(
        rgb_fixed=obs.rgb_fixed,
        rgb_wrist=obs.rgb_wrist,
        tcp_pose=obs.tcp_pose.as_vector(),
        gripper=obs.gripper,
        wrench=obs.wrench_tcp,
    )


def command_from_action(base: Pose, action: np.ndarray) -> Command:
    """One row of `data/action` (position delta, rotation-vector delta, gripper) applied to `base`: a target."""
    target_quat = quat_multiply(quat_from_rotation_vector(action[3:6]), base.quaternion)
    target = Pose(base.position + action[:3], target_quat / np.linalg.norm(target_quat))
    return Command(target, float(np.clip(action[6], 0.0, 1.0)))


def chunk_command(chunk, k: int, obs: Observation) -> Command:
    """Row k of a policy chunk as a command, applied to the pose the chunk's rows are relative to."""
    base = chunk.base_pose(obs.tcp_pose.as_vector())
    return command_from_action(Pose(base[:3], base[3:]), chunk.actions[k])


EXECUTION_MODES = ("blocking", "async", "rtc", "rtc-identity")


@dataclass(frozen=True)
class Execution:
    """How chunks reach the arm while the next one is being predicted.

    - `blocking`: the arm holds its last target while a chunk is predicted (the authors' code), then
      runs it from its first row.
    - `async`: the next chunk is predicted while the current one runs, started early enough to be
      ready when the executed rows run out; it takes over at the row that matches the time it
      arrived, however much that jumps.
    - `rtc`: as `async`, and the new chunk is inpainted to agree with the rows that run while it is
      predicted and to blend into the rest of the old plan (real-time chunking, `ChunkPrefix`): the
      paper's guided Euler steps, a backward pass through the network at each.
    - `rtc-identity`: `rtc` with the identity for the network's Jacobian in the guidance, so the
      compiled sampler runs with no backward pass, at the cost of plain sampling.

    `delay_steps` is the inference time charged in control steps: an int for a fixed delay
    (deterministic; 0 lets the simulator wait for the policy, as all figures before these modes
    did), or None to charge each prediction's measured wall time. A delay of `execute` steps or
    more leaves the non-blocking modes nothing to run from the old chunk for part of the wait: the
    arm holds its last target there (counted as idle), and a delay past the chunk's whole length
    makes the new chunk arrive with every row in the past (counted as an overrun).
    """

    mode: str = "blocking"
    delay_steps: int | None = 0
    control_hz: float = 30.0

    def __post_init__(self) -> None:
        if self.mode not in EXECUTION_MODES:
            raise ConfigError(f"unknown execution mode {self.mode!r}; use one of {', '.join(EXECUTION_MODES)}")
        if self.delay_steps is not None and self.delay_steps < 0:
            raise ConfigError(f"the inference delay must be >= 0 control steps, got {self.delay_steps}")
        if not (np.isfinite(self.control_hz) and self.control_hz > 0):
            raise ConfigError(f"control_hz must be > 0, got {self.control_hz}")


@dataclass
class ExecutionStats:
    """What the execution did over an episode: for the modes' table (idle steps, delays, switches)."""

    inference_ms: list[float] = field(default_factory=list)
    delays: list[int] = field(default_factory=list)  # steps charged per prediction
    idle_steps: int = 0  # control periods the arm held still waiting for a chunk
    overruns: int = 0  # predictions that took longer than a whole chunk: taken over at its last row
    switch_steps: list[int] = field(default_factory=list)  # controller steps at which a new chunk took over
    targets: list[np.ndarray] = field(default_factory=list)  # the commanded tcp position of every period

    def boundary_jerk(self, control_hz: float) -> float:
        """Mean over chunk switches of the largest commanded-position jerk (m/s^3, third differences) in the
        periods around the switch: what a re-plan does to the arm."""
        p = np.asarray(self.targets)
        jerk = np.linalg.norm(p[3:] - 3 * p[2:-1] + 3 * p[1:-2] - p[:-3], axis=1) * control_hz**3 if len(p) > 3 else []
        peaks = []
        for step in self.switch_steps:  # step s is the period whose command is targets[s - 1]
            window = jerk[max(step - 4, 0) : step]  # the differences that include the switch's command
            if len(window):
                peaks.append(float(np.max(window)))
        return float(np.mean(peaks)) if peaks else 0.0

    def to_json(self, control_hz: float) -> dict:
        return {
            "idle_steps": self.idle_steps,
            "overruns": self.overruns,
            "chunks": len(self.delays),
            "mean_inference_ms": float(np.mean(self.inference_ms)) if self.inference_ms else 0.0,
            "mean_delay_steps": float(np.mean(self.delays)) if self.delays else 0.0,
            "boundary_jerk_m_s3": self.boundary_jerk(control_hz),
        }


class PolicyController:
    """A contact policy closed loop: predict a chunk, execute its first `action_execute` rows, repeat.

    `policy` is a `contact_policy.ForceFlowPolicy` or anything with its `predict_chunk`, `observe`
    and `config.action_execute`; reset it (with the handover pose) before the first `act`.
    `last_predicted_force` is the policy's force prediction for the command just returned (None
    for policies that predict none), for logs and the force watchdog. `execute` re-plans after that
    many rows instead (1 .. the chunk's length): an inference-time setting, as in receding-horizon
    control, for contacts too stiff for a second of open-loop rows. `execution` sets how the
    prediction time is spent (`Execution`).

    The simulator's clock stands still while the policy computes, so the time a prediction takes is
    charged afterwards: the steps it would have lasted run on the old chunk (async, rtc) or holding
    still (blocking) before the new chunk takes over.
    """

    done = False  # a policy never finishes by itself: the judge, a guard or the time limit ends it

    def __init__(self, policy, execute: int | None = None, execution: Execution | None = None) -> None:
        self.policy = policy
        self.execute = int(policy.config.action_execute) if execute is None else int(execute)
        self.horizon = int(getattr(policy.config, "action_horizon", self.execute))
        if not 1 <= self.execute <= self.horizon:
            raise ConfigError(f"execute must be 1 to {self.horizon} rows (the chunk's length), got {execute}")
        self.execution = execution or Execution()
        self.stats = ExecutionStats()
        self._chunk = None
        self._row = 0
        self._pending = None  # (chunk, steps until it takes over, its row then)
        # The last prediction's delay, the next one's estimate: the rows of the running chunk that will
        # have run when the next chunk arrives.
        self._expected_delay = self.execution.delay_steps or 0
        self._hold: Command | None = None
        self._last: Command | None = None
        self.last_predicted_force: np.ndarray | None = None

    @property
    def chunks(self) -> int:
        """Chunks predicted so far."""
        return len(self.stats.delays)

    def act(self, obs: Observation) -> Command:
        policy_obs = to_policy_observation(obs)
        if self._pending is not None:
            command = self._wait(obs, policy_obs)
        elif self._chunk is None or (self.execution.mode == "blocking" and self._row >= self.execute):
            command = self._blocking_predict(obs, policy_obs)
        elif self.execution.mode != "blocking" and self._row >= self.execute - self._lead():
            command = self._start_background(obs, policy_obs)
        else:
            self.policy.observe(policy_obs)
            command = self._next_row(obs)
        self._last = command
        self.stats.targets.append(command.target.position.copy())
        return command

    # -- the three ways a chunk arrives -------------------------------------------------------

    def _blocking_predict(self, obs: Observation, policy_obs) -> Command:
        chunk, delay = self._predict(policy_obs, None)
        if delay == 0:
            return self._take_over(chunk, 0, obs)
        # Idle for `delay` periods (this one included), then the chunk from its first row: the arm held still.
        self._pending = (chunk, delay - 1, 0)
        self._hold = self._last or Command(obs.tcp_pose, float(np.clip(obs.gripper, 0.0, 1.0)))
        self.stats.idle_steps += 1
        return self._hold

    def _start_background(self, obs: Observation, policy_obs) -> Command:
        prefix = None
        # Past the running chunk's last row (an earlier overrun) there is no plan left to continue.
        if self.execution.mode.startswith("rtc") and self._row < self.horizon:
            from contact_policy.policy import ChunkPrefix

            jacobian = self.execution.mode == "rtc"
            prefix = ChunkPrefix(self._chunk, self._row, self._expected_delay, jacobian=jacobian)
        chunk, delay = self._predict(policy_obs, prefix)
        if delay == 0:
            return self._take_over(chunk, 0, obs)
        # The old chunk runs this period and `delay - 1` more; then the new one from the row of that moment.
        self._pending = (chunk, delay - 1, delay)
        return self._old_row(obs)

    def _wait(self, obs: Observation, policy_obs) -> Command:
        """A period while a prediction is still running: hold (blocking) or go on with the old chunk."""
        self.policy.observe(policy_obs)
        chunk, remaining, row = self._pending
        if remaining <= 0:
            self._pending = None
            return self._take_over(chunk, row, obs)
        self._pending = (chunk, remaining - 1, row)
        if self._hold is not None:
            self.stats.idle_steps += 1
            return self._hold
        return self._old_row(obs)

    # -- helpers ----------------------------------------------------------------------------------

    def _lead(self) -> int:
        """Rows before the re-plan is due at which the next prediction starts: the expected delay, at most
        execute - 1, so every chunk runs a row before the next prediction starts."""
        return min(self._expected_delay, self.execute - 1)

    def _predict(self, policy_obs, prefix):
        began = time.perf_counter()
        chunk = (
            self.policy.predict_chunk(policy_obs) if prefix is None else self.policy.predict_chunk(policy_obs, prefix)
        )
        seconds = time.perf_counter() - began
        delay = self.execution.delay_steps
        if delay is None:
            delay = int(np.ceil(seconds * self.execution.control_hz))
        self.stats.inference_ms.append(1000.0 * seconds)
        self.stats.delays.append(delay)
        self._expected_delay = delay
        return chunk, delay

    def _take_over(self, chunk, row: int, obs: Observation) -> Command:
        if row >= self.horizon:  # every row of the new chunk lies in the past: run its last one
            self.stats.overruns += 1
            row = self.horizon - 1
        self._chunk, self._row, self._hold = chunk, row, None
        if self.chunks > 1:
            self.stats.switch_steps.append(len(self.stats.targets) + 1)  # this period, counted from 1
        return self._next_row(obs)

    def _old_row(self, obs: Observation) -> Command:
        """The running chunk's next row; past its end (a delay longer than its rows), hold the last one."""
        if self._row >= self.horizon:
            self.stats.idle_steps += 1
            return self._last
        return self._next_row(obs)

    def _next_row(self, obs: Observation) -> Command:
        chunk, k = self._chunk, self._row
        self._row += 1
        self.last_predicted_force = chunk.forces[k] if chunk.forces is not None else None
        return chunk_command(chunk, k, obs)

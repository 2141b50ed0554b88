"""Time parameterisation with Ruckig: jerk-limited motion along a joint path, sampled at the control rate.

Each straight segment of the path is one Ruckig problem from rest to rest with phase
synchronisation: all joints follow one scaled profile, so the motion stays exactly on the segment
that the collision checker proved free, and velocity, acceleration and jerk stay within their
limits (acceleration is continuous across segments). The price is a stop at each corner of the
path; shortcutting leaves few. Ruckig's `intermediate_positions` is never used (the free build sends
such problems to a remote service).
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import numpy as np
import ruckig

from planner.errors import PlannerError
from planner.robot import JointLimits

LIMIT_HEADROOM = 1.0 - 1e-6


@dataclass(frozen=True)
class JointTrajectory:
    """Joint states at a fixed rate, from the start (t = 0) to the goal (last sample, at rest)."""

    times_s: np.ndarray  # (k,)
    positions: np.ndarray  # (k, n) rad
    velocities: np.ndarray  # (k, n) rad/s
    accelerations: np.ndarray  # (k, n) rad/s^2
    rate_hz: float

    @property
    def duration_s(self) -> float:
        return float(self.times_s[-1])


class TimedPath:
    """A path with its Ruckig timing; evaluate it at any time or sample it at a rate."""

    def __init__(self, waypoints: np.ndarray, limits: JointLimits) -> None:
        waypoints = np.asarray(waypoints, dtype=float)
        if waypoints.ndim != 2 or len(waypoints) < 2 or waypoints.shape[1] != limits.dof:
            raise PlannerError(f"a timed path needs (k >= 2, {limits.dof}) waypoints, got shape {waypoints.shape}")
        self.waypoints = waypoints
        self.limits = limits
        n = limits.dof
        generator = ruckig.Ruckig(n)
        request = ruckig.InputParameter(n)
        # A hair under each limit, so that floating-point round-off never samples above it.
        request.max_velocity = (limits.velocity * LIMIT_HEADROOM).tolist()
        request.max_acceleration = (limits.acceleration * LIMIT_HEADROOM).tolist()
        request.max_jerk = (limits.jerk * LIMIT_HEADROOM).tolist()
        request.synchronization = ruckig.Synchronization.Phase
        zero = [0.0] * n
        self.segments: list[ruckig.Trajectory] = []
        for a, b in itertools.pairwise(waypoints):
            if np.abs(b - a).max() < 1e-12:
                continue
            request.current_position, request.current_velocity, request.current_acceleration = a.tolist(), zero, zero
            request.target_position, request.target_velocity, request.target_acceleration = b.tolist(), zero, zero
            segment = ruckig.Trajectory(n)
            result = generator.calculate(request, segment)
            if result not in (ruckig.Result.Working, ruckig.Result.Finished):
                raise PlannerError(f"Ruckig could not time the segment {a.round(4)} -> {b.round(4)}: {result}")
            self.segments.append(segment)
        self.starts_s = np.concatenate([[0.0], np.cumsum([s.duration for s in self.segments])])

    @property
    def duration_s(self) -> float:
        return float(self.starts_s[-1])

    def at(self, time_s: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(position, velocity, acceleration) at `time_s`, held at the goal after the end."""
        if not self.segments or time_s >= self.duration_s:
            return self.waypoints[-1].copy(), np.zeros(self.limits.dof), np.zeros(self.limits.dof)
        index = int(np.searchsorted(self.starts_s, max(time_s, 0.0), side="right") - 1)
        index = min(index, len(self.segments) - 1)
        position, velocity, acceleration = self.segments[index].at_time(max(time_s, 0.0) - self.starts_s[index])
        return np.array(position), np.array(velocity), np.array(acceleration)

    def sample(self, rate_hz: float) -> JointTrajectory:
        """States every 1/rate_hz from 0, with a final sample at the goal (the end time rounded up)."""
        steps = int(np.ceil(self.duration_s * rate_hz - 1e-9))
        times = np.arange(steps + 1) / rate_hz
        states = [self.at(t) for t in times]
        positions, velocities, accelerations = (np.array(values) for values in zip(*states, strict=True))
        positions[-1] = self.waypoints[-1]
        return JointTrajectory(times, positions, velocities, accelerations, rate_hz)


def limit_ratios(timed: TimedPath, rate_hz: float = 1000.0) -> dict[str, float]:
    """Largest |velocity|, |acceleration| and |jerk| over their limits, from dense samples.

    Jerk is the finite difference of sampled accelerations: the mean jerk over each interval,
    which never exceeds the largest instantaneous jerk.
    """
    dense = timed.sample(rate_hz)
    limits = timed.limits
    jerk = np.diff(dense.accelerations, axis=0) * rate_hz
    return {
        "velocity": float((np.abs(dense.velocities) / limits.velocity).max()),
        "acceleration": float((np.abs(dense.accelerations) / limits.acceleration).max()),
        "jerk": float((np.abs(jerk) / limits.jerk).max()) if len(jerk) else 0.0,
    }

"""What the runtime must know of a contact task: its tool, force limit, time limit and how to approach it.

The simulated tasks (`v2f.sim.tasks`) give theirs with `Task.spec`; a task on a real robot is one
`TaskSpec(...)` in its config.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal


@dataclass(frozen=True)
class TaskSpec:
    name: str
    tool: str  # the mounted tool ("pusher", "eraser", "gripper"), as the planner's robot model has it
    force_limit_n: float  # the safety limit: the force guard ends the episode beyond it
    force_statistic: Literal["peak", "mean"] = "peak"  # the paper's force figure for this task
    episode_seconds: float = 25.0  # interaction time limit
    approach_gripper: float = 0.0  # gripper closure held during the approach (1 holds a connector)
    # How the tool turns about the approach axis: None keeps yaw 0; a number lines the tool up with
    # the sides of the target's flat top seen in depth, turned by that many radians.
    flat_top_yaw_offset_rad: float | None = None

    def __post_init__(self) -> None:
        if not self.force_limit_n > 0 or not self.episode_seconds > 0:
            raise ValueError(f"task {self.name!r}: force_limit_n and episode_seconds must be > 0")

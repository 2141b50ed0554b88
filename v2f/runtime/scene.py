"""What the approach planner plans among: obstacles, and the one being approached.

A `SceneModel` turns the first observation (and the target point the pointer found) into a
`PlanningScene`. On any robot that is `v2f.runtime.perception.PerceivedScene`, built from the
fixed RGB-D camera; in simulation `v2f.sim.oracle.OracleScene` hands over the exact geometry,
an upper bound asked for by name (`--scene oracle`).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Protocol

import numpy as np

from v2f.runtime.robot import Observation

if TYPE_CHECKING:
    from planner import RobotModel, SceneObstacle


@dataclass(frozen=True)
class PlanningScene:
    obstacles: tuple[SceneObstacle, ...]  # primitives and height fields, base frame
    target: str | None  # the obstacle being approached (it gets the planner's smaller target margin)
    source: str  # "perceived" or "oracle", for logs and reports


class SceneModel(Protocol):
    name: str  # "perceived", "oracle", ...

    def planning_scene(self, obs: Observation, target_point: np.ndarray, kinematics: RobotModel) -> PlanningScene:
        """Obstacles seen in (or known for) `obs`; `target_point` (base frame, m) is where the tool will work."""
        ...

"""Non-expert controllers used as baselines and in tests: they show what force is needed for.

`FixedHeightController` is the vision-only heuristic of the paper's analysis: it reaches the
target seen in the image and descends to one terminal height chosen for the whole task, which is
what a policy that cannot feel converges to. `ApproachOnly` stops at the handover pose.
"""

from __future__ import annotations

import numpy as np

from v2f.geometry import Pose
from v2f.runtime.robot import Observation
from v2f.sim.tasks.base import TaskInstance
from v2f.sim.tasks.expert import Expert, ExpertConfig, Script, hold, move


class ApproachOnly(Expert):
    """Approach to the pre-contact pose and wait there: never makes contact."""

    def script(self, obs: Observation) -> Script:
        goal = yield from self.approach(obs)
        yield from hold(goal, 30)


class FixedHeightController(Expert):
    """Descend above the (visually known) target to a fixed tcp height, hold, lift."""

    def __init__(
        self, instance: TaskInstance, rng: np.random.Generator, height_m: float, config: ExpertConfig | None = None
    ) -> None:
        super().__init__(instance, rng, config)
        self.height_m = height_m

    def script(self, obs: Observation) -> Script:
        start = yield from self.approach(obs)
        bottom = Pose(np.array([*start.position[:2], self.height_m]), start.quaternion)
        yield from move(start, bottom, 0.03)
        yield from hold(bottom, 30)
        yield from move(bottom, start, 0.05)
        yield from hold(start, 10)

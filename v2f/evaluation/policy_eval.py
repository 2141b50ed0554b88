"""`v2f eval policy`: a trained contact policy, closed loop in simulation, from the expert's handover.

The approach is the scripted expert's (the pointing-driven approach is `v2f run`'s); at the
handover the policy takes over in the handover frame and runs its chunks: execute the first
`action_execute` steps of each 64-step chunk, then predict again. Each trial's force statistic is
compared with the scripted expert's on the same scene (the paper's force-fidelity cost).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from v2f.runtime.policy import PolicyController
from v2f.runtime.robot import Command, Observation
from v2f.sim.episode import EpisodeRecord, run_episode
from v2f.sim.robot import SimConfig
from v2f.sim.tasks import make_expert, make_task
from v2f.sim.tasks.expert import Expert, Script


class PolicyAfterHandover(Expert):
    """The expert's approach, then the policy's chunks until the episode ends."""

    def __init__(self, instance, rng, policy, gripper_during_approach: float = 0.0) -> None:
        super().__init__(instance, rng)
        self.policy = policy
        self.gripper_during_approach = gripper_during_approach
        self.predicted_forces: list[np.ndarray] = []

    def script(self, obs: Observation) -> Script:
        handover = yield from self.approach(obs, gripper=self.gripper_during_approach)
        obs = yield Command(handover, self.gripper_during_approach)
        self.policy.reset(handover_pose=obs.tcp_pose.as_vector())
        yield from policy_chunks(self.policy, obs, self.predicted_forces.append)


def policy_chunks(policy, obs: Observation, on_predicted_force: Callable[[np.ndarray], None] | None = None) -> Script:
    """The runtime's `PolicyController` as an expert script step source, forever."""
    controller = PolicyController(policy)
    while True:
        command = controller.act(obs)
        if on_predicted_force is not None and controller.last_predicted_force is not None:
            on_predicted_force(controller.last_predicted_force)
        obs = yield command


def trial_record(
    seed: int, success: bool, reason: str, statistic: float, reference: float, summary: dict[str, float], **extra
) -> dict:
    """One trial of `v2f eval` or `v2f eval policy` as JSON: its outcome and the force-fidelity cost
    (|the trial's force statistic - the scripted expert's on the same scene|)."""
    return {
        "seed": seed,
        "success": bool(success),
        "reason": reason,
        "force_statistic_n": float(statistic),
        "expert_force_statistic_n": float(reference),
        "force_cost_n": abs(float(statistic) - float(reference)),
        "summary": summary,
        **extra,
    }


def expert_force_statistic(task, instance, seed: int) -> float:
    """The scripted expert's force statistic on the same scene: the reference of the force-fidelity cost."""
    expert = run_episode(task, instance, make_expert(instance, seed), SimConfig(render=False), record=False)
    return float(expert.force_statistic)


@dataclass
class PolicyEvalReport:
    task: str
    trials: int
    successes: int
    force_costs: list[float] = field(default_factory=list)
    episodes: list[dict] = field(default_factory=list)

    @property
    def success_rate(self) -> float:
        return self.successes / self.trials if self.trials else 0.0

    @property
    def force_cost_n(self) -> float:
        return float(np.mean(self.force_costs)) if self.force_costs else 0.0

    def to_json(self) -> dict:
        return {
            "task": self.task,
            "success_rate": self.success_rate,
            "force_cost_n": self.force_cost_n,
            "trials": self.trials,
            "episodes": self.episodes,
        }


def evaluate_policy(
    policy_factory: Callable[[], object],
    task_name: str,
    trials: int,
    seed: int = 10_000,
    region: str = "train",
    variant: str = "seen",
    on_trial: Callable[[dict], None] = lambda _: None,
) -> PolicyEvalReport:
    """Run `trials` seeded episodes with the policy after the expert's approach; compare to the expert."""
    task = make_task(task_name)
    policy = policy_factory()
    report = PolicyEvalReport(task_name, 0, 0)
    for k in range(trials):
        instance = task.sample(seed + k, region, variant)
        controller = PolicyAfterHandover(instance, np.random.default_rng([seed + k, 11]), policy, task.approach_gripper)
        episode: EpisodeRecord = run_episode(
            task, instance, controller, SimConfig(), record=False, stop_on_success=True
        )
        reference = expert_force_statistic(task, instance, seed + k)
        trial = trial_record(
            seed + k, episode.success, episode.reason, episode.force_statistic, reference, episode.summary
        )
        report.trials += 1
        report.successes += int(episode.success)
        report.force_costs.append(trial["force_cost_n"])
        report.episodes.append(trial)
        on_trial(trial)
    return report


__all__ = [
    "PolicyAfterHandover",
    "PolicyEvalReport",
    "evaluate_policy",
    "expert_force_statistic",
    "policy_chunks",
    "trial_record",
]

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

from v2f.geometry import Pose
from v2f.runtime.robot import Observation
from v2f.sim.episode import EpisodeRecord, run_episode
from v2f.sim.robot import SimConfig
from v2f.sim.tasks import make_expert, make_task
from v2f.sim.tasks.expert import Command, Expert, Script


def to_policy_observation(obs: Observation):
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
    import mujoco

    rotation = np.empty(4)
    angle = float(np.linalg.norm(action[3:6]))
    axis = action[3:6] / angle if angle > 1e-12 else np.array([1.0, 0.0, 0.0])
    mujoco.mju_axisAngle2Quat(rotation, axis, angle)
    target_quat = np.empty(4)
    mujoco.mju_mulQuat(target_quat, rotation, base.quaternion)
    target = Pose(base.position + action[:3], target_quat / np.linalg.norm(target_quat))
    return Command(target, float(np.clip(action[6], 0.0, 1.0)))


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
    """The policy closed loop, forever: predict a chunk, execute its first `action_execute` steps, repeat."""
    execute = policy.config.action_execute
    while True:
        chunk = policy.predict_chunk(to_policy_observation(obs))
        for k in range(execute):
            if k:
                policy.observe(to_policy_observation(obs))
            if on_predicted_force is not None and chunk.forces is not None:
                on_predicted_force(chunk.forces[k])
            obs = yield chunk_command(chunk, k, obs)


def chunk_command(chunk, k: int, obs: Observation) -> Command:
    """Row k of a policy chunk as a command, applied to the pose the chunk's rows are relative to."""
    base = chunk.base_pose(obs.tcp_pose.as_vector())
    return command_from_action(Pose(base[:3], base[3:]), chunk.actions[k])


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
        cost = abs(episode.force_statistic - reference)
        report.trials += 1
        report.successes += int(episode.success)
        report.force_costs.append(cost)
        trial = {
            "seed": seed + k,
            "success": bool(episode.success),
            "reason": episode.reason,
            "force_statistic_n": episode.force_statistic,
            "expert_force_statistic_n": reference,
            "force_cost_n": cost,
            "summary": episode.summary,
        }
        report.episodes.append(trial)
        on_trial(trial)
    return report


__all__ = [
    "PolicyAfterHandover",
    "PolicyEvalReport",
    "chunk_command",
    "command_from_action",
    "evaluate_policy",
    "expert_force_statistic",
    "policy_chunks",
]

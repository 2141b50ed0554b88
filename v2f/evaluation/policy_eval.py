"""`v2f eval policy`: a trained contact policy, closed loop in simulation, from the expert's handover.

The approach is the scripted expert's (the pointing-driven approach is `v2f run`'s); at the
handover the policy takes over in the handover frame and runs its chunks: execute the first
`action_execute` steps of each 64-step chunk, then predict again. Each trial's force statistic is
compared with the scripted expert's on the same scene (the paper's force-fidelity cost). A LeRobot
policy (`evaluate_lerobot`) runs through the same loop, judge and cost, from the handover or from home.
"""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from v2f.errors import ConfigError
from v2f.lerobot.policy import LeRobotController, LeRobotPolicy
from v2f.runtime.loop import Controller
from v2f.runtime.policy import Execution, PolicyController
from v2f.runtime.robot import Command, Observation
from v2f.sim.episode import EpisodeRecord, policy_arm_control, run_episode
from v2f.sim.robot import SimConfig
from v2f.sim.tasks import TaskInstance, make_expert, make_task
from v2f.sim.tasks.baselines import BlindRelativeDepth
from v2f.sim.tasks.expert import Expert, Script


class PolicyAfterHandover(Expert):
    """The expert's approach, then the policy's chunks until the episode ends."""

    def __init__(
        self,
        instance,
        rng,
        policy,
        gripper_during_approach: float = 0.0,
        execute: int | None = None,
        execution: Execution | None = None,
    ) -> None:
        super().__init__(instance, rng)
        self.policy = policy
        self.gripper_during_approach = gripper_during_approach
        self.controller = PolicyController(policy, execute, execution)

    def script(self, obs: Observation) -> Script:
        handover = yield from self.approach(obs, gripper=self.gripper_during_approach)
        obs = yield Command(handover, self.gripper_during_approach)
        self.policy.reset(handover_pose=obs.tcp_pose.as_vector())
        yield from policy_chunks(self.policy, obs, controller=self.controller)

    def execution_figures(self) -> dict:
        """How the chunks were executed (`ExecutionStats.to_json`), for the trial's record."""
        return self.controller.stats.to_json(self.controller.execution.control_hz)


def policy_chunks(
    policy, obs: Observation, execute: int | None = None, controller: PolicyController | None = None
) -> Script:
    """The runtime's `PolicyController` as the steps of an expert script, forever."""
    controller = controller or PolicyController(policy, execute)
    while True:
        obs = yield controller.act(obs)


def trial_record(
    seed: int, success: bool, reason: str, statistic: float, reference: float, summary: dict[str, float]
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
    }


def expert_force_statistic(task, instance, seed: int) -> float:
    """The scripted expert's force statistic on the same scene: the reference of the force-fidelity cost.

    Scenes are deterministic in (task, seed, region, variant), so each reference is computed once
    per process: a depth sweep evaluates the same scenes at every depth."""
    return _expert_reference(task.name, instance.seed, instance.region, instance.variant, seed)


@functools.lru_cache(maxsize=4096)
def _expert_reference(task_name: str, scene_seed: int, region: str, variant: str, expert_seed: int) -> float:
    task = make_task(task_name)
    instance = task.sample(scene_seed, region, variant)
    expert = run_episode(task, instance, make_expert(instance, expert_seed), SimConfig(render=False), record=False)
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

    def execution_summary(self) -> dict:
        """The chunk execution figures (idle steps, overruns, inference time, delay, boundary jerk) averaged
        over the trials that predicted a chunk: one that ended before the handover has none to average."""
        figures = [e["execution"] for e in self.episodes if e.get("execution", {}).get("chunks")]
        if not figures:
            return {}
        return {f"mean_{key.removeprefix('mean_')}": float(np.mean([f[key] for f in figures])) for key in figures[0]}


ControllerFactory = Callable[[TaskInstance, int], Controller]  # (scene, trial seed) -> a fresh controller


def evaluate_controller(
    make_controller: ControllerFactory,
    task_name: str,
    trials: int,
    seed: int = 10_000,
    region: str = "train",
    variant: str = "seen",
    on_trial: Callable[[dict], None] = lambda _: None,
    render: bool = True,
    arm_control: str | None = None,
) -> PolicyEvalReport:
    """Run `trials` seeded episodes with a fresh controller each; compare each to the expert on its scene.
    `render=False` skips the cameras, for controllers that read no images; `arm_control` overrides the task's."""
    task = make_task(task_name)
    report = PolicyEvalReport(task_name, 0, 0)
    for k in range(trials):
        instance = task.sample(seed + k, region, variant)
        controller = make_controller(instance, seed + k)
        episode: EpisodeRecord = run_episode(
            task,
            instance,
            controller,
            SimConfig(render=render, arm_control=arm_control),
            record=False,
            stop_on_success=True,
        )
        reference = expert_force_statistic(task, instance, seed + k)
        trial = trial_record(
            seed + k, episode.success, episode.reason, episode.force_statistic, reference, episode.summary
        )
        if hasattr(controller, "execution_figures"):
            trial["execution"] = controller.execution_figures()
        report.trials += 1
        report.successes += int(episode.success)
        report.force_costs.append(trial["force_cost_n"])
        report.episodes.append(trial)
        on_trial(trial)
    return report


def evaluate_policy(
    policy_factory: Callable[[], object],
    task_name: str,
    trials: int,
    seed: int = 10_000,
    region: str = "train",
    variant: str = "seen",
    on_trial: Callable[[dict], None] = lambda _: None,
    execute: int | None = None,
    execution: Execution | None = None,
) -> PolicyEvalReport:
    """Run `trials` seeded episodes with the policy after the expert's approach; compare to the expert.
    `execute` re-plans after that many rows of each chunk instead of the checkpoint's `action_execute`;
    `execution` sets how prediction time is spent (`Execution`: blocking, async, rtc, and the delay)."""
    task = make_task(task_name)
    # Delays are charged in the simulated robot's control periods.
    execution = dataclasses.replace(execution or Execution(), control_hz=SimConfig().control_hz)
    policy = policy_factory()
    PolicyController(policy, execute, execution)  # a bad `execute` fails here, before any episode
    if hasattr(policy, "warm_up"):
        policy.warm_up()  # compile (when compiled) before the first trial, not inside its first chunk

    def make(instance: TaskInstance, trial_seed: int) -> Controller:
        return PolicyAfterHandover(
            instance, np.random.default_rng([trial_seed, 11]), policy, task.approach_gripper, execute, execution
        )

    return evaluate_controller(
        make, task_name, trials, seed, region, variant, on_trial, arm_control=policy_arm_control(policy)
    )


LEROBOT_STARTS = ("handover", "home")


class LeRobotAfterHandover(Expert):
    """The expert's approach, then a LeRobot policy's actions, one per period, until the episode ends."""

    def __init__(self, instance, rng, policy, gripper_during_approach: float = 0.0) -> None:
        super().__init__(instance, rng)
        self.gripper_during_approach = gripper_during_approach
        self.controller = LeRobotController(policy, instance.instruction)

    def script(self, obs: Observation) -> Script:
        handover = yield from self.approach(obs, gripper=self.gripper_during_approach)
        obs = yield Command(handover, self.gripper_during_approach)
        self.controller.policy.reset()
        while True:
            obs = yield self.controller.act(obs)


def evaluate_lerobot(
    policy: LeRobotPolicy,
    task_name: str,
    trials: int,
    seed: int = 10_000,
    region: str = "train",
    variant: str = "seen",
    start: str = "handover",
    on_trial: Callable[[dict], None] = lambda _: None,
) -> PolicyEvalReport:
    """A LeRobot policy over `trials` seeded episodes, judged and compared with the expert as ForceFlow is:
    from the expert's handover (`start="handover"`) or the whole episode from the home pose (`"home"`)."""
    if start not in LEROBOT_STARTS:
        raise ConfigError(f"unknown start {start!r}; use one of {', '.join(LEROBOT_STARTS)}")
    task = make_task(task_name)

    def make(instance: TaskInstance, trial_seed: int) -> Controller:
        if start == "handover":
            rng = np.random.default_rng([trial_seed, 11])
            return LeRobotAfterHandover(instance, rng, policy, task.approach_gripper)
        policy.reset()
        return LeRobotController(policy, instance.instruction)

    return evaluate_controller(make, task_name, trials, seed, region, variant, on_trial)


BLIND_TASKS = ("stamp", "press")  # the tasks whose contact phase is one push along the normal
# Every millimetre from 15 to 80 mm: on the stiff arm a force window is about a millimetre of depth wide,
# so a coarser grid would understate the best a blind push can do.
BLIND_DEPTHS_M = tuple(np.round(np.arange(0.015, 0.0801, 0.001), 3))
SWEEP_SEED = 0  # the sweep's training scenes are seeds 0, 1, ... of the train region (the collect seeds)


def contact_gap_m(episode: EpisodeRecord, threshold_n: float = 1.0) -> float:
    """How far (m) the tool moved below its handover before the force first passed `threshold_n`:
    where a recorded episode (an expert's) met the contact, relative to the frame a policy works in."""
    z = episode.array("tcp_pose")[:, 2]
    force = np.linalg.norm(episode.array("wrench")[:, :3], axis=1)
    start = episode.handover_index
    touch = start + int(np.argmax(force[start:] > threshold_n))
    return float(z[start] - z[touch])


def require_blind_task(task_name: str) -> None:
    if task_name not in BLIND_TASKS:
        raise ConfigError(
            f"the blind baseline is defined for {', '.join(BLIND_TASKS)} (one push along the normal); "
            f"{task_name!r} needs a contact motion of its own"
        )


def blind_factory(depth_m: float) -> ControllerFactory:
    def make(instance: TaskInstance, trial_seed: int) -> Controller:
        return BlindRelativeDepth(instance, np.random.default_rng([trial_seed, 11]), depth_m)

    return make


def sweep_blind_depth(
    task_name: str, scenes: int = 6, depths_m: tuple[float, ...] = BLIND_DEPTHS_M, on_depth=lambda *_: None
) -> tuple[float, dict[float, float]]:
    """The blind script's one depth, chosen on `scenes` training scenes: the most successes, then the
    smaller depth. Returns it and every depth's success rate."""
    require_blind_task(task_name)
    rates = {}
    for depth in depths_m:
        report = evaluate_controller(blind_factory(depth), task_name, scenes, SWEEP_SEED, render=False)
        rates[float(depth)] = report.success_rate
        on_depth(float(depth), rates[float(depth)])
    best = max(rates, key=lambda d: (rates[d], -d))
    return best, rates


__all__ = [
    "BLIND_TASKS",
    "LEROBOT_STARTS",
    "LeRobotAfterHandover",
    "PolicyAfterHandover",
    "PolicyEvalReport",
    "blind_factory",
    "contact_gap_m",
    "evaluate_controller",
    "evaluate_lerobot",
    "evaluate_policy",
    "expert_force_statistic",
    "policy_chunks",
    "require_blind_task",
    "sweep_blind_depth",
    "trial_record",
]

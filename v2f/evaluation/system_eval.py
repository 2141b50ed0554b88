"""`v2f eval`: seeded episodes of the whole system, or of a policy alone, and the paper's figures.

Two arms, as the paper's spatial-OOD table compares them:

- **ForceFlow + V2F** (the default): the pointer finds the keypoint, the planner brings the tool to
  the approach pose, the positional handover starts the interaction-mode policy there.
- **Policy alone** (`--no-v2f`): a `full`-mode policy (trained on whole episodes in the base
  frame) runs closed loop from the home pose, with no pointing and no planner.

Each trial's force statistic is compared with the scripted expert's on the same scene (the
force-fidelity cost). Trials run in worker processes when asked, local ones or a Ray cluster's;
every worker gets its own simulator and models and one torch thread, and the trial list is fixed
by the seeds, so the figures do not depend on the number of workers or where they run.
"""

from __future__ import annotations

import multiprocessing
from collections import Counter
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from v2f.errors import ConfigError
from v2f.runtime.policy import Execution
from v2f.runtime.robot import Observation
from v2f.shipped_models import models_dir
from v2f.sim.episode import SCENE_MODELS, run_episode
from v2f.sim.robot import SimConfig
from v2f.sim.tasks import make_task
from v2f.sim.tasks.expert import Expert, Script


def default_policy_dir(task: str, mode: str = "interaction") -> Path:
    """Where the shipped policy of `task` lives: `models/policies/TASK` (`_full` for the policy-alone arm),
    in the checkout or the wheel's copy (`v2f.shipped_models`)."""
    return models_dir() / "policies" / (task if mode == "interaction" else f"{task}_full")


def resolve_policy_dir(task: str, policy: str | Path | None, mode: str) -> Path:
    path = Path(policy) if policy else default_policy_dir(task, mode)
    if not (path / "checkpoint.pt").exists():
        hint = "" if mode == "interaction" else " --mode full"
        raise ConfigError(
            f"no contact policy for task {task!r} in {path}: train one with `v2f train policy --dataset DEMOS "
            f"--preset sim{hint} --out {path}` or pass --policy DIR"
        )
    return path


class PolicyFromHome(Expert):
    """A `full`-mode policy from the very first step, in the base frame: the paper's policy-alone arm."""

    def __init__(self, instance, rng, policy) -> None:
        super().__init__(instance, rng)
        self.policy = policy
        self.handover_step = 0

    def script(self, obs: Observation) -> Script:
        from v2f.evaluation.policy_eval import policy_chunks

        self.policy.reset()
        yield from policy_chunks(self.policy, obs)


@dataclass(frozen=True)
class EvalRequest:
    task: str
    trials: int
    region: str = "ood"
    seed: int = 20_000
    use_v2f: bool = True
    policy: str | None = None  # checkpoint folder; default: the shipped one for the arm
    pointer: str | None = None  # keypoint-head folder, http://HOST:PORT (a server) or "oracle"; default: shipped head
    pointer_model: str | None = None  # the server's model; default: the first it lists
    pointer_api_key: str | None = field(default=None, repr=False)  # the server's key; never in a report
    answer_format: str = "embodied-r1"  # what the server's model answers in
    scene: str = "perceived"  # the planner's obstacles: from the fixed camera's depth, or "oracle" (exact)
    device: str = "cpu"
    seconds: float | None = None  # interaction time limit; default: the task's episode time
    fast: bool = True  # the restructured bf16 sampler (False: the plain fp32 one)
    compile: bool = False  # torch.compile it: costly once per process, repaid only over many chunks (docs/results.md)
    execution: Execution = field(default_factory=Execution)  # how prediction time is spent (blocking, async, rtc)

    @property
    def mode(self) -> str:
        """The policy mode the arm needs: interaction (after the handover) or full (from home)."""
        return "interaction" if self.use_v2f else "full"

    @property
    def arm(self) -> str:
        return "forceflow+v2f" if self.use_v2f else "policy_alone"


@dataclass
class SystemEvalReport:
    request: EvalRequest
    episodes: list[dict] = field(default_factory=list)

    @property
    def success_rate(self) -> float:
        return float(np.mean([e["success"] for e in self.episodes])) if self.episodes else 0.0

    @property
    def force_cost_n(self) -> float:
        return float(np.mean([e["force_cost_n"] for e in self.episodes])) if self.episodes else 0.0

    def to_json(self) -> dict:
        r = self.request
        reasons = dict(Counter(reason_kind(episode["reason"]) for episode in self.episodes))
        return {
            "task": r.task,
            "region": r.region,
            "arm": r.arm,
            "scene": r.scene if r.use_v2f else None,
            "pointer": _pointer_name(r) if r.use_v2f else None,
            "success_rate": self.success_rate,
            "success_interval_95": wilson_interval(sum(e["success"] for e in self.episodes), len(self.episodes)),
            "force_cost_n": self.force_cost_n,
            "trials": len(self.episodes),
            "seed": r.seed,
            "reasons": reasons,
            "execution": {
                "mode": r.execution.mode,
                "delay_steps": "measured" if r.execution.delay_steps is None else r.execution.delay_steps,
                **_mean_execution(self.episodes),
            },
            "episodes": self.episodes,
        }


def _pointer_name(request: EvalRequest) -> str:
    """The pointer as a report names it: a server with the model asked for (never its key)."""
    from pointing.pointer import is_server_address

    if is_server_address(request.pointer):
        return f"{request.pointer} (model {request.pointer_model or 'the first listed'}, {request.answer_format})"
    return request.pointer or "keypoint head"


def _mean_execution(episodes: list[dict]) -> dict:
    """The trials' chunk execution figures averaged (those that reached the policy)."""
    figures = [e["execution"] for e in episodes if e.get("execution")]
    if not figures:
        return {}
    return {f"mean_{key.removeprefix('mean_')}": float(np.mean([f[key] for f in figures])) for key in figures[0]}


def reason_kind(reason: str) -> str:
    """The kind of an episode's end ("timeout", "force limit", "command rejected"): its text before
    the first colon, so that trials that failed the same way tally together whatever the figures."""
    return reason.split(":", 1)[0].strip()


def wilson_interval(successes: int, trials: int, z: float = 1.96) -> tuple[float, float]:
    """The Wilson score interval of a success rate (95 % by default): honest at 0 % and 100 % too."""
    if trials <= 0:
        return (0.0, 1.0)
    p = successes / trials
    centre = (p + z * z / (2 * trials)) / (1 + z * z / trials)
    half = z * np.sqrt(p * (1 - p) / trials + z * z / (4 * trials * trials)) / (1 + z * z / trials)
    return (float(max(0.0, centre - half)), float(min(1.0, centre + half)))


def markdown_table(reports: list[dict]) -> str:
    """One row per report (`to_json()` objects): task, region, arm, scene, success with its interval, force cost."""
    lines = [
        "| task | region | arm | scene | success | 95 % interval | force cost (N) | trials |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for r in reports:
        low, high = r.get("success_interval_95") or wilson_interval(round(r["success_rate"] * r["trials"]), r["trials"])
        lines.append(
            f"| {r['task']} | {r['region']} | {r['arm']} | {r.get('scene') or '-'} | {100 * r['success_rate']:.0f} % "
            f"| {100 * low:.0f}-{100 * high:.0f} % | {r['force_cost_n']:.2f} | {r['trials']} |"
        )
    return "\n".join(lines) + "\n"


_WORKER: dict = {}


def _load(request: EvalRequest) -> None:
    """Models for this process, loaded once per worker."""
    from contact_policy.policy import ForceFlowPolicy

    if _WORKER.get("request") == request:
        return
    mode = request.mode
    policy = ForceFlowPolicy.from_checkpoint(
        resolve_policy_dir(request.task, request.policy, mode),
        request.device,
        fast=request.fast,
        compile=request.compile,
    )
    if policy.config.mode != mode:
        raise ConfigError(
            f"the {request.arm} arm needs a policy trained with --mode {mode}; this one was trained in "
            f"{policy.config.mode!r} mode"
        )
    policy.warm_up()  # compile (when compiled) now, not inside the first trial's first chunk
    pointer = request.pointer  # "oracle" is made per scene, in the trial
    if request.use_v2f and request.pointer != "oracle":
        from pointing.pointer import open_pointer

        pointer = open_pointer(request.pointer, request.pointer_model, request.pointer_api_key, request.answer_format)
    _WORKER.update(request=request, policy=policy, pointer=pointer)


def run_trial(request: EvalRequest, seed: int) -> dict:
    """One seeded episode of the requested arm and the expert on the same scene."""
    from v2f.evaluation.policy_eval import expert_force_statistic, trial_record
    from v2f.runtime.handover import V2FConfig
    from v2f.sim.episode import policy_arm_control, run_v2f

    _load(request)
    task = make_task(request.task)
    instance = task.sample(seed, request.region)
    policy = _WORKER["policy"]
    if request.use_v2f:
        config = V2FConfig(interaction_timeout_s=request.seconds, execution=request.execution)
        result = run_v2f(
            task,
            instance,
            _WORKER["pointer"],
            policy,
            request.scene,
            config,
            seed=seed,
            arm_control=policy_arm_control(policy),
        )
        success, reason, statistic = result.success, result.reason, result.force_statistic_n
        summary, execution = result.task_summary, result.execution
    else:
        controller = PolicyFromHome(instance, np.random.default_rng([seed, 11]), policy)
        episode = run_episode(
            task,
            instance,
            controller,
            SimConfig(arm_control=policy_arm_control(policy)),
            request.seconds,
            record=False,
            stop_on_success=True,
        )
        success, statistic, summary = episode.success, episode.force_statistic, episode.summary
        reason, execution = episode.reason, {}
    reference = expert_force_statistic(task, instance, seed)
    trial = trial_record(seed, success, reason, statistic, reference, summary)
    if execution:
        trial["execution"] = execution
    return trial


def _worker_init() -> None:
    import torch

    torch.set_num_threads(1)


def _trial_in_worker(job: tuple[EvalRequest, int]) -> dict:
    return run_trial(*job)


def _trials(request: EvalRequest, workers: int, ray_address: str | None = None) -> Iterator[dict]:
    seeds = [request.seed + k for k in range(request.trials)]
    if ray_address is not None:
        from v2f.evaluation.ray_trials import ray_session, ray_trials

        with ray_session(ray_address, local_cpus=workers) as ray:
            _load(request)  # fail here, with the clear error, before any task is sent
            yield from ray_trials(ray, request, seeds)
        return
    if workers <= 1:
        for seed in seeds:
            yield run_trial(request, seed)
        return
    _load(request)  # fail here, with the clear error, before any worker starts
    context = multiprocessing.get_context("spawn")  # no forked GL contexts or torch thread pools
    with context.Pool(workers, initializer=_worker_init) as pool:
        yield from pool.imap(_trial_in_worker, [(request, seed) for seed in seeds])


def evaluate_system(
    request: EvalRequest,
    workers: int = 1,
    on_trial: Callable[[dict], None] = lambda _: None,
    ray_address: str | None = None,
) -> SystemEvalReport:
    """Run the request's seeded trials (in `workers` processes, or as Ray tasks on the cluster at
    `ray_address`: v2f.evaluation.ray_trials) and collect them in seed order."""
    if request.trials < 1:
        raise ConfigError(f"--trials must be >= 1, got {request.trials}")
    if request.scene not in SCENE_MODELS:
        raise ConfigError(f"unknown scene model {request.scene!r}; use one of {', '.join(SCENE_MODELS)}")
    report = SystemEvalReport(request)
    for trial in _trials(request, workers, ray_address):
        report.episodes.append(trial)
        on_trial(trial)
    return report


__all__ = [
    "EvalRequest",
    "PolicyFromHome",
    "SystemEvalReport",
    "default_policy_dir",
    "evaluate_system",
    "markdown_table",
    "resolve_policy_dir",
    "run_trial",
    "wilson_interval",
]

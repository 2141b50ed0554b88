"""`v2f eval`: the whole system (or a policy alone) over seeded episodes; `v2f eval policy`: a
contact policy from the expert's handover pose."""

from __future__ import annotations

import argparse
import sys
from typing import TYPE_CHECKING

from cli.arguments import count, number, positive, seed, writable_output
from cli.data import add_lerobot_python_flag
from cli.output import (
    add_compile_flag,
    add_execution_flags,
    add_overwrite_flag,
    add_ray_flag,
    execution_from,
    print_json,
)
from cli.pointer_flags import add_server_flags, client_api_key
from cli.vocabulary import add_flag

if TYPE_CHECKING:
    from cli.main import CommandGroups


def _progress(args: argparse.Namespace, message: str) -> None:
    if not args.quiet:
        print(message, file=sys.stderr)


def _trial_bar(trials: int, description: str, quiet: bool):
    """A progress bar over trials and the callback that advances it, showing successes so far."""
    from tqdm import tqdm

    bar = tqdm(total=trials, desc=description, unit="trial", file=sys.stderr, disable=quiet)
    wins = 0

    def tick(trial: dict) -> None:
        nonlocal wins
        wins += int(trial["success"])
        bar.update(1)
        bar.set_postfix(success=f"{wins}/{bar.n}")

    return bar, tick


def _eval_policy(args: argparse.Namespace) -> int:
    from v2f.errors import ConfigError
    from v2f.evaluation.policy_eval import (
        blind_factory,
        evaluate_controller,
        evaluate_policy,
        require_blind_task,
        sweep_blind_depth,
    )

    if args.lerobot is not None:
        return _eval_lerobot(args)
    if args.start != "handover":
        raise ConfigError(
            "--start home runs a LeRobot policy from the home pose (--lerobot); ForceFlow starts at the handover"
        )
    extra: dict = {"controller": args.controller}
    if args.sampler != "fast" and args.controller != "policy":
        raise ConfigError(
            f"--sampler chooses how a policy's chunks are sampled; --controller {args.controller} has none"
        )
    if args.execute_steps is not None and args.controller != "policy":
        raise ConfigError(f"--execute-steps re-plans a policy's chunks; --controller {args.controller} has none")
    if (args.execution != "blocking" or args.delay_steps != 0) and args.controller != "policy":
        raise ConfigError(
            f"--execution and --delay-steps run a policy's chunks; --controller {args.controller} has none"
        )
    if args.controller == "policy":
        if args.policy is None:
            raise ConfigError(
                "v2f eval policy needs --policy DIR (or --controller blind for the wrench-blind baseline)"
            )
        from contact_policy.policy import ForceFlowPolicy

        bar, tick = _trial_bar(args.trials, f"eval {args.task}", args.quiet)
        report = evaluate_policy(
            lambda: ForceFlowPolicy.from_checkpoint(
                args.policy, device=args.device, compile=args.compile, fast=args.sampler == "fast"
            ),
            args.task,
            args.trials,
            seed=args.seed,
            region=args.region,
            variant=args.variant,
            on_trial=tick,
            execute=args.execute_steps,
            execution=execution_from(args),
        )
        extra["sampler"] = args.sampler
        if args.execute_steps is not None:
            extra["execute_steps"] = args.execute_steps
        delay = "measured" if args.delay_steps is None else args.delay_steps
        extra["execution"] = {"mode": args.execution, "delay_steps": delay, **report.execution_summary()}
    elif args.controller == "expert":
        from v2f.sim.tasks import make_expert

        bar, tick = _trial_bar(args.trials, f"eval expert {args.task}", args.quiet)
        report = evaluate_controller(
            make_expert, args.task, args.trials, args.seed, args.region, args.variant, tick, render=False
        )
    else:
        require_blind_task(args.task)
        if args.blind_depth_mm is not None:
            depth = args.blind_depth_mm / 1000.0
        else:
            _progress(args, f"[eval policy] sweeping the blind depth on {args.sweep_trials} training scenes")
            depth, rates = sweep_blind_depth(
                args.task,
                args.sweep_trials,
                on_depth=lambda d, r: _progress(args, f"  depth {1000 * d:.0f} mm: {100 * r:.0f} %"),
            )
            extra["sweep"] = {f"{1000 * d:.0f}": r for d, r in rates.items()}
        extra["blind_depth_mm"] = round(1000 * depth, 1)
        bar, tick = _trial_bar(args.trials, f"eval blind {args.task}", args.quiet)
        report = evaluate_controller(
            blind_factory(depth), args.task, args.trials, args.seed, args.region, args.variant, tick, render=False
        )
    bar.close()
    figures = {**report.to_json(), "region": args.region, "variant": args.variant, **extra}
    if args.json:
        print_json(figures)
    print(
        f"{args.task} ({args.controller}): success {100 * report.success_rate:.0f} % over {report.trials} trials, "
        f"force cost {report.force_cost_n:.2f} N",
        file=sys.stderr,
    )
    return 0


def _eval_lerobot(args: argparse.Namespace) -> int:
    """`v2f eval policy --lerobot`: a LeRobot policy through the same loop, judge and force-fidelity cost."""
    from v2f.errors import ConfigError
    from v2f.evaluation.policy_eval import evaluate_lerobot
    from v2f.lerobot.bridge import lerobot_python
    from v2f.lerobot.policy import LeRobotPolicy

    if args.policy is not None or args.controller != "policy":
        raise ConfigError("--lerobot evaluates a LeRobot policy; leave out --policy and --controller")
    chunk_flags = args.execute_steps is not None or args.execution != "blocking" or args.delay_steps != 0
    if chunk_flags or args.sampler != "fast":
        raise ConfigError(
            "--execute-steps, --execution, --delay-steps and --sampler run ForceFlow's chunks; a LeRobot policy "
            "queues its own (set its n_action_steps when training)"
        )
    python = lerobot_python(args.lerobot_python)
    with LeRobotPolicy(args.lerobot, python, device=args.device) as policy:
        bar, tick = _trial_bar(args.trials, f"eval {policy.type} {args.task} (from {args.start})", args.quiet)
        report = evaluate_lerobot(
            policy, args.task, args.trials, args.seed, args.region, args.variant, args.start, on_trial=tick
        )
        bar.close()
    figures = {
        **report.to_json(),
        "region": args.region,
        "variant": args.variant,
        "controller": "lerobot",
        "lerobot": {"path": policy.path, "type": policy.type, "start": args.start},
    }
    if args.json:
        print_json(figures)
    print(
        f"{args.task} (LeRobot {policy.type}, from {args.start}): success {100 * report.success_rate:.0f} % over "
        f"{report.trials} trials, force cost {report.force_cost_n:.2f} N",
        file=sys.stderr,
    )
    return 0


def _eval_system(args: argparse.Namespace) -> int:
    import json

    from pointing.atomic_io import write_text_atomic
    from v2f.errors import ConfigError
    from v2f.evaluation.system_eval import (
        EvalRequest,
        SystemEvalReport,
        evaluate_system,
        markdown_table,
        resolve_policy_dir,
    )

    if args.task is None:
        raise ConfigError("v2f eval needs --task (or a subcommand: `v2f eval policy`, `v2f eval pointer`)")
    request = EvalRequest(
        task=args.task,
        trials=args.trials,
        region=args.region,
        seed=args.seed,
        use_v2f=not args.no_v2f,
        policy=args.policy,
        pointer=args.pointer,
        pointer_model=args.model,
        pointer_api_key=client_api_key(args),
        answer_format=args.answer_format,
        scene=args.scene,
        device=args.device,
        seconds=args.max_interaction_s,
        compile=args.compile,
        execution=execution_from(args),
    )
    resolve_policy_dir(args.task, args.policy, request.mode)  # fail before the bar
    suffix = f"_{request.scene}" if request.use_v2f and request.scene != "perceived" else ""
    out = writable_output(
        args.out or f"runs/eval/{args.task}_{args.region}_{request.arm}{suffix}.json", "--out", args.overwrite
    )
    writable_output(out.with_suffix(".md"), "--out's table", args.overwrite)
    bar, tick = _trial_bar(args.trials, f"eval {args.task} ({request.arm}, {args.region})", args.quiet)
    so_far = SystemEvalReport(request)

    def keep(trial: dict) -> None:
        """Write the trials so far after each one, so a stopped evaluation keeps what it measured."""
        tick(trial)
        so_far.episodes.append(trial)
        write_text_atomic(out, json.dumps({**so_far.to_json(), "complete": False}, indent=1))

    report = evaluate_system(request, workers=args.workers, on_trial=keep, ray_address=args.ray)
    bar.close()
    figures = {**report.to_json(), "complete": True}
    write_text_atomic(out, json.dumps(figures, indent=1))
    write_text_atomic(out.with_suffix(".md"), markdown_table([figures]))
    if args.json:
        print_json(figures)
    print(markdown_table([figures]), file=sys.stderr)
    print(f"wrote {out} and {out.with_suffix('.md')}", file=sys.stderr)
    return 0


def register(commands: argparse._SubParsersAction, groups: CommandGroups) -> None:
    from v2f.sim.tasks import REGION_NAMES, TASK_NAMES, VARIANT_NAMES

    system = groups.own_command("eval")
    system.description = (
        "Without a subcommand: seeded episodes of ForceFlow + V2F (pointing, planning, handover, policy) or, with "
        "--no-v2f, of a full-mode policy alone from the home pose; writes JSON and a markdown table."
    )
    system.add_argument("--task", choices=TASK_NAMES)
    system.add_argument("--trials", type=count(1), default=20)
    system.add_argument("--region", default="ood", choices=REGION_NAMES)
    system.add_argument("--seed", type=seed, default=20_000, help="scene seed of the first trial (then +1, ...)")
    system.add_argument("--no-v2f", action="store_true", help="the policy alone from the home pose (--mode full)")
    system.add_argument("--policy", default=None, help="checkpoint folder; default: models/policies/TASK[_full]")
    system.add_argument(
        "--pointer",
        default=None,
        help="keypoint-head folder, a pointer server http://HOST:PORT (vLLM, v2f serve pointer) or 'oracle'; "
        "default: the shipped head",
    )
    add_server_flags(system)
    system.add_argument(
        "--answer-format", default="embodied-r1", help="point format a server's model answers in (default embodied-r1)"
    )
    system.add_argument(
        "--scene",
        default="perceived",
        choices=("perceived", "oracle"),
        help="the planner's obstacles: perceived from depth (default) or the simulator's exact geometry",
    )
    add_flag(
        system,
        "--max-interaction-s",
        renamed_from=("--seconds",),
        type=positive,
        default=None,
        help="interaction time limit (default: the task's)",
    )
    system.add_argument("--workers", type=count(1), default=1, help="parallel worker processes, one torch thread each")
    add_ray_flag(system)
    system.add_argument("--out", default=None, help="JSON path (default runs/eval/TASK_REGION_ARM.json; .md beside)")
    add_overwrite_flag(system)
    system.add_argument("--device", default="cpu")
    add_compile_flag(system)
    add_execution_flags(system)
    system.add_argument("--json", action="store_true")
    system.set_defaults(handler=_eval_system)

    policy = groups["eval"].add_parser("policy", help="a trained contact policy, closed loop from the handover pose")
    add_flag(
        policy, "--policy", renamed_from=("--checkpoint",), default=None, help="folder written by `v2f train policy`"
    )
    policy.add_argument(
        "--controller",
        default="policy",
        choices=("policy", "blind", "expert"),
        help="the checkpoint's policy; the wrench-blind baseline (stamp, press): one fixed push along the normal "
        "from the same handover, its depth swept on training scenes; or the scripted expert (the reference)",
    )
    policy.add_argument(
        "--blind-depth-mm",
        type=number(0.0, 200.0, exclusive_minimum=True),
        default=None,
        help="the blind push's depth (default: swept)",
    )
    add_flag(
        policy,
        "--sweep-trials",
        renamed_from=("--sweep-scenes",),
        type=count(1),
        default=6,
        help="training scenes per depth the blind depth is chosen on",
    )
    policy.add_argument(
        "--lerobot",
        default=None,
        metavar="PATH_OR_DIR",
        help="a trained LeRobot policy instead (lerobot-train's output folder, a checkpoint, its pretrained_model "
        "folder or a Hub id), run in the LeRobot environment",
    )
    add_lerobot_python_flag(policy)
    policy.add_argument(
        "--start",
        default="handover",
        choices=("handover", "home"),
        help="with --lerobot: take over at the expert's handover (default) or run the whole episode from home",
    )
    policy.add_argument("--task", required=True, choices=TASK_NAMES)
    policy.add_argument("--trials", type=count(1), default=20)
    policy.add_argument("--seed", type=seed, default=10_000, help="scene seed of the first trial (then +1, ...)")
    policy.add_argument("--region", default="train", choices=REGION_NAMES)
    add_flag(policy, "--variant", renamed_from=("--variants",), default="seen", choices=VARIANT_NAMES)
    policy.add_argument("--device", default="cpu")
    policy.add_argument(
        "--execute-steps",
        type=count(1),
        default=None,
        help="re-plan after this many rows of each chunk (default: the checkpoint's action_execute)",
    )
    add_compile_flag(policy)
    policy.add_argument(
        "--sampler",
        default="fast",
        choices=("fast", "plain"),
        help="the chunk sampler: fast (restructured, bf16; what v2f runs) or plain (the network as trained, eager "
        "fp32), to check that the fast path does not change the closed loop",
    )
    add_execution_flags(policy)
    policy.add_argument("--json", action="store_true")
    policy.set_defaults(handler=_eval_policy)

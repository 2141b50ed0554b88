"""`v2f run`: one instruction to a finished (or cleanly failed) contact task on the simulated robot."""

from __future__ import annotations

import argparse
import sys
from typing import TYPE_CHECKING

from cli.arguments import positive, seed, threads, writable_output
from cli.hardware import add_robot_flags, check_robot_flags, run_on_xarm
from cli.output import add_compile_flag, add_execution_flags, add_overwrite_flag, execution_from, print_json
from cli.pointer_flags import add_server_flags, client_api_key
from cli.vocabulary import add_flag

if TYPE_CHECKING:
    from cli.main import CommandGroups


def _set_policy_threads(policy, requested: int | str | None, quiet: bool) -> dict | None:
    """Intra-op threads for the policy: as given, or with "auto" timed on this machine before the episode."""
    import torch

    if requested is None:
        return None
    if requested != "auto":
        torch.set_num_threads(requested)
        return None
    from contact_policy.threads import choose_policy_threads

    choice = choose_policy_threads(policy)
    if not quiet:
        slowest = ", ".join(f"{count}: {ms:.1f} ms" for count, ms in choice.slowest_ms.items())
        print(f"[v2f run] threads: {choice.threads} (slowest chunk per count: {slowest})", file=sys.stderr)
    return choice.to_json()


def _run(args: argparse.Namespace) -> int:
    from contact_policy.errors import ContactPolicyError
    from contact_policy.policy import ForceFlowPolicy
    from pointing.errors import PointingError
    from pointing.pointer import is_server_address, load_pointer, open_pointer
    from v2f.errors import ConfigError
    from v2f.evaluation.system_eval import resolve_policy_dir
    from v2f.runtime.handover import V2FConfig, task_from_instruction
    from v2f.sim.episode import policy_arm_control, run_v2f
    from v2f.sim.tasks import make_task

    check_robot_flags(args)
    task_name = args.task or task_from_instruction(args.instruction)
    if args.task is not None:
        try:
            named = task_from_instruction(args.instruction)
        except ConfigError:
            named = None  # the instruction names no task: --task decides
        if named is not None and named != args.task:
            raise ConfigError(
                f"--task {args.task} contradicts the instruction {args.instruction!r}, which names {named}; "
                "drop --task or change the instruction"
            )
    rrd = writable_output(args.rrd or f"runs/{task_name}_{args.region}_{args.seed}.rrd", "--rrd", args.overwrite)
    task = make_task(task_name)
    instance = task.sample(args.seed, args.region)
    try:
        if args.pointer == "oracle":
            pointer = "oracle"
        elif args.pointer_backend == "hf":
            pointer = load_pointer("hf", args.pointer, answer_format=args.answer_format)
        elif args.pointer_backend == "http" and not is_server_address(args.pointer):
            raise ConfigError("--pointer-backend http needs the server: --pointer http://HOST:PORT")
        else:  # the shipped head, a head's folder, or a server: --pointer http://HOST:PORT
            pointer = open_pointer(args.pointer, args.model, client_api_key(args), args.answer_format)
        policy = ForceFlowPolicy.from_checkpoint(
            resolve_policy_dir(task_name, args.policy, "interaction"), device=args.device, compile=args.compile
        )
    except (PointingError, ContactPolicyError) as error:
        print(f"v2f: error: {error}", file=sys.stderr)
        return 2
    thread_choice = _set_policy_threads(policy, args.threads, args.quiet)
    policy.warm_up()  # at the chosen threads: a compiled sampler compiles here, not at the handover
    if args.robot == "xarm":
        return run_on_xarm(args, task, pointer, policy, rrd, thread_choice)
    if not args.quiet:
        print(f"[v2f run] {task_name} ({args.region}, seed {args.seed}): {args.instruction!r}", file=sys.stderr)
    result = run_v2f(
        task,
        instance,
        pointer,
        policy,
        args.scene,
        V2FConfig(execution=execution_from(args), interaction_timeout_s=args.max_interaction_s),
        rrd=rrd,
        instruction=args.instruction,
        arm_control=policy_arm_control(policy),
    )
    figures = result.to_json()
    if thread_choice is not None:
        figures["thread_choice"] = thread_choice
    if args.json:
        print_json(figures)
    for key in (
        "success",
        "reason",
        "pixel",
        "waypoint",
        "scene",
        "planning_ms",
        "stage_seconds",
        "peak_force_n",
        "force_statistic_n",
        "rrd",
    ):
        print(f"{key:18s} {figures[key]}", file=sys.stderr)
    if args.spawn:
        import subprocess

        subprocess.Popen(["rerun", str(rrd)])
    return 0 if result.success else 1


def register(commands: argparse._SubParsersAction, groups: CommandGroups) -> None:
    from v2f.sim.tasks import REGION_NAMES, TASK_NAMES

    run = commands.add_parser("run", help="point, plan, hand over and feel: one instruction on the simulated xArm6")
    run.add_argument("--instruction", required=True, help='e.g. "press the bottle"')
    run.add_argument("--task", choices=TASK_NAMES, help="default: told from the instruction")
    run.add_argument("--region", default="train", choices=REGION_NAMES)
    run.add_argument("--seed", type=seed, default=0, help="the scene's seed")
    add_flag(
        run,
        "--pointer",
        renamed_from=("--url",),
        default=None,
        help="keypoint-head checkpoint, a Qwen2.5-VL folder (with --pointer-backend hf), a pointer server "
        "http://HOST:PORT (vLLM, v2f serve pointer), or 'oracle' (the ground-truth keypoint); default: the shipped "
        "keypoint head",
    )
    run.add_argument("--pointer-backend", default="keypoint", choices=("keypoint", "hf", "http"))
    add_server_flags(run)
    run.add_argument(
        "--answer-format", default="embodied-r1", help="point format a VLM pointer answers in (default embodied-r1)"
    )
    run.add_argument(
        "--scene",
        default="perceived",
        choices=("perceived", "oracle"),
        help="the planner's obstacles: perceived from the fixed camera's depth (default), or the simulator's exact "
        "geometry (an upper bound)",
    )
    run.add_argument("--policy", default=None, help="contact-policy checkpoint folder; default: models/policies/TASK")
    run.add_argument("--device", default="cpu")
    run.add_argument(
        "--threads",
        type=threads,
        help="the policy's intra-op threads, or 'auto': timed at each count on this machine before the episode, "
        "the count whose slowest chunk is quickest kept (default: torch's, one per core)",
    )
    run.add_argument(
        "--max-interaction-s", type=positive, default=None, help="interaction time limit (default: the task's)"
    )
    add_compile_flag(run)
    add_execution_flags(run)
    run.add_argument("--rrd", default=None, help="recording path (default runs/TASK_REGION_SEED.rrd)")
    add_overwrite_flag(run, "--rrd")
    run.add_argument("--spawn", action="store_true", help="open the Rerun viewer on the recording")
    add_robot_flags(run)
    run.add_argument("--json", action="store_true")
    run.set_defaults(handler=_run)

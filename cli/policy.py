"""`v2f train policy`, `v2f bench policy` and `v2f bench train`: the ForceFlow contact policy (contact_policy/)."""

from __future__ import annotations

import argparse
import dataclasses
import sys
from pathlib import Path
from typing import TYPE_CHECKING

from cli.arguments import count, positive, seed, threads, writable_output
from cli.config_flags import add_config_flags, config_changes
from cli.output import print_figures, print_json
from cli.vocabulary import add_flag

if TYPE_CHECKING:
    from cli.main import CommandGroups


def _say(message: str) -> None:
    print(f"[policy] {message}", file=sys.stderr, flush=True)


def _known_errors():
    from contact_policy.errors import ContactPolicyError

    return ContactPolicyError


def _set_threads(threads: int | str | None) -> None:
    if threads and threads != "auto":  # "auto" is chosen by timing, once the work is built
        import torch

        torch.set_num_threads(threads)


def _train(args: argparse.Namespace) -> int:
    from contact_policy.config import preset
    from contact_policy.train import train_policy

    writable_output(Path(args.out) / "checkpoint.pt", "--out")  # refuse before any step, not at the first save
    _set_threads(args.threads)
    try:
        overrides = {"mode": args.mode} if args.mode else {}
        if args.action_anchor:
            overrides["action_anchor"] = args.action_anchor
        config, train = preset(args.preset, args.ablation, **overrides)
        train = dataclasses.replace(train, **config_changes(args))
        result = train_policy(
            args.dataset,
            args.out,
            config,
            train,
            resume=args.resume,
            device=args.device,
            progress=not args.quiet,
            preset=args.preset,
            variant=args.ablation,
        )
    except _known_errors() as error:
        print(f"v2f: error: {error}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:  # a checkpoint save is atomic: what is in --out is a whole one, or none
        print(
            f"interrupted: {args.out} keeps the last checkpoint saved (every --checkpoint-every steps), if any; "
            "continue it with the same command and --resume",
            file=sys.stderr,
        )
        return 130
    summary = {
        "step": result.step,
        "loss": result.loss,
        "checkpoint": str(result.checkpoint),
        "seconds": result.seconds,
    }
    if result.rank != 0:  # under torchrun one process reports for the run
        return 0
    if args.json:
        print_json(summary)
    else:
        _say(f"trained to step {result.step}, loss {result.loss:.4f}, checkpoint {result.checkpoint}")
    return 0


def _bench(args: argparse.Namespace) -> int:
    from contact_policy.bench import benchmark_policy

    _set_threads(args.threads)
    try:
        figures = benchmark_policy(
            args.preset,
            euler_steps=args.euler_steps,
            dtype=args.dtype,
            calls=args.calls,
            warmup=args.warmup,
            checkpoint=args.policy,
            compile=args.compile,
            progress=None if args.quiet else _say,
            busy=args.busy_cores,
            auto_threads=args.threads == "auto",
        )
    except _known_errors() as error:
        print(f"v2f: error: {error}", file=sys.stderr)
        return 2
    return print_figures(figures, args.json)


def _bench_train(args: argparse.Namespace) -> int:
    from contact_policy.bench import benchmark_training

    _set_threads(args.threads)
    try:
        figures = benchmark_training(
            args.preset,
            steps=args.steps,
            warmup=args.warmup,
            compile=args.compile,
            progress=None if args.quiet else _say,
        )
    except _known_errors() as error:
        print(f"v2f: error: {error}", file=sys.stderr)
        return 2
    return print_figures(figures, args.json)


def register(commands: argparse._SubParsersAction, groups: CommandGroups) -> None:
    from contact_policy.config import ACTION_ANCHORS, PRESETS, TRAIN_STEPS, VARIANTS, TrainConfig

    train = groups["train"].add_parser(
        "policy", help="train ForceFlow on a demonstration store (torchrun for several processes)"
    )
    train.add_argument("--dataset", required=True, help="v2f-demos zarr store (docs/dataset.md)")
    train.add_argument("--preset", choices=sorted(PRESETS), default="sim")
    add_flag(
        train,
        "--ablation",
        renamed_from=("--variant",),
        choices=list(VARIANTS),
        default="full",
        help="the paper's ablations",
    )
    train.add_argument("--mode", choices=["interaction", "full"], help="default: the preset's (interaction)")
    train.add_argument(
        "--action-anchor",
        choices=list(ACTION_ANCHORS),
        help="what chunk rows are relative to (default: the preset's; docs/contact_policy.md)",
    )
    train.add_argument("--out", required=True, help="run folder: checkpoint.pt and metrics.csv")
    train.add_argument("--resume", action="store_true", help="continue the checkpoint in --out")
    train.add_argument("--device", choices=["auto", "cpu", "cuda"], default="auto")
    # Every TrainConfig field, named as the vocabulary names its meaning (docs/contact_policy.md).
    add_config_flags(
        train,
        TrainConfig,
        {name: chosen.train for name, chosen in sorted(PRESETS.items())},
        flags={"max_steps": "--steps", "step": "--train-step", "num_workers": "--loader-workers"},
        parsers={
            "max_steps": count(1),
            "batch_size": count(1),
            "lr": positive,
            "seed": seed,
            "checkpoint_every": count(1),
            "log_every": count(1),
        },
        choices={"step": TRAIN_STEPS},
        renamed_from={"num_workers": ("--num-workers",)},
    )
    train.add_argument("--threads", type=count(1), help="intra-op threads per process (default: torch's)")
    train.add_argument("--json", action="store_true", help="print the summary as one JSON object on stdout")
    train.set_defaults(handler=_train)

    bench = groups["bench"].add_parser(
        "policy", help="latency of one predict_chunk: fast path vs the plain eager fp32 path, side by side"
    )
    bench.add_argument("--preset", choices=sorted(PRESETS), default="paper")
    add_flag(bench, "--euler-steps", renamed_from=("--steps",), type=count(1), default=20, help="Euler steps per chunk")
    bench.add_argument("--dtype", choices=["fp32", "bf16"], default="bf16", help="the fast path's matmul precision")
    bench.add_argument("--calls", type=count(1), default=50, help="timed calls of each path")
    bench.add_argument("--warmup", type=count(1), default=3, help="untimed calls of each path (the first compiles)")
    add_flag(
        bench,
        "--policy",
        renamed_from=("--checkpoint",),
        help="bench a trained checkpoint folder instead of random weights (must match --preset)",
    )
    bench.add_argument(
        "--compile", action=argparse.BooleanOptionalAction, default=True, help="the fast path through torch.compile"
    )
    bench.add_argument(
        "--threads",
        type=threads,
        help="intra-op threads, or 'auto': the count whose slowest chunk is quickest on this machine, timed under "
        "the same conditions (default: torch's, one per core)",
    )
    bench.add_argument(
        "--busy-cores",
        type=count(0),
        default=0,
        help="keep this many cores busy with other processes (a pinned Python loop each) while timing: the tail "
        "under load (default 0)",
    )
    bench.add_argument("--json", action="store_true", help="print the figures as one JSON object on stdout")
    bench.set_defaults(handler=_bench)

    bench_train = groups["bench"].add_parser(
        "train", help="seconds per training step: the fast step vs the plain one, side by side"
    )
    bench_train.add_argument("--preset", choices=sorted(PRESETS), default="sim")
    bench_train.add_argument("--steps", type=count(1), default=20, help="timed optimisation steps of each")
    bench_train.add_argument("--warmup", type=count(1), default=3, help="untimed steps of each (the first compiles)")
    bench_train.add_argument(
        "--compile", action=argparse.BooleanOptionalAction, default=True, help="the fast step through torch.compile"
    )
    bench_train.add_argument("--threads", type=count(1), help="intra-op threads (default: torch's, one per core)")
    bench_train.add_argument("--json", action="store_true", help="print the figures as one JSON object on stdout")
    bench_train.set_defaults(handler=_bench_train)

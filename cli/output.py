"""How commands print (people read stderr, programs read one JSON object on stdout), and flags they share."""

from __future__ import annotations

import argparse
import json
import sys


def print_json(payload: dict) -> None:
    sys.stdout.write(json.dumps(payload) + "\n")
    sys.stdout.flush()


def print_figures(figures: dict, as_json: bool) -> int:
    """A command's or script's figures: one JSON object on stdout, or one aligned line each on stderr."""
    if as_json:
        print_json(figures)
    else:
        width = max(map(len, figures)) + 2
        for key, value in figures.items():
            print(f"{key:{width}s} {value}", file=sys.stderr)
    return 0


def add_compile_flag(parser) -> None:
    """`--compile` for commands that run a contact policy: one flag, one explanation."""
    parser.add_argument(
        "--compile",
        action=argparse.BooleanOptionalAction,
        default=False,
        help="torch.compile the fast sampler: a compile of a minute or more once, then faster chunks; worth it for "
        "long evaluations (docs/contact_policy.md)",
    )


def add_execution_flags(parser) -> None:
    """`--execution` and `--delay-steps` for commands that run a contact policy (`v2f.runtime.policy.Execution`)."""
    from cli.arguments import delay_steps

    parser.add_argument(
        "--execution",
        default="blocking",
        choices=("blocking", "async", "rtc", "rtc-identity"),
        help="while a chunk is predicted: hold the arm (blocking), run the old chunk and switch (async), "
        "or run it and inpaint the new chunk to join it (rtc: real-time chunking's guided steps; "
        "rtc-identity: the same without the backward pass)",
    )
    parser.add_argument(
        "--delay-steps",
        type=delay_steps,
        default=0,
        help="inference time charged in control steps, or 'measured' (each prediction's wall time); "
        "default 0: the simulator waits for the policy",
    )


def execution_from(args):
    """The `Execution` the flags of `add_execution_flags` ask for."""
    from v2f.runtime.policy import Execution

    return Execution(args.execution, args.delay_steps)


def add_ray_flag(parser) -> None:
    """`--ray ADDRESS` for commands that fan seeded trials out as `--workers` does (v2f.evaluation.ray_trials)."""
    parser.add_argument(
        "--ray",
        metavar="ADDRESS",
        help="run the trials on a Ray cluster: local (started here, --workers CPUs), auto, HOST:PORT or "
        "ray://HOST:PORT; the same records as --workers 1 (pip install 'v2f[ray]')",
    )


def add_overwrite_flag(parser, what: str = "--out") -> None:
    """`--overwrite` for commands that refuse to replace an existing output without being told to."""
    parser.add_argument("--overwrite", action="store_true", help=f"replace an existing {what} (default: refuse)")

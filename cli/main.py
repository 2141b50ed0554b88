"""The `v2f` command line: parses arguments, calls one library function, prints the result.

Human-readable output goes to stderr, `--json` output to stdout as one object. Known errors
(`V2FError`) print one line and exit with status 2; anything else shows its traceback.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Callable, Sequence

from v2f.errors import V2FError

Handler = Callable[[argparse.Namespace], int]


def _print_json(payload: dict) -> None:
    sys.stdout.write(json.dumps(payload) + "\n")


def _sim_check(args: argparse.Namespace) -> int:
    from v2f.sim.check import THRESHOLDS, run_sim_check

    report = run_sim_check(progress=lambda stage: print(f"[sim check] {stage} ...", file=sys.stderr))
    figures = report.to_json()
    if args.json:
        _print_json(figures)
    else:
        for key, value in figures.items():
            if key == "passed":
                continue
            bound = THRESHOLDS.get(key)
            target = f"  (target {bound[0]} {bound[1]:g})" if bound else ""
            print(f"{key:28s} {value:12.6g}{target}", file=sys.stderr)
    failures = report.failures()
    for failure in failures:
        print(f"FAIL {failure}", file=sys.stderr)
    if not failures:
        print("all simulation checks passed", file=sys.stderr)
    return 0 if not failures else 1


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="v2f", description="Vision-to-Force handover for contact-rich manipulation.")
    commands = parser.add_subparsers(dest="command", required=True)

    sim = commands.add_parser("sim", help="the embedded MuJoCo simulation of the xArm6")
    sim_commands = sim.add_subparsers(dest="sim_command", required=True)
    check = sim_commands.add_parser(
        "check", help="measure the simulated robot: kinematics, wrench, depth, real-time factor"
    )
    check.add_argument("--json", action="store_true", help="print the figures as one JSON object on stdout")
    check.set_defaults(handler=_sim_check)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    handler: Handler = args.handler
    try:
        return handler(args)
    except V2FError as error:
        print(f"v2f: error: {error}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    raise SystemExit(main())

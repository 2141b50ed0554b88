"""The `v2f` command line: parses arguments, calls one library function, prints the result.

Each area registers its own subcommands (`cli/sim.py`, ...). Human-readable output goes to
stderr, `--json` output to stdout as one object. Known errors (`V2FError`) print one line and
exit with status 2; anything else shows its traceback.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

from cli import sim
from v2f.errors import V2FError

COMMAND_MODULES = (sim,)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="v2f", description="Vision-to-Force handover for contact-rich manipulation.")
    commands = parser.add_subparsers(dest="command", required=True)
    for module in COMMAND_MODULES:
        module.register(commands)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return args.handler(args)
    except V2FError as error:
        print(f"v2f: error: {error}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    raise SystemExit(main())

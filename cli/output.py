"""How commands print (people read stderr, programs read one JSON object on stdout), and flags they share."""

from __future__ import annotations

import json
import sys


def print_json(payload: dict) -> None:
    sys.stdout.write(json.dumps(payload) + "\n")
    sys.stdout.flush()


def add_compile_flag(parser) -> None:
    """`--compile` for commands that run a contact policy: one flag, one explanation."""
    parser.add_argument(
        "--compile",
        action="store_true",
        help="torch.compile the fast sampler: 40-90 s once, then ~3x faster chunks; pays off only after ~1000 chunks",
    )

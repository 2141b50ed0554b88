"""How commands print: people read stderr, programs read one JSON object on stdout."""

from __future__ import annotations

import json
import sys


def print_json(payload: dict) -> None:
    sys.stdout.write(json.dumps(payload) + "\n")
    sys.stdout.flush()

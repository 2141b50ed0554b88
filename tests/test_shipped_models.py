"""The models that ship with the project: present as the manifest records them, small, and loadable."""

import hashlib
import json
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
MANIFEST = ROOT / "models" / "MANIFEST.json"
ENTRIES = json.loads(MANIFEST.read_text())["models"] if MANIFEST.exists() else {}


def test_the_manifest_lists_the_shipped_defaults_within_60_mb():
    assert "policy/press" in ENTRIES and "pointer/keypoint_head" in ENTRIES, sorted(ENTRIES)
    total = sum(f["bytes"] for entry in ENTRIES.values() for f in entry["files"].values())
    assert total <= 60 * 1024 * 1024


@pytest.mark.parametrize("name", sorted(ENTRIES))
def test_each_shipped_file_matches_its_manifest_entry(name):
    entry = ENTRIES[name]
    assert entry["command"] and entry["data"]
    for path, recorded in entry["files"].items():
        data = (ROOT / path).read_bytes()
        assert len(data) == recorded["bytes"] and hashlib.sha256(data).hexdigest() == recorded["sha256"], path


@pytest.mark.parametrize("name", sorted(n for n in ENTRIES if n.startswith("policy/")))
def test_each_shipped_policy_loads_for_inference(name):
    from contact_policy.checkpoint import load_checkpoint

    checkpoint = load_checkpoint(ROOT / ENTRIES[name]["path"])
    assert (
        checkpoint.train_state is None
        and checkpoint.preset == "sim"
        and checkpoint.config.mode in ("interaction", "full")
    )


def test_the_shipped_keypoint_head_is_the_default_pointer():
    from pointing.pointer import load_pointer

    assert load_pointer("keypoint") is not None

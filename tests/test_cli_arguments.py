"""Every command refuses a bad number before any work starts: one argparse line, exit 2, no traceback."""

from __future__ import annotations

import argparse

import pytest

from cli.arguments import MAX_SEED, count, number, port, seed
from cli.main import main

# (argv, the argument named in the error)
BAD = [
    (["collect", "--task", "press", "--episodes", "-3", "--out", "x.zarr"], "--episodes"),
    (["collect", "--task", "press", "--episodes", "2", "--seed", str(2**64), "--out", "x.zarr"], "--seed"),
    (["collect", "--task", "press", "--episodes", "2", "--handover-offset-mm", "nan", "--out", "x.zarr"], "--handover"),
    (["dataset", "view", "x.zarr", "--episode", "-1"], "--episode"),
    (["eval", "--task", "press", "--trials", "0"], "--trials"),
    (["eval", "--task", "press", "--max-interaction-s", "-1"], "--max-interaction-s"),
    (["eval", "--task", "press", "--workers", "0"], "--workers"),
    (["eval", "policy", "--task", "stamp", "--trials", "-5", "--controller", "blind"], "--trials"),
    (["eval", "policy", "--task", "stamp", "--controller", "blind", "--blind-depth-mm", "inf"], "--blind-depth-mm"),
    (["eval", "policy", "--task", "stamp", "--seed", "-1", "--controller", "blind"], "--seed"),
    (["eval", "policy", "--task", "stamp", "--controller", "expert", "--execute-steps", "0"], "--execute-steps"),
    (["eval", "pointer", "--scenes", "0"], "--scenes"),
    (["plan", "--target", "0.4", "0", "nan"], "--target"),
    (["plan", "--target", "0.4", "0", "0.2", "--time-budget", "nan"], "--time-budget"),
    (["bench", "planner", "--trials", "0"], "--trials"),
    (["bench", "policy", "--calls", "0"], "--calls"),
    (["bench", "policy", "--threads", "0"], "--threads"),
    (["bench", "policy", "--warmup", "0"], "--warmup"),  # the first warm-up call times the compile
    (["train", "policy", "--dataset", "d.zarr", "--out", "o", "--betas", "0.9,x"], "--betas"),
    (["bench", "train", "--steps", "0"], "--steps"),
    (["bench", "pointer", "--threads", "0"], "--threads"),
    (["train", "policy", "--dataset", "d.zarr", "--out", "o", "--steps", "0"], "--steps"),
    (["train", "policy", "--dataset", "d.zarr", "--out", "o", "--batch-size", "0"], "--batch-size"),
    (["train", "policy", "--dataset", "d.zarr", "--out", "o", "--lr", "nan"], "--lr"),
    (["train", "policy", "--dataset", "d.zarr", "--out", "o", "--train-step", "quick"], "--train-step"),
    (["train", "pointer", "--annotations", "a.jsonl", "--out", "o", "--lr", "-1e-3"], "--lr"),
    (["annotate", "--out", "a.jsonl", "--port", "70000"], "--port"),
    (["run", "--instruction", "press the bottle", "--seed", "abc"], "--seed"),
]


@pytest.mark.parametrize(("argv", "argument"), BAD, ids=[" ".join(a[:3]) + " " + n for a, n in BAD])
def test_a_bad_value_is_refused_before_any_work(argv, argument, capsys, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    with pytest.raises(SystemExit) as stop:
        main(argv)
    err = capsys.readouterr().err
    assert stop.value.code == 2 and f"argument {argument}" in err and "Traceback" not in err, err
    assert list(tmp_path.iterdir()) == []  # nothing written


def test_the_types_accept_good_values_and_name_the_rule():
    assert count(1)("3") == 3 and count(0)("0") == 0 and seed(str(MAX_SEED)) == MAX_SEED and port("0") == 0
    assert number(0.0, 20.0)("3.5") == 3.5 and number(0.0, exclusive_minimum=True)("1e-4") == 1e-4
    for parse, text, rule in [
        (count(1), "0", ">= 1"),
        (count(1), "2.5", "whole number"),
        (seed, "-1", "[0, "),
        (number(0.0, 20.0), "21", "<= 20"),
        (number(0.0, exclusive_minimum=True), "0", "> 0"),
        (number(), "nan", "finite"),
    ]:
        with pytest.raises(argparse.ArgumentTypeError, match=rule.replace("[", r"\[")):
            parse(text)


@pytest.mark.parametrize(
    "argv",
    [
        ["eval", "--task", "press", "--trials", "1", "--out", "{file}/report.json"],
        ["run", "--instruction", "press the bottle", "--rrd", "{file}/run.rrd"],
        ["collect", "--task", "press", "--episodes", "1", "--out", "{file}/demos.zarr"],
        ["train", "policy", "--dataset", "d.zarr", "--out", "{file}/run"],
        ["dataset", "view", "d.zarr", "--out", "{file}/view.rrd"],
    ],
    ids=lambda argv: " ".join(argv[:2]),
)
def test_an_output_that_cannot_be_written_is_refused_before_any_work(argv, capsys, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "a_file").write_text("not a folder")
    argv = [arg.replace("{file}", "a_file") for arg in argv]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert "is a file, not a folder" in err and "Traceback" not in err, err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a_file"]  # nothing else written


# (argv, the existing output it names); every one refuses before any work and leaves the output as it was
EXISTING = [
    (["eval", "--task", "press", "--trials", "1", "--out", "report.json"], "report.json"),
    (["eval", "--task", "press", "--trials", "1", "--out", "table.json"], "table.md"),  # the table beside it
    (["run", "--instruction", "press the bottle", "--rrd", "run.rrd"], "run.rrd"),
    (["plan", "--target", "0.4", "0", "0.2", "--rrd", "run.rrd"], "run.rrd"),
    (["dataset", "view", "d.zarr", "--out", "view.rrd"], "view.rrd"),
    (["dataset", "view", "d.zarr"], "d.zarr_episode0.rrd"),  # the default path too
    (["train", "pointer", "--annotations", "a.jsonl", "--out", "head"], "head"),
    (["annotate", "--scenes", "1", "--out", "labels.jsonl"], "labels.jsonl"),
]


@pytest.mark.parametrize(("argv", "existing"), EXISTING, ids=[" ".join(a[:2]) + " " + e for a, e in EXISTING])
def test_an_existing_output_is_refused_unless_overwrite_is_given(argv, existing, capsys, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    if existing == "head":
        (tmp_path / "head").mkdir()
        (tmp_path / "head" / "config.json").write_text("{}")
    else:
        (tmp_path / existing).write_text("a finished result")
    before = sorted(p.name for p in tmp_path.iterdir())
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert f"{existing} already exists; pass --overwrite" in err and "Traceback" not in err, err
    assert sorted(p.name for p in tmp_path.iterdir()) == before
    if existing != "head":
        assert (tmp_path / existing).read_text() == "a finished result"


def test_overwrite_and_an_empty_folder_pass_the_existing_output_check(capsys, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "view.rrd").write_text("old")
    assert main(["dataset", "view", "d.zarr", "--out", "view.rrd", "--overwrite"]) == 2  # the store is missing
    assert "already exists" not in capsys.readouterr().err
    (tmp_path / "head").mkdir()  # an empty folder holds nothing to lose
    assert main(["train", "pointer", "--annotations", "none.jsonl", "--out", "head"]) == 2
    assert "no such annotation file" in capsys.readouterr().err


def test_annotate_refuses_an_unwritable_out_before_serving(capsys, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "a_file").write_text("not a folder")
    assert main(["annotate", "store.zarr", "--out", "a_file/labels.jsonl", "--port", "0"]) == 2
    err = capsys.readouterr().err
    assert "is a file, not a folder" in err and "Traceback" not in err, err


def test_a_folder_without_a_policy_checkpoint_is_one_line(capsys, tmp_path):
    assert main(["eval", "policy", "--policy", str(tmp_path), "--task", "press", "--trials", "1"]) == 2
    err = capsys.readouterr().err
    assert "no checkpoint.pt" in err and "Traceback" not in err, err


@pytest.mark.parametrize(
    ("damage", "named"),
    [
        ({"config.json": b"{not json"}, "config.json: not JSON"),
        ({"config.json": b'{"kind": "v2f-keypoint-head", "config": {"channels": 3}}'}, "config is damaged"),
        ({"weights.pt": b""}, "weights.pt: not readable weights"),
        ({"weights.pt": b"not a torch file"}, "weights.pt: not readable weights"),
    ],
    ids=["config not json", "config fields", "empty weights", "junk weights"],
)
def test_a_damaged_keypoint_head_is_one_line_naming_the_file(damage, named, capsys, tmp_path):
    from pointing.keypoint_head import PRESETS, KeypointHead, save_checkpoint

    head = save_checkpoint(KeypointHead(PRESETS["tiny"]), tmp_path / "head")
    for name, content in damage.items():
        (head / name).write_bytes(content)
    assert main(["point", "--image", "x.png", "--instruction", "press the box", "--pointer", str(head)]) == 2
    err = capsys.readouterr().err
    assert named in err and err.count("\n") == 1 and "Traceback" not in err, err


def test_ctrl_c_in_train_pointer_is_one_line_naming_the_snapshot(capsys, tmp_path, monkeypatch):
    import pointing.keypoint_training

    def interrupted(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(pointing.keypoint_training, "train_pointer_from_annotations", interrupted)
    assert main(["train", "pointer", "--annotations", "a.jsonl", "--out", str(tmp_path / "head"), "--quiet"]) == 130
    err = capsys.readouterr().err
    assert "latest snapshot" in err and f"--init {tmp_path / 'head'}" in err and "Traceback" not in err, err


def test_run_refuses_a_task_that_contradicts_the_instruction(capsys):
    assert main(["run", "--instruction", "press the bottle", "--task", "stamp"]) == 2
    err = capsys.readouterr().err
    assert "--task stamp contradicts" in err and "names press" in err, err


@pytest.mark.parametrize("kind", ["missing", "not a store"])
def test_repair_opens_only_an_existing_store_and_writes_nothing_elsewhere(kind, capsys, tmp_path):
    target = tmp_path / "demos.zarr"
    if kind == "not a store":
        target.mkdir()
        (target / "notes.txt").write_text("mine")
    assert main(["dataset", "info", str(target), "--repair"]) == 2
    assert "is not a v2f demonstration store" in capsys.readouterr().err
    assert (not target.exists()) if kind == "missing" else sorted(p.name for p in target.iterdir()) == ["notes.txt"]


@pytest.mark.parametrize("depth", [[], ["--blind-depth-mm", "40"]])
def test_the_blind_baseline_refuses_a_task_that_is_not_one_push(depth, capsys):
    assert main(["eval", "policy", "--task", "plug", "--controller", "blind", *depth]) == 2
    assert "defined for stamp, press" in capsys.readouterr().err


def test_execution_flags_are_refused_for_controllers_without_chunks(capsys):
    assert main(["eval", "policy", "--task", "stamp", "--controller", "expert", "--execution", "rtc"]) == 2
    assert "--execution and --delay-steps run a policy's chunks" in capsys.readouterr().err


@pytest.mark.parametrize("value", ["-1", "soon", "1.5"])
def test_a_bad_inference_delay_is_named(value, capsys):
    with pytest.raises(SystemExit) as exit_:
        main(["eval", "policy", "--task", "stamp", "--policy", "x", "--delay-steps", value])
    assert exit_.value.code == 2
    assert "must be a whole number >= 0 or 'measured'" in capsys.readouterr().err


def test_the_sampler_is_refused_for_controllers_without_chunks(capsys):
    assert main(["eval", "policy", "--task", "stamp", "--controller", "blind", "--sampler", "plain"]) == 2
    assert "--sampler chooses how a policy's chunks are sampled; --controller blind" in capsys.readouterr().err
    assert main(["eval", "policy", "--task", "stamp", "--lerobot", "x", "--sampler", "plain"]) == 2
    assert "--sampler run ForceFlow's chunks; a LeRobot policy queues its own" in capsys.readouterr().err


def test_execute_steps_is_refused_for_controllers_without_chunks(capsys):
    assert main(["eval", "policy", "--task", "stamp", "--controller", "expert", "--execute-steps", "8"]) == 2
    assert "--execute-steps re-plans a policy's chunks" in capsys.readouterr().err


def test_execute_steps_beyond_the_chunk_is_refused_before_any_episode():
    from types import SimpleNamespace

    from v2f.errors import ConfigError
    from v2f.runtime.policy import PolicyController

    policy = SimpleNamespace(config=SimpleNamespace(action_horizon=16, action_execute=8))
    assert PolicyController(policy, 4).execute == 4
    with pytest.raises(ConfigError, match="1 to 16 rows"):
        PolicyController(policy, 17)

"""`v2f run --robot xarm --dry-run`: V2F's stages on the real cell's driver, every command checked, none sent.

The fake cameras show the simulated press scene (its fixed camera's frame, intrinsics and pose), so the
shipped pointer, the perceived scene and the planner work on a real scene; the fake arm only answers the
dry run's single reading of its joints.
"""

from __future__ import annotations

import json
from dataclasses import replace

import fake_realsense_sdk as fake_rs
import numpy as np
import pytest
from hardware_cells import FIXED_SERIAL, cell_config, install_fake_sdks

from cli.main import main
from v2f.hardware.config import save_config


@pytest.fixture(scope="module")
def kinematics():
    from v2f.sim.planning import robot_model

    return robot_model("pusher")


@pytest.fixture
def press_scene():
    """The fixed camera's first frame of press scene 2, as the simulator renders it."""
    from v2f.sim.episode import sim_robot
    from v2f.sim.tasks import make_task

    task = make_task("press")
    instance = task.sample(2)
    robot = sim_robot(task, instance)
    try:
        obs = robot.reset(seed=instance.seed)
    finally:
        robot.close()
    return obs, instance


def test_a_dry_run_on_the_xarm_plans_hands_over_and_runs_the_policy_sending_nothing(
    tmp_path, monkeypatch, capsys, kinematics, press_scene
):
    obs, instance = press_scene
    arms = install_fake_sdks(monkeypatch, kinematics)
    camera = obs.fixed_camera
    fixed = fake_rs.DEVICES[FIXED_SERIAL]
    fixed.rgb, fixed.depth_m, fixed.k = obs.rgb_fixed, obs.depth_fixed, camera.intrinsics
    config = cell_config()
    config = config.with_fixed_extrinsics(camera.base_from_camera, config.calibration)
    stream = {"stream_width": 320, "stream_height": 240}
    config = replace(
        config,
        fixed_camera=replace(config.fixed_camera, **stream),
        wrist_camera=replace(config.wrist_camera, stream_width=640, stream_height=480),
    )
    path = save_config(config, tmp_path / "cell.toml")
    rrd = tmp_path / "run.rrd"
    args = ["run", "--robot", "xarm", "--config", str(path), "--dry-run", "--instruction", "press the bottle"]
    code = main([*args, "--max-interaction-s", "1", "--rrd", str(rrd), "--json"])
    assert code == 0
    result = json.loads(capsys.readouterr().out)
    assert result["robot"] == "xarm" and result["dry_run"]
    assert result["stage_seconds"].keys() == {"approach", "handover", "interaction"}, result["reason"]
    assert result["reason"].startswith("timeout: the task was not completed"), "no judge on a real cell"
    pump = instance.keypoint
    assert np.linalg.norm(np.array(result["waypoint"]) - pump) < 0.02, "the shipped pointer found the pump"
    assert result["sent"]["set_servo_angle_j"] > 100 and result["sent"]["set_ft_sensor_zero"] == 1
    assert arms[-1].calls == [("disconnect", ())], "the real arm was read once and let go: nothing was sent"
    assert rrd.is_file()


def test_run_on_the_xarm_needs_a_config_and_refuses_the_oracles(tmp_path, capsys):
    base = ["run", "--robot", "xarm", "--instruction", "press the bottle", "--rrd", str(tmp_path / "r.rrd")]
    assert main(base) == 2
    assert "--robot xarm needs --config FILE" in capsys.readouterr().err
    path = save_config(cell_config(), tmp_path / "cell.toml")
    assert main([*base, "--config", str(path), "--pointer", "oracle"]) == 2
    assert "exist only in simulation" in capsys.readouterr().err
    for flags in (["--execution", "rtc-identity"], ["--delay-steps", "measured"], ["--delay-steps", "3"]):
        assert main([*base, "--config", str(path), *flags]) == 2
        assert "drop them for --robot xarm" in capsys.readouterr().err
    assert main(["run", "--instruction", "press the bottle", "--dry-run"]) == 2
    assert "--config and --dry-run are for --robot xarm" in capsys.readouterr().err

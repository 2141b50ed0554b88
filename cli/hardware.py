"""`v2f calibrate`, `v2f teleop` and `v2f run --robot xarm`: the real cell (docs/hardware.md)."""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import replace
from datetime import UTC, datetime
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from cli.arguments import count, number, positive, seed, writable_output
from cli.output import add_overwrite_flag, print_json
from cli.vocabulary import add_flag

if TYPE_CHECKING:
    from cli.main import CommandGroups


def _say(message: str) -> None:
    print(f"[v2f] {message}", file=sys.stderr)


def _progress(args: argparse.Namespace, message: str) -> None:
    if not args.quiet:
        _say(message)


def _kinematics(tool: str):
    from v2f.sim.planning import robot_model

    return robot_model(tool)


# -- v2f calibrate ------------------------------------------------------------------------------------


def _calibrate(args: argparse.Namespace) -> int:
    from v2f.errors import ConfigError
    from v2f.hardware.calibration import CalibrationError, CharucoSpec, calibrate_fixed_camera, default_poses
    from v2f.hardware.cell import open_cell
    from v2f.hardware.config import CalibrationRecord, load_config, save_config

    config = load_config(args.config)
    out = writable_output(args.out or args.config, "--out")
    spec = CharucoSpec.parse(args.board)
    if args.poses:
        try:
            poses = [np.asarray(q, dtype=float) for q in json.loads(Path(args.poses).read_text())]
        except (OSError, ValueError, TypeError) as error:
            raise ConfigError(f"--poses {args.poses}: not a JSON list of joint lists (rad): {error}") from None
        if any(q.shape != (6,) for q in poses):
            raise ConfigError(f"--poses {args.poses}: every pose needs 6 joint angles (rad)")
    else:
        poses = default_poses(config.arm.home_joints)
    # Calibrate at the stream's full resolution: the board's corners are found to a fraction of a pixel there.
    camera = config.fixed_camera
    full = replace(config, fixed_camera=replace(camera, width=camera.stream_width, height=camera.stream_height))
    _progress(args, f"calibrating the fixed camera from {len(poses)} arm poses; keep the workspace clear")
    robot = open_cell(full, _kinematics(config.arm.tool))
    try:
        robot.reset()
        result = calibrate_fixed_camera(
            robot,
            spec,
            poses,
            args.settle_s,
            on_view=lambda k, obs, view: _progress(
                args, f"pose {k + 1}/{len(poses)}: {'board found' if view else 'no board'}"
            ),
        )
        robot.reset()
    finally:
        robot.close()
    if result.reprojection_error_px > args.max_error_px:
        raise CalibrationError(
            f"the solution misses the detected corners by {result.reprojection_error_px:.2f} px on average (more than "
            f"--max-error-px {args.max_error_px}); check that the board is rigid on the tool, flat, and its sizes "
            f"({args.board}) are the printed ones; {args.config} was not changed"
        )
    record = CalibrationRecord(
        method="charuco eye-to-hand (cv2.calibrateHandEye, Park)",
        views=result.views,
        reprojection_error_px=result.reprojection_error_px,
        position_residual_m=result.position_residual_m,
        date=datetime.now(UTC).isoformat(timespec="seconds"),
    )
    save_config(config.with_fixed_extrinsics(result.base_from_camera, record), out)
    if args.json:
        print_json({**result.to_json(), "config": str(out)})
    _say(
        f"fixed camera at {np.round(result.base_from_camera[:3, 3], 4).tolist()} m from {result.views} views, "
        f"corners within {result.reprojection_error_px:.2f} px, "
        f"board pose spread {1000 * result.position_residual_m:.1f} mm -> {out}"
    )
    return 0


# -- v2f teleop ---------------------------------------------------------------------------------------


def _teleop(args: argparse.Namespace) -> int:
    from v2f.errors import ConfigError
    from v2f.hardware.teleop_devices import KeyboardDevice, ScriptedKeys, SpaceMouseDevice, TerminalKeys, parse_key_file
    from v2f.runtime.teleop import OperatorScene, TeleopConfig, TeleopPanel, TeleopSession
    from v2f.sim.tasks import make_task

    writable_output(Path(args.out) / "zarr.json", "--out")  # appended to; refuse an unwritable one before anything
    if args.rrd:
        writable_output(args.rrd, "--rrd", args.overwrite)
    task = make_task(args.task)
    keys = ScriptedKeys(parse_key_file(args.keys_from)) if args.keys_from else TerminalKeys()
    cleanup = [keys.close]  # the terminal's mode is restored whatever happens
    try:
        device = KeyboardDevice(keys) if args.input_device == "keyboard" else SpaceMouseDevice(keys)
        cleanup.append(device.close)
        if args.robot == "sim":
            from v2f.sim.teleop import SimEpisodes

            episodes = SimEpisodes(args.task, args.region, args.variant, args.seed)
            cleanup.append(episodes.close)
        else:
            if not args.config or not args.instruction:
                raise ConfigError(
                    "--robot xarm needs --config FILE (the cell) and --instruction (what the episodes do)"
                )
            from v2f.hardware.cell import open_cell
            from v2f.hardware.config import load_config

            config = load_config(args.config)
            if config.arm.tool != task.tool:
                raise ConfigError(f"task {args.task} uses the {task.tool}; the config's arm.tool is {config.arm.tool}")
            robot = open_cell(config, _kinematics(config.arm.tool))
            cleanup.append(robot.close)

            def episodes(k: int, robot=robot):
                return robot, OperatorScene(task.spec, args.instruction, seed=args.seed + k)

        showing = args.rrd or args.spawn
        panel = TeleopPanel(args.rrd, args.spawn, arm=_kinematics(task.tool)) if showing else None
        if panel is None:
            _progress(args, "no live panel: pass --spawn for the viewer or --rrd PATH")
        else:
            cleanup.append(panel.close)
        config = TeleopConfig(max_episode_s=args.max_episode_s, episodes=args.episodes)
        session = TeleopSession(episodes, device, args.out, task.spec, config, panel, say=_say)
        try:
            report = session.run()
        except KeyboardInterrupt:
            _say(f"interrupted: {session.report.saved} episodes are in {args.out} (the one in progress is lost)")
            return 130
    finally:
        for close in reversed(cleanup):
            close()
    if args.json:
        print_json(report.to_json())
    _say(
        f"{report.saved} episodes saved ({report.successes} successful, {report.handovers_marked} with the handover "
        f"marked), {report.discarded} discarded -> {report.out}"
    )
    return 0


# -- v2f run --robot xarm -----------------------------------------------------------------------------


def run_on_xarm(args: argparse.Namespace, task, pointer, policy, rrd: Path, thread_choice: dict | None = None) -> int:
    """V2F on the real cell (or its dry run): the sim's stage machine and force guard, a `NoJudge`;
    `thread_choice` is `--threads auto`'s, for the report."""
    from cli.output import execution_from
    from v2f.errors import ConfigError
    from v2f.hardware.cell import open_cell
    from v2f.hardware.config import load_config
    from v2f.runtime.handover import V2FConfig, V2FEpisode
    from v2f.runtime.loop import NoJudge
    from v2f.runtime.perception import PerceivedScene

    config = load_config(args.config)
    if config.arm.tool != task.tool:
        raise ConfigError(f"task {task.name} uses the {task.tool}; the config's arm.tool is {config.arm.tool}")
    robot = open_cell(config, _kinematics(config.arm.tool), dry_run=args.dry_run)
    v2f_config = V2FConfig(execution=execution_from(args), interaction_timeout_s=args.max_interaction_s)
    mode = "dry run: nothing is sent to the arm" if args.dry_run else "the arm will move"
    _say(f"{task.name} on the xArm ({mode}): {args.instruction!r}")
    try:
        episode = V2FEpisode(robot, pointer, policy, PerceivedScene(), NoJudge(), task.spec, v2f_config, rrd=rrd)
        result = episode.run(args.instruction)
        robot.reset()  # back home: the run ends with the tool clear of the work
    finally:
        robot.close()
    figures = result.to_json()
    figures["robot"] = "xarm"
    figures["dry_run"] = args.dry_run
    figures["force_holds"] = robot.force_holds
    figures["box_holds"] = robot.box_holds
    figures["controller_warnings"] = robot.warnings
    if thread_choice is not None:
        figures["thread_choice"] = thread_choice
    if args.dry_run:
        figures["sent"] = robot.arm.counts()
    if args.json:
        print_json(figures)
    for key in ("success", "reason", "pixel", "waypoint", "planning_ms", "stage_seconds", "peak_force_n", "rrd"):
        print(f"{key:18s} {figures[key]}", file=sys.stderr)
    if args.dry_run:
        print(f"{'checked, not sent':18s} {figures['sent']}", file=sys.stderr)
    return 0 if result.success or args.dry_run else 1


def check_robot_flags(args: argparse.Namespace) -> None:
    """Refuse inconsistent robot flags before any model is loaded."""
    from v2f.errors import ConfigError

    if args.robot == "sim":
        if args.config is not None or args.dry_run:
            raise ConfigError("--config and --dry-run are for --robot xarm; the simulated robot needs neither")
        return
    if args.config is None:
        raise ConfigError("--robot xarm needs --config FILE: the cell's robot config (docs/hardware.md)")
    if args.pointer == "oracle" or args.scene == "oracle":
        raise ConfigError("the oracle pointer and scene exist only in simulation; drop --pointer/--scene oracle")
    if args.execution != "blocking" or args.delay_steps != 0:
        # The modes charge a simulated inference time afterwards; on the arm the loop waits for the
        # prediction in real time, so any charge would count that time twice.
        raise ConfigError(
            "--execution and --delay-steps simulate the inference time; on the arm the loop waits for each "
            "prediction (blocking) in real time: drop them for --robot xarm"
        )


def add_robot_flags(parser: argparse.ArgumentParser) -> None:
    """`v2f run`'s flags for the real cell."""
    parser.add_argument("--robot", default="sim", choices=("sim", "xarm"), help="the simulated xArm6 or the real one")
    parser.add_argument("--config", default=None, help="--robot xarm: the cell's robot config (TOML or JSON)")
    parser.add_argument(
        "--dry-run",
        action="store_true",
        help="--robot xarm: read the cameras and the arm's joints, plan and check every command, send none",
    )


def register(commands: argparse._SubParsersAction, groups: CommandGroups) -> None:
    from v2f.sim.tasks import REGION_NAMES, TASK_NAMES, VARIANT_NAMES

    calibrate = commands.add_parser(
        "calibrate", help="the fixed camera's extrinsics from a ChArUco board on the tool, into the robot config"
    )
    calibrate.add_argument("--config", required=True, help="the cell's robot config; its fixed camera is rewritten")
    calibrate.add_argument("--out", default=None, help="write the calibrated config here instead of --config")
    calibrate.add_argument(
        "--board", default="7x5:0.04:0.03:DICT_5X5_100", help="SQUARESxSQUARES:SQUARE_M:MARKER_M:DICTIONARY"
    )
    calibrate.add_argument("--poses", default=None, help="JSON list of joint poses (rad); default: ten around home")
    calibrate.add_argument("--settle-s", type=positive, default=1.5, help="hold each pose this long before the image")
    calibrate.add_argument(
        "--max-error-px", type=positive, default=2.0, help="refuse a solution whose mean corner error is larger"
    )
    calibrate.add_argument("--json", action="store_true")
    calibrate.set_defaults(handler=_calibrate)

    teleop = commands.add_parser(
        "teleop", help="record demonstrations by teleoperation (SpaceMouse or keyboard) with the live panel"
    )
    teleop.add_argument("--robot", default="sim", choices=("sim", "xarm"))
    add_flag(
        teleop,
        "--input-device",
        renamed_from=("--device",),
        default="keyboard",
        choices=("keyboard", "spacemouse"),
        help="what the operator moves the tool with",
    )
    teleop.add_argument("--task", required=True, choices=TASK_NAMES)
    teleop.add_argument("--out", required=True, help="zarr store (the one `v2f collect` writes); appended to")
    teleop.add_argument("--config", default=None, help="--robot xarm: the cell's robot config")
    teleop.add_argument("--instruction", default=None, help="--robot xarm: the instruction stored with the episodes")
    teleop.add_argument("--region", default="train", choices=REGION_NAMES, help="--robot sim: the scenes' region")
    add_flag(teleop, "--variant", renamed_from=("--variants",), default="seen", choices=VARIANT_NAMES)
    teleop.add_argument("--seed", type=seed, default=0, help="seed of the first episode's scene (then +1, ...)")
    teleop.add_argument("--episodes", type=count(1), default=None, help="stop after saving this many (default: quit)")
    teleop.add_argument("--max-episode-s", type=number(1.0), default=60.0)
    teleop.add_argument("--keys-from", default=None, help="a key file instead of the terminal (see docs/hardware.md)")
    add_flag(teleop, "--rrd", renamed_from=("--rerun-save",), default=None, help="write the live panel to this .rrd")
    add_overwrite_flag(teleop, "--rrd")
    teleop.add_argument("--spawn", action="store_true", help="open the Rerun viewer as the live panel")
    teleop.add_argument("--json", action="store_true")
    teleop.set_defaults(handler=_teleop)

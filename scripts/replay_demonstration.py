"""Replay a demonstration's commands open loop from the expert's handover in a new scene, by action anchor.

    python scripts/replay_demonstration.py --demos data/clean_whiteboard_train.zarr --region ood \
        --anchor chunk --trials 4 [--json]

Episode k of the store is replayed in the scene of seed 10000 + k of the store's task (`--region`):
the expert approaches, and from its handover on the demonstration's commands, taken in the
demonstration's handover frame and turned into the new one, are applied as a policy with that
`action_anchor` would apply its chunks: `step` moves the pose measured at each step by that step's
`data/action`; `chunk` re-anchors every `--execute` steps on the measured pose and commands the
demonstration's targets relative to its own pose at that step. No learning is involved, so what
differs between regions is how the same commands execute (docs/contact_policy.md, "Action anchor").
Prints, per trial, the mean deviation (mm) of the replayed tcp path from the demonstration's, in the
handover frame, and the task's outcome.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from contact_policy import frames
from v2f.dataset.store import DemoReader
from v2f.geometry import Pose, quat_from_matrix
from v2f.runtime.policy import command_from_action
from v2f.sim.episode import run_episode
from v2f.sim.robot import SimConfig
from v2f.sim.tasks import make_task
from v2f.sim.tasks.expert import Command, Expert


class DemonstrationReplay(Expert):
    """The expert's approach, then one demonstration's commands, re-expressed in this handover frame."""

    def __init__(self, instance, rng, steps: dict[str, np.ndarray], handover: int, anchor: str, execute: int, grip):
        super().__init__(instance, rng)
        self.grip = grip
        self.measured = steps["tcp_pose"][handover:].astype(np.float64)
        self.targets = steps["target_pose"][handover:].astype(np.float64)
        self.actions = steps["action"][handover:].astype(np.float64)
        self.anchor, self.execute = anchor, execute
        self.path: list[np.ndarray] = []

    def script(self, obs):
        handover = yield from self.approach(obs, gripper=self.grip)
        obs = yield Command(handover, self.grip)
        origin, frame = obs.tcp_pose.position.copy(), frames.quat_to_matrix(obs.tcp_pose.quaternion)
        demo_frame = frames.quat_to_matrix(self.measured[0, 3:])
        turn = frame @ demo_frame.T  # demonstration handover frame -> this one, about the base origin
        for t in range(0, 10**6, self.execute):
            i = min(t, len(self.actions) - 1)
            anchor_pose = obs.tcp_pose
            for j in range(self.execute):
                k = min(i + j, len(self.actions) - 1)
                self.path.append(frame.T @ (obs.tcp_pose.position - origin))
                if self.anchor == "step":
                    action = self.actions[k].copy()
                    action[:3], action[3:6] = turn @ action[:3], turn @ action[3:6]
                    obs = yield command_from_action(obs.tcp_pose, action)
                    continue
                anchor_demo = frames.quat_to_matrix(self.measured[i, 3:])
                local = anchor_demo.T @ (self.targets[k, :3] - self.measured[i, :3])
                local_turn = anchor_demo.T @ frames.quat_to_matrix(self.targets[k, 3:])
                anchor_rotation = frames.quat_to_matrix(anchor_pose.quaternion)
                target = Pose(
                    anchor_pose.position + anchor_rotation @ local, quat_from_matrix(anchor_rotation @ local_turn)
                )
                obs = yield Command(target, float(self.actions[k, 6]))


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--demos", required=True, type=Path, help="v2f-demos store with data/target_pose")
    parser.add_argument("--region", default="ood", choices=("train", "ood"))
    parser.add_argument("--anchor", default="chunk", choices=("step", "chunk"))
    parser.add_argument("--execute", type=int, default=32, help="steps between re-anchoring (chunk anchor)")
    parser.add_argument("--trials", type=int, default=4)
    parser.add_argument("--json", action="store_true", help="print the figures as one JSON object")
    args = parser.parse_args()
    reader = DemoReader(args.demos)
    if args.trials > len(reader):
        parser.error(f"--trials {args.trials}: {args.demos} has only {len(reader)} episodes")
    task = make_task(reader.meta[0]["task"])
    trials = []
    for k in range(args.trials):
        steps = reader.steps(k, ("tcp_pose", "target_pose", "action"))
        handover = int(reader.episode(k)["handover_index"])
        demo_path = frames.pose_in_frame(
            steps["tcp_pose"][handover:],
            steps["tcp_pose"][handover, :3],
            frames.quat_to_matrix(steps["tcp_pose"][handover, 3:]),
        )[:, :3]
        instance = task.sample(10_000 + k, args.region)
        rng = np.random.default_rng([k, 11])
        replay = DemonstrationReplay(instance, rng, steps, handover, args.anchor, args.execute, task.approach_gripper)
        episode = run_episode(task, instance, replay, SimConfig(render=False), record=False, stop_on_success=True)
        path = np.array(replay.path)
        n = min(len(path), len(demo_path))
        deviation = np.abs(path[:n] - demo_path[:n]).mean(axis=0) * 1000
        trials.append(
            {
                "seed": instance.seed,
                "success": bool(episode.success),
                "deviation_mm": deviation.round(2).tolist(),
                **episode.summary,
            }
        )
        print(json.dumps(trials[-1]), file=sys.stderr, flush=True)
    figures = {
        "task": task.name,
        "region": args.region,
        "anchor": args.anchor,
        "success_rate": float(np.mean([t["success"] for t in trials])),
        "mean_xy_deviation_mm": float(np.mean([np.mean(t["deviation_mm"][:2]) for t in trials])),
        "trials": trials,
    }
    if args.json:
        print(json.dumps(figures))
    else:
        print(
            f"{task.name} {args.region} anchor={args.anchor}: success {figures['success_rate']:.0%}, "
            f"mean xy deviation {figures['mean_xy_deviation_mm']:.2f} mm"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""Add a contact-policy ablation variant ("history3": three wrench readings of force history), train it, run it.

`contact_policy.config.VARIANTS` maps a variant name to ForceFlowConfig fields that `preset(name,
variant)` switches on top of a preset. This example adds one at runtime, collects a tiny
demonstration store with the press expert, trains a toy-width model a few steps with the project's
trainer (what `v2f train policy` calls), loads the checkpoint as the runtime does and predicts one
chunk from a rendered observation.

    python examples/add_a_policy_variant.py --episodes 1 --steps 30 --json
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import json
import tempfile
from pathlib import Path

# Toy widths (the real architecture): trains in seconds on one CPU thread. Drop them for the sim preset.
TINY = dict(
    image_height=24,
    image_width=32,
    convnet_channels=(8, 16),
    image_embed_dim=16,
    state_hidden=16,
    state_embed_dim=8,
    force_hidden=16,
    force_embed_dim=16,
    d_model=32,
    depth=2,
    heads=2,
    euler_steps=4,
)


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--task", default="press")
    parser.add_argument("--episodes", type=int, default=1, help="expert demonstrations to collect")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--steps", type=int, default=100, help="training steps")
    parser.add_argument("--lr", type=float, default=1e-3)
    parser.add_argument("--history", type=int, default=3, help="force history of the new variant")
    parser.add_argument("--full-size", action="store_true", help="the sim preset's widths instead of toy ones")
    parser.add_argument("--out", help="working folder (default: a temporary one, removed afterwards)")
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args(argv)

    import torch

    from contact_policy.config import VARIANTS, preset
    from contact_policy.policy import ForceFlowPolicy
    from contact_policy.train import METRICS_FILE, train_policy
    from v2f.runtime.policy import to_policy_observation
    from v2f.sim.collect import collect
    from v2f.sim.episode import sim_robot
    from v2f.sim.tasks import make_task

    torch.set_num_threads(args.threads)
    variant = f"history{args.history}"
    VARIANTS.setdefault(variant, {"force_history": args.history})  # one line: the variant exists
    with tempfile.TemporaryDirectory() as scratch:
        work = Path(args.out or scratch)
        store, run = work / "demos.zarr", work / f"policy_{variant}"
        collected = collect(args.task, args.episodes, "train", "seen", args.seed, store).to_json()

        config, train = preset("sim", variant, **({} if args.full_size else TINY))
        steps = args.steps
        train = dataclasses.replace(
            train, max_steps=steps, batch_size=8, lr=args.lr, warmup_steps=5, log_every=10, checkpoint_every=steps
        )
        trained = train_policy(store, run, config, train, preset="sim", variant=variant, progress=False)
        with (run / METRICS_FILE).open() as handle:
            losses = [float(row["loss"]) for row in csv.DictReader(handle)]

        policy = ForceFlowPolicy.from_checkpoint(run, compile=False)  # as `v2f run --policy DIR` loads it
        task = make_task(args.task)
        robot = sim_robot(task, task.sample(args.seed + 1000))  # a scene the demonstrations did not show
        try:
            obs = robot.observe()
        finally:
            robot.close()
        policy.reset(handover_pose=obs.tcp_pose.as_vector())
        chunk = policy.predict_chunk(to_policy_observation(obs))
    report = {
        "variant": variant,
        "variant_fields": VARIANTS[variant],
        "collected": {k: collected[k] for k in ("task", "episodes", "success_rate")},
        "steps": trained.step,
        "loss_first": losses[0],
        "loss_last": losses[-1],
        "train_seconds": round(trained.seconds, 1),
        "loaded_force_history": policy.config.force_history,
        "chunk_actions_shape": list(chunk.actions.shape),
        "chunk_forces_shape": None if chunk.forces is None else list(chunk.forces.shape),
        "first_action": [round(float(a), 5) for a in chunk.actions[0]],
    }
    print(json.dumps(report) if args.json else json.dumps(report, indent=2))
    return report


if __name__ == "__main__":
    main()

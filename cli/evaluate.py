"""`v2f eval policy`: a trained contact policy in closed loop in simulation."""

from __future__ import annotations

import argparse
import sys
from typing import TYPE_CHECKING

from cli.output import print_json

if TYPE_CHECKING:
    from cli.main import CommandGroups


def _eval_policy(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from contact_policy.policy import ForceFlowPolicy
    from v2f.policy_eval import evaluate_policy

    bar = tqdm(total=args.trials, desc=f"eval {args.task}", unit="trial", file=sys.stderr)
    wins = 0

    def tick(trial: dict) -> None:
        nonlocal wins
        wins += int(trial["success"])
        bar.update(1)
        bar.set_postfix(success=f"{wins}/{bar.n}")

    report = evaluate_policy(
        lambda: ForceFlowPolicy.from_checkpoint(args.checkpoint, device=args.device),
        args.task, args.trials, seed=args.seed, region=args.region, variant=args.variant, on_trial=tick,
    )
    bar.close()
    figures = report.to_json()
    if args.json:
        print_json(figures)
    print(f"{args.task}: success {100 * report.success_rate:.0f} % over {report.trials} trials, force cost "
          f"{report.force_cost_n:.2f} N", file=sys.stderr)
    return 0


def register(commands: argparse._SubParsersAction, groups: CommandGroups) -> None:
    from v2f.sim.tasks import REGION_NAMES, TASK_NAMES, VARIANT_NAMES

    policy = groups["eval"].add_parser("policy", help="a trained contact policy, closed loop from the handover pose")
    policy.add_argument("--checkpoint", required=True, help="directory written by `v2f train policy`")
    policy.add_argument("--task", required=True, choices=TASK_NAMES)
    policy.add_argument("--trials", type=int, default=20)
    policy.add_argument("--seed", type=int, default=10_000, help="scene seed of the first trial (then +1, ...)")
    policy.add_argument("--region", default="train", choices=REGION_NAMES)
    policy.add_argument("--variants", dest="variant", default="seen", choices=VARIANT_NAMES)
    policy.add_argument("--device", default="cpu")
    policy.add_argument("--json", action="store_true")
    policy.set_defaults(handler=_eval_policy)

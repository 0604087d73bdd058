"""``echoarena demo``: the main job on the embedded defaults, in one command."""

from __future__ import annotations

import argparse
from pathlib import Path


def cmd_demo(args: argparse.Namespace) -> int:
    from echoarena.demo import run_demo

    run_demo(Path(args.out), episodes=args.episodes, task=args.task)
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    s = sub.add_parser(
        "demo",
        help="run the main job on the embedded default and say where its output went",
        description="Starts the service with the shipped twin world model, runs a small leaderboard through it in "
        "closed loop (three reference policies, one task, a few episodes each, twin ground truth beside), prints "
        "the table and names the report and the MCAP files.",
    )
    s.add_argument("--out", default="out/demo", help="output folder (default: out/demo)")
    s.add_argument("--episodes", type=int, default=4, help="episodes per policy in each environment (default 4)")
    from echoarena.demo import DEMO_TASK  # light: the demo's heavy imports are inside run_demo

    s.add_argument(
        "--task",
        default=DEMO_TASK,
        help=f"twin task (default {DEMO_TASK}: one the shipped arena orders the demo's policies right on)",
    )
    s.set_defaults(func=cmd_demo)

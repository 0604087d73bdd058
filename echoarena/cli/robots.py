"""``echoarena robots``: the registered embodiments and their action layouts."""

from __future__ import annotations

import argparse


def cmd_robots(args: argparse.Namespace) -> int:
    from echoarena import robots

    for name in robots.names():
        e = robots.get(name)
        arms = "; ".join(
            f"{a.side}: {len(a.joints)} joints → {a.ee_frame}" + (" + gripper" if a.gripper else "") for a in e.arms
        )
        print(
            f"{name}\t{e.action_dim}-d action ({arms}); cameras {', '.join(e.cameras) or '-'}; "
            f"{e.control_hz:g} Hz — {e.description}"
        )
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    s = sub.add_parser(
        "robots",
        help="list the registered embodiments and their action layouts",
        description="Embodiments from example-robot-data (Panda, UR5, SO-101, Baxter dual-arm).",
    )
    s.set_defaults(func=cmd_robots)

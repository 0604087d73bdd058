"""``echoarena data info``: what a LeRobot v3.0 dataset folder holds, and whether all of it decodes."""

from __future__ import annotations

import argparse
import json


def cmd_data_info(args: argparse.Namespace) -> int:
    from echoarena.data.lerobot_v3 import LeRobotV3Dataset

    ds = LeRobotV3Dataset(args.dataset)
    print(json.dumps(ds.summary(), indent=1))
    if args.verify:
        for i in range(len(ds)):
            ds.arrays(i)
            for c in ds.cameras:
                ds.video(i, c)
        print(f"verified: all {len(ds)} episodes decode, with as many frames as their metadata says")
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    data = sub.add_parser("data", help="inspect datasets", description="Datasets in the LeRobot v3.0 layout.")
    dsub = data.add_subparsers(dest="data_command", required=True, metavar="SUBCOMMAND")
    s = dsub.add_parser(
        "info",
        help="summarise a dataset folder (and --verify that every video decodes)",
        description="Print a dataset's size, robot, cameras, action and state layout, tasks and success rate "
        "(from the episodes' metadata or LeRobot's next.success).",
    )
    s.add_argument("dataset", help="dataset folder")
    s.add_argument("--verify", action="store_true", help="decode every episode's data and videos")
    s.set_defaults(func=cmd_data_info)

"""``echoarena inspect``: one episode MCAP file summarised, verified, exported or recovered (the options and the
work are the episode store's own)."""

from __future__ import annotations

import argparse


def register(sub: argparse._SubParsersAction) -> None:
    from storage import episode_inspect

    s = sub.add_parser(
        "inspect",
        help="summarise, verify, export or recover an episode MCAP file",
        description="An episode's MCAP file: topics, counts, duration, metadata and judge; --verify checks it; "
        "--export writes a video per camera; --recover salvages every finished round of a file cut short.",
    )
    episode_inspect.add_arguments(s)
    s.set_defaults(func=episode_inspect.run)

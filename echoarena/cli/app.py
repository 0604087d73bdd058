"""The whole command line: every group's commands on one parser, and ``main``, which runs the chosen command and
turns a user's mistake into one line on stderr with exit status 2."""

from __future__ import annotations

import argparse
import sys

from echoarena.cli import data, demo, episodes, judge, leaderboard, policies, robots, service, twin, vae, world_model

# in the order `echoarena --help` lists their commands
GROUPS = (demo, robots, twin, data, vae, world_model, policies, service, judge, leaderboard, episodes)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="echoarena",
        description="EchoArena: rank robot policies in a joint-action-conditioned video world model. "
        "The built-in MuJoCo twin supplies ground truth and training data.",
    )
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for group in GROUPS:
        group.register(sub)
    return p


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return args.func(args)
    except (ValueError, KeyError, FileNotFoundError, RuntimeError) as e:
        msg = e.args[0] if isinstance(e, KeyError) and e.args else str(e)
        print(f"echoarena: error: {msg}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("echoarena: interrupted; finished episodes are on disk and the same command resumes", file=sys.stderr)
        return 130

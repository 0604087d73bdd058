"""``echoarena leaderboard|evaluation``: the batch job that ranks policies in world models against the twin, and
EVALUATION.md from its headline run."""

from __future__ import annotations

import argparse
from pathlib import Path

from echoarena.cli.arguments import config_from_args

STOPPED_EARLY = 75  # EX_TEMPFAIL: not finished, not failed; a Makefile's next step (the report) must not run


def cmd_leaderboard(args: argparse.Namespace) -> int:
    from echoarena.leaderboard import LeaderboardConfig, run_leaderboard

    cfg = config_from_args(LeaderboardConfig, args, base=LeaderboardConfig.from_file(args.config), optional=True)
    res = run_leaderboard(
        cfg,
        args.out,
        progress=not args.quiet,
        max_minutes=args.max_minutes,
        twin_from=args.twin_from,
        rerun_changed=args.rerun_changed,
    )
    if res.get("stopped"):
        print(
            f"stopped after {args.max_minutes:g} min: {res['ran']} episodes ran, {res['missing']} to go; the same "
            "command resumes (no report until every episode has run)"
        )
        return STOPPED_EARLY
    print(Path(args.out, "report.md").read_text())
    print(
        f"report: {Path(args.out, 'report.html')}  results: {Path(args.out, 'results.json')}  "
        f"episodes: {Path(args.out, 'mcap')}/ ({res['rows']} in the store)"
    )
    return 0


def cmd_evaluation(args: argparse.Namespace) -> int:
    from echoarena.evaluation_document import write_evaluation

    write_evaluation(args.run, args.out, mcap_from=args.mcap_from)
    print(f"wrote {args.out}")
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    s = sub.add_parser(
        "leaderboard",
        help="rank policies in world models against twin ground truth (resumable batch job)",
        description="Policies × tasks × world models × seeds: twin ground truth, world-model episodes judged from "
        "their frames, success rates with Wilson intervals, Pearson / Spearman / Kendall / MMRV against the twin, "
        "paired A/B; writes OUT/results.json, report.md, report.html and one MCAP per episode. Rerun to resume.",
    )
    s.add_argument("--config", required=True, help="leaderboard TOML (see echoarena/configs/)")
    s.add_argument("--out", required=True, help="output folder")
    s.add_argument("--backend", choices=["process", "ray", "inline"], help="override the config's backend")
    s.add_argument("--workers", type=int, help="override the config's worker count")
    s.add_argument("--judge", help="override the config's frame judge folder")
    s.add_argument(
        "--max-minutes",
        type=float,
        help="start no new episodes after this many minutes and exit with status 75, no report (the same command "
        "resumes)",
    )
    s.add_argument(
        "--twin-from",
        metavar="RUN",
        help="start a new --out with RUN's twin episodes (rows, MCAP files), which depend on no world-model "
        "setting: the same ground truth for another arena setting, without running it again",
    )
    s.add_argument(
        "--rerun-changed",
        action="store_true",
        help="where a world model, the judge or a learned policy has other weights than made some of --out's "
        "episodes (a retrained model copied over the old one), set those episodes aside in OUT/superseded/ and run "
        "them again, keeping the rest (without it such a run is refused)",
    )
    s.add_argument("--quiet", action="store_true")
    s.set_defaults(func=cmd_leaderboard)

    s = sub.add_parser("evaluation", help="write EVALUATION.md from the headline leaderboard run")
    s.add_argument("--run", default="runs/headline", help="the headline leaderboard's output folder")
    s.add_argument("--out", default="EVALUATION.md")
    s.add_argument(
        "--mcap-from",
        nargs="*",
        default=[],
        metavar="RUN",
        help="runs that recorded some of --run's episodes again (leaderboard-headline-twin-mcap.toml: the twin's, "
        "for a run carried here without its MCAP files); their files stand in where the outcome is the same",
    )
    s.set_defaults(func=cmd_evaluation)

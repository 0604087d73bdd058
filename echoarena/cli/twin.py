"""``echoarena twin tasks|generate``: the MuJoCo twin's tasks, and datasets of its scripted experts' episodes."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from echoarena.cli.arguments import config_from_args, ratio, size


def cmd_twin_tasks(args: argparse.Namespace) -> int:
    from echoarena.twin.tasks import TASKS

    for t in TASKS.values():
        print(f"{t.name}\t{t.instruction}\t({t.episode_steps} steps, rubric {t.rubric})")
    if args.sizes:
        from echoarena.twin.object_sizes import measure_object_sizes

        sizes = measure_object_sizes(list(TASKS), list(range(args.sizes)))
        print(f"\nobject span in pixels (shorter side of its mask's bounding box) over seeds 0…{args.sizes - 1}:")
        print("task\tcamera\tobject\tmin\tmedian\tat the frame's edge")
        for o in sizes:
            print(f"{o.task}\t{o.camera}\t{o.obj}\t{o.min}\t{o.median:g}\t{o.edge_share:.0%}")
    return 0


def speed_range(text: str) -> tuple[float, float]:
    """``LO,HI`` → (LO, HI): a range of expert speeds (its bounds are checked by GenerateConfig)."""
    try:
        lo, hi = (float(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: give LO,HI, e.g. 0.6,1.2") from None
    return lo, hi


def cmd_twin_generate(args: argparse.Namespace) -> int:
    from echoarena.twin.generate import GenerateConfig, generate
    from echoarena.twin.tasks import TASKS

    if args.task_agnostic:
        tasks: tuple[str, ...] = ()
    elif not args.task:
        raise ValueError("--task is required (a task name, a comma-separated list, or 'all'), or pass --task-agnostic")
    else:
        tasks = tuple(TASKS) if args.task == "all" else tuple(t.strip() for t in args.task.split(",") if t.strip())
    cfg = config_from_args(GenerateConfig, args, tasks=tasks, out=Path(args.out))
    summary = generate(cfg, progress=not args.quiet)
    print(json.dumps(summary, indent=1))
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    twin = sub.add_parser(
        "twin",
        help="the MuJoCo twin: list tasks, generate datasets",
        description="The built-in MuJoCo twin of the scene.",
    )
    tsub = twin.add_subparsers(dest="twin_command", required=True, metavar="SUBCOMMAND")
    s = tsub.add_parser(
        "tasks",
        help="list the twin's tasks (name first, then the instruction)",
        description="One line per task: name, instruction, episode length and rubric.",
    )
    s.add_argument(
        "--sizes",
        type=int,
        default=0,
        metavar="N",
        help="also measure how many pixels each task object spans in the side view (scenes of seeds 0…N-1, at "
        "the start) and the wrist view (as the expert's tool approaches it)",
    )
    s.set_defaults(func=cmd_twin_tasks)
    s = tsub.add_parser(
        "generate",
        help="generate a LeRobot v3.0 dataset of twin episodes (balanced success/failure or play)",
        description="Run scripted experts in the twin, in parallel over processes, and write a LeRobot v3.0 "
        "dataset with per-episode success and partial credit. Re-running the same command resumes.",
    )
    s.add_argument("--task", help="task name, comma-separated names, or 'all' (see `echoarena twin tasks`)")
    s.add_argument(
        "--task-agnostic",
        action="store_true",
        help="record task-agnostic random motions (pre-training data) instead of task episodes",
    )
    s.add_argument("--episodes", type=int, required=True, help="episodes per task")
    s.add_argument(
        "--success-ratio",
        type=ratio,
        default=0.5,
        help="fraction of successful episodes (default 0.5, as in the paper), or 'natural'",
    )
    s.add_argument("--seed", type=int, default=0, help="base seed: attempt k uses layout seed SEED+k")
    s.add_argument("--out", required=True, help="dataset folder (created, or resumed if it holds this plan)")
    s.add_argument("--workers", type=int, default=0, help="worker processes (default: one per CPU core)")
    s.add_argument("--image-size", type=size, default=(128, 128), help="HEIGHTxWIDTH per view (default 128x128)")
    s.add_argument(
        "--recolour",
        action="store_true",
        help="paint each episode's cubes in colours drawn from the four cube colours (world-model pre-training "
        "data: no colour keeps one role; the rubrics read bodies, not colours)",
    )
    s.add_argument(
        "--success-speeds",
        type=speed_range,
        default=(0.9, 1.2),
        help="LO,HI: the range each episode's nominal expert speed is drawn from (default 0.9,1.2; 1 is nominal). "
        "Slower successes for a judge's data: with the default every success finishes early, and a judge learns "
        "that a late finish is a failure",
    )
    s.add_argument(
        "--keep-short",
        action="store_true",
        help="where a task's attempts (6 × --episodes) run out before its success/failure quota is met, keep the "
        "episodes accepted so far and go on to the next task (the summary's short_of says what is missing) "
        "instead of failing",
    )
    s.add_argument("--quiet", action="store_true", help="no progress bar")
    s.set_defaults(func=cmd_twin_generate)

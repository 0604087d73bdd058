"""The ``echoarena`` command line. Each subcommand's ``--help`` says what it does."""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")


def _size(text: str) -> tuple[int, int]:
    try:
        h, w = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected HEIGHTxWIDTH such as 96x96, got {text!r}") from None
    return h, w


def _ratio(text: str) -> float | None:
    if text.lower() == "natural":
        return None
    try:
        return float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number in [0, 1] or 'natural', got {text!r}") from None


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


def cmd_twin_tasks(args: argparse.Namespace) -> int:
    from echoarena.twin.tasks import TASKS

    for t in TASKS.values():
        print(f"{t.name}\t{t.instruction}\t({t.episode_steps} steps, rubric {t.rubric})")
    return 0


def cmd_twin_generate(args: argparse.Namespace) -> int:
    from echoarena.twin.generate import GenerateConfig, generate
    from echoarena.twin.tasks import TASKS

    if args.task_agnostic:
        tasks: tuple[str, ...] = ()
    elif not args.task:
        raise ValueError("--task is required (a task name, a comma-separated list, or 'all'), or pass --task-agnostic")
    else:
        tasks = tuple(TASKS) if args.task == "all" else tuple(t.strip() for t in args.task.split(",") if t.strip())
    cfg = GenerateConfig(
        tasks=tasks,
        episodes=args.episodes,
        out=Path(args.out),
        success_ratio=args.success_ratio,
        seed=args.seed,
        workers=args.workers,
        image_size=args.image_size,
        task_agnostic=args.task_agnostic,
    )
    summary = generate(cfg, progress=not args.quiet)
    print(json.dumps(summary, indent=1))
    return 0


def cmd_data_info(args: argparse.Namespace) -> int:
    from echoarena.data.lerobot_v3 import LeRobotV3Dataset

    ds = LeRobotV3Dataset(args.dataset)
    succ = [bool(r.get("success")) for r in ds.episodes]
    print(
        json.dumps(
            {
                "root": str(ds.root),
                "episodes": len(ds),
                "frames": ds.num_frames,
                "fps": ds.fps,
                "cameras": ds.cameras,
                "tasks": ds.tasks,
                "success_rate": sum(succ) / len(succ) if succ else None,
                "features": {k: f["shape"] for k, f in ds.info["features"].items()},
            },
            indent=1,
        )
    )
    if args.verify:
        for i in range(len(ds)):
            ds.arrays(i)
            for c in ds.cameras:
                ds.video(i, c)
        print(f"verified: all {len(ds)} episodes decode, with as many frames as their metadata says")
    return 0


def cmd_demo(args: argparse.Namespace) -> int:
    from echoarena.demo import run_demo

    run_demo(Path(args.out), image_size=args.image_size)
    return 0


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="echoarena",
        description="EchoArena: rank robot policies in a joint-action-conditioned video world model. "
        "The built-in MuJoCo twin supplies ground truth and training data.",
    )
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")

    s = sub.add_parser(
        "demo",
        help="run the main job on the embedded default and say where its output went",
        description="One twin episode per task with the scripted expert: a LeRobot v3.0 dataset, "
        "contact sheets and a summary in --out.",
    )
    s.add_argument("--out", default="out/demo", help="output folder (default: out/demo)")
    s.add_argument("--image-size", type=_size, default=(96, 96), help="HEIGHTxWIDTH per view (default 96x96)")
    s.set_defaults(func=cmd_demo)

    s = sub.add_parser(
        "robots",
        help="list the registered embodiments and their action layouts",
        description="Embodiments from example-robot-data (Panda, UR5, SO-101, Baxter dual-arm).",
    )
    s.set_defaults(func=cmd_robots)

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
        type=_ratio,
        default=0.5,
        help="fraction of successful episodes (default 0.5, as in the paper), or 'natural'",
    )
    s.add_argument("--seed", type=int, default=0, help="base seed: attempt k uses layout seed SEED+k")
    s.add_argument("--out", required=True, help="dataset folder (created, or resumed if it holds this plan)")
    s.add_argument("--workers", type=int, default=0, help="worker processes (default: one per CPU core)")
    s.add_argument("--image-size", type=_size, default=(96, 96), help="HEIGHTxWIDTH per view (default 96x96)")
    s.add_argument("--quiet", action="store_true", help="no progress bar")
    s.set_defaults(func=cmd_twin_generate)

    data = sub.add_parser("data", help="inspect datasets", description="Datasets in the LeRobot v3.0 layout.")
    dsub = data.add_subparsers(dest="data_command", required=True, metavar="SUBCOMMAND")
    s = dsub.add_parser(
        "info",
        help="summarise a dataset folder (and --verify that every video decodes)",
        description="Print a dataset's size, cameras, tasks and success rate.",
    )
    s.add_argument("dataset", help="dataset folder")
    s.add_argument("--verify", action="store_true", help="decode every episode's data and videos")
    s.set_defaults(func=cmd_data_info)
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


if __name__ == "__main__":
    raise SystemExit(main())

"""``echoarena train-judge|judge-eval``: the frame-reading judge of world-model episodes, trained on labelled
episodes (the twin's, or a lab's own) and checked against their ground truth."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from echoarena.cli.arguments import command_line, config_from_args, size


def cmd_train_judge(args: argparse.Namespace) -> int:
    from echoarena.judge import JudgeTrainConfig, train_judge

    cfg = config_from_args(JudgeTrainConfig, args, world_models=args.world_model)
    r = train_judge(cfg, progress=not args.quiet, command=command_line())
    print(json.dumps({"out": args.out, "wall_s": r["wall_s"], **r["metrics"]}, indent=2))
    return 0


def cmd_judge_eval(args: argparse.Namespace) -> int:
    from echoarena.judge import evaluate_judge
    from echoarena.judge.ensemble import ENSEMBLE_FILE, load_judge, write_ensemble_card
    from echoarena.judge.geometric import GEOMETRIC_FILE, write_geometric_card

    ensemble = (Path(args.judge) / ENSEMBLE_FILE).is_file()
    geometric = (Path(args.judge) / GEOMETRIC_FILE).is_file()
    r = evaluate_judge(load_judge(args.judge), args.data, args.world_model)
    text = json.dumps(r, indent=2)
    out = Path(args.out) if args.out else (Path(args.judge) / "judge_eval.json" if args.card else None)
    if out:
        out.write_text(text + "\n")
    if args.card and ensemble:
        print(f"card: {write_ensemble_card(args.judge)}")
    elif args.card and geometric:
        print(f"card: {write_geometric_card(args.judge, r)}")
    elif args.card:
        from echoarena.judge import write_card

        train_cmd = json.loads((Path(args.judge) / "judge.json").read_text()).get("command", "echoarena train-judge")
        print(f"card: {write_card(args.judge, r, train_cmd)}")
    print(text)
    return 0


def cmd_judge_ensemble(args: argparse.Namespace) -> int:
    from echoarena.judge import FrameJudge
    from echoarena.judge.closed_loop_episodes import labelled_closed_loop
    from echoarena.judge.ensemble import ENSEMBLE_FILE, calibrate_ensemble, simplex_weights, write_ensemble_card

    out = Path(args.out)
    if (out / "config.json").is_file():
        raise ValueError(f"--out {out}: a trained judge is there; give the ensemble its own folder")
    if len(set(args.judges)) != len(args.judges) or len(args.judges) < 2:
        raise ValueError(f"--judges {args.judges}: give two or more different judge folders")
    if not 0.5 < args.target_accuracy < 1:
        raise ValueError(f"--target-accuracy {args.target_accuracy}: must be in (0.5, 1)")
    if not 0 <= args.min_coverage <= 1:
        raise ValueError(f"--min-coverage {args.min_coverage}: must be in [0, 1] (a share of the episodes)")
    simplex_weights(len(args.judges), args.grid_step)  # a bad grid is refused before anything is read
    members = [FrameJudge.from_pretrained(j) for j in args.judges]
    episodes, truth = [], []
    for root in args.calibration_data:
        for episode, facts in labelled_closed_loop(root):
            episodes.append(episode)
            truth.append(facts["success"])
    if not episodes:
        raise ValueError(f"--calibration-data {args.calibration_data}: no episodes")
    ensemble, report = calibrate_ensemble(
        members, episodes, truth, args.grid_step, args.target_accuracy, args.min_coverage
    )
    report["data"] = [str(d) for d in args.calibration_data]
    ensemble.save_pretrained(out, report, command_line())
    card = write_ensemble_card(out)
    brief = {k: report[k] for k in ("episodes", "successes", "chosen", "threshold", "coverage", "accuracy_confident")}
    print(
        json.dumps(
            {"out": str(out / ENSEMBLE_FILE), "card": str(card), **brief, "members": report["members"]}, indent=2
        )
    )
    return 0


def cmd_judge_geometric(args: argparse.Namespace) -> int:
    from echoarena.judge.geometric import GeometricJudge, GeometricJudgeConfig, write_geometric_judge

    cfg = config_from_args(GeometricJudgeConfig, args)
    GeometricJudge(cfg)  # a camera the twin has not calibrated is refused before anything is written
    f = write_geometric_judge(args.out, cfg, command_line())
    print(json.dumps({"out": str(f), "config": json.loads(f.read_text())["config"]}, indent=2))
    return 0


def cmd_judge_episodes(args: argparse.Namespace) -> int:
    from echoarena.judge.closed_loop_episodes import write_closed_loop_episodes
    from echoarena.twin.tasks import TASKS
    from echoarena.wm.precision import resolve_precision

    tasks = list(TASKS) if args.task == ["all"] else args.task
    r = write_closed_loop_episodes(
        args.out,
        args.policies,
        tasks,
        args.episodes,
        args.seed,
        world_model=args.world_model,
        precision=resolve_precision(args.precision, "--precision"),
        progress=not args.quiet,
        command=command_line(),
    )
    print(json.dumps(r))
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    from echoarena.judge.geometric import GeometricJudgeConfig

    s = sub.add_parser(
        "judge-episodes",
        help="closed-loop arena episodes labelled by the twin in lockstep: training data for the judge",
        description="Policies act on a world model's frames while the twin executes the same actions; each episode's "
        "generated frames are written with MuJoCo's outcome (its latched stages) as a LeRobot v3 episode that "
        "`echoarena train-judge --data` reads. Resumable: episodes already in --out are not run again.",
    )
    s.add_argument("--policies", nargs="+", required=True, help="registry names or policy folders")
    s.add_argument("--task", nargs="+", default=["all"], help="twin tasks, or all (default)")
    s.add_argument("--episodes", type=int, default=10, help="scenes per policy and task (default 10)")
    s.add_argument("--seed", type=int, required=True, help="first scene seed (keep clear of the ranking's seeds)")
    s.add_argument("--world-model", help="the world model folder (default: the shipped joint model)")
    s.add_argument("--precision", choices=["fp32", "bf16", "auto"], default="auto")
    s.add_argument("--out", required=True, help="the dataset folder (created, or appended to)")
    s.add_argument("--quiet", action="store_true")
    s.set_defaults(func=cmd_judge_episodes)

    s = sub.add_parser(
        "train-judge",
        help="train the frame-reading judge of world-model episodes on labelled episodes (the twin's, or your own)",
        description="A small classifier from frames, with an abstention threshold calibrated on --val-data: of the "
        "twin's four rubric stages on twin task episodes (stages from simulator state), or of success alone on any "
        "dataset whose episodes record it (an episode `success` column or LeRobot's per-frame `next.success`).",
    )
    s.add_argument("--data", nargs="+", required=True, help="labelled datasets to learn from")
    s.add_argument("--val-data", nargs="+", required=True, help="labelled datasets to calibrate on")
    s.add_argument(
        "--cameras",
        nargs="+",
        help="the views the judge reads, in order (default: the first --data dataset's; an arena's world model "
        "must render the same ones)",
    )
    s.add_argument("--vae", help="the world model's VAE folder: half the training clips pass through it")
    s.add_argument(
        "--world-model",
        nargs="+",
        default=[],
        help="world model folders: half the training clips are their open-loop replays of the training episodes "
        "(each episode through one model in turn, labelled with its recorded outcome), the frames an arena shows",
    )
    s.add_argument(
        "--replay-data",
        nargs="+",
        help="the --data datasets whose episodes are replayed (default: all); leave out the world models' own "
        "training data",
    )
    s.add_argument(
        "--replay-cache",
        help="folder keeping the replays between trainings (default: $ECHOARENA_CACHE/judge-replays, "
        "~/.cache/echoarena/judge-replays); keyed by the world model's weights and each episode's content",
    )
    s.add_argument("--out", required=True, help="output folder")
    s.add_argument("--steps", type=int, default=800, help="optimiser steps (default 800)")
    s.add_argument("--batch-size", type=int, default=32)
    s.add_argument("--seed", type=int, default=0)
    s.add_argument("--target-accuracy", type=float, default=0.95, help="of confident verdicts (default 0.95)")
    s.add_argument(
        "--min-coverage",
        type=float,
        default=0.0,
        help="the least share of validation episodes the judge decides: caps the threshold (default 0: no floor)",
    )
    s.add_argument(
        "--command-steps",
        type=int,
        default=0,
        help="also read this many of each episode's commanded joint vectors, spread over it (default 0: frames "
        "alone); such a judge is then given the commands wherever it judges",
    )
    s.add_argument(
        "--pool",
        choices=["mean", "keypoints"],
        default="mean",
        help="how each frame's feature map is read: mean (which objects are there; default) or keypoints (also "
        "where: each channel's soft-argmax position, so the judge can compare a cube's place with the target's)",
    )
    s.add_argument("--quiet", action="store_true")
    s.set_defaults(func=cmd_train_judge)

    s = sub.add_parser(
        "judge-ensemble",
        help="mix trained judges into one, its weights and threshold chosen on labelled closed-loop episodes",
        description="The members' stage probabilities are averaged with the weights (a grid on the simplex) whose "
        "p(success) has the lowest Brier score against MuJoCo's outcome on --calibration-data (episodes written by "
        "`echoarena judge-episodes`, of policies and scenes the ranking it serves does not use); the abstention "
        "threshold is then calibrated on the same episodes. Writes OUT/ensemble.json and a card; anything that "
        "takes a judge folder (a leaderboard's judge = PATH, the closed-loop judge benchmark) takes OUT.",
    )
    s.add_argument("--judges", nargs="+", required=True, help="two or more trained judge folders")
    s.add_argument(
        "--calibration-data", nargs="+", required=True, help="judge-episodes datasets to choose the weights on"
    )
    s.add_argument("--grid-step", type=float, default=0.05, help="weight grid spacing (default 0.05)")
    s.add_argument(
        "--target-accuracy", type=float, default=0.95, help="of confident verdicts on the calibration episodes"
    )
    s.add_argument(
        "--min-coverage",
        type=float,
        default=0.0,
        help="the least share of calibration episodes the ensemble decides: caps the threshold that "
        "--target-accuracy gives, since a leaderboard's rates come from the episodes its judge decides (default 0)",
    )
    s.add_argument("--out", required=True, help="the ensemble's folder")
    s.set_defaults(func=cmd_judge_ensemble)

    d = GeometricJudgeConfig()
    s = sub.add_parser(
        "judge-geometric",
        help="write a judge with no weights: the twin rubric's tests on where the objects are seen",
        description="Segments each task object by its colour in the calibrated view, back-projects it onto the "
        "plane it rests on and applies the twin rubric's tests; the commanded joints (Pinocchio FK) tell a cube in "
        "the hand from one resting. It reads any world model's frames the same way (no training on them). Writes "
        "OUT/geometric_judge.json; `echoarena judge-eval --judge OUT --data HELDOUT --card` measures it and writes its "
        "card, and anything that takes a judge folder (a leaderboard's judge = PATH) takes OUT.",
    )
    s.add_argument("--out", required=True, help="the judge's folder")
    s.add_argument("--camera", default=d.camera, help=f"the calibrated fixed view it reads (default {d.camera})")
    s.add_argument(
        "--image-size",
        type=size,
        default=d.image_size,
        help=f"HxW of the frames it reads (default {d.image_size[0]}x{d.image_size[1]}: the twin's)",
    )
    s.add_argument("--num-frames", type=int, default=d.num_frames, help=f"frames read (default {d.num_frames})")
    s.add_argument(
        "--hold-frames",
        type=int,
        default=d.hold_frames,
        help=f"consecutive read frames a stage's test must hold in (default {d.hold_frames})",
    )
    s.add_argument("--min-pixels", type=int, default=d.min_pixels, help=f"least blob seen (default {d.min_pixels})")
    s.add_argument(
        "--margin",
        type=float,
        default=d.margin,
        help=f"metres: a deciding distance this close to its threshold is unsure (default {d.margin})",
    )
    s.add_argument(
        "--held-radius",
        type=float,
        default=d.held_radius,
        help=f"metres: a cube this close to a closed gripper's line of sight is in the hand (default {d.held_radius})",
    )
    s.add_argument(
        "--rest-tolerance",
        type=float,
        default=d.rest_tolerance,
        help=f"metres: a cube in the hand this close to its resting height rests (default {d.rest_tolerance})",
    )
    s.add_argument(
        "--moved-distance",
        type=float,
        default=d.moved_distance,
        help=f"metres: a cube seen this far from where it started has moved (default {d.moved_distance})",
    )
    s.add_argument(
        "--garble-ratio",
        type=float,
        default=d.garble_ratio,
        help="a source whose colour covers more than this many times its first frame's pixels in a frame that "
        f"decides the final state is smeared there: unsure (default {d.garble_ratio}; leave out for the default)",
    )
    s.set_defaults(func=cmd_judge_geometric)

    s = sub.add_parser(
        "judge-eval", help="measure the judge's agreement with ground truth on held-out labelled episodes"
    )
    s.add_argument("--judge", required=True, help="judge folder")
    s.add_argument(
        "--data",
        nargs="+",
        required=True,
        help="held-out labelled datasets (twin task episodes, or your own with recorded success)",
    )
    s.add_argument(
        "--world-model",
        nargs="+",
        default=[],
        help="also score the judge on each world model's open-loop replay of those episodes",
    )
    s.add_argument("--out", help="write the result JSON here")
    s.add_argument("--card", action="store_true", help="write JUDGE/judge_eval.json and the model card README.md")
    s.set_defaults(func=cmd_judge_eval)

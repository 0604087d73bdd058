"""``echoarena policies|rollout|train-policy``: the reference policies, closed-loop episodes of one, and
behaviour cloning of a compact ACT or Diffusion Policy."""

from __future__ import annotations

import argparse
import json

from echoarena.cli.arguments import command_line, config_from_args
from echoarena.lr_schedules import LR_SCHEDULES


def cmd_policies(args: argparse.Namespace) -> int:
    from policies import registry

    for name in [*registry.names(), *registry.BUILTIN]:  # the twin's reference pool, then those for any robot
        spec, desc = registry.make(name).spec, registry.get(name).description
        size = f"{spec.image_size[0]}x{spec.image_size[1]}"
        views = ",".join(spec.views)
        print(f"{name}\t{spec.family}, H={spec.horizon}, f={spec.frames}, {views} {size}, {spec.embodiment} — {desc}")
    return 0


def cmd_rollout(args: argparse.Namespace) -> int:
    from echoarena.rollout import RolloutConfig, rollout

    for line in rollout(config_from_args(RolloutConfig, args)):
        print(line, flush=True)
    return 0


def cmd_train_policy(args: argparse.Namespace) -> int:
    from policies.train_policy import PolicyTrainConfig, train_policy

    try:
        save_at = [int(x) for x in args.save_at.split(",")] if args.save_at else []
    except ValueError:
        raise ValueError(
            f"--save-at {args.save_at!r}: give whole step counts separated by commas, e.g. 300,1500"
        ) from None
    cfg = config_from_args(PolicyTrainConfig, args, save_at=save_at)
    out = train_policy(cfg, progress=not args.quiet, command=command_line(), max_minutes=args.max_minutes)
    print(json.dumps(out, indent=1))
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    s = sub.add_parser(
        "policies",
        help="list the reference policies and their specs",
        description="The named reference policies for the twin (all act from camera frames).",
    )
    s.set_defaults(func=cmd_policies)

    s = sub.add_parser(
        "rollout",
        help="run a policy in closed loop in the twin or the world model and write the episodes",
        description="Closed-loop episodes: the policy sees frames, returns joint chunks, the environment (the twin's "
        "ground truth, or the world model starting from the twin's first frame or a dataset episode's, --scenes) "
        "renders what follows.",
    )
    s.add_argument(
        "--policy",
        required=True,
        help="reference policy name (see `echoarena policies`; random-walk acts for any robot), or a train-policy "
        "checkpoint folder",
    )
    s.add_argument("--task", help="twin task (see `echoarena twin tasks`); not with --scenes")
    s.add_argument("--env", default="twin", choices=["twin", "wm"], help="twin (ground truth) or wm (world model)")
    s.add_argument("--episodes", type=int, default=4, help="episodes (default 4; with --scenes: the first N scenes)")
    s.add_argument("--seed", type=int, default=0, help="episode k uses scene seed SEED+k (default 0)")
    s.add_argument("--out", required=True, help="output folder (episodes as a LeRobot v3.0 dataset + summary)")
    s.add_argument("--model", help="world model folder for --env wm (default: the shipped twin model)")
    s.add_argument("--steps", type=int, default=1, help="world-model sampler steps (default 1)")
    s.add_argument("--sampler", default="ddim", help="world-model sampler (default ddim)")
    s.add_argument("--lerobot", action="store_true", help="also write the episodes as a LeRobot v3.0 dataset")
    s.add_argument("--batch", type=int, default=8, help="episodes stepped together (default 8)")
    s.add_argument(
        "--frame-every",
        type=int,
        default=1,
        help="render/decode only every k-th frame (plus those the policy sees) — same results, faster, sparser "
        "MCAP logs (default 1: every frame)",
    )
    s.add_argument(
        "--scenes",
        help="--env wm: start each episode from an episode of this LeRobot v3.0 dataset (its first frames and state; "
        "its task text is the instruction) instead of the twin's scene; no ground truth",
    )
    s.add_argument(
        "--scene-episodes",
        help="with --scenes: N (the first N episodes) or indices separated by commas, e.g. 0,3,5 (5, for episode 5 "
        "alone); default: the first --episodes",
    )
    s.add_argument("--episode-steps", type=int, help="with --scenes: control steps per episode (required)")
    s.add_argument(
        "--camera-map",
        help="NAME=MODEL_VIEW,...: a dataset camera or a policy's view (e.g. base_0_rgb, observation.images.front) "
        "that stands for one of the model's views",
    )
    s.set_defaults(func=cmd_rollout)

    s = sub.add_parser(
        "train-policy",
        help="behaviour-clone a compact ACT or Diffusion Policy on twin episodes",
        description="Train a small ACT or DP (pixels + commanded joints → 15 joint targets) on a twin dataset's "
        "successful episodes; checkpoints at each --save-at budget give policies of several skill levels.",
    )
    s.add_argument("--family", required=True, choices=["act", "dp"], help="act or dp")
    s.add_argument("--data", nargs="+", required=True, help="twin dataset folder(s)")
    s.add_argument("--out", required=True, help="output folder (one step-N/ checkpoint per budget)")
    s.add_argument("--steps", type=int, default=4000, help="optimiser steps (default 4000)")
    s.add_argument("--save-at", help="comma-separated budgets to save at, e.g. 250,1000,4000")
    s.add_argument("--batch-size", type=int, default=32, help="samples per step (default 32)")
    s.add_argument("--lr", type=float, default=3e-4, help="AdamW learning rate (default 3e-4)")
    s.add_argument("--seed", type=int, default=3407, help="seed (default 3407)")
    s.add_argument("--all-episodes", action="store_true", help="learn from failed episodes too")
    s.add_argument("--hidden", type=int, default=96, help="model width (default 96)")
    s.add_argument("--shift", type=int, default=4, help="random-shift augmentation in pixels (default 4; 0 = off)")
    s.add_argument(
        "--image-size",
        type=int,
        default=64,
        help="square input size every view is resized to, a multiple of 16 in [32, 256] (default 64)",
    )
    s.add_argument(
        "--pool",
        choices=["spatial_softmax", "avg"],
        help="DP: image features as spatial-softmax keypoints (default, Chi et al.) or the pooled map",
    )
    s.add_argument("--downsample", type=int, choices=[8, 16], help="DP: vision encoder stride (default 8)")
    s.add_argument("--ckpt-every", type=int, default=500, help="save the resumable state every N steps (default 500)")
    s.add_argument("--max-minutes", type=float, help="stop cleanly after this many minutes (the same command resumes)")
    s.add_argument(
        "--backbone",
        choices=["unet", "transformer"],
        help="DP: the denoiser, a FiLM U-Net (DP-C, default) or a transformer over observation tokens (DP-T)",
    )
    s.add_argument(
        "--state-steps", type=int, help="DP: proprioception steps it sees, 0-2 (default 2; 2 gives it velocity)"
    )
    s.add_argument(
        "--vision-init",
        help="start the vision encoder from this trained policy folder's (e.g. an ACT checkpoint; same width and "
        "stride)",
    )
    s.add_argument(
        "--init",
        help="start every weight (and the action normalisation) from this trained policy folder of the same family "
        "and shape: a second stage, e.g. a cosine cool-down of a constant-lr run",
    )
    s.add_argument(
        "--lr-schedule",
        choices=list(LR_SCHEDULES),
        default="constant",
        help="constant --lr (default), or cosine from --lr to 0 at --steps",
    )
    s.add_argument("--quiet", action="store_true", help="no progress bar")
    s.set_defaults(func=cmd_train_policy)

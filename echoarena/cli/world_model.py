"""``echoarena train|fidelity|swap-decoder``: the action-conditioned video DiT, trained one stage at a time, scored
open loop on held-out episodes, and given a decoder fine-tuned on its own codec's latents."""

from __future__ import annotations

import argparse
import json

from echoarena.cli.arguments import add_detail_carry, command_line, config_from_args
from echoarena.lr_schedules import LR_SCHEDULES


def cmd_train(args: argparse.Namespace) -> int:
    from echoarena.wm.train import TrainConfig, train

    cfg = config_from_args(TrainConfig, args, val_data=args.val_data or [], val_every=args.ckpt_every)
    last = train(
        cfg, progress=not args.quiet, max_minutes=args.max_minutes, command=command_line(), stop_after=args.stop_after
    )
    print(json.dumps(last))
    return 0


def cmd_fidelity(args: argparse.Namespace) -> int:
    from echoarena.wm.fidelity import FidelityConfig, run_fidelity
    from echoarena.wm.precision import resolve_precision

    args.precision = resolve_precision(args.precision, "--precision")  # the report records what ran
    cfg = config_from_args(FidelityConfig, args)
    report = run_fidelity(cfg, progress=not args.quiet, update_card_=args.card, command=command_line())
    print(json.dumps(report["summary"], indent=1))
    return 0


def cmd_swap_decoder(args: argparse.Namespace) -> int:
    from echoarena.provenance import git_commit
    from echoarena.wm.decoder_swap import swap_decoder

    print(json.dumps(swap_decoder(args.model, args.vae, command=command_line(), commit=git_commit()), indent=1))
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    s = sub.add_parser(
        "train",
        help="train (or resume) the action-conditioned video DiT: one stage, pretrain or finetune",
        description="DDPM training on VAE latents of 16-frame clips (1 conditioning + 15 predicted frames). "
        "Re-running the same command resumes exactly; the exported model is refreshed in OUT/model at each checkpoint.",
    )
    s.add_argument("--data", nargs="+", required=True, help="training dataset folder(s)")
    s.add_argument("--out", required=True, help="run folder (created, or resumed)")
    s.add_argument("--vae", required=True, help="diffusers VAE folder (from `echoarena train-vae`, or e.g. SDXL's)")
    s.add_argument("--preset", default="twin", help="twin (default), simpler, robotwin or franka_real (Table 1)")
    s.add_argument("--stage", default="finetune", choices=["pretrain", "finetune"], help="lr and steps of this stage")
    s.add_argument(
        "--interface",
        default="joint",
        choices=["joint", "ee_pose", "ee_delta"],
        help="what conditions the frames: joint (default), ee_pose (Ctrl-World), ee_delta (IRASim)",
    )
    s.add_argument("--init", help="start from this run's (or model's) DiT, e.g. the pre-training run")
    s.add_argument("--val-data", nargs="*", help="validation dataset folder(s) (default: hold out 5%% of episodes)")
    s.add_argument(
        "--embodiment",
        help="the robot: a registry name (default: the preset's; `echoarena robots` lists them), a .urdf or MuJoCo "
        ".xml (MJCF) path, or from-data (joint names and limits from the first --data's metadata: joint interface "
        "only); a file or description is saved in the model",
    )
    s.add_argument(
        "--gripper-joints",
        metavar="NAME[,NAME]",
        help="the gripper's joints in the robot file (or its action channels, with from-data): kept as their own "
        "channels after the arm's, or one [0, 1] value where the data has a single gripper channel; "
        "ee_pose/ee_delta carry them",
    )
    s.add_argument(
        "--ee-frame",
        metavar="LINK",
        help="end-effector frame of the robot file (default: the link the gripper joints hang from, else the child "
        "link of the last arm joint; train reports which)",
    )
    s.add_argument("--steps", type=int, help="optimiser steps (default: the preset's for the stage)")
    s.add_argument("--batch-size", type=int, help="clips per step (default: the preset's)")
    s.add_argument("--lr", type=float, help="learning rate (default: the preset's for the stage)")
    s.add_argument(
        "--lr-schedule",
        choices=list(LR_SCHEDULES),
        default="constant",
        help="constant --lr (default; a resumed run with more --steps is the longer run), or cosine from --lr to 0 "
        "at --steps: a cool-down stage from an --init model",
    )
    s.add_argument("--seed", type=int, help="seed (default 3407)")
    s.add_argument(
        "--object-weight",
        type=float,
        help="extra loss weight on latent cells that hold a task object (default: the preset's; 0: plain MSE)",
    )
    s.add_argument(
        "--concat-condition",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="also concatenate the clean conditioning latent to every frame's channels (SVD-style; default: the "
        "preset's)",
    )
    s.add_argument(
        "--patch-size",
        type=int,
        help="latent cells per DiT token side (default: the preset's; 1 gives 4x the tokens of 2 and finer detail)",
    )
    s.add_argument(
        "--cond-noise",
        type=float,
        help="noise augmentation of the conditioning frame: largest std of the noise added to its latent, the DiT "
        "told the level (GameNGen, against closed-loop drift; default: the preset's, 0 = off)",
    )
    s.add_argument(
        "--anchor",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="give the DiT the episode's first latent beside every frame, a one-frame memory of the scene (added "
        "with zero weights to an --init model that lacks it; default: the preset's)",
    )
    s.add_argument(
        "--pushforward",
        type=int,
        help="train on conditioning frames the model generated itself over up to K closed-loop rounds (0–4; "
        "default: the preset's, 0 = the true frame)",
    )
    s.add_argument(
        "--prediction-type",
        choices=["epsilon", "v_prediction", "sample"],
        help="what the DiT predicts: the noise (IRASim), the velocity, or the clean frames (sample: x-prediction, "
        "JiT); default: the preset's",
    )
    s.add_argument(
        "--residual",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="diffuse each frame's difference from the last conditioning latent (default: the preset's)",
    )
    s.add_argument(
        "--context-frames",
        type=int,
        help="clean frames that condition a round: the last K frames (1–4; IRASim 1, DIAMOND 4; default: the preset's)",
    )
    s.add_argument(
        "--ee-maps",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="draw the commanded tool-centre point into each calibrated view as a per-frame DiT input (EnerVerse-AC; "
        "the twin's calibration, or the dataset's meta/camera_calibration.json; default: the preset's)",
    )
    s.add_argument(
        "--reproject",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="give the DiT, for each camera on the arm (the wrist), the conditioning latent warped into every frame's "
        "camera pose through the table plane (FK, the camera's mount, its intrinsics: the twin's, or T_ee_cam in the "
        "dataset's meta/camera_calibration.json; grown with zero weights onto an --init model; default: the preset's)",
    )
    s.add_argument(
        "--robot-maps",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="draw the robot itself (MuJoCo, from its URDF) at every frame's commanded joints into each calibrated or "
        "mounted view — silhouette, depth, link — as per-frame DiT input after any --ee-maps (the twin's rig, or the "
        "dataset's meta/camera_calibration.json; grown with zero weights onto an --init model; default: the preset's)",
    )
    s.add_argument(
        "--state-conditioning",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="every frame's action features also carry the chunk's start (the joints last commanded), so the model "
        "can tell a held arm from a moving one (grown with zero weights onto an --init model; default: the preset's)",
    )
    s.add_argument(
        "--still-clips",
        type=float,
        metavar="P",
        help="make this fraction of each batch held-still clips: a frame where the recorded arm rests, repeated, its "
        "joints commanded throughout (0–0.5; default: the preset's, 0)",
    )
    s.add_argument("--ckpt-every", type=int, default=200, help="checkpoint and validate every N steps (default 200)")
    s.add_argument("--max-minutes", type=float, help="stop cleanly after this many minutes (resume later)")
    s.add_argument(
        "--stop-after",
        type=int,
        metavar="STEP",
        help="stop cleanly at this step of the --steps schedule (an A/B arm matched in steps to another; resume later)",
    )
    s.add_argument(
        "--resume-from",
        metavar="MODEL",
        help="when OUT has no checkpoint (a new machine), continue this run from a model it exported (e.g. the "
        "committed fp16 one): its step count, EMA weights and normalisation, with a fresh optimiser",
    )
    s.add_argument("--cache", help="latent cache folder (default ~/.cache/echoarena/latents or $ECHOARENA_CACHE)")
    s.add_argument(
        "--compile",
        action="store_true",
        help="run the training step through torch.compile (needs a C++ compiler; ~70 s to compile; 1.0-1.1x per step "
        "on the twin recipe, BENCHMARKS.md); how a step is computed, not a setting a resumed "
        "run must share",
    )
    s.add_argument(
        "--bf16",
        action="store_true",
        help="mixed precision: the forward pass in bfloat16 (CPU autocast), weights, loss and optimiser in float32; "
        "2.3x per step on a CPU with AMX, 2.7x with --compile (BENCHMARKS.md); how a step is computed, not a "
        "setting a resumed run must share",
    )
    s.add_argument("--quiet", action="store_true", help="no progress bar")
    s.set_defaults(func=cmd_train)

    s = sub.add_parser(
        "fidelity",
        help="open-loop fidelity of a world model on held-out episodes (PSNR/SSIM vs the repeat-frame baseline)",
        description="Replay held-out episodes' joint actions through the world model from their first frame, "
        "round after round, and score every predicted frame against the recorded one.",
    )
    s.add_argument("--model", default=None, help="world model folder (default: the shipped twin model)")
    s.add_argument("--data", required=True, help="held-out dataset folder")
    s.add_argument("--out", required=True, help="JSON report path (a PNG plot is written beside it)")
    s.add_argument("--rounds", type=int, default=3, help="rounds of 15 frames per episode (default 3)")
    s.add_argument("--episodes", type=int, help="use only the first N episodes")
    s.add_argument("--sampler", default="ddim", help="ddim (default), dpmsolver++ or ddpm")
    s.add_argument("--steps", type=int, default=1, help="sampler steps (default 1: the shipped model's best)")
    s.add_argument(
        "--strength",
        type=float,
        default=1.0,
        help="start from the repeat-frame prediction noised to this fraction of the schedule and run the last "
        "int(steps × strength) steps (default 1: from pure noise)",
    )
    s.add_argument(
        "--cond-noise-level",
        type=float,
        default=0.0,
        help="a model trained with --cond-noise: noise its conditioning latent to this std and tell it so "
        "(default 0: the context as it is)",
    )
    s.add_argument("--seed", type=int, default=0, help="sampling seed (default 0)")
    s.add_argument("--batch-size", type=int, default=8, help="episodes per world-model batch (default 8)")
    s.add_argument("--card", action="store_true", help="write the result into the model's card (README.md)")
    s.add_argument("--summary-only", action="store_true", help="leave the per-episode rows out of the JSON")
    s.add_argument(
        "--still",
        action="store_true",
        help="also roll each episode out with the arm holding still and score it against the first frame (drift)",
    )
    s.add_argument(
        "--frames",
        type=int,
        default=0,
        metavar="N",
        help="draw the first N episodes: per view, the recorded frames above the predicted ones every 3rd step, "
        "in OUT's name + -frames.jpg (default 0: none)",
    )
    s.add_argument(
        "--precision",
        choices=["fp32", "bf16", "auto"],
        default="fp32",
        help="bf16: the DiT and the codec under CPU autocast to bfloat16 (about 2x on a CPU with AMX; frames within "
        "bfloat16's rounding); auto: bf16 where the CPU has AMX, else fp32",
    )
    add_detail_carry(s)
    s.add_argument(
        "--reproject-from",
        choices=["round", "first"],
        default="round",
        help="a model trained with --reproject: warp the round's conditioning latent into each frame's camera pose "
        "(round, as trained) or the episode's first observation from the pose it was seen from (first)",
    )
    s.add_argument("--quiet", action="store_true", help="no progress bar")
    s.set_defaults(func=cmd_fidelity)

    s = sub.add_parser(
        "swap-decoder",
        help="give a world model the decoder of a codec fine-tuned from its own (same encoder, same latents)",
        description="Replace a world model's codec by a decoder-only fine-tune of it (`train-vae --init MODEL/vae "
        "--decoder-only`): the DiT's latents are the encoder's, so they decode as before, only sharper. A codec with "
        "another encoder is refused. The swap is recorded in echoarena.json and the card, and the fidelity report is "
        "dropped (rerun `echoarena fidelity --card`).",
    )
    s.add_argument("--model", required=True, help="exported world model folder (changed in place)")
    s.add_argument("--vae", required=True, help="the fine-tuned codec folder (diffusers AutoencoderKL)")
    s.set_defaults(func=cmd_swap_decoder)

"""``echoarena train-vae|vae-eval``: the twin's frame codec, trained and measured."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from echoarena.cli.arguments import command_line, config_from_args

SHAPE = ("downsample", "latent_channels", "width", "layers_per_block")  # the codec's shape: TwinVAEConfig's if unset


def cmd_train_vae(args: argparse.Namespace) -> int:
    from echoarena.wm.vae import TwinVAEConfig, train_vae

    shape = [k for k in SHAPE if getattr(args, k) is not None]
    if args.init and shape:
        raise ValueError(f"--{shape[0].replace('_', '-')}: the --init VAE fixes the codec's shape; drop one of the two")
    if args.decoder_only and not args.init:
        raise ValueError("--decoder-only: needs --init (the VAE whose encoder stays as it is)")
    cfg = config_from_args(TwinVAEConfig, args, optional=SHAPE)
    metrics = train_vae(args.data, args.out, cfg, progress=not args.quiet, command=command_line())
    print(json.dumps(metrics, indent=1))
    return 0


def cmd_vae_eval(args: argparse.Namespace) -> int:
    from echoarena.wm.vae import codec_card, evaluate_vae

    if args.card:  # before any evaluation runs
        for vae in args.vae:
            if not (Path(vae) / "training.json").is_file():
                raise ValueError(f"--card: {vae} has no training.json (a codec made by `echoarena train-vae` has one)")
    for vae in args.vae:
        result = evaluate_vae(vae, args.data, every=args.every)
        print(json.dumps(result))
        if args.card:
            (Path(vae) / "README.md").write_text(codec_card(vae, result))
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    s = sub.add_parser(
        "train-vae",
        help="train the small twin VAE (diffusers AutoencoderKL) on dataset frames",
        description="Train a small AutoencoderKL on every camera frame of the datasets and write a diffusers folder "
        "with its measured latent scaling factor. Any diffusers VAE folder (e.g. the SDXL VAE) can be used instead.",
    )
    s.add_argument("--data", nargs="+", required=True, help="dataset folder(s)")
    s.add_argument("--out", required=True, help="output folder (a diffusers AutoencoderKL)")
    s.add_argument("--steps", type=int, default=3000, help="optimiser steps (default 3000)")
    s.add_argument("--batch-size", type=int, default=16, help="frames per step (default 16)")
    s.add_argument("--lr", type=float, default=1e-3, help="peak learning rate (one-cycle; default 1e-3)")
    s.add_argument("--seed", type=int, default=3407, help="seed (default 3407)")
    s.add_argument("--max-minutes", type=float, help="stop early after this many minutes")
    s.add_argument(
        "--stop-after",
        type=int,
        help="stop after this many steps of the --steps schedule (replays a run that --max-minutes cut short)",
    )
    s.add_argument(
        "--object-weight",
        type=float,
        default=None,
        help="extra loss weight on task-object pixels (default 20 on the twin's scenes, 0 elsewhere: the masks are "
        "the twin's colours; 0: none)",
    )
    s.add_argument(
        "--downsample", type=int, choices=[2, 4, 8, 16], help="spatial downsampling of the latents (TwinVAEConfig)"
    )
    s.add_argument("--latent-channels", type=int, help="latent channels (TwinVAEConfig)")
    s.add_argument("--width", type=int, help="codec channels at full resolution, doubling per level (TwinVAEConfig)")
    s.add_argument("--layers-per-block", type=int, help="resnet layers per resolution level (TwinVAEConfig)")
    s.add_argument("--init", help="continue from this diffusers VAE folder (its shape replaces the shape flags)")
    s.add_argument(
        "--decoder-only", action="store_true", help="train only the decoder: the latents stay valid for a world model"
    )
    s.add_argument(
        "--latent-noise",
        type=float,
        default=0.0,
        help="largest std of noise added to the scaled latents before decoding (robust decoder; default 0)",
    )
    s.add_argument(
        "--latent-blend",
        type=float,
        default=0.0,
        help="fraction of each batch decoded from a blend of two latents of one view a few frames apart, the same "
        "blend of the frames the target: a world model's one-step mean decodes to the mean frame (default 0)",
    )
    s.add_argument(
        "--blend-gap",
        type=int,
        default=8,
        help="with --latent-blend: the most frames apart a blended pair may be (default 8)",
    )
    s.add_argument("--quiet", action="store_true", help="no progress bar")
    s.set_defaults(func=cmd_train_vae)

    s = sub.add_parser("vae-eval", help="a codec's round trip on held-out frames: PSNR and object IoU")
    s.add_argument("--vae", nargs="+", required=True, help="VAE folder(s), measured on the same frames")
    s.add_argument("--data", nargs="+", required=True, help="held-out dataset folder(s)")
    s.add_argument("--every", type=int, default=5, help="use every k-th frame (default 5)")
    s.add_argument("--card", action="store_true", help="write each VAE's model card (README.md) with the result")
    s.set_defaults(func=cmd_vae_eval)

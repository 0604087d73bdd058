"""Diffusion Policy's settings: the architecture of the compact DP the twin trains, and the observation-encoder
options `train-policy --family dp` takes, with the defaults each backbone gets.

The model (``policies.diffusion.modeling_diffusion.DPModel``) registers the same names with diffusers, so a
checkpoint's ``config.json`` reads as a ``DiffusionConfig``; the defaults live here, once.
"""

from __future__ import annotations

from dataclasses import dataclass

__all__ = ["BACKBONES", "POOLS", "DiffusionConfig", "resolve_dp_options"]

BACKBONES = ("unet", "transformer")  # DP-C (FiLM U-Net over the chunk) and DP-T (the chunk cross-attends)
POOLS = ("avg", "spatial_softmax")  # how DP-C turns an image's feature map into features


@dataclass(frozen=True)
class DiffusionConfig:
    """Chi et al. 2023 scaled down to a CPU: 2 observation frames, a chunk of 16 (the arena executes the last 15),
    DDPM with 100 training steps and DDIM with 10 at inference, a 128-wide network. ``pool`` defaults to ``avg`` and
    ``downsample`` to 16 here because a checkpoint saved without them used those; new runs get the backbone's
    defaults from ``resolve_dp_options``."""

    action_dim: int = 8
    state_dim: int = 8
    horizon: int = 16
    n_obs: int = 2
    num_views: int = 2
    image_size: int = 64
    hidden: int = 128
    cond_dim: int = 256
    train_steps: int = 100
    inference_steps: int = 10
    pool: str = "avg"
    keypoints: int = 32
    downsample: int = 16
    backbone: str = "unet"
    layers: int = 4
    heads: int = 4


def resolve_dp_options(
    backbone: str | None, pool: str | None, downsample: int | None, state_steps: int | None, image_size: int
) -> tuple[str, str, int, int]:
    """The observation encoder a new DP run gets: DP-C reads spatial-softmax keypoints of an 8× map (the paper's),
    DP-T every cell of a 16× map as a token; both see 2 proprioception steps unless told otherwise. Bad values are
    refused by flag name."""
    backbone = backbone or "unet"
    if backbone not in BACKBONES:
        raise ValueError(f"--backbone {backbone!r}: choose unet (DP-C) or transformer (DP-T)")
    if backbone == "transformer" and pool is not None:
        raise ValueError("--pool: DP-T reads every cell of the feature map as a token; leave --pool out")
    pool = pool or ("spatial_softmax" if backbone == "unet" else "avg")
    downsample = downsample or (8 if backbone == "unet" else 16)
    if pool not in POOLS:
        raise ValueError(f"--pool {pool!r}: choose spatial_softmax (Chi et al.) or avg")
    if downsample not in (8, 16) or image_size % downsample:
        raise ValueError(f"--downsample {downsample}: choose 8 or 16, a divisor of --image-size")
    state_steps = 2 if state_steps is None else state_steps
    if not 0 <= state_steps <= 2:
        raise ValueError(f"--state-steps {state_steps}: give 0 (no proprioception), 1 or 2")
    return backbone, pool, downsample, state_steps

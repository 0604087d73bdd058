"""ACT's settings: the architecture of the compact ACT the twin trains, and which `train-policy` options it takes.

The model (``policies.act.modeling_act.ACTModel``) registers the same names with diffusers, so a checkpoint's
``config.json`` reads as an ``ACTConfig``; the defaults live here, once.
"""

from __future__ import annotations

from dataclasses import dataclass

__all__ = ["ACTConfig", "check_act_options"]


@dataclass(frozen=True)
class ACTConfig:
    """Zhao et al. 2023 scaled down to a CPU: a 128-wide transformer of 3 encoder and 3 decoder layers reading a 16×
    feature map per view, a 16-d CVAE style latent with KL weight 10 (the paper's), a chunk of 15 joint targets."""

    action_dim: int = 8
    state_dim: int = 8
    horizon: int = 15
    num_views: int = 2
    image_size: int = 64
    hidden: int = 128
    layers: int = 3
    heads: int = 4
    latent_dim: int = 16
    kl_weight: float = 10.0


def check_act_options(pool: str | None, downsample: int | None, state_steps: int | None, backbone: str | None) -> None:
    """ACT has no choice of observation encoder: refuse the Diffusion Policy options by name."""
    if (pool, downsample, state_steps, backbone) != (None,) * 4:
        raise ValueError(
            "--pool/--downsample/--state-steps/--backbone set DP's observation encoder; ACT reads its 16× "
            "feature map as tokens and the last command"
        )

"""The solver loop that turns noise into a round of latent frames — one copy, used at inference and in training.

``WorldModel.sample_latents`` runs it for closed-loop rounds; ``echoarena train --pushforward`` runs the very same
loop (the default sampler and step count) to make a training clip's conditioning frame the model's own prediction,
so what the model is trained to repair is exactly what the arena will hand it.
"""

from __future__ import annotations

from collections.abc import Callable

import torch
from diffusers import DDIMScheduler, DDPMScheduler, DPMSolverMultistepScheduler, SchedulerMixin

__all__ = ["SAMPLERS", "DEFAULT_SAMPLER", "DEFAULT_STEPS", "make_sampler", "denoise"]

SAMPLERS = ("ddim", "dpmsolver++", "ddpm")
# The defaults everywhere (rollouts, the service, fidelity, pushforward training): one DDIM step, the step count
# that served the twin's models best; `python -m benchmarks.world_model` sweeps the step counts for the shipped model
# (BENCHMARKS.md, with the numbers).
DEFAULT_SAMPLER = "ddim"
DEFAULT_STEPS = 1


def make_sampler(name: str | SchedulerMixin, train_config: dict) -> SchedulerMixin:
    """A solver for the model's DDPM: by name, or any diffusers scheduler (reconfigured to the training betas)."""
    if isinstance(name, SchedulerMixin):
        return type(name).from_config(train_config)
    key = name.lower()
    if key == "ddim":
        return DDIMScheduler.from_config(train_config, timestep_spacing="trailing", set_alpha_to_one=False)
    if key in ("dpmsolver++", "dpm++", "dpm-solver++"):
        return DPMSolverMultistepScheduler.from_config(
            train_config, algorithm_type="dpmsolver++", solver_order=2, timestep_spacing="trailing"
        )
    if key == "ddpm":
        return DDPMScheduler.from_config(train_config)
    raise ValueError(f"--sampler {name!r} is unknown; choose one of {', '.join(SAMPLERS)}")


def denoise(
    forward: Callable[..., torch.Tensor],
    sched: SchedulerMixin,
    timesteps: torch.Tensor,
    x: torch.Tensor,
    cond: torch.Tensor,
    actions: torch.Tensor,
    level: torch.Tensor | None = None,
    anchor: torch.Tensor | None = None,
    generators: list[torch.Generator] | None = None,
    maps: torch.Tensor | None = None,
    reproject: torch.Tensor | None = None,
    reproject_source: torch.Tensor | None = None,
) -> torch.Tensor:
    """Run ``sched`` over ``timesteps`` from ``x`` [B, F, V, C, h, w]; the first frame(s) are ``cond`` ([B, V, C, h, w],
    or [B, k, V, C, h, w] for a model with k context frames), re-imposed after every step as in training. Returns the
    last iterate (all frames, the residual space if the model's is)."""
    B = x.shape[0]
    if cond.dim() == x.dim() - 1:
        cond = cond[:, None]
    k = cond.shape[1]
    kw = {}
    if level is not None:
        kw["cond_level"] = level
    if anchor is not None:
        kw["anchor"] = anchor
    if maps is not None:  # [B, F, V, M, h, w] end-effector maps of every frame
        kw["maps"] = maps
    if reproject is not None:  # [B, F, V, h, w, 2] each frame's warp into the conditioning frame
        kw["reproject"] = reproject
    if reproject_source is not None:  # [B, V, C, h, w] the latent the warp samples (default: the last context)
        kw["reproject_source"] = reproject_source
    x[:, :k] = cond
    for t in timesteps:
        out = forward(x, t.reshape(1).expand(B), actions, **kw)
        # Ancestral (DDPM) steps draw fresh noise: from each episode's own generator, one per batch row.
        x = sched.step(out, t, x, generator=generators if isinstance(sched, DDPMScheduler) else None).prev_sample
        x[:, :k] = cond
    return x

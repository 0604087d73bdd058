"""The codec itself: the small twin VAE's architecture and ``FrameCodec``, the one place that knows how uint8 frames
become scaled latents and back."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import torch
from diffusers import AutoencoderKL

from echoarena.wm.precision import autocast, check_precision

__all__ = ["FrameCodec", "latent_fingerprint", "twin_vae"]


def twin_vae(
    sample_size: int = 128, downsample: int = 8, latent_channels: int = 4, width: int = 8, layers_per_block: int = 1
) -> AutoencoderKL:
    """The small twin VAE: one resolution level per factor of 2 of ``downsample`` (plus the full-resolution one),
    ``width`` channels at full resolution doubling per level. The defaults (≈0.7M parameters, 8×, 4 channels) are
    the first shipped codec's; ``TwinVAEConfig`` holds the current recipe."""
    if downsample not in (2, 4, 8, 16):
        raise ValueError(f"downsample {downsample}: choose 2, 4, 8 or 16")
    levels = int(math.log2(downsample)) + 1
    return AutoencoderKL(
        in_channels=3,
        out_channels=3,
        down_block_types=("DownEncoderBlock2D",) * levels,
        up_block_types=("UpDecoderBlock2D",) * levels,
        block_out_channels=tuple(width * 2**i for i in range(levels)),
        layers_per_block=layers_per_block,
        latent_channels=latent_channels,
        norm_num_groups=4,
        sample_size=sample_size,
        scaling_factor=1.0,  # replaced by the measured value after training
        force_upcast=False,
    )


ENCODER_PREFIXES = ("encoder.", "quant_conv.")  # the modules that turn frames into latents (with the scale)


def latent_fingerprint(vae: AutoencoderKL) -> str:
    """What decides the latents a codec makes: its architecture and scale (its config, less diffusers' private keys
    such as the folder it was loaded from) and its encoder-side weights. A decoder-only fine-tune (``train-vae
    --decoder-only``) keeps it, so latents cached or a world model trained under the old decoder stay valid."""
    import hashlib
    import json

    config = {k: v for k, v in dict(vae.config).items() if not k.startswith("_")}
    h = hashlib.sha256(json.dumps(config, sort_keys=True, default=str).encode())
    for k, v in sorted(vae.state_dict().items()):
        if k.startswith(ENCODER_PREFIXES):
            h.update(k.encode())
            h.update(v.detach().to(torch.float32).cpu().numpy().tobytes())
    return h.hexdigest()[:16]


class FrameCodec:
    """uint8 frames ↔ scaled latents, in batches, without gradients; the one place that knows the VAE's conventions."""

    def __init__(self, vae: AutoencoderKL, batch_size: int = 64, precision: str = "fp32"):
        self.vae = vae.eval().requires_grad_(False)
        self.batch_size = batch_size
        # "bf16": the convolutions under CPU autocast (echoarena.wm.precision), latents and frames as in float32
        self.precision = check_precision(precision)

    @classmethod
    def from_pretrained(cls, path: str | Path, **kw) -> FrameCodec:
        path = Path(path)
        if not (path / "config.json").is_file():
            raise FileNotFoundError(
                f"--vae {path}: not a diffusers VAE folder (no config.json); pass a folder that "
                "`AutoencoderKL.from_pretrained` loads, e.g. one written by `echoarena train-vae`"
            )
        return cls(AutoencoderKL.from_pretrained(path, torch_dtype=torch.float32, low_cpu_mem_usage=False), **kw)

    @property
    def scaling_factor(self) -> float:
        return float(self.vae.config.scaling_factor)

    @property
    def downsample(self) -> int:
        return 2 ** (len(self.vae.config.block_out_channels) - 1)

    @property
    def latent_channels(self) -> int:
        return int(self.vae.config.latent_channels)

    @torch.no_grad()
    def encode(
        self, frames: np.ndarray, sample: bool = False, generator: torch.Generator | None = None
    ) -> torch.Tensor:
        """uint8 [N, H, W, 3] → float32 latents [N, C, H/8, W/8], multiplied by the scaling factor (mean by default)."""
        out = []
        for i in range(0, len(frames), self.batch_size):
            x = torch.from_numpy(np.ascontiguousarray(frames[i : i + self.batch_size])).permute(0, 3, 1, 2)
            x = x.float().div_(127.5).sub_(1.0)
            with autocast(self.precision):
                dist = self.vae.encode(x).latent_dist
                z = dist.sample(generator) if sample else dist.mean
            out.append(z.float())
        return torch.cat(out) * self.scaling_factor

    @torch.no_grad()
    def decode(self, latents: torch.Tensor) -> np.ndarray:
        """Scaled latents [N, C, h, w] → uint8 frames [N, H, W, 3]."""
        out = []
        for i in range(0, len(latents), self.batch_size):
            z = latents[i : i + self.batch_size].float() / self.scaling_factor
            with autocast(self.precision):
                x = self.vae.decode(z).sample.float()
            out.append(((x.clamp(-1, 1) + 1) * 127.5).round().to(torch.uint8).permute(0, 2, 3, 1).numpy())
        return np.concatenate(out) if out else np.zeros((0,), np.uint8)

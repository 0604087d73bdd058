"""The frame codec: a diffusers ``AutoencoderKL`` — the project's small twin VAE, or any local diffusers VAE folder.

Why a small VAE of our own: the SDXL VAE costs ~0.3 TFLOP per 96×96 frame, which would dominate both training
(latent caching) and every closed-loop round on a 2-core CPU. The twin renders are simple, so a 4-level VAE with
8–64 channels reconstructs them well at 1/8 resolution with 4 latent channels — the same latent layout as SDXL's,
so the DiT does not care which one produced its latents. The latent scale (``scaling_factor``) is measured on the
training frames (1 / std of the latents), as Stable Diffusion did for its 0.18215; the SDXL VAE carries its 0.13025.
"""

from __future__ import annotations

import json
import math
import time
from dataclasses import asdict, dataclass, replace
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F
from diffusers import AutoencoderKL
from tqdm import tqdm

from echoarena.data.lerobot_v3 import LeRobotV3Dataset

__all__ = ["FrameCodec", "TwinVAEConfig", "train_vae", "twin_vae", "load_frames", "evaluate_vae", "codec_card"]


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


class FrameCodec:
    """uint8 frames ↔ scaled latents, in batches, without gradients; the one place that knows the VAE's conventions."""

    def __init__(self, vae: AutoencoderKL, batch_size: int = 64):
        self.vae = vae.eval().requires_grad_(False)
        self.batch_size = batch_size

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
            dist = self.vae.encode(x).latent_dist
            out.append(dist.sample(generator) if sample else dist.mean)
        return torch.cat(out) * self.scaling_factor

    @torch.no_grad()
    def decode(self, latents: torch.Tensor) -> np.ndarray:
        """Scaled latents [N, C, h, w] → uint8 frames [N, H, W, 3]."""
        out = []
        for i in range(0, len(latents), self.batch_size):
            z = latents[i : i + self.batch_size].float() / self.scaling_factor
            x = self.vae.decode(z).sample
            out.append(((x.clamp(-1, 1) + 1) * 127.5).round().to(torch.uint8).permute(0, 2, 3, 1).numpy())
        return np.concatenate(out) if out else np.zeros((0,), np.uint8)


def load_frames(datasets: list[str | Path], every: int = 1) -> np.ndarray:
    """All camera frames of the given datasets (every ``every``-th frame), uint8 [N, H, W, 3]."""
    frames = []
    for root in datasets:
        ds = LeRobotV3Dataset(root)
        for e in range(len(ds)):
            for cam in ds.cameras:
                frames.append(ds.video(e, cam)[::every])
    if not frames:
        raise ValueError(f"--data {', '.join(map(str, datasets))}: no episodes to train on")
    shapes = {f.shape[1:] for f in frames}
    if len(shapes) > 1:
        raise ValueError(f"--data: frames of different sizes {sorted(shapes)}; train one VAE per image size")
    return np.concatenate(frames)


@dataclass
class TwinVAEConfig:
    """Defaults sized for ~15 minutes on a 2-core CPU at 96×96."""

    steps: int = 3000
    batch_size: int = 16
    lr: float = 1e-3
    kl_weight: float = 1e-6  # small, as in SD's VAE: a near-deterministic code with a bounded latent scale
    seed: int = 3407
    val_fraction: float = 0.05
    max_minutes: float | None = None
    stop_after: int | None = None  # stop after this many steps of the ``steps``-long schedule (replays a cut run)
    # Extra loss weight on pixels of the task objects (found by colour in the target frame, 1 px dilated). The cubes
    # are 4–8 px of a 96×96 view; with a plain per-pixel loss the codec learns the table and arm and drops them
    # (object IoU of the unweighted twin VAE's reconstructions: 0.02 — BENCHMARKS / the model card).
    object_weight: float = 20.0
    # The codec's shape (``twin_vae``): spatial downsampling, latent channels, channels at full resolution.
    downsample: int = 8
    latent_channels: int = 4
    width: int = 8
    layers_per_block: int = 1
    # Continue from this diffusers VAE folder (its shape replaces the four fields above): a longer run in stages, or
    # a decoder fine-tune of a codec whose latents a world model was already trained on.
    init: str | None = None
    # Train only the decoder (the encoder, hence the latents, stay as they are): GameNGen's decoder fine-tune.
    decoder_only: bool = False
    # Largest std of Gaussian noise added to the (scaled) latents before decoding, drawn per frame from [0, this]:
    # a decoder that has seen imperfect latents draws clean objects from a world model's slightly-off samples.
    latent_noise: float = 0.0


def _object_weights(x: torch.Tensor, weight: float) -> torch.Tensor:
    """Per-pixel loss weights [B, 1, H, W]: 1 + ``weight`` on (dilated) task-object pixels of the target frames."""
    from echoarena.wm.metrics_image import object_mask

    img = ((x.detach().permute(0, 2, 3, 1) + 1) * 127.5).clamp(0, 255).round().to(torch.uint8).numpy()
    m = object_mask(img)
    mask = F.max_pool2d(torch.from_numpy(m).float()[:, None], 3, stride=1, padding=1)
    return 1.0 + weight * mask


def _psnr(a: np.ndarray, b: np.ndarray) -> float:
    mse = float(np.mean((a.astype(np.float64) - b.astype(np.float64)) ** 2))
    return float("inf") if mse == 0 else 10 * math.log10(255.0**2 / mse)


def train_vae(
    datasets: list[str | Path], out: str | Path, cfg: TwinVAEConfig, progress: bool = True, command: str = ""
) -> dict:
    """Train the twin VAE on every frame of ``datasets``; write a diffusers folder with its measured scaling factor
    and ``training.json`` (config, data, metrics, the commit the run started from, machine and command)."""
    from echoarena.wm.train import _git_commit

    commit = _git_commit()
    out = Path(out)
    torch.manual_seed(cfg.seed)
    rng = np.random.default_rng(cfg.seed)
    if cfg.stop_after is not None and not 1 <= cfg.stop_after <= cfg.steps:
        raise ValueError(f"--stop-after {cfg.stop_after}: give a step count between 1 and --steps ({cfg.steps})")
    if cfg.latent_noise < 0 or not math.isfinite(cfg.latent_noise):
        raise ValueError(f"--latent-noise {cfg.latent_noise:g}: give a finite std ≥ 0 (0 = off)")
    init_vae = None
    if cfg.init:  # the shape is the initial VAE's
        init_vae = FrameCodec.from_pretrained(cfg.init).vae.float().train().requires_grad_(True)
        c = init_vae.config
        cfg = replace(
            cfg,
            downsample=2 ** (len(c.block_out_channels) - 1),
            latent_channels=int(c.latent_channels),
            width=int(c.block_out_channels[0]),
            layers_per_block=int(c.layers_per_block),
        )
    frames = load_frames(datasets)
    H, W = frames.shape[1:3]
    if H % cfg.downsample or W % cfg.downsample:
        raise ValueError(
            f"frames are {H}x{W}; a VAE with downsampling {cfg.downsample} needs sizes divisible by it "
            "(regenerate with --image-size, or pick another --downsample)"
        )
    perm = rng.permutation(len(frames))
    n_val = max(1, int(len(frames) * cfg.val_fraction))
    val, train = frames[perm[:n_val]], frames[perm[n_val:]]
    if init_vae is not None:
        vae = init_vae
    else:
        vae = twin_vae(H, cfg.downsample, cfg.latent_channels, cfg.width, cfg.layers_per_block)
    if cfg.decoder_only:
        for m in (vae.encoder, vae.quant_conv):
            if m is not None:
                m.requires_grad_(False)
    scale = float(vae.config.scaling_factor) if cfg.init else 1.0  # latent noise is in the DiT's (scaled) units
    params = [p for p in vae.parameters() if p.requires_grad]
    opt = torch.optim.AdamW(params, lr=cfg.lr, weight_decay=0.0)
    sched = torch.optim.lr_scheduler.OneCycleLR(opt, max_lr=cfg.lr, total_steps=cfg.steps, pct_start=0.05)
    t0 = time.time()
    bar = tqdm(range(cfg.steps), desc="train-vae", disable=not progress, dynamic_ncols=True)
    loss_ema = None
    done = 0
    for _ in bar:
        idx = rng.integers(len(train), size=cfg.batch_size)
        x = torch.from_numpy(train[idx]).permute(0, 3, 1, 2).float().div(127.5).sub(1.0)
        if rng.random() < 0.5:  # the twin's scenes are not mirror-symmetric, but the codec should not care
            x = x.flip(-1)
        dist = vae.encode(x).latent_dist
        z = dist.sample()
        if cfg.latent_noise > 0:
            sigma = torch.rand(len(z), 1, 1, 1) * cfg.latent_noise
            z = z + sigma * torch.randn_like(z) / scale
        rec = vae.decode(z).sample
        if cfg.object_weight > 0:
            w = _object_weights(x, cfg.object_weight)
            err = (rec - x).abs() + (rec - x) ** 2
            rec_loss = (w * err).sum() / (w.sum() * x.shape[1])
        else:
            rec_loss = F.l1_loss(rec, x) + F.mse_loss(rec, x)
        loss = rec_loss + cfg.kl_weight * dist.kl().mean()
        opt.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(params, 1.0)
        opt.step()
        sched.step()
        rec_f = rec_loss.item()
        loss_ema = rec_f if loss_ema is None else 0.98 * loss_ema + 0.02 * rec_f
        bar.set_postfix(rec=f"{loss_ema:.4f}")
        done += 1
        if cfg.max_minutes and time.time() - t0 > cfg.max_minutes * 60:
            break
        if cfg.stop_after and done >= cfg.stop_after:
            break
    if cfg.decoder_only:  # same encoder, same latents: a world model trained on them keeps its scale
        scaling = scale
    else:
        vae.register_to_config(scaling_factor=1.0)
        lat = FrameCodec(vae).encode(train[rng.integers(len(train), size=min(2048, len(train)))])
        scaling = float(1.0 / lat.std())
    vae.register_to_config(scaling_factor=scaling)
    rec = FrameCodec(vae).decode(FrameCodec(vae).encode(val))
    from echoarena.wm.metrics_image import object_iou

    metrics = {
        "val_psnr_db": round(_psnr(rec, val), 2),
        "val_object_iou": round(float(np.nanmean(object_iou(rec, val))), 3),
        "val_frames": int(len(val)),
        "train_frames": int(len(train)),
        "steps": done,
        "minutes": round((time.time() - t0) / 60, 1),
        "scaling_factor": scaling,
        "params": sum(p.numel() for p in vae.parameters()),
        "image_size": [int(H), int(W)],
    }
    out.mkdir(parents=True, exist_ok=True)
    vae.half().save_pretrained(out, safe_serialization=True)
    from echoarena.wm.train import _machine

    record = {
        "config": asdict(cfg),
        "data": [str(d) for d in datasets],
        "metrics": metrics,
        "commit": commit,
        "machine": _machine(),
        "command": command,
    }
    (out / "training.json").write_text(json.dumps(record, indent=1))
    return metrics


def evaluate_vae(vae: str | Path, datasets: list[str | Path], every: int = 5) -> dict:
    """A codec's round trip on held-out frames: PSNR, and object IoU (do the task objects survive the latents?)."""
    from echoarena.wm.metrics_image import object_iou

    frames = load_frames(datasets, every=every)
    codec = FrameCodec.from_pretrained(vae)
    rec = codec.decode(codec.encode(frames))
    return {
        "vae": str(vae),
        "data": [str(d) for d in datasets],
        "frames": int(len(frames)),
        "psnr_db": round(_psnr(rec, frames), 2),
        "object_iou": round(float(np.nanmean(object_iou(rec, frames))), 3),
    }


def codec_card(vae: str | Path, held_out: dict | None = None) -> str:
    """The codec's model card (README.md) from its ``training.json`` — and, through ``config.init``, each earlier
    stage's that is still on disk — plus a held-out round trip from ``evaluate_vae``."""
    vae = Path(vae)
    stages = []
    here: Path | None = vae
    while here is not None and (here / "training.json").is_file():
        rec = json.loads((here / "training.json").read_text())
        stages.append((here, rec))
        init = rec["config"].get("init")
        here = Path(init) if init else None
    c = stages[0][1]["config"]
    lines = [
        "# EchoArena frame codec (diffusers AutoencoderKL)",
        "",
        f"{c['downsample']}× spatial downsampling, {c['latent_channels']} latent channels, width {c['width']}; "
        f"frames {stages[0][1]['metrics']['image_size'][0]}×{stages[0][1]['metrics']['image_size'][1]}, "
        f"{stages[0][1]['metrics']['params']:,} parameters, scaling factor "
        f"{stages[0][1]['metrics']['scaling_factor']:.4f}. Load with `AutoencoderKL.from_pretrained(THIS_FOLDER)` "
        "or pass it as `--vae` to `echoarena train`.",
        "",
        "## How it was made (latest stage first)",
    ]
    for i, (path, rec) in enumerate(stages):
        cfg, m = rec["config"], rec["metrics"]
        what = "decoder only" if cfg.get("decoder_only") else "encoder and decoder"
        lines += [
            f"{i + 1}. `{path}`: {m['steps']} of {cfg['steps']} steps of batch {cfg['batch_size']}, lr {cfg['lr']:g} "
            f"(one-cycle), seed {cfg['seed']}, object weight {cfg['object_weight']:g}, {what}"
            + (f", latent noise up to {cfg['latent_noise']:g}" if cfg.get("latent_noise") else "")
            + f"; {m['minutes']:.1f} min",
            f"   - Command: `{rec.get('command') or 'not recorded'}`",
            f"   - Commit: `{rec.get('commit') or 'not recorded'}`; machine: {rec.get('machine') or 'not recorded'}",
            f"   - Data: {', '.join(f'`{d}`' for d in rec['data'])} ({m['train_frames']} training frames)",
            f"   - Validation ({m['val_frames']} frames held out of those datasets): PSNR {m['val_psnr_db']} dB, "
            f"object IoU {m['val_object_iou']}",
        ]
    if any(not rec.get("command") for _, rec in stages):
        lines += [
            "",
            "Stages without a recorded command predate `train-vae` recording it; for the twin's codec, `make "
            "twin-codec` (Makefile) replays every stage with the commands it was trained with.",
        ]
    if held_out:
        lines += [
            "",
            "## Held-out round trip",
            f"`echoarena vae-eval --vae THIS_FOLDER --data {' '.join(held_out['data'])}` ({held_out['frames']} "
            f"frames): PSNR {held_out['psnr_db']} dB, object IoU {held_out['object_iou']}.",
        ]
    return "\n".join(lines) + "\n"

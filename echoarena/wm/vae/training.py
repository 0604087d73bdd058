"""``echoarena train-vae``: the twin VAE trained (or continued, or its decoder alone fine-tuned) on dataset frames,
with task-object pixels weighted up, its latent scale measured, and a training record beside the weights."""

from __future__ import annotations

import json
import math
import time
from dataclasses import asdict, dataclass, replace
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F
from tqdm import tqdm

from echoarena.data.lerobot_v3 import LeRobotV3Dataset
from echoarena.twin.colours import shows_twin_objects
from echoarena.wm.metrics_image import pooled_psnr
from echoarena.wm.vae.card import earlier_stages
from echoarena.wm.vae.codec import FrameCodec, twin_vae

__all__ = ["TWIN_OBJECT_WEIGHT", "TwinVAEConfig", "load_frames", "object_weights", "train_vae"]

TWIN_OBJECT_WEIGHT = 20.0  # the object weight of the twin's codecs (their cards measure what it buys)


def load_frames(datasets: list[str | Path], every: int = 1) -> np.ndarray:
    """All camera frames of the given datasets (every ``every``-th frame), uint8 [N, H, W, 3]."""
    return load_frame_clips(datasets, every)[0]


def load_frame_clips(datasets: list[str | Path], every: int = 1) -> tuple[np.ndarray, np.ndarray]:
    """``load_frames`` and, for each frame, which clip (one episode seen by one camera) it belongs to: int [N], so
    that frames a few steps apart in the same view can be paired (``latent_blend``)."""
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
    clips = np.concatenate([np.full(len(f), i) for i, f in enumerate(frames)])
    return np.concatenate(frames), clips


def blend_partners(clips: np.ndarray, idx: np.ndarray, gap: int, rng: np.random.Generator) -> np.ndarray:
    """For each frame ``idx``, a frame of the same clip 1..``gap`` steps before or after it (the frame itself where
    the clip has no such frame): the pairs whose latent averages a world model's uncertain predictions resemble."""
    d = rng.integers(1, gap + 1, size=len(idx)) * rng.choice([-1, 1], size=len(idx))

    def same_clip(j: np.ndarray) -> np.ndarray:
        inside = (j >= 0) & (j < len(clips))
        return inside & (clips[np.clip(j, 0, len(clips) - 1)] == clips[idx])

    j = np.where(same_clip(idx + d), idx + d, idx - d)  # the other direction at a clip's start or end
    return np.where(same_clip(j), j, idx)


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
    # Extra loss weight on pixels of the task objects (found by the twin's colour masks in the target frame, 1 px
    # dilated): with a plain per-pixel loss the codec learns the table and arm and drops the small cubes (see the
    # codec's model card). None: TWIN_OBJECT_WEIGHT on the twin's scenes, 0 on anyone else's data, where the
    # colour masks would mark whatever happens to be red or blue.
    object_weight: float | None = None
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
    # Fraction of each batch decoded from a blend of two latents of the same view up to ``blend_gap`` frames apart
    # (weights drawn from U(0, 1)), the same blend of their pixels the target. A one-step sample of a world model is
    # the mean of what may come, and where a cube may have moved or been covered that mean lies between two codes:
    # without this the twin's codec decodes such a mean of a blue cube as green (a task object's colour that the
    # scene does not have); with it the mean of the codes decodes to the mean of the frames.
    latent_blend: float = 0.0
    blend_gap: int = 8


def object_weights(x: torch.Tensor, weight: float) -> torch.Tensor:
    """Per-pixel loss weights [B, 1, H, W]: 1 + ``weight`` on (dilated) task-object pixels of the target frames."""
    from echoarena.wm.metrics_image import object_mask

    img = ((x.detach().permute(0, 2, 3, 1) + 1) * 127.5).clamp(0, 255).round().to(torch.uint8).numpy()
    m = object_mask(img)
    mask = F.max_pool2d(torch.from_numpy(m).float()[:, None], 3, stride=1, padding=1)
    return 1.0 + weight * mask


def _blend(
    vae: torch.nn.Module,
    z: torch.Tensor,
    x: torch.Tensor,
    train: np.ndarray,
    train_order: np.ndarray,
    position: np.ndarray,
    all_clips: np.ndarray,
    idx: np.ndarray,
    flip: bool,
    cfg: TwinVAEConfig,
    rng: np.random.Generator,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor | None]:
    """Replace a ``latent_blend`` fraction of the batch by blends with a nearby frame of the same view: the latents
    and the pixels mixed with the same weight. Returns the latents, the targets and the partners' object weights."""
    pick = rng.random(len(idx)) < cfg.latent_blend
    if not pick.any():
        return z, x, None
    frame_of = train_order[idx]  # indices into the frames in their recorded order
    # (validation frames have no clip in ``all_clips``, so a partner is always a training frame)
    partner = np.where(pick, blend_partners(all_clips, frame_of, cfg.blend_gap, rng), frame_of)
    x2 = torch.from_numpy(train[position[partner]]).permute(0, 3, 1, 2).float().div(127.5).sub(1.0)
    if flip:
        x2 = x2.flip(-1)
    with torch.no_grad():
        z2 = vae.encode(x2).latent_dist.sample()
    a = torch.from_numpy(np.where(pick, rng.random(len(idx)), 1.0)).float()[:, None, None, None]
    w2 = object_weights(x2, cfg.object_weight) if cfg.object_weight > 0 else None
    return a * z + (1 - a) * z2, a * x + (1 - a) * x2, w2


def train_vae(
    datasets: list[str | Path], out: str | Path, cfg: TwinVAEConfig, progress: bool = True, command: str = ""
) -> dict:
    """Train the twin VAE on every frame of ``datasets``; write a diffusers folder with its measured scaling factor
    and ``training.json`` (config, data, metrics, the commit the run started from, machine and command)."""
    from echoarena.provenance import git_commit

    commit = git_commit()
    out = Path(out)
    torch.manual_seed(cfg.seed)
    rng = np.random.default_rng(cfg.seed)
    if cfg.stop_after is not None and not 1 <= cfg.stop_after <= cfg.steps:
        raise ValueError(f"--stop-after {cfg.stop_after}: give a step count between 1 and --steps ({cfg.steps})")
    if cfg.latent_noise < 0 or not math.isfinite(cfg.latent_noise):
        raise ValueError(f"--latent-noise {cfg.latent_noise:g}: give a finite std ≥ 0 (0 = off)")
    if not 0 <= cfg.latent_blend <= 1:
        raise ValueError(f"--latent-blend {cfg.latent_blend:g}: give the fraction of a batch to blend, 0–1 (0 = off)")
    if cfg.blend_gap < 1:
        raise ValueError(f"--blend-gap {cfg.blend_gap}: give the most frames apart a blended pair may be, ≥ 1")
    others = [str(d) for d in datasets if not shows_twin_objects(d)]
    if cfg.object_weight is None:
        cfg = replace(cfg, object_weight=0.0 if others else TWIN_OBJECT_WEIGHT)
    elif cfg.object_weight > 0 and others:
        raise ValueError(
            f"--object-weight {cfg.object_weight:g}: the object masks are the twin's colours, and {', '.join(others)} "
            "is not the twin's scenes (they would mark whatever is red or blue there); pass --object-weight 0"
        )
    elif cfg.object_weight < 0 or not math.isfinite(cfg.object_weight):
        raise ValueError(f"--object-weight {cfg.object_weight:g}: give a finite weight ≥ 0 (0 = a plain loss)")
    init_vae = None
    earlier = earlier_stages(cfg.init)  # read now: the init folder may be replaced by the time this run ends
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
    frames, clips = load_frame_clips(datasets)
    H, W = frames.shape[1:3]
    if H % cfg.downsample or W % cfg.downsample:
        raise ValueError(
            f"frames are {H}x{W}; a VAE with downsampling {cfg.downsample} needs sizes divisible by it "
            "(regenerate with --image-size, or pick another --downsample)"
        )
    perm = rng.permutation(len(frames))
    n_val = max(1, int(len(frames) * cfg.val_fraction))
    val, train = frames[perm[:n_val]], frames[perm[n_val:]]
    train_order = perm[n_val:]  # train[i] is frames[train_order[i]]: partners are found in the frames' order
    position = np.full(len(frames), -1)
    position[train_order] = np.arange(len(train_order))
    all_clips = np.where(position >= 0, clips, -1)  # validation frames are nobody's partner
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
        flip = rng.random() < 0.5  # the twin's scenes are not mirror-symmetric, but the codec should not care
        if flip:
            x = x.flip(-1)
        dist = vae.encode(x).latent_dist
        z = dist.sample()
        w_extra = None
        if cfg.latent_blend > 0:
            z, x, w_extra = _blend(vae, z, x, train, train_order, position, all_clips, idx, flip, cfg, rng)
        if cfg.latent_noise > 0:
            sigma = torch.rand(len(z), 1, 1, 1) * cfg.latent_noise
            z = z + sigma * torch.randn_like(z) / scale
        rec = vae.decode(z).sample
        if cfg.object_weight > 0:
            w = object_weights(x, cfg.object_weight)
            if w_extra is not None:  # a blended target: where either frame shows an object
                w = torch.maximum(w, w_extra)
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
        "val_psnr_db": round(pooled_psnr(rec, val), 2),
        "val_object_iou": None if others else round(float(np.nanmean(object_iou(rec, val))), 3),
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
    from echoarena.provenance import machine

    record = {
        "config": asdict(cfg),
        "data": [str(d) for d in datasets],
        "metrics": metrics,
        "commit": commit,
        "machine": machine(),
        "command": command,
        "earlier": earlier,
    }
    (out / "training.json").write_text(json.dumps(record, indent=1))
    return metrics

"""``echoarena vae-eval``: a codec's round trip on held-out frames — PSNR over all frames and task-object IoU."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from echoarena.twin.colours import shows_twin_objects
from echoarena.wm.metrics_image import pooled_psnr
from echoarena.wm.vae.codec import FrameCodec
from echoarena.wm.vae.training import load_frames

__all__ = ["evaluate_vae"]


def evaluate_vae(vae: str | Path, datasets: list[str | Path], every: int = 5) -> dict:
    """A codec's round trip on held-out frames: PSNR, and object IoU (do the task objects survive the latents?) —
    on the twin's scenes only, where the colour masks find them; None elsewhere."""
    from echoarena.wm.metrics_image import object_iou

    frames = load_frames(datasets, every=every)
    codec = FrameCodec.from_pretrained(vae)
    rec = codec.decode(codec.encode(frames))
    return {
        "vae": str(vae),
        "data": [str(d) for d in datasets],
        "frames": int(len(frames)),
        "psnr_db": round(pooled_psnr(rec, frames), 2),
        "object_iou": round(float(np.nanmean(object_iou(rec, frames))), 3)
        if all(shows_twin_objects(d) for d in datasets)
        else None,
    }

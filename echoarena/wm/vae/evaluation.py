"""``echoarena vae-eval``: a codec's round trip on held-out frames — PSNR over all frames and task-object IoU — and
what it decodes from the mean of two frames' latents (what a world model's one-step sample is where it is unsure)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from echoarena.twin.colours import shows_twin_objects
from echoarena.wm.metrics_image import pooled_psnr
from echoarena.wm.vae.codec import FrameCodec
from echoarena.wm.vae.training import load_frame_clips

__all__ = ["BLEND_GAP", "evaluate_vae", "foreign_object_pixels"]

BLEND_GAP = 4  # frames apart (0.4 s at the twin's 10 fps): a cube pushed or covered within one such step


def foreign_object_pixels(decoded: np.ndarray, a: np.ndarray, b: np.ndarray, min_pixels: int = 4) -> np.ndarray:
    """Pixels of ``decoded`` [N, H, W, 3] in the colour of a task object that neither ``a`` nor ``b`` shows: [N].
    A codec that decodes the mean of a blue cube's codes as a green cube paints one the scene does not have."""
    from echoarena.twin.colours import colour_mask
    from echoarena.wm.metrics_image import OBJECTS

    out = np.zeros(len(decoded))
    for name in OBJECTS:
        shown = (colour_mask(a, name).sum((-1, -2)) >= min_pixels) | (colour_mask(b, name).sum((-1, -2)) >= min_pixels)
        out += np.where(shown, 0, colour_mask(decoded, name).sum((-1, -2)))
    return out


def evaluate_vae(vae: str | Path, datasets: list[str | Path], every: int = 5, blend_gap: int = BLEND_GAP) -> dict:
    """A codec's round trip on held-out frames: PSNR, and object IoU (do the task objects survive the latents?) —
    on the twin's scenes only, where the colour masks find them; None elsewhere. Then pairs of frames ``blend_gap``
    apart in one view (one every ``every`` frames): the mean of their latents decoded against the mean of their
    pixels — PSNR, object IoU and, on the twin, task-object colours that neither frame shows."""
    from echoarena.wm.metrics_image import object_iou

    frames, clips = load_frame_clips(datasets)
    codec = FrameCodec.from_pretrained(vae)
    # the frames the round trip reads: each clip's every ``every``-th, as ``load_frames(datasets, every)`` gives them
    sample = np.concatenate([np.flatnonzero(clips == c)[::every] for c in np.unique(clips)])
    rec = codec.decode(codec.encode(frames[sample]))
    twin = all(shows_twin_objects(d) for d in datasets)
    result = {
        "vae": str(vae),
        "data": [str(d) for d in datasets],
        "frames": int(len(sample)),
        "psnr_db": round(pooled_psnr(rec, frames[sample]), 2),
        "object_iou": round(float(np.nanmean(object_iou(rec, frames[sample]))), 3) if twin else None,
    }
    partner = np.minimum(sample + blend_gap, len(frames) - 1)
    first = sample[(sample + blend_gap < len(frames)) & (clips[partner] == clips[sample])]
    if len(first):
        a, b = frames[first], frames[first + blend_gap]
        mean_latent = (codec.encode(a) + codec.encode(b)) / 2
        decoded = codec.decode(mean_latent)
        mean_frame = ((a.astype(np.float32) + b) / 2).round().astype(np.uint8)
        result["blend"] = {
            "gap": blend_gap,
            "pairs": int(len(first)),
            "psnr_db": round(pooled_psnr(decoded, mean_frame), 2),
            "object_iou": round(float(np.nanmean(object_iou(decoded, mean_frame))), 3) if twin else None,
            "foreign_object_px": round(float(foreign_object_pixels(decoded, a, b).mean()), 2) if twin else None,
        }
    return result

"""Frame-quality metrics: PSNR and SSIM on uint8 RGB frames (data range 255), batched over leading axes.

SSIM is Wang et al. 2004's: an 11×11 Gaussian window (σ = 1.5), K1 = 0.01, K2 = 0.03, population (not sample)
variances, per channel, averaged over the valid region and the channels.
"""

from __future__ import annotations

import numpy as np
import torch
import torch.nn.functional as F

__all__ = ["pooled_psnr", "psnr", "ssim"]


def pooled_psnr(pred: np.ndarray, target: np.ndarray) -> float:
    """PSNR in dB of the mean squared error over *all* frames (a codec's round trip on a held-out set; ``psnr`` is the
    per-frame one that fidelity averages). Identical sets give +inf."""
    mse = float(np.mean((pred.astype(np.float64) - target.astype(np.float64)) ** 2))
    return float("inf") if mse == 0 else float(10 * np.log10(255.0**2 / mse))


def psnr(pred: np.ndarray, target: np.ndarray) -> np.ndarray:
    """PSNR in dB of frames ``[..., H, W, 3]`` (one value per frame; identical frames give +inf → capped at 100)."""
    if pred.shape != target.shape:
        raise ValueError(f"psnr: shapes differ {pred.shape} vs {target.shape}")
    mse = ((pred.astype(np.float64) - target.astype(np.float64)) ** 2).mean(axis=(-3, -2, -1))
    with np.errstate(divide="ignore"):
        out = 10 * np.log10(255.0**2 / mse)
    return np.minimum(out, 100.0)


def _gaussian_1d(size: int = 11, sigma: float = 1.5) -> torch.Tensor:
    x = torch.arange(size, dtype=torch.float64) - (size - 1) / 2
    g = torch.exp(-(x**2) / (2 * sigma**2))
    return g / g.sum()


def ssim(pred: np.ndarray, target: np.ndarray) -> np.ndarray:
    """Mean SSIM of frames ``[..., H, W, 3]`` (one value per frame): 11×11 Gaussian window (σ 1.5), valid region.

    The window is separable, so it is applied as a column then a row filter — 22 taps instead of 121, 9× faster on
    a CPU (fidelity's per-frame SSIM was most of its time) and equal to the 2-D filter to 1e-15."""
    if pred.shape != target.shape:
        raise ValueError(f"ssim: shapes differ {pred.shape} vs {target.shape}")
    lead = pred.shape[:-3]
    H, W, C = pred.shape[-3:]
    x = torch.from_numpy(pred.reshape(-1, H, W, C).astype(np.float64)).permute(0, 3, 1, 2).reshape(-1, 1, H, W)
    y = torch.from_numpy(target.reshape(-1, H, W, C).astype(np.float64)).permute(0, 3, 1, 2).reshape(-1, 1, H, W)
    g = _gaussian_1d()
    col, row = g.view(1, 1, -1, 1), g.view(1, 1, 1, -1)

    def filt(z: torch.Tensor) -> torch.Tensor:
        return F.conv2d(F.conv2d(z, col), row)

    c1, c2 = (0.01 * 255) ** 2, (0.03 * 255) ** 2
    mx, my = filt(x), filt(y)
    sxx, syy, sxy = filt(x * x) - mx**2, filt(y * y) - my**2, filt(x * y) - mx * my
    s = ((2 * mx * my + c1) * (2 * sxy + c2)) / ((mx**2 + my**2 + c1) * (sxx + syy + c2))
    return s.reshape(-1, C, *s.shape[-2:]).mean(dim=(1, 2, 3)).numpy().reshape(lead)


OBJECTS = ("red_cube", "yellow_cube", "green_cube", "blue_cube", "target")


def object_mask(frames: np.ndarray) -> np.ndarray:
    """Where any task object shows: the union of the objects' colour masks. uint8 [..., H, W, 3] → bool [..., H, W].

    The one segmentation that the VAE's and the DiT's object-weighted losses and :func:`object_iou` share.
    """
    from echoarena.twin.colours import colour_mask, rgb_to_hsv

    hsv = rgb_to_hsv(frames)
    m = np.zeros(frames.shape[:-1], bool)
    for name in OBJECTS:
        m |= colour_mask(None, name, hsv=hsv)
    return m


def object_pixels(frames: np.ndarray, objects: tuple[str, ...] | list[str]) -> np.ndarray:
    """How many pixels of the given task objects show (their colour masks, :data:`OBJECTS` only: the white plate's
    mask also takes in the white arm). uint8 [..., H, W, 3] → int [...]. A world model that loses the objects shows
    it here long before a judge or a policy trips over it."""
    from echoarena.twin.colours import colour_mask, rgb_to_hsv

    hsv = rgb_to_hsv(frames)
    n = np.zeros(frames.shape[:-3], np.int64)
    for name in objects:
        if name in OBJECTS:
            n += colour_mask(None, name, hsv=hsv).sum(axis=(-1, -2))
    return n


def first_last_object_pixels(
    views: dict[str, tuple[np.ndarray, np.ndarray]], objects: tuple[str, ...] | list[str]
) -> dict[str, list[int]]:
    """{view: (first frame, last frame)} → {view: [object pixels in the first, in the last]}: do the objects survive
    the episode? (the leaderboard stores it per episode; the evaluation report compares arenas with the twin)."""
    return {v: [int(object_pixels(a, objects)), int(object_pixels(b, objects))] for v, (a, b) in views.items()}


def object_iou(pred: np.ndarray, target: np.ndarray, min_pixels: int = 4) -> np.ndarray:
    """Do the task's objects appear where they are? Mean IoU of each object's colour mask (the same segmentation
    the reference policies use) between prediction and ground truth, over the objects visible in the ground truth.

    PSNR is dominated by table and arm pixels, so a model that blurs the 4–8 px cubes away still scores well on it;
    this measures what a judge or a policy needs. uint8 [..., H, W, 3] → [...] (NaN where no object is visible).
    """
    from echoarena.twin.colours import colour_mask, rgb_to_hsv

    if pred.shape != target.shape:
        raise ValueError(f"object_iou: shapes differ, {pred.shape} vs {target.shape}")
    total = np.zeros(target.shape[:-3])
    count = np.zeros(target.shape[:-3])
    hsv_target, hsv_pred = rgb_to_hsv(target), None
    for name in OBJECTS:
        g = colour_mask(None, name, hsv=hsv_target)
        present = g.sum(axis=(-1, -2)) >= min_pixels
        if not present.any():
            continue
        hsv_pred = rgb_to_hsv(pred) if hsv_pred is None else hsv_pred
        p = colour_mask(None, name, hsv=hsv_pred)
        inter = (g & p).sum(axis=(-1, -2))
        union = (g | p).sum(axis=(-1, -2))
        total += np.where(present, inter / np.maximum(union, 1), 0.0)
        count += present
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(count > 0, total / np.maximum(count, 1), np.nan)

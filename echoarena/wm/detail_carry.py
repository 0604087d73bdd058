"""Keep the first observation's own detail where a predicted frame has not changed.

A latent codec loses fine detail in its round trip: on the re-framed twin its object IoU is ~0.9 where repeating the
real first frame scores ~0.99 as long as nothing moves, so a model whose frames all pass through the codec falls below
that trivial baseline wherever the scene is still. The first observation is real and the arena has it, so where a
decoded prediction still matches the decoded first latent — pixels the model says did not change — the first frame's
residual (what the codec lost there) is added back, faded out as the two decodings part (linearly, gone at a
difference of ``threshold`` × 255 in any channel).

Nothing is invented: a region the model changed (the arm passing, an object moved, or lost) gets no residual, and a
region it kept gets the real frame's detail with the model's own small changes on top. It is a decoding step: the
latents, and so every later round, are untouched. What it buys is measured in README's long-run table (its rows at
detail carry 0 and 0.2 on one export): a still scene's object IoU at step 45 0.85 → 0.97.
"""

from __future__ import annotations

import numpy as np

__all__ = ["DEFAULT_DETAIL_CARRY", "check_detail_carry", "carry_detail"]

# the sweep's best (README: 0.3 the same to 0.002 IoU, 0.1 a little below, 0.05 half the gain)
DEFAULT_DETAIL_CARRY = 0.2


def check_detail_carry(threshold: float, field: str = "detail_carry") -> float:
    """The threshold as a float in [0, 1] (0: off), or a ValueError naming ``field``."""
    try:
        t = float(threshold)
    except (TypeError, ValueError):
        raise ValueError(f"{field}: expected a number in [0, 1] (0 turns it off), got {threshold!r}") from None
    if not (np.isfinite(t) and 0.0 <= t <= 1.0):
        raise ValueError(f"{field}: expected a number in [0, 1] (0 turns it off), got {threshold!r}")
    return t


def carry_detail(frames: np.ndarray, first: np.ndarray, first_decoded: np.ndarray, threshold: float) -> np.ndarray:
    """``frames`` uint8 [n, V, H, W, 3] decoded predictions; ``first`` [V, H, W, 3] the episode's first observation
    and ``first_decoded`` its codec round trip (the decoded first latent) → the frames with the first observation's
    residual added where they still match ``first_decoded`` (weight 1 at no difference, 0 from ``threshold``)."""
    if threshold <= 0 or len(frames) == 0:
        return frames
    pred = frames.astype(np.float32)
    dec = first_decoded.astype(np.float32)
    weight = np.clip(1.0 - np.abs(pred - dec).max(-1, keepdims=True) / (threshold * 255.0), 0.0, 1.0)
    out = pred + weight * (first.astype(np.float32) - dec)
    return np.clip(np.rint(out), 0, 255).astype(np.uint8)

"""The twin's task objects by colour: their hue, saturation and value ranges under its lights, and each one's mask.

One segmentation serves both who look at pixels: the scripted reference policies (``policies/vision.py``), which must
never read simulator state, and the world model's object-weighted losses and metrics (``echoarena/wm/metrics_image``).
"""

from __future__ import annotations

import numpy as np

__all__ = ["COLOURS", "colour_mask", "rgb_to_hsv", "shows_twin_objects"]

# Hue ranges in degrees, minimum saturation and value (HSV in [0, 1]) of each object under the twin's lights.
COLOURS: dict[str, dict] = {
    "red_cube": {"hue": [(345, 360), (0, 12)], "sat": 0.55, "val": 0.25},
    "yellow_cube": {"hue": [(42, 65)], "sat": 0.55, "val": 0.35},
    "green_cube": {"hue": [(95, 160)], "sat": 0.45, "val": 0.2},
    "blue_cube": {"hue": [(205, 245)], "sat": 0.45, "val": 0.2},
    "target": {"hue": [(18, 36)], "sat": 0.7, "val": 0.45},
    "plate": {"white": True, "sat": 0.12, "val": 0.72},
}


def rgb_to_hsv(img: np.ndarray) -> np.ndarray:
    """uint8 [..., 3] → float [..., 3] with hue in degrees [0, 360) and saturation, value in [0, 1]."""
    x = img.astype(np.float32) / 255.0
    r, g, b = x[..., 0], x[..., 1], x[..., 2]
    mx, mn = x.max(-1), x.min(-1)
    d = mx - mn
    h = np.zeros_like(mx)
    nz = d > 1e-6
    rm = nz & (mx == r)
    gm = nz & (mx == g) & ~rm
    bm = nz & ~rm & ~gm
    h[rm] = (60 * ((g[rm] - b[rm]) / d[rm])) % 360
    h[gm] = 60 * ((b[gm] - r[gm]) / d[gm]) + 120
    h[bm] = 60 * ((r[bm] - g[bm]) / d[bm]) + 240
    s = np.where(mx > 1e-6, d / np.maximum(mx, 1e-6), 0.0)
    return np.stack([h, s, mx], -1)


def colour_mask(
    img: np.ndarray | None,
    name: str,
    ignore: np.ndarray | None = None,
    hsv: np.ndarray | None = None,
    palette: dict[str, dict] | None = None,
) -> np.ndarray:
    """Where the object ``name`` of :data:`COLOURS` shows: uint8 [..., H, W, 3] → bool [..., H, W] (``ignore``: pixels
    to leave out). ``hsv``: the image's :func:`rgb_to_hsv`, where the caller masks several objects in one image (the
    conversion is most of the cost). ``palette``: ranges to use instead of :data:`COLOURS`."""
    c = (COLOURS if palette is None else palette)[name]
    hsv = rgb_to_hsv(img) if hsv is None else hsv
    h, s, v = hsv[..., 0], hsv[..., 1], hsv[..., 2]
    if c.get("white"):
        m = (s < c["sat"]) & (v > c["val"])
    else:
        m = np.zeros(h.shape, bool)
        for lo, hi in c["hue"]:
            m |= (h >= lo) & (h <= hi)
        m &= (s >= c["sat"]) & (v >= c["val"])
    if ignore is not None:
        m &= ~ignore
    return m


def shows_twin_objects(root) -> bool:
    """Whether a dataset's frames are the twin's scenes, so these colour masks find its task objects: one written by
    ``echoarena twin generate`` (its generation record) or by a rollout in the twin (episodes name their
    ``twin_task``). Elsewhere a red mug or an orange towel would be counted as a cube, so object metrics and
    object-weighted losses apply to the twin's data only."""
    from pathlib import Path

    from echoarena.data.lerobot_v3 import LeRobotV3Dataset

    if (Path(root) / "meta" / "echoarena_generation.json").is_file():
        return True
    return any("twin_task" in r for r in LeRobotV3Dataset(root).episodes)

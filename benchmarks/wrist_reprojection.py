"""How far geometry alone carries the wrist view: object IoU per step of a round when each recorded episode's first
wrist frame is warped through the table plane into every later frame's commanded pose (``echoarena.wm.reprojection``,
what ``train --reproject`` hands the DiT), beside repeating that frame and the codec's round trip of the truth.

    python -m benchmarks.wrist_reprojection --data data/twin_heldout --episodes 12 --write BENCHMARKS.md

No world model runs: this is the prior a reprojecting model starts from (at pixel resolution here; the DiT reads it
at latent resolution), measured on the same held-out episodes as ``echoarena fidelity``. Cubes stand above the
plane and the arm moves with the camera, so the warp is not the truth; what it says is where the objects go.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from benchmarks.common import add_write, parser, write_section

os.environ.setdefault("MUJOCO_GL", "egl")

STEPS = (1, 2, 4, 6, 8, 10, 12, 15)


def measure(data: Path, episodes: int, codec: str | None) -> dict[str, list[float]]:
    """{"repeat" | "warped" | "codec": mean wrist object IoU at each step 1…15 of the first round}."""
    import torch

    from echoarena import robots
    from echoarena.data.lerobot_v3 import LeRobotV3Dataset
    from echoarena.twin.calibration import dataset_mounts
    from echoarena.wm.metrics_image import object_iou
    from echoarena.wm.reprojection import Reprojector, warp_latent

    ds = LeRobotV3Dataset(data)
    size = tuple(ds.info["features"][f"observation.images.{ds.cameras[0]}"]["shape"][:2])
    mounts = dataset_mounts(data, size)
    rp = Reprojector(robots.get(ds.info.get("robot_type") or "panda"), mounts, ds.cameras, size, size)
    wrist = [c for c in ds.cameras if c in mounts][0]
    wi = ds.cameras.index(wrist)
    vae = None
    if codec:
        from echoarena.wm.vae import FrameCodec

        vae = FrameCodec.from_pretrained(codec)
    rows: dict[str, list[np.ndarray]] = {"repeat": [], "warped": [], "codec": []}
    eligible = [e for e in range(len(ds)) if int(ds.episodes[e]["length"]) >= 16][:episodes]
    for e in eligible:
        arr = ds.arrays(e)
        views = [ds.video(e, c)[:16] for c in ds.cameras]
        truth = views[wi][1:16]
        grids = rp.grids(arr["observation.state"][0], arr["action"][:15])
        first = torch.from_numpy(np.stack([v[0] for v in views])).permute(0, 3, 1, 2).float()[None]
        warped = warp_latent(first, torch.from_numpy(grids)[None])[0, :, wi, :3]
        img = warped.permute(0, 2, 3, 1).numpy().clip(0, 255).astype(np.uint8)
        rows["warped"].append(object_iou(img, truth))
        rows["repeat"].append(object_iou(np.repeat(views[wi][:1], 15, 0), truth))
        if vae is not None:
            rows["codec"].append(object_iou(vae.decode(vae.encode(truth)), truth))
    return {k: np.nanmean(np.stack(v), 0).round(3).tolist() for k, v in rows.items() if v}


def table(result: dict[str, list[float]], data: Path, episodes: int) -> str:
    what = {
        "repeat": "the first frame repeated",
        "warped": "the first frame warped through the table plane into each frame's pose",
        "codec": "the truth through the codec's round trip (its ceiling)",
    }
    lines = [
        "## The wrist view by geometry alone",
        "",
        f"Object IoU of the wrist view at steps of the first round (15 frames), mean over {episodes} episodes of "
        f"`{data}`: the episode's first wrist frame repeated, or warped by each frame's commanded joints (FK, the "
        "camera's mount on the hand, its intrinsics) through the table plane (`echoarena/wm/reprojection.py`, what "
        "`train --reproject` gives the DiT at latent resolution). No model runs.",
        "",
        "| wrist view | " + " | ".join(f"step {s}" for s in STEPS) + " |",
        "|---|" + "---|" * len(STEPS),
    ]
    for k, row in result.items():
        lines.append(f"| {what[k]} | " + " | ".join(f"{row[s - 1]:.2f}" for s in STEPS) + " |")
    return "\n".join(lines)


def main() -> None:
    ap = parser(__doc__)
    ap.add_argument("--data", type=Path, default=Path("data/twin_heldout"), help="a twin dataset (default heldout)")
    ap.add_argument("--episodes", type=int, default=12, help="episodes to measure (default 12, as fidelity's)")
    ap.add_argument("--codec", default="echoarena/models/twin-codec", help="the codec whose ceiling to show")
    add_write(ap)
    args = ap.parse_args()
    result = measure(args.data, args.episodes, args.codec)
    body = table(result, args.data, args.episodes)
    print(body)
    if args.write:
        command = f"python -m benchmarks.wrist_reprojection --data {args.data} --episodes {args.episodes}"
        if args.codec != "echoarena/models/twin-codec":
            command += f" --codec {args.codec}"
        write_section(args.write, "wrist-reprojection", body, command + f" --write {args.write}")


if __name__ == "__main__":
    main()

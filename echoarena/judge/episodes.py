"""What the judge learns from and is scored on: twin task episodes with their latched stages, their clips through
the world model's VAE, and their recorded actions replayed open loop through a world model."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from echoarena.judge.model import frame_positions
from echoarena.twin.tasks import STAGES, TASKS

__all__ = ["judge_world_model", "load_episodes", "replay_through", "vae_roundtrip"]


def load_episodes(datasets: list[str], cameras: tuple[str, ...]) -> list[dict]:
    """Every task episode with its frames and latched stages (task-agnostic play episodes have no rubric)."""
    from echoarena.data.lerobot_v3 import LeRobotV3Dataset

    eps = []
    for root in datasets:
        ds = LeRobotV3Dataset(root)
        for i in range(len(ds)):
            e = ds.episode(i)
            task = e.extra.get("twin_task")
            if task not in TASKS or "stages" not in e.extra:
                continue
            stages = json.loads(e.extra["stages"]) if isinstance(e.extra["stages"], str) else e.extra["stages"]
            eps.append(
                {
                    "frames": np.stack([e.images[c] for c in cameras], axis=1),  # [N, V, H, W, 3]
                    "task": task,
                    "y": np.array([float(stages[s]) for s in STAGES], np.float32),
                    "source": f"{root}#{i}",
                    "root": root,
                    "action": np.asarray(e.action, np.float32),
                    "state0": np.asarray(e.state[0], np.float32),
                }
            )
    if not eps:
        raise ValueError(f"{datasets}: no twin task episodes with stages to learn from")
    return eps


def vae_roundtrip(eps: list[dict], vae: str, k: int) -> None:
    """Precompute each episode's canonical clip passed through the VAE (what generated frames look like)."""
    from echoarena.wm.vae import FrameCodec

    codec = FrameCodec.from_pretrained(vae)
    for e in eps:
        pos = frame_positions(len(e["frames"]), k)
        clip = e["frames"][pos]  # [k, V, H, W, 3]
        flat = clip.reshape(-1, *clip.shape[2:])
        e["roundtrip"] = codec.decode(codec.encode(flat)).reshape(clip.shape)


def judge_world_model(path: str | Path):
    """The world model whose replays the judge learns from or is scored on, refused early and by its flag's name."""
    from echoarena.wm.world_model import WorldModel

    try:
        wm = WorldModel.from_pretrained(path)
    except FileNotFoundError as err:
        raise FileNotFoundError(str(err).replace("--model", "--world-model", 1)) from None
    if tuple(wm.cameras) != ("side", "wrist"):
        raise ValueError(f"--world-model {path}: renders {list(wm.cameras)}; the judge reads ['side', 'wrist']")
    return wm


def replay_through(eps: list[dict], world_model, k: int, seed: int = 0, batch: int = 16) -> None:
    """Each episode's recorded joint targets replayed open loop through ``world_model`` from its recorded first
    frame and joints, decoding only the ``k`` frames the judge reads (``e["generated"]``, [k, V, H, W, 3]).

    The twin's verdict on those actions is the label: where the generated video loses what happened (a cube that
    fades, a grasp that is not drawn), a judge trained on it learns to be unsure there instead of guessing from the
    blur. Open loop is the closest thing to a closed-loop arena episode that has ground truth."""
    wm = judge_world_model(world_model) if isinstance(world_model, (str, Path)) else world_model
    for b in range(0, len(eps), batch):
        part = eps[b : b + batch]
        states = wm.start(
            [e["frames"][0] for e in part], [e["state0"] for e in part], [seed + b + i for i in range(len(part))]
        )
        chunks, masks = [], []
        for e in part:
            n = len(e["frames"])
            chunk = e["action"][: n - 1]  # frame i + 1 is the observation after action i
            mask = np.zeros(len(chunk), bool)
            mask[frame_positions(n, k) - 1] = True
            chunks.append(chunk)
            masks.append(mask)
        for e, res in zip(part, wm.step(states, chunks, decode=masks, fk=False), strict=True):
            e["generated"] = np.asarray(res.frames)  # frames at the judge's positions, in order

"""What the judge learns from and is scored on: labelled episodes — twin task episodes with their four latched
stages, or any dataset's episodes with their recorded success (its episode metadata or LeRobot's ``next.success``)
— their clips through the world model's VAE, and their recorded actions replayed open loop through a world model."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from echoarena.judge.model import frame_positions
from echoarena.twin.tasks import STAGES, TASKS

__all__ = [
    "SUCCESS_ONLY",
    "dataset_cameras",
    "judge_world_model",
    "load_episodes",
    "replay_cache_dir",
    "replay_through",
    "rubric_of",
    "vae_roundtrip",
    "with_commands",
]

# The rubric of a judge trained on episodes that record only whether they succeeded (a lab's own dataset).
SUCCESS_ONLY = ("complete",)


def dataset_cameras(root: str) -> tuple[str, ...]:
    """The views a dataset records, in its own order: what a judge trained on it reads by default."""
    from echoarena.data.lerobot_v3 import LeRobotV3Dataset

    return tuple(LeRobotV3Dataset(root).cameras)


def load_episodes(datasets: list[str], cameras: tuple[str, ...], stages: tuple[str, ...] | None = None) -> list[dict]:
    """Every labelled episode with its frames and its labels ``y`` over ``stages`` (default: ``rubric_of`` them).

    A twin task episode is labelled with its four latched stages; any other episode with its recorded success
    (task-agnostic play episodes and episodes with no recorded outcome have nothing to learn from). Its task is the
    twin task's name or the dataset's task text, which is what a judge is then asked about."""
    from echoarena.data.lerobot_v3 import LeRobotV3Dataset

    eps = []
    for root in datasets:
        ds = LeRobotV3Dataset(root)
        missing = [c for c in cameras if c not in ds.cameras]
        if missing:
            raise ValueError(
                f"--data {root}: has no camera(s) {missing} (it records {list(ds.cameras)}); pass "
                "--cameras with views it has"
            )
        outcomes, _ = ds.outcomes()
        for i in range(len(ds)):
            e = ds.episode(i)
            task = e.extra.get("twin_task")
            if task in TASKS and "stages" in e.extra:
                st = json.loads(e.extra["stages"]) if isinstance(e.extra["stages"], str) else e.extra["stages"]
                labels = {s: float(st[s]) for s in STAGES}
            elif outcomes[i] is not None and not e.extra.get("twin_task"):
                task, labels = e.task, {"complete": float(outcomes[i])}
            else:
                continue
            eps.append(
                {
                    "frames": np.stack([e.images[c] for c in cameras], axis=1),  # [N, V, H, W, 3]
                    "task": task,
                    "labels": labels,
                    "source": f"{root}#{i}",
                    "root": root,
                    "action": np.asarray(e.action, np.float32),
                    "state0": np.asarray(e.state[0], np.float32),
                }
            )
    if not eps:
        raise ValueError(
            f"{datasets}: no labelled episodes to learn from (twin task episodes with stages, or episodes whose "
            "success is recorded: an episode `success` column or LeRobot's `next.success`)"
        )
    for e in eps:
        e["y"] = _labels(e, rubric_of(eps) if stages is None else stages)
    return eps


def with_commands(eps: list[dict], k: int) -> None:
    """``e["commands"]``: ``k`` of each episode's commanded joints, what a judge that reads them sees beside its
    frames (the recorded actions before the last frame; the dataset's last row only pads the episode)."""
    from echoarena.judge.model import command_samples

    for e in eps:
        e["commands"] = command_samples(e["action"][: max(1, len(e["frames"]) - 1)], k)


def rubric_of(eps: list[dict]) -> tuple[str, ...]:
    """The stages every episode is labelled with: the twin's four latched stages where all are twin task episodes,
    else success alone (a twin episode's success is its last stage)."""
    return tuple(STAGES) if all(set(STAGES) <= set(e["labels"]) for e in eps) else SUCCESS_ONLY


def _labels(e: dict, stages: tuple[str, ...]) -> np.ndarray:
    missing = [s for s in stages if s not in e["labels"]]
    if missing:
        raise ValueError(f"{e['source']}: records {sorted(e['labels'])}, not the stage(s) {missing} this judge reads")
    return np.array([e["labels"][s] for s in stages], np.float32)


def vae_roundtrip(eps: list[dict], vae: str, k: int) -> None:
    """Precompute each episode's canonical clip passed through the VAE (what generated frames look like)."""
    from echoarena.wm.vae import FrameCodec

    codec = FrameCodec.from_pretrained(vae)
    for e in eps:
        pos = frame_positions(len(e["frames"]), k)
        clip = e["frames"][pos]  # [k, V, H, W, 3]
        flat = clip.reshape(-1, *clip.shape[2:])
        e["roundtrip"] = codec.decode(codec.encode(flat)).reshape(clip.shape)


def judge_world_model(path: str | Path, cameras: tuple[str, ...] | None = ("side", "wrist")):
    """The world model whose replays the judge learns from or is scored on, refused early and by its flag's name:
    it must render the judge's ``cameras``, in that order (its start frames are the dataset's, view by view; None:
    the caller checks its views)."""
    from echoarena.wm.world_model import WorldModel

    try:
        wm = WorldModel.from_pretrained(path)
    except FileNotFoundError as err:
        raise FileNotFoundError(str(err).replace("--model", "--world-model", 1)) from None
    if cameras is not None and tuple(wm.cameras) != tuple(cameras):
        raise ValueError(f"--world-model {path}: renders {list(wm.cameras)}; the judge reads {list(cameras)}")
    return wm


REPLAY_CACHE_VERSION = "1"  # bump when replay_through's generation changes: older cached replays then miss


def replay_cache_dir() -> Path:
    """Where open-loop replays are kept between judge trainings (``ECHOARENA_CACHE``, as the latent cache)."""
    import os

    return Path(os.environ.get("ECHOARENA_CACHE", Path.home() / ".cache" / "echoarena")) / "judge-replays"


def _replay_key(digest: str, e: dict, k: int, seed: int) -> str:
    """An episode's replay is fixed by the world model (its content and generation settings, ``digest``), the first
    frame and joints, the actions, the frames read and the noise seed: hash exactly those, so a cached replay is the
    one this call would make."""
    import hashlib

    n = len(e["frames"])
    h = hashlib.sha256(f"{REPLAY_CACHE_VERSION}|{digest}|{k}|{seed}|{n}".encode())
    for a in (e["frames"][0], e["state0"], e["action"][: n - 1]):
        h.update(np.ascontiguousarray(a).tobytes())
    return h.hexdigest()


def replay_through(
    eps: list[dict], world_model, k: int, seed: int = 0, batch: int = 16, cache: str | Path | None = None
) -> None:
    """Each episode's recorded joint targets replayed open loop through ``world_model`` from its recorded first
    frame and joints, decoding only the ``k`` frames the judge reads (``e["generated"]``, [k, V, H, W, 3]).

    The twin's verdict on those actions is the label: where the generated video loses what happened (a cube that
    fades, a grasp that is not drawn), a judge trained on it learns to be unsure there instead of guessing from the
    blur. Open loop is the closest thing to a closed-loop arena episode that has ground truth."""
    wm = judge_world_model(world_model) if isinstance(world_model, (str, Path)) else world_model
    seeds = {id(e): seed + i for i, e in enumerate(eps)}  # by position, whatever is cached
    todo, keys = list(eps), {}
    if cache is not None and getattr(wm, "path", None):
        from echoarena.leaderboard import model_digest

        # the weights, and the settings that change what the same weights generate
        settings = [getattr(wm, a, None) for a in ("precision", "reproject_from", "detail_carry")]
        digest = f"{model_digest(Path(wm.path))}|{settings}"
        todo = []
        for e in eps:
            keys[id(e)] = Path(cache) / f"{_replay_key(digest, e, k, seeds[id(e)])}.npy"
            try:
                e["generated"] = np.load(keys[id(e)])
            except (OSError, ValueError):  # not cached (or a torn file from a killed run): generate it
                todo.append(e)
    for b in range(0, len(todo), batch):
        part = todo[b : b + batch]
        states = wm.start([e["frames"][0] for e in part], [e["state0"] for e in part], [seeds[id(e)] for e in part])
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
            if id(e) in keys:
                keys[id(e)].parent.mkdir(parents=True, exist_ok=True)
                tmp = keys[id(e)].with_suffix(".tmp.npy")
                np.save(tmp, e["generated"])
                tmp.replace(keys[id(e)])  # whole or absent: a killed run leaves no half replay behind

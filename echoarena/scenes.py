"""Arena scenes from a dataset: held-out episodes of a lab's own LeRobot v3.0 dataset as world-model starting points.

Without a twin there is no simulator to render a first frame, so a world-model episode starts where a recorded one
did: its first frame of every view, its first state (``observation.state``, the joints the next chunk starts from)
and its task text (LeRobot's ``meta/tasks``) as the instruction. How long the episode runs is the caller's (the
rollout's or the leaderboard's config), not the recording's. There is no ground truth and no twin judge for such a
scene: only a judge the caller names decides it.

Camera names meet three times: the dataset's, the world model's (its training data's) and each policy's. A
``camera_map`` {name: model view} maps a dataset camera or a policy's view name (openpi's ``base_0_rgb``, LeRobot's
``observation.images.front``) onto one of the model's views; names equal to a model view need no entry, and
LeRobot's ``observation.images.`` prefix is understood.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from echoarena import robots
from echoarena.data.lerobot_v3 import IMAGE_KEY_PREFIX, LeRobotV3Dataset

__all__ = ["Scene", "SceneSet", "parse_camera_map", "parse_scene_episodes", "source_view", "twin_scene_problem"]


def twin_scene_problem(cameras: Sequence[str], embodiment: robots.Embodiment) -> str | None:
    """Why a world model of these views and robot cannot start from a twin scene (None: it can): the twin renders
    the Panda from its ``side`` and ``wrist`` cameras only."""
    other = [c for c in cameras if c not in ("side", "wrist")]
    if embodiment.name != "panda" or other:
        return (
            f"the twin renders a Panda from its side and wrist cameras; this model is for {embodiment.name!r} with "
            f"views {list(cameras)}"
        )
    return None


def parse_camera_map(spec: str | Mapping[str, str] | None) -> dict[str, str]:
    """``--camera-map base_0_rgb=front,wrist_0_rgb=wrist`` (or a config table) → {name: model view}."""
    if not spec:
        return {}
    if isinstance(spec, Mapping):
        pairs = list(spec.items())
    else:
        pairs = []
        for part in str(spec).split(","):
            name, eq, view = part.partition("=")
            if not eq or not name.strip() or not view.strip():
                raise ValueError(f"--camera-map {spec!r}: give NAME=MODEL_VIEW pairs separated by commas")
            pairs.append((name.strip(), view.strip()))
    out: dict[str, str] = {}
    for name, view in pairs:
        if not isinstance(view, str) or not view:
            raise ValueError(f"camera_map[{name!r}]: give the model view it stands for, got {view!r}")
        if name in out and out[name] != view:
            raise ValueError(f"camera_map: {name!r} is mapped twice ({out[name]!r}, {view!r})")
        out[str(name)] = view
    return out


def source_view(name: str, views: list[str], camera_map: Mapping[str, str]) -> str | None:
    """Which of ``views`` (the model's, or a record's cameras) a camera called ``name`` sees: itself, its mapped
    view, or the view its LeRobot key names; None where none fits (a policy then gets it zero-filled and masked)."""
    for cand in (name, camera_map.get(name), name.removeprefix(IMAGE_KEY_PREFIX)):
        if cand in views:
            return cand
    return None


def parse_scene_episodes(spec: int | str | list[int] | None, default: int) -> int | list[int]:
    """``N`` (the first N episodes) or a list of episode indices (``"0,3,5"``, ``"5,"`` for episode 5 alone, or a
    config's list); None: the first ``default``."""
    if spec is None:
        return default
    if isinstance(spec, bool):
        raise ValueError(f"scene_episodes {spec!r}: give a count or a list of episode indices")
    if isinstance(spec, int):
        return spec
    if isinstance(spec, list | tuple):
        return [int(x) for x in spec]
    text = str(spec).strip()
    try:
        if "," in text:
            return [int(x) for x in text.split(",") if x.strip()]
        return int(text)
    except ValueError:
        raise ValueError(
            f"--scene-episodes {spec!r}: give a count (the first N episodes) or episode indices separated by commas "
            "(e.g. 0,3,5; 5, for episode 5 alone)"
        ) from None


@dataclass(frozen=True)
class Scene:
    """One arena starting point: a dataset episode's first observation, in the model's views."""

    episode: int  # the dataset episode it comes from
    frames: dict[str, np.ndarray]  # model view → uint8 [H, W, 3]
    joints: np.ndarray  # [A] the first recorded state
    instruction: str  # the episode's task text


class SceneSet:
    """Dataset episodes as scenes for a world model of ``cameras`` at ``image_size`` on ``embodiment``, each view
    read from the dataset camera of the same name or the one ``camera_map`` maps onto it."""

    def __init__(
        self,
        root: str | Path,
        episodes: int | list[int],
        cameras: list[str],
        image_size: tuple[int, int],
        embodiment: robots.Embodiment,
        camera_map: Mapping[str, str] | None = None,
    ):
        self.root = str(root)
        ds = LeRobotV3Dataset(root)
        where = f"--scenes {root}"
        if ds.robot_type and ds.robot_type != embodiment.name:
            raise ValueError(f"{where}: was recorded on {ds.robot_type!r}; the world model is for {embodiment.name!r}")
        cmap = dict(camera_map or {})
        self.sources: dict[str, str] = {}  # model view → dataset camera
        for view in cameras:
            mapped = [c for c in ds.cameras if cmap.get(c) == view or cmap.get(IMAGE_KEY_PREFIX + c) == view]
            cands = [view] if view in ds.cameras and not mapped else mapped
            if len(cands) != 1:
                how = "none" if not cands else f"{cands}"
                raise ValueError(
                    f"{where}: which camera shows the model's view {view!r}? The dataset has {ds.cameras} ({how} "
                    f"fit); map one with --camera-map DATASET_CAMERA={view} (config: camera_map)"
                )
            self.sources[view] = cands[0]
        for view, cam in self.sources.items():
            h, w = ds.info["features"][IMAGE_KEY_PREFIX + cam]["shape"][:2]
            if (h, w) != tuple(image_size):
                raise ValueError(
                    f"{where}: camera {cam!r} records {h}x{w}; the world model's view {view!r} is "
                    f"{image_size[0]}x{image_size[1]} (the size of the data it was trained on)"
                )
        width = (ds.info["features"].get("observation.state") or {}).get("shape", [None])[0]
        if width != embodiment.action_dim:
            raise ValueError(
                f"{where}: observation.state has {width} channels; {embodiment.name} has {embodiment.action_dim} "
                f"({', '.join(embodiment.action_names)}), which a scene's first state must give"
            )
        if isinstance(episodes, int):
            if not 1 <= episodes <= len(ds):
                raise ValueError(f"{where}: {episodes} scene episodes asked for; the dataset has {len(ds)}")
            chosen = list(range(episodes))
        else:
            bad = [e for e in episodes if not 0 <= e < len(ds)]
            if bad or not episodes or len(set(episodes)) != len(episodes):
                raise ValueError(
                    f"{where}: scene episodes {list(episodes)}: give distinct indices from 0 to {len(ds) - 1}"
                )
            chosen = list(episodes)
        self.embodiment = embodiment
        self._ds = ds
        self.episodes = chosen
        self._cache: dict[int, Scene] = {}

    def instruction(self, episode: int) -> str:
        """The episode's task text (its first task in LeRobot's ``meta/tasks``)."""
        tasks = self._ds.episodes[episode].get("tasks") or [""]
        return str(tasks[0])

    def scene(self, episode: int) -> Scene:
        """The episode's first observation in the model's views, its first state and its instruction."""
        if episode not in self._cache:
            if episode not in self.episodes:
                raise ValueError(f"scene {episode}: not one of the scenes of {self.root} ({self.episodes})")
            frames = {v: self._ds.video(episode, c)[0] for v, c in self.sources.items()}
            state = self._ds.arrays(episode)["observation.state"][0].astype(np.float64)
            if not np.isfinite(state).all():
                raise ValueError(f"--scenes {self.root}: episode {episode}'s first state is not finite")
            self._cache[episode] = Scene(episode, frames, state, self.instruction(episode))
        return self._cache[episode]

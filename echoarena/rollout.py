"""``echoarena rollout``: closed-loop episodes of one policy on one task, in the twin or the world model, written out.

Each episode goes to ``OUT/mcap/<policy>__<task>__<seed>__<env>.mcap`` (Foxglove schemas, one durable round per
executed chunk, the outcome in its metadata) and one line of ``OUT/summary.jsonl``; with ``lerobot=True`` also into
``OUT/episodes``, a LeRobot v3.0 dataset (frames, the commanded joints as state and action, per-episode policy, seed,
environment, outcome and failure) for training on. Episodes already in ``OUT`` are not run again (the same command
resumes).

``--env wm --scenes DATASET`` starts the world-model episodes from a dataset's own episodes instead of the twin's
scenes (``echoarena.scenes``): the first frame of each view and the first state of each chosen episode
(``--scene-episodes``), its task text as the instruction, ``--episode-steps`` steps each; ``--camera-map`` maps a
dataset camera or a policy's view name onto the model's views. Those episodes have no ground truth (``success`` is
null): nothing judges them here.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from echoarena.arena import EpisodeSpec, TwinEnvironment, WorldModelEnvironment, run_episodes
from echoarena.data.lerobot_v3 import DatasetWriter, EpisodeData
from echoarena.episode_recorder import EpisodeRecorder, episode_filename
from echoarena.scenes import SceneSet, parse_camera_map, parse_scene_episodes
from echoarena.twin.env import TwinConfig
from echoarena.twin.tasks import get_task
from policies import registry

__all__ = ["RolloutConfig", "rollout"]


@dataclass
class RolloutConfig:
    policy: str
    out: str
    task: str | None = None  # a twin task; None with ``scenes`` (each scene's own task text)
    env: str = "twin"
    episodes: int = 4
    seed: int = 0
    model: str | None = None
    steps: int = 1
    sampler: str = "ddim"
    batch: int = 8
    lerobot: bool = False
    frame_every: int = 1  # > 1: render only every k-th frame (and what the policy sees); MCAP images get sparser
    scenes: str | None = None  # a dataset whose episodes start the world-model episodes instead of the twin's scenes
    scene_episodes: str | int | list[int] | None = None  # N (the first N) or a list of indices; None: --episodes
    episode_steps: int | None = None  # the length of a scene's episode (required with scenes)
    camera_map: str | dict[str, str] | None = None  # NAME=MODEL_VIEW,…: a dataset camera or a policy view → model's

    def __post_init__(self) -> None:
        if self.env not in ("twin", "wm"):
            raise ValueError(f"--env {self.env!r}: choose twin or wm")
        parse_camera_map(self.camera_map)
        if self.scenes is not None:
            if self.env != "wm":
                raise ValueError("--scenes: dataset scenes start world-model episodes; pass --env wm")
            if self.task is not None:
                raise ValueError(
                    "--task: with --scenes each episode's instruction is its scene's task text; choose the scenes "
                    "with --scene-episodes instead"
                )
            if self.episode_steps is None or self.episode_steps < 1:
                raise ValueError("--episode-steps: give how many control steps a scene's episode runs (≥ 1)")
            parse_scene_episodes(self.scene_episodes, self.episodes)
        else:
            if self.task is None:
                raise ValueError("--task: name a twin task (`echoarena twin tasks`), or start from --scenes DATASET")
            for flag, v in (("--scene-episodes", self.scene_episodes), ("--episode-steps", self.episode_steps)):
                if v is not None:
                    raise ValueError(f"{flag}: only with --scenes DATASET (a twin task's episode length is fixed)")
        if self.episodes < 1:
            raise ValueError(f"--episodes must be at least 1, got {self.episodes}")
        if self.batch < 1:
            raise ValueError(f"--batch must be at least 1, got {self.batch}")
        if self.frame_every < 1:
            raise ValueError(f"--frame-every must be at least 1 (1 = every frame), got {self.frame_every}")
        if self.lerobot and self.frame_every != 1:
            raise ValueError("--lerobot writes every frame of a dataset: use it with --frame-every 1")
        if self.task is not None:
            get_task(self.task)
        registry.get(self.policy)


def rollout(cfg: RolloutConfig):
    """Run the episodes in batches; yields one summary line (text) per finished episode."""
    out = Path(cfg.out)
    out.mkdir(parents=True, exist_ok=True)
    cmap = parse_camera_map(cfg.camera_map)
    if cfg.env == "twin":
        env = TwinEnvironment(TwinConfig())
    else:

        def scenes(wm) -> SceneSet:
            chosen = parse_scene_episodes(cfg.scene_episodes, cfg.episodes)
            return SceneSet(cfg.scenes, chosen, wm.cameras, wm.image_size, wm.embodiment, cmap)

        env = WorldModelEnvironment.from_pretrained(
            cfg.model, steps=cfg.steps, sampler=cfg.sampler, scenes=scenes if cfg.scenes else None
        )
    unknown = sorted({v for v in cmap.values() if v not in env.cameras})
    if unknown:
        raise ValueError(f"--camera-map: {unknown} is not a view of the environment; its views are {env.cameras}")
    summary_path = out / "summary.jsonl"
    done = set()
    if summary_path.is_file():
        for line in summary_path.read_text().splitlines():
            d = json.loads(line)
            done.add((d["policy"], d["task"], d["seed"], d["env"]))

    # Episode files are named by interface (``wm-joint``), not by model: a second world model whose episodes would
    # take the same file names as those already here is refused (one --out: the twin and at most one such model).
    def same_files(e: str) -> bool:
        return episode_filename("p", "t", 0, e) == episode_filename("p", "t", 0, env.name)

    others = sorted({d[3] for d in done if d[3] != env.name and same_files(d[3])})
    if others:
        raise ValueError(
            f"--out {cfg.out}: already holds episodes of another world model ({others[0]}); "
            f"write {env.name} to a fresh --out"
        )
    if cfg.scenes:  # one episode per scene, its noise seeded by SEED + the scene's episode index
        sc = env.scenes
        specs = [
            EpisodeSpec(sc.instruction(e), cfg.seed + e, cfg.policy, scene=e, length=cfg.episode_steps)
            for e in sc.episodes
        ]
    else:
        specs = [EpisodeSpec(cfg.task, cfg.seed + k, cfg.policy) for k in range(cfg.episodes)]
    specs = [s for s in specs if (s.policy, s.task, s.seed, env.name) not in done]
    emb = env.embodiment
    H, W = env.image_size if cfg.env == "wm" else env.config.image_size
    writer = None
    if cfg.lerobot:
        writer = DatasetWriter(
            out / "episodes",
            fps=10,
            robot_type=emb.name,
            cameras=tuple(env.cameras),
            image_size=(H, W),
            state_names=emb.action_names,
            action_names=emb.action_names,
        )
    from dataclasses import asdict

    for b in range(0, len(specs), cfg.batch):
        recorder = EpisodeRecorder(
            out / "mcap",
            emb,
            configs={"rollout": asdict(cfg)},
            extra_meta={"scenes": str(cfg.scenes)} if cfg.scenes else None,
        )
        recs = run_episodes(
            env,
            specs[b : b + cfg.batch],
            lambda s: registry.make(s.policy, s.seed, emb),
            observers=[recorder],
            frame_every=cfg.frame_every,
            camera_map=cmap,
        )
        paths = recorder.finish(recs)
        for rec, path in zip(recs, paths, strict=True):
            s = rec.summary() | {"mcap": None if path is None else str(path.relative_to(out))}
            if writer is not None and rec.steps:
                cmds = np.stack(rec.commands).astype(np.float32)
                state = np.concatenate([cmds[:1], cmds]).astype(np.float32)  # commanded joints before each frame
                action = np.concatenate([cmds, cmds[-1:]]).astype(np.float32)
                writer.add_episode(
                    EpisodeData(
                        images={c: np.stack(rec.frames[c]) for c in env.cameras},
                        state=state,
                        action=action,
                        task=rec.instruction,
                        extra={k: v for k, v in s.items() if v is not None and k not in ("task",)}
                        | ({} if rec.spec.scene is not None else {"twin_task": rec.spec.task}),
                    )
                )
            with summary_path.open("a") as f:
                f.write(json.dumps(s) + "\n")
            yield json.dumps(s)

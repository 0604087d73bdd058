"""``echoarena rollout``: closed-loop episodes of one policy on one task, in the twin or the world model, written out.

Each episode goes to ``OUT/mcap/<policy>__<task>__<seed>__<env>.mcap`` (Foxglove schemas, one durable round per
executed chunk, the outcome in its metadata) and one line of ``OUT/summary.jsonl``; with ``lerobot=True`` also into
``OUT/episodes``, a LeRobot v3.0 dataset (frames, the commanded joints as state and action, per-episode policy, seed,
environment, outcome and failure) for training on. Episodes already in ``OUT`` are not run again (the same command
resumes).
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from echoarena.arena import EpisodeSpec, TwinEnvironment, WorldModelEnvironment, run_episodes
from echoarena.data.lerobot_v3 import DatasetWriter, EpisodeData
from echoarena.episode_recorder import EpisodeRecorder, episode_filename
from echoarena.twin.env import TwinConfig
from echoarena.twin.tasks import get_task
from policies import registry

__all__ = ["RolloutConfig", "rollout"]


@dataclass
class RolloutConfig:
    policy: str
    task: str
    out: str
    env: str = "twin"
    episodes: int = 4
    seed: int = 0
    model: str | None = None
    steps: int = 1
    sampler: str = "ddim"
    batch: int = 8
    lerobot: bool = False
    frame_every: int = 1  # > 1: render only every k-th frame (and what the policy sees); MCAP images get sparser

    def __post_init__(self) -> None:
        if self.env not in ("twin", "wm"):
            raise ValueError(f"--env {self.env!r}: choose twin or wm")
        if self.episodes < 1:
            raise ValueError(f"--episodes must be at least 1, got {self.episodes}")
        if self.batch < 1:
            raise ValueError(f"--batch must be at least 1, got {self.batch}")
        if self.frame_every < 1:
            raise ValueError(f"--frame-every must be at least 1 (1 = every frame), got {self.frame_every}")
        if self.lerobot and self.frame_every != 1:
            raise ValueError("--lerobot writes every frame of a dataset: use it with --frame-every 1")
        get_task(self.task)
        registry.make(self.policy)


def rollout(cfg: RolloutConfig):
    """Run the episodes in batches; yields one summary line (text) per finished episode."""
    out = Path(cfg.out)
    out.mkdir(parents=True, exist_ok=True)
    if cfg.env == "twin":
        env = TwinEnvironment(TwinConfig())
    else:
        env = WorldModelEnvironment.from_pretrained(cfg.model, steps=cfg.steps, sampler=cfg.sampler)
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
    specs = [EpisodeSpec(cfg.task, cfg.seed + k, cfg.policy) for k in range(cfg.episodes)]
    specs = [s for s in specs if (s.policy, s.task, s.seed, env.name) not in done]
    emb = env.embodiment
    H, W = env.twin.image_size if cfg.env == "wm" else env.config.image_size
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
        recorder = EpisodeRecorder(out / "mcap", emb, configs={"rollout": asdict(cfg)})
        recs = run_episodes(
            env,
            specs[b : b + cfg.batch],
            lambda s: registry.make(s.policy, s.seed),
            observers=[recorder],
            frame_every=cfg.frame_every,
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
                        | {"twin_task": rec.spec.task},
                    )
                )
            with summary_path.open("a") as f:
                f.write(json.dumps(s) + "\n")
            yield json.dumps(s)

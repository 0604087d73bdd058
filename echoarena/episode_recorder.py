"""MCAP logs for closed-loop episodes run in this process (``echoarena rollout``, the leaderboard).

An ``EpisodeRecorder`` is an ``arena.EpisodeObserver`` of ``run_episodes``: each episode's log opens at its first
chunk and every executed chunk is a durable round, so an interrupted run leaves files that
``echoarena inspect --recover`` salvages. ``finish`` closes each log with the episode's outcome (twin ground truth or
a judge's verdict) and failure.
"""

from __future__ import annotations

import re
from pathlib import Path

from echoarena.arena import EpisodeRecord
from echoarena.chunks import ExecutedChunk
from echoarena.kinematics import Kinematics
from storage import EpisodeLog, LogHeader, open_episode_log

__all__ = ["EpisodeRecorder", "episode_filename"]


def episode_filename(policy: str, task: str, seed: int, env: str) -> str:
    """A stable, filesystem-safe name: the same episode always maps to the same file."""
    env_tag = "twin" if env == "twin" else "wm-" + env.split(":")[1] if ":" in env else env
    # a dataset scene's task is its task text: its first 60 characters name the file (the seed tells scenes apart)
    safe = re.sub(r"[^A-Za-z0-9_.-]+", "_", f"{policy}__{task[:60]}__{seed}__{env_tag}")
    return safe + ".mcap"


class EpisodeRecorder:
    def __init__(
        self,
        out_dir: str | Path,
        embodiment,
        configs: dict[str, dict] | None = None,
        image_format: str = "jpeg",
        extra_meta: dict | None = None,
        env_name: str | None = None,
    ):
        """``env_name`` names the files' environment instead of the episodes' own ``env`` (``wm:INTERFACE:PATH``): a
        leaderboard passes ``wm:ID``, so two world models of one interface never share a file name."""
        self.out = Path(out_dir)
        self.env_name = env_name
        self.emb = embodiment
        self.kin = Kinematics.for_embodiment(embodiment)
        self.out.mkdir(parents=True, exist_ok=True)
        self.configs = configs or {}
        self.image_format = image_format
        self.extra_meta = extra_meta or {}
        self.logs: dict[int, EpisodeLog] = {}
        self.paths: dict[int, Path] = {}

    def path_for(self, rec: EpisodeRecord) -> Path:
        return self.out / episode_filename(rec.spec.policy, rec.spec.task, rec.spec.seed, self.env_name or rec.env)

    def _open(self, index: int, rec: EpisodeRecord) -> EpisodeLog:
        meta = {
            "policy": rec.spec.policy,
            "task": rec.spec.task,
            "seed": rec.spec.seed,
            "env": rec.env,
            "instruction": rec.instruction,
            **({} if rec.spec.scene is None else {"scene": rec.spec.scene}),  # the dataset episode it started from
            **self.extra_meta,
        }
        header = LogHeader(
            meta,
            cameras=list(rec.cameras),
            joint_names=self.emb.action_names,
            link_names=self.kin.link_names,
            configs=self.configs,
            image_format=self.image_format,
        )
        path = self.path_for(rec)
        log = open_episode_log(path, header, {c: rec.frames[c][0] for c in rec.cameras}, set_aside=True)
        self.logs[index], self.paths[index] = log, path
        return log

    def on_chunk(self, index: int, record: EpisodeRecord, chunk: ExecutedChunk) -> None:
        """Append the chunk just executed as one durable round (a step that rendered no frame logs no image)."""
        log = self.logs.get(index) or self._open(index, record)
        frames = {c: chunk.frame_list(c) for c in record.cameras}
        log.write_round(frames, chunk.actions, chunk.ee_poses, chunk.link_poses, trusted=True)

    def finish(self, records: list[EpisodeRecord], judged: list[dict | None] | None = None) -> list[Path | None]:
        """Close every log with the episode's outcome (or ``judged[i]``) and failure; returns the file paths."""
        out: list[Path | None] = []
        for i, rec in enumerate(records):
            log = self.logs.pop(i, None)
            if log is None:
                out.append(None)  # the policy failed before its first chunk: nothing to log
                continue
            result = dict((judged[i] if judged else None) or rec.outcome or {})
            if rec.failure:
                result["failure"] = rec.failure
            log.close(result or None)
            out.append(self.paths[i])
        return out

"""Verdicts from frames: a trained ``JudgeNet`` behind the interface the leaderboard uses, abstaining (``unsure``)
inside its calibrated band."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from echoarena.judge.model import JudgeNet, command_samples, frame_positions

__all__ = ["default_judge_path", "FrameJudge", "predict_stages", "rendered_at"]


def default_judge_path() -> Path:
    """The shipped judge (trained by ``make twin-judge``), beside the shipped world model."""
    return Path(__file__).resolve().parents[1] / "models" / "twin-judge"


def rendered_at(frames, i: int, camera: str) -> np.ndarray:
    """Frame ``i``, or the last rendered one before it where the closed loop skipped frames (only an episode cut
    short by a policy failure reaches this: the loop renders the frames ``steps_read`` names)."""
    for k in range(i, -1, -1):
        if frames[k] is not None:
            return frames[k]
    raise ValueError(f"frames[{camera!r}]: no rendered frame at or before {i}")


class FrameJudge:
    """Verdicts for episodes from their frames: ``{"success", "unsure", "p_success", "stages", "partial_credit"}``."""

    def __init__(self, net: JudgeNet, path: str = ""):
        self.net = net.eval().requires_grad_(False)
        self.path = path
        self.tasks = list(net.config.tasks)
        self.cameras = list(net.config.cameras)
        self.stages = list(net.config.stages)  # the twin's four latched stages, or success alone

    @classmethod
    def from_pretrained(cls, path: str | Path) -> FrameJudge:
        path = Path(path)
        if not (path / "config.json").is_file():
            raise FileNotFoundError(
                f"--judge {path}: no judge there (expected config.json from `echoarena train-judge`)"
            )
        return cls(JudgeNet.from_pretrained(path, low_cpu_mem_usage=False), str(path))

    @property
    def threshold(self) -> float:
        return float(self.net.config.threshold)

    def steps_read(self, spec, episode_steps: int) -> list[int]:
        """The frame indices this judge reads of an episode of ``episode_steps`` actions (frame 0 = the first
        observation): the closed loop renders them even when it skips others."""
        return frame_positions(episode_steps + 1, self.net.config.num_frames).tolist()

    def _clip(self, frames: dict[str, list | np.ndarray], task: str) -> np.ndarray:
        if task not in self.tasks:
            raise ValueError(f"task {task!r}: this judge knows {self.tasks}")
        missing = [c for c in self.cameras if c not in frames]
        if missing:
            raise ValueError(f"frames: missing camera(s) {missing}; the judge reads {self.cameras}")
        n = len(frames[self.cameras[0]])
        pos = frame_positions(n, self.net.config.num_frames)
        H, W = self.net.config.image_size
        views = []
        for c in self.cameras:
            v = np.stack([np.asarray(rendered_at(frames[c], i, c)) for i in pos])
            if v.shape[1:] != (H, W, 3):
                raise ValueError(f"frames[{c!r}] are {v.shape[1:]}; the judge reads {H}x{W} RGB")
            views.append(v)
        return np.stack(views, axis=1)  # [T, V, H, W, 3]

    @property
    def reads_commands(self) -> bool:
        """Whether this judge also reads the episode's commanded joints (``train-judge --command-steps``)."""
        return self.net.reads_commands

    def _commands(self, episode: tuple) -> np.ndarray:
        commands = episode[2] if len(episode) > 2 else None
        if commands is None:
            raise ValueError(
                f"the judge {self.path or ''} reads each episode's commanded joints too: pass (frames, task, commands)"
            )
        c = command_samples(commands, self.net.config.command_steps)
        if c.shape[1] != self.net.config.command_dim:
            raise ValueError(f"commands have {c.shape[1]} joints; the judge reads {self.net.config.command_dim}")
        return c

    @property
    def image_size(self) -> tuple[int, int]:
        """(H, W) of the frames it reads."""
        return tuple(int(x) for x in self.net.config.image_size)

    @torch.no_grad()
    def stage_probabilities(self, episodes: list[tuple], batch: int = 32) -> np.ndarray:
        """[episodes, stages]: p(stage reached) for each episode, the rubric's order (success last)."""
        out = []
        for b in range(0, len(episodes), batch):
            part = episodes[b : b + batch]
            x = torch.from_numpy(np.stack([self._clip(ep[0], ep[1]) for ep in part]))
            task = torch.tensor([self.tasks.index(ep[1]) for ep in part])
            cmd = torch.from_numpy(np.stack([self._commands(ep) for ep in part])) if self.reads_commands else None
            out.append(torch.sigmoid(self.net(x, task, cmd)).numpy())
        return np.concatenate(out) if out else np.zeros((0, len(self.stages)), np.float32)

    def judge(self, episodes: list[tuple], batch: int = 32) -> list[dict]:
        """``episodes``: (camera → frames in time order, task[, the commanded joints, [steps, dof]]) each → one
        verdict each; the commands are read by a judge trained to read them, and ignored by one that is not."""
        return [self.verdict(row) for row in self.stage_probabilities(episodes, batch)]

    def verdict(self, p: np.ndarray) -> dict:
        """One episode's verdict from its stage probabilities ``p`` (the rubric's order; success is the last)."""
        ps = float(p[self.stages.index("complete")])
        unsure = max(ps, 1 - ps) < self.threshold
        stages = {s: round(float(v), 4) for s, v in zip(self.stages, p, strict=True)}
        return {
            "judge": "frames",
            "success": None if unsure else ps >= 0.5,
            "unsure": unsure,
            "p_success": round(ps, 4),
            "stages": stages,
            "partial_credit": sum(v >= 0.5 for v in p) / len(self.stages),  # the share of the rubric reached
        }


def predict_stages(net: JudgeNet, eps: list[dict], k: int, source: str = "frames") -> np.ndarray:
    """p(stage) per episode from its rendered ``frames``, their VAE ``roundtrip`` or the world model's ``generated``."""
    tasks = list(net.config.tasks)
    with torch.no_grad():
        out = []
        for b in range(0, len(eps), 32):
            part = eps[b : b + 32]
            x = np.stack(
                [e[source] if source != "frames" else e["frames"][frame_positions(len(e["frames"]), k)] for e in part]
            )
            t = torch.tensor([tasks.index(e["task"]) for e in part])
            c = torch.from_numpy(np.stack([e["commands"] for e in part])) if net.reads_commands else None
            out.append(torch.sigmoid(net(torch.from_numpy(x), t, c)).numpy())
    return np.concatenate(out)

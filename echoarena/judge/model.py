"""The judge's network: a small shared CNN over every view of a few frames spread over an episode, pooled over time,
predicting the rubric's stages for the episode's task (the twin's four latched stages, or success alone for a
dataset that records only that)."""

from __future__ import annotations

import numpy as np
import torch
import torch.nn as nn
import torch.nn.functional as F
from diffusers import ConfigMixin, ModelMixin
from diffusers.configuration_utils import register_to_config

from echoarena.twin.tasks import STAGES, TASKS

__all__ = ["frame_positions", "JudgeNet"]


def frame_positions(n_frames: int, k: int) -> np.ndarray:
    """``k`` indices spread over an episode of ``n_frames`` frames (0 is the initial observation), the last included."""
    return np.clip(np.round(np.linspace(1 / k, 1, k) * (n_frames - 1)).astype(int), 0, n_frames - 1)


class JudgeNet(ModelMixin, ConfigMixin):
    @register_to_config
    def __init__(
        self,
        num_views: int = 2,
        num_frames: int = 6,
        tasks: tuple[str, ...] = tuple(TASKS),
        width: int = 16,
        hidden: int = 128,
        image_size: tuple[int, int] = (96, 96),
        cameras: tuple[str, ...] = ("side", "wrist"),
        threshold: float = 0.8,
        stages: tuple[str, ...] = tuple(STAGES),
    ):
        super().__init__()
        if not stages or stages[-1] != "complete":
            raise ValueError(f"stages {list(stages)}: the rubric's last stage must be 'complete' (success)")
        w = width

        def block(i, o):
            return nn.Sequential(nn.Conv2d(i, o, 4, 2, 1), nn.GroupNorm(4, o), nn.GELU())

        self.encoder = nn.Sequential(block(3, w), block(w, 2 * w), block(2 * w, 4 * w), block(4 * w, 4 * w))
        self.view_proj = nn.Linear(num_views * 4 * w, hidden)
        self.task_embed = nn.Embedding(len(tasks), hidden)
        self.time_embed = nn.Parameter(torch.zeros(num_frames, hidden))
        self.head = nn.Sequential(nn.Linear(2 * hidden, hidden), nn.GELU(), nn.Linear(hidden, len(stages)))

    def forward(self, frames: torch.Tensor, task: torch.Tensor) -> torch.Tensor:
        """``frames`` uint8 or float [B, T, V, H, W, 3], ``task`` long [B] → stage logits [B, len(stages)]."""
        B, T, V, H, W, _ = frames.shape
        x = frames.float().div(255.0) if frames.dtype == torch.uint8 else frames
        x = x.reshape(B * T * V, H, W, 3).permute(0, 3, 1, 2) * 2 - 1
        f = self.encoder(x).mean(dim=(2, 3)).reshape(B, T, -1)
        f = self.view_proj(f) + self.time_embed[None, :T] + self.task_embed(task)[:, None]
        pooled = torch.cat([f.max(dim=1).values, f[:, -1]], dim=-1)  # any time (latched stages) + the final state
        return self.head(F.gelu(pooled))

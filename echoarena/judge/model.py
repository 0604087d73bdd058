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

__all__ = ["command_samples", "frame_positions", "JudgeNet", "POOLS", "spatial_keypoints"]

# How a frame's feature map becomes its feature vector. "mean": global average pooling (what the judge did first):
# which objects are in the picture, but hardly where. "keypoints": that, plus each channel's expected image position
# under a softmax over the map (the spatial soft-argmax of Levine et al. 2016 / robomimic's SpatialSoftmax), so the
# head can compare where the cube is with where the target is — the push rubric is a distance.
POOLS = ("mean", "keypoints")


def spatial_keypoints(fmap: torch.Tensor) -> torch.Tensor:
    """[N, C, H, W] → [N, 2C]: each channel's expected (x, y) in [-1, 1] under the softmax over its H·W cells."""
    n, c, h, w = fmap.shape
    attn = fmap.reshape(n, c, h * w).softmax(dim=-1)
    ys, xs = torch.meshgrid(
        torch.linspace(-1, 1, h, dtype=fmap.dtype, device=fmap.device),
        torch.linspace(-1, 1, w, dtype=fmap.dtype, device=fmap.device),
        indexing="ij",
    )
    grid = torch.stack([xs.reshape(-1), ys.reshape(-1)], dim=-1)  # [H·W, 2]
    return (attn @ grid).reshape(n, 2 * c)


def frame_positions(n_frames: int, k: int) -> np.ndarray:
    """``k`` indices spread over an episode of ``n_frames`` frames (0 is the initial observation), the last included."""
    return np.clip(np.round(np.linspace(1 / k, 1, k) * (n_frames - 1)).astype(int), 0, n_frames - 1)


def command_samples(commands, k: int) -> np.ndarray:
    """``k`` of an episode's commanded joint vectors spread evenly from its first action to its last ([k, dof]).

    Why a judge reads them: in closed loop a world model can draw a grasp the actions never made, and frames alone
    cannot tell; the commands say where the gripper went and when it closed, whatever the video shows."""
    c = np.asarray(commands, np.float32)
    if c.ndim != 2 or len(c) == 0:
        raise ValueError(f"commands: expected [steps, dof] with at least one step, got shape {c.shape}")
    return c[np.round(np.linspace(0, len(c) - 1, k)).astype(int)]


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
        command_steps: int = 0,  # commanded joint vectors read beside the frames (0: frames alone)
        command_dim: int = 0,
        command_mean: tuple[float, ...] | None = None,  # the training commands' statistics, to normalise them
        command_std: tuple[float, ...] | None = None,
        pool: str = "mean",  # POOLS: a judge saved before this option read its frames by "mean"
    ):
        super().__init__()
        if pool not in POOLS:
            raise ValueError(f"pool {pool!r}: choose from {', '.join(POOLS)}")
        if not stages or stages[-1] != "complete":
            raise ValueError(f"stages {list(stages)}: the rubric's last stage must be 'complete' (success)")
        w = width

        def block(i, o):
            return nn.Sequential(nn.Conv2d(i, o, 4, 2, 1), nn.GroupNorm(4, o), nn.GELU())

        self.encoder = nn.Sequential(block(3, w), block(w, 2 * w), block(2 * w, 4 * w), block(4 * w, 4 * w))
        per_view = 4 * w * (3 if pool == "keypoints" else 1)  # mean features (+ an (x, y) per channel)
        self.view_proj = nn.Linear(num_views * per_view, hidden)
        self.task_embed = nn.Embedding(len(tasks), hidden)
        self.time_embed = nn.Parameter(torch.zeros(num_frames, hidden))
        feat = 2 * hidden
        if command_steps:
            if command_dim < 1:
                raise ValueError(f"command_dim {command_dim}: a judge reading commands needs their dimension")
            mean = torch.tensor(command_mean or [0.0] * command_dim, dtype=torch.float32)
            std = torch.tensor(command_std or [1.0] * command_dim, dtype=torch.float32)
            self.register_buffer("_cmd_mean", mean, persistent=False)
            self.register_buffer("_cmd_std", std.clamp_min(1e-3), persistent=False)
            self.command_net = nn.Sequential(
                nn.Linear(command_steps * command_dim, hidden), nn.GELU(), nn.Linear(hidden, hidden)
            )
            feat += hidden
        self.head = nn.Sequential(nn.Linear(feat, hidden), nn.GELU(), nn.Linear(hidden, len(stages)))

    @property
    def reads_commands(self) -> bool:
        return bool(self.config.command_steps)

    def forward(self, frames: torch.Tensor, task: torch.Tensor, commands: torch.Tensor | None = None) -> torch.Tensor:
        """``frames`` uint8 or float [B, T, V, H, W, 3], ``task`` long [B] (``commands`` [B, command_steps,
        command_dim] for a judge that reads them) → stage logits [B, len(stages)]."""
        B, T, V, H, W, _ = frames.shape
        x = frames.float().div(255.0) if frames.dtype == torch.uint8 else frames
        x = x.reshape(B * T * V, H, W, 3).permute(0, 3, 1, 2) * 2 - 1
        fmap = self.encoder(x)
        f = fmap.mean(dim=(2, 3))
        if self.config.pool == "keypoints":
            f = torch.cat([f, spatial_keypoints(fmap)], dim=-1)
        f = f.reshape(B, T, -1)
        f = self.view_proj(f) + self.time_embed[None, :T] + self.task_embed(task)[:, None]
        pooled = torch.cat([f.max(dim=1).values, f[:, -1]], dim=-1)  # any time (latched stages) + the final state
        if self.reads_commands:
            if commands is None:
                raise ValueError("this judge reads the episode's commanded joints too; pass them")
            c = (commands.float() - self._cmd_mean) / self._cmd_std
            pooled = torch.cat([pooled, self.command_net(c.reshape(B, -1))], dim=-1)
        return self.head(F.gelu(pooled))

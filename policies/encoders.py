"""What the compact learned policies see with: a small CNN over each view, spatial-softmax keypoints, and the helpers
that turn uint8 frames into its input and its feature maps into tokens. ACT and Diffusion Policy share them, so a
vision encoder trained in one family can initialise the other (``train-policy --vision-init``)."""

from __future__ import annotations

import torch
from torch import nn

__all__ = ["SpatialSoftmax", "VisionEncoder", "images_in", "task_ids", "view_tokens"]


class VisionEncoder(nn.Module):
    """A small CNN: [N, 3, S, S] in [-1, 1] → [N, C, S/d, S/d] features, d = ``downsample`` (16 or 8; GroupNorm, no
    pretrained weights). At 64 px, d = 16 leaves a 4×4 map in which a 4–8 px cube is a fraction of one cell."""

    def __init__(self, channels: int = 128, downsample: int = 16):
        super().__init__()
        if downsample not in (8, 16):
            raise ValueError(f"downsample {downsample}: the vision encoder downsamples by 8 or 16")
        chans = (32, 64, 128, channels)
        strides = (2, 2, 2, 2 if downsample == 16 else 1)
        layers, c_in = [], 3
        for c, st in zip(chans, strides, strict=True):
            layers += [nn.Conv2d(c_in, c, 3, stride=st, padding=1), nn.GroupNorm(8, c), nn.SiLU()]
            c_in = c
        self.net = nn.Sequential(*layers)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.net(x)


class SpatialSoftmax(nn.Module):
    """Feature map → K keypoints, each the softmax-weighted mean image position of one learned map (Levine et al.
    2016; Diffusion Policy's replacement for global average pooling). [N, C, h, w] → [N, 2K] in [-1, 1]: where a
    thing is survives, at sub-cell precision, which pooling a coarse map throws away."""

    def __init__(self, channels: int, keypoints: int = 32):
        super().__init__()
        self.maps = nn.Conv2d(channels, keypoints, 1)
        self.log_temperature = nn.Parameter(torch.zeros(()))

    def forward(self, f: torch.Tensor) -> torch.Tensor:
        N, _, h, w = f.shape
        logits = self.maps(f).flatten(2) / self.log_temperature.exp()  # [N, K, h·w]
        attn = logits.softmax(-1)
        ys, xs = torch.meshgrid(
            torch.linspace(-1, 1, h, device=f.device, dtype=f.dtype),
            torch.linspace(-1, 1, w, device=f.device, dtype=f.dtype),
            indexing="ij",
        )
        kx = (attn * xs.reshape(1, 1, -1)).sum(-1)
        ky = (attn * ys.reshape(1, 1, -1)).sum(-1)
        return torch.stack([kx, ky], -1).reshape(N, -1)


def images_in(images: torch.Tensor) -> torch.Tensor:
    """uint8 [B, ..., H, W, 3] → float [B·…, 3, H, W] in [-1, 1]."""
    x = images.reshape(-1, *images.shape[-3:]).permute(0, 3, 1, 2).float()
    return x / 127.5 - 1.0


def view_tokens(vision: nn.Module, images: torch.Tensor) -> torch.Tensor:
    """uint8 [B, V, f, H, W, 3] → one token per cell of each frame's feature map, [B, V, f, g·g, C]: ACT and the
    transformer DP attend over them, so they can find where in the frame an object is (a pooled vector loses that)."""
    B, V, f = images.shape[:3]
    m = vision(images_in(images))  # [B·V·f, C, g, g]
    return m.flatten(2).transpose(1, 2).reshape(B, V, f, -1, m.shape[1])


def task_ids(task: torch.Tensor | None, batch: int) -> torch.Tensor:
    if task is None:
        raise ValueError("this policy model is task-conditioned: pass task (indices into its config's tasks)")
    return task.reshape(batch).long()

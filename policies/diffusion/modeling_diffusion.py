"""Diffusion Policy (Chi et al. 2023), scaled down for the twin. The observation (``n_obs`` frames per view + joints) is
encoded — each image to spatial-softmax keypoints as in the paper (``pool="spatial_softmax"``; ``pool="avg"`` pools
the map instead, which is what a checkpoint without the setting loads as) — to one conditioning vector that
FiLM-modulates a 1-D temporal U-Net denoising the action chunk (DP-C), or the noisy chunk's tokens cross-attend to
observation tokens (DP-T, ``backbone="transformer"``). DDPM with 100 squared-cosine steps in training, DDIM with 10
at inference. The task is a learned embedding of the instruction, as in ACT (``policies.act``)."""

from __future__ import annotations

import torch
import torch.nn.functional as F
from diffusers import ConfigMixin, DDIMScheduler, DDPMScheduler, ModelMixin
from diffusers.configuration_utils import register_to_config
from diffusers.models.embeddings import Timesteps
from torch import nn

from policies.diffusion.configuration_diffusion import BACKBONES, POOLS, DiffusionConfig
from policies.encoders import SpatialSoftmax, VisionEncoder, images_in, task_ids, view_tokens

__all__ = ["DPModel", "FiLMBlock"]


class FiLMBlock(nn.Module):
    """A 1-D conv residual block whose features the observation scales and shifts (FiLM), as DP-C's U-Net does."""

    def __init__(self, c_in: int, c_out: int, cond: int):
        super().__init__()
        self.conv1 = nn.Conv1d(c_in, c_out, 3, padding=1)
        self.conv2 = nn.Conv1d(c_out, c_out, 3, padding=1)
        self.n1, self.n2 = nn.GroupNorm(8, c_out), nn.GroupNorm(8, c_out)
        self.film = nn.Linear(cond, 2 * c_out)
        self.skip = nn.Conv1d(c_in, c_out, 1) if c_in != c_out else nn.Identity()

    def forward(self, x: torch.Tensor, c: torch.Tensor) -> torch.Tensor:
        h = F.mish(self.n1(self.conv1(x)))
        scale, shift = self.film(c)[..., None].chunk(2, dim=1)
        h = h * (1 + scale) + shift
        h = F.mish(self.n2(self.conv2(h)))
        return h + self.skip(x)


class DPModel(ModelMixin, ConfigMixin):
    """The compact Diffusion Policy; its settings and their defaults are ``DiffusionConfig``'s."""

    @register_to_config
    def __init__(
        self,
        action_dim: int = DiffusionConfig.action_dim,
        state_dim: int = DiffusionConfig.state_dim,
        horizon: int = DiffusionConfig.horizon,
        n_obs: int = DiffusionConfig.n_obs,
        num_views: int = DiffusionConfig.num_views,
        image_size: int = DiffusionConfig.image_size,
        hidden: int = DiffusionConfig.hidden,
        cond_dim: int = DiffusionConfig.cond_dim,
        train_steps: int = DiffusionConfig.train_steps,
        inference_steps: int = DiffusionConfig.inference_steps,
        tasks: list[str] | None = None,
        pool: str = DiffusionConfig.pool,
        keypoints: int = DiffusionConfig.keypoints,
        downsample: int = DiffusionConfig.downsample,
        state_steps: int | None = None,
        backbone: str = DiffusionConfig.backbone,
        layers: int = DiffusionConfig.layers,
        heads: int = DiffusionConfig.heads,
    ):
        super().__init__()
        if pool not in POOLS:
            raise ValueError(f"pool {pool!r}: choose avg or spatial_softmax")
        if backbone not in BACKBONES:
            raise ValueError(f"backbone {backbone!r}: choose unet (DP-C) or transformer (DP-T)")
        # How many of the n_obs proprioception steps the policy sees (default all, as in the paper). Two steps give
        # it the arm's velocity, from which a chunk can be extrapolated without looking: behaviour cloning's
        # "copycat" shortcut (Wen et al. 2020). 1 = the last command only; 0 = none.
        self.n_state = n_obs if state_steps is None else state_steps
        if not 0 <= self.n_state <= n_obs:
            raise ValueError(f"state_steps {state_steps}: give 0 … n_obs={n_obs}")
        self.vision = VisionEncoder(hidden, downsample)
        g = image_size // downsample
        if backbone == "transformer":
            self._init_transformer(g)
            return
        self.task_in = nn.Embedding(len(tasks), cond_dim) if tasks else None
        if pool == "spatial_softmax":  # Chi et al.: keypoints per view and frame
            self.image_pool = SpatialSoftmax(hidden, keypoints)
            per_image = 2 * keypoints
        else:  # the first twin DP: 2×2 average pooling of the map, flattened
            self.image_pool = nn.AvgPool2d(2) if g >= 2 else nn.Identity()
            per_image = hidden * g * g // 4
        self.obs_proj = nn.Linear(num_views * n_obs * per_image + self.n_state * state_dim, cond_dim)
        self.t_proj = Timesteps(64, flip_sin_to_cos=True, downscale_freq_shift=0)
        self.t_mlp = nn.Sequential(nn.Linear(64, cond_dim), nn.Mish(), nn.Linear(cond_dim, cond_dim))
        c = cond_dim
        self.down1 = FiLMBlock(action_dim, hidden, c)
        self.down2 = FiLMBlock(hidden, 2 * hidden, c)
        self.mid = FiLMBlock(2 * hidden, 2 * hidden, c)
        self.up2 = FiLMBlock(4 * hidden, hidden, c)
        self.up1 = FiLMBlock(2 * hidden, hidden, c)
        self.out = nn.Conv1d(hidden, action_dim, 1)

    def _init_transformer(self, g: int) -> None:
        """DP-T (Chi et al.'s transformer backbone): the noisy chunk's tokens cross-attend to observation tokens — every
        cell of every view's feature map at each observation step, the proprioception steps, the task and the
        diffusion step — the way ACT reads the scene, where the U-Net sees one vector through FiLM."""
        c = self.config
        d = c.hidden
        self.view_pos = nn.Parameter(torch.randn(c.num_views, c.n_obs, g * g, d) * 0.02)
        self.state_in = nn.Linear(c.state_dim, d)
        self.state_pos = nn.Parameter(torch.randn(self.n_state, d) * 0.02) if self.n_state else None
        self.task_in = nn.Embedding(len(c.tasks), d) if c.tasks else None
        self.t_proj = Timesteps(64, flip_sin_to_cos=True, downscale_freq_shift=0)
        self.t_mlp = nn.Sequential(nn.Linear(64, d), nn.Mish(), nn.Linear(d, d))
        enc = nn.TransformerEncoderLayer(d, c.heads, 4 * d, dropout=0.1, batch_first=True, norm_first=True)
        self.obs_encoder = nn.TransformerEncoder(enc, 2, enable_nested_tensor=False)
        self.action_in = nn.Linear(c.action_dim, d)
        self.action_pos = nn.Parameter(torch.randn(c.horizon, d) * 0.02)
        dec = nn.TransformerDecoderLayer(d, c.heads, 4 * d, dropout=0.1, batch_first=True, norm_first=True)
        self.decoder = nn.TransformerDecoder(dec, c.layers)
        self.head = nn.Sequential(nn.LayerNorm(d), nn.Linear(d, c.action_dim))

    def _encode_tokens(self, images: torch.Tensor, state_hist: torch.Tensor, task: torch.Tensor | None):
        B = images.shape[0]
        tok = view_tokens(self.vision, images) + self.view_pos  # [B, V, f, g·g, C]
        parts = [tok.reshape(B, -1, tok.shape[-1])]
        if self.n_state:
            seen = state_hist[:, state_hist.shape[1] - self.n_state :]
            parts.append(self.state_in(seen) + self.state_pos)
        if self.task_in is not None:
            parts.append(self.task_in(task_ids(task, B))[:, None])
        return self.obs_encoder(torch.cat(parts, dim=1))

    def _denoise_tokens(self, x: torch.Tensor, t: torch.Tensor, memory: torch.Tensor) -> torch.Tensor:
        t_tok = self.t_mlp(self.t_proj(t.reshape(-1).expand(x.shape[0])).to(x.dtype))[:, None]
        h = self.decoder(self.action_in(x) + self.action_pos, torch.cat([t_tok, memory], dim=1))
        return self.head(h)

    def scheduler(self) -> DDPMScheduler:
        return DDPMScheduler(
            num_train_timesteps=self.config.train_steps,
            beta_schedule="squaredcos_cap_v2",
            prediction_type="epsilon",
            clip_sample=True,
        )

    def encode(self, images: torch.Tensor, state_hist: torch.Tensor, task: torch.Tensor | None = None) -> torch.Tensor:
        """images uint8 [B, V, n_obs, H, W, 3], state_hist [B, n_obs, D], task [B] → conditioning [B, cond_dim]
        (U-Net) or observation tokens [B, N, hidden] (transformer)."""
        if self.config.backbone == "transformer":
            return self._encode_tokens(images, state_hist, task)
        B = images.shape[0]
        f = self.image_pool(self.vision(images_in(images))).reshape(B, -1)
        seen = state_hist[:, state_hist.shape[1] - self.n_state :]
        cond = self.obs_proj(torch.cat([f, seen.reshape(B, -1)], dim=1))
        if self.task_in is not None:
            cond = cond + self.task_in(task_ids(task, B))
        return cond

    def denoise(self, x: torch.Tensor, t: torch.Tensor, cond: torch.Tensor) -> torch.Tensor:
        """x [B, horizon, A] noisy actions → predicted noise."""
        if self.config.backbone == "transformer":
            return self._denoise_tokens(x, t, cond)
        c = cond + self.t_mlp(self.t_proj(t.reshape(-1).expand(x.shape[0])).to(x.dtype))
        h0 = x.transpose(1, 2)
        h1 = self.down1(h0, c)
        h2 = self.down2(F.avg_pool1d(h1, 2, ceil_mode=True), c)
        m = self.mid(h2, c)
        u2 = self.up2(torch.cat([m, h2], 1), c)
        u2 = F.interpolate(u2, size=h1.shape[-1], mode="nearest")
        u1 = self.up1(torch.cat([u2, h1], 1), c)
        return self.out(u1).transpose(1, 2)

    def loss(
        self, images: torch.Tensor, state_hist: torch.Tensor, actions: torch.Tensor, task: torch.Tensor | None = None
    ) -> torch.Tensor:
        sched = self.scheduler()
        noise = torch.randn_like(actions)
        t = torch.randint(0, self.config.train_steps, (actions.shape[0],), device=actions.device)
        cond = self.encode(images, state_hist, task)
        return F.mse_loss(self.denoise(sched.add_noise(actions, noise, t), t, cond), noise)

    @torch.no_grad()
    def predict(
        self, images: torch.Tensor, state_hist: torch.Tensor, generator=None, task: torch.Tensor | None = None
    ) -> torch.Tensor:
        cond = self.encode(images, state_hist, task)
        sched = DDIMScheduler.from_config(self.scheduler().config)
        sched.set_timesteps(self.config.inference_steps)
        x = torch.randn((cond.shape[0], self.config.horizon, self.config.action_dim), generator=generator)
        for t in sched.timesteps:
            x = sched.step(self.denoise(x, t, cond), t, x).prev_sample
        return x

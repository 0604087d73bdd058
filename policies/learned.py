"""Compact learned policies for the twin — ACT and Diffusion Policy — trained on twin data by the project's command.

Both read pixels (every view, resized to ``image_size``), the commanded joints and the task, and predict a chunk of
``horizon`` joint targets; both are diffusers ``ModelMixin``/``ConfigMixin`` models, so a checkpoint is a folder. The
task enters as a learned embedding of the instruction, one per instruction seen in training (``tasks`` in the config):
the twin's four tasks share scenes, so a policy without it cannot tell "put the red cube on the plate" from "put the
red cube and the green cube on the plate" — the compact stand-in for the language encoders of multi-task DP/ACT.

- ``ACTModel`` (Zhao et al. 2023, scaled down): per-view CNN feature maps as tokens plus a state token and a latent
  style token go through a transformer encoder; ``horizon`` learned queries decode the chunk (L1 loss). Training adds
  ACT's CVAE encoder over the true chunk (KL weight 10); inference uses z = 0.
- ``DPModel`` (Chi et al. 2023, scaled down): the observation (``n_obs`` frames per view + joints) is encoded — each
  image to spatial-softmax keypoints, as in the paper (``pool="spatial_softmax"``; the first twin DP pooled its map
  instead, ``pool="avg"``, which is what a checkpoint without the setting loads as) — to one conditioning vector
  that FiLM-modulates a 1-D temporal U-Net denoising the action chunk; DDPM with 100 squared-cosine steps in
  training, DDIM with 10 steps at inference.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F
from diffusers import ConfigMixin, DDIMScheduler, DDPMScheduler, ModelMixin
from diffusers.configuration_utils import register_to_config
from diffusers.models.embeddings import Timesteps
from torch import nn

from echoarena import robots
from policies.base import PolicyObservation, PolicySpec

__all__ = ["ACTModel", "DPModel", "LearnedPolicy", "VisionEncoder"]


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


def _images_in(images: torch.Tensor) -> torch.Tensor:
    """uint8 [B, ..., H, W, 3] → float [B·…, 3, H, W] in [-1, 1]."""
    x = images.reshape(-1, *images.shape[-3:]).permute(0, 3, 1, 2).float()
    return x / 127.5 - 1.0


def _view_tokens(vision: nn.Module, images: torch.Tensor) -> torch.Tensor:
    """uint8 [B, V, f, H, W, 3] → one token per cell of each frame's feature map, [B, V, f, g·g, C]: ACT and the
    transformer DP attend over them, so they can find where in the frame an object is (a pooled vector loses that)."""
    B, V, f = images.shape[:3]
    m = vision(_images_in(images))  # [B·V·f, C, g, g]
    return m.flatten(2).transpose(1, 2).reshape(B, V, f, -1, m.shape[1])


def _task_ids(task: torch.Tensor | None, batch: int) -> torch.Tensor:
    if task is None:
        raise ValueError("this policy model is task-conditioned: pass task (indices into its config's tasks)")
    return task.reshape(batch).long()


class ACTModel(ModelMixin, ConfigMixin):
    @register_to_config
    def __init__(
        self,
        action_dim: int = 8,
        state_dim: int = 8,
        horizon: int = 15,
        num_views: int = 2,
        image_size: int = 64,
        hidden: int = 128,
        layers: int = 3,
        heads: int = 4,
        latent_dim: int = 16,
        kl_weight: float = 10.0,
        tasks: list[str] | None = None,
    ):
        super().__init__()
        self.vision = VisionEncoder(hidden)
        self.task_in = nn.Embedding(len(tasks), hidden) if tasks else None
        g = image_size // 16
        self.view_pos = nn.Parameter(torch.randn(num_views, g * g, hidden) * 0.02)
        self.state_in = nn.Linear(state_dim, hidden)
        self.latent_in = nn.Linear(latent_dim, hidden)
        enc = nn.TransformerEncoderLayer(hidden, heads, 4 * hidden, dropout=0.1, batch_first=True, norm_first=True)
        self.encoder = nn.TransformerEncoder(enc, layers, enable_nested_tensor=False)
        dec = nn.TransformerDecoderLayer(hidden, heads, 4 * hidden, dropout=0.1, batch_first=True, norm_first=True)
        self.decoder = nn.TransformerDecoder(dec, layers)
        self.queries = nn.Parameter(torch.randn(horizon, hidden) * 0.02)
        self.head = nn.Linear(hidden, action_dim)
        # CVAE posterior q(z | state, chunk) — used in training only
        self.cls = nn.Parameter(torch.zeros(1, 1, hidden))
        self.action_in = nn.Linear(action_dim, hidden)
        self.post_pos = nn.Parameter(torch.randn(horizon + 2, hidden) * 0.02)
        post = nn.TransformerEncoderLayer(hidden, heads, 4 * hidden, dropout=0.1, batch_first=True, norm_first=True)
        self.posterior = nn.TransformerEncoder(post, 2, enable_nested_tensor=False)
        self.to_latent = nn.Linear(hidden, 2 * latent_dim)

    def _obs_tokens(self, images: torch.Tensor, state: torch.Tensor, task: torch.Tensor | None) -> torch.Tensor:
        B = images.shape[0]
        tok = _view_tokens(self.vision, images[:, :, -1:])[:, :, 0] + self.view_pos  # latest frame: [B, V, g·g, C]
        state_tok = self.state_in(state)[:, None]
        if self.task_in is not None:
            state_tok = state_tok + self.task_in(_task_ids(task, B))[:, None]
        return torch.cat([state_tok, tok.reshape(B, -1, tok.shape[-1])], dim=1)

    def forward(
        self,
        images: torch.Tensor,
        state: torch.Tensor,
        z: torch.Tensor | None = None,
        task: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """images uint8 [B, V, f, H, W, 3], state [B, D] (normalised), task [B] (index into ``tasks``) →
        normalised actions [B, horizon, A]."""
        B = state.shape[0]
        if z is None:
            z = torch.zeros(B, self.config.latent_dim, device=state.device)
        tokens = torch.cat([self.latent_in(z)[:, None], self._obs_tokens(images, state, task)], dim=1)
        memory = self.encoder(tokens)
        out = self.decoder(self.queries.expand(B, -1, -1), memory)
        return self.head(out)

    def loss(
        self, images: torch.Tensor, state: torch.Tensor, actions: torch.Tensor, task: torch.Tensor | None = None
    ) -> torch.Tensor:
        B = state.shape[0]
        seq = torch.cat([self.cls.expand(B, -1, -1), self.state_in(state)[:, None], self.action_in(actions)], dim=1)
        h = self.posterior(seq + self.post_pos)[:, 0]
        mu, logvar = self.to_latent(h).chunk(2, dim=-1)
        z = mu + torch.randn_like(mu) * (0.5 * logvar).exp()
        pred = self.forward(images, state, z, task)
        kl = -0.5 * (1 + logvar - mu**2 - logvar.exp()).sum(-1).mean()
        return F.l1_loss(pred, actions) + self.config.kl_weight * kl

    @torch.no_grad()
    def predict(
        self, images: torch.Tensor, state: torch.Tensor, generator=None, task: torch.Tensor | None = None
    ) -> torch.Tensor:
        return self.forward(images, state, task=task)


class _FiLMBlock(nn.Module):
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
    @register_to_config
    def __init__(
        self,
        action_dim: int = 8,
        state_dim: int = 8,
        horizon: int = 16,
        n_obs: int = 2,
        num_views: int = 2,
        image_size: int = 64,
        hidden: int = 128,
        cond_dim: int = 256,
        train_steps: int = 100,
        inference_steps: int = 10,
        tasks: list[str] | None = None,
        pool: str = "avg",
        keypoints: int = 32,
        downsample: int = 16,
        state_steps: int | None = None,
        backbone: str = "unet",
        layers: int = 4,
        heads: int = 4,
    ):
        super().__init__()
        if pool not in ("avg", "spatial_softmax"):
            raise ValueError(f"pool {pool!r}: choose avg or spatial_softmax")
        if backbone not in ("unet", "transformer"):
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
        self.down1 = _FiLMBlock(action_dim, hidden, c)
        self.down2 = _FiLMBlock(hidden, 2 * hidden, c)
        self.mid = _FiLMBlock(2 * hidden, 2 * hidden, c)
        self.up2 = _FiLMBlock(4 * hidden, hidden, c)
        self.up1 = _FiLMBlock(2 * hidden, hidden, c)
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
        tok = _view_tokens(self.vision, images) + self.view_pos  # [B, V, f, g·g, C]
        parts = [tok.reshape(B, -1, tok.shape[-1])]
        if self.n_state:
            seen = state_hist[:, state_hist.shape[1] - self.n_state :]
            parts.append(self.state_in(seen) + self.state_pos)
        if self.task_in is not None:
            parts.append(self.task_in(_task_ids(task, B))[:, None])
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
        f = self.image_pool(self.vision(_images_in(images))).reshape(B, -1)
        seen = state_hist[:, state_hist.shape[1] - self.n_state :]
        cond = self.obs_proj(torch.cat([f, seen.reshape(B, -1)], dim=1))
        if self.task_in is not None:
            cond = cond + self.task_in(_task_ids(task, B))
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


class LearnedPolicy:
    """A trained ACT or DP checkpoint folder (from ``echoarena train-policy``) behind the Policy protocol."""

    def __init__(self, folder: str | Path, seed: int = 0, name: str | None = None):
        folder = Path(folder)
        if not (folder / "policy.json").is_file():
            raise FileNotFoundError(
                f"{folder}: not a policy checkpoint (no policy.json); train one with `echoarena train-policy`"
            )
        self.meta = json.loads((folder / "policy.json").read_text())
        cls = {"act": ACTModel, "dp": DPModel}[self.meta["family"]]
        self.model = cls.from_pretrained(folder, torch_dtype=torch.float32, low_cpu_mem_usage=False).eval()
        s = int(self.meta["image_size"])
        self.n_obs = int(getattr(self.model.config, "n_obs", 1))
        self.spec = PolicySpec(
            family=self.meta["family"],
            horizon=15,
            frames=self.n_obs,
            views=tuple(self.meta["cameras"]),
            image_size=(s, s),
            description=name or f"{self.meta['family']} at {self.meta['step']} steps",
        )
        self.mean = np.asarray(self.meta["action_mean"], np.float32)
        self.std = np.asarray(self.meta["action_std"], np.float32)
        self.lo, self.hi = robots.get(self.spec.embodiment).action_bounds()
        self.seed = seed

    def reset(self, instruction: str) -> None:
        tasks = list(self.model.config.tasks or [])
        if tasks and instruction not in tasks:
            raise ValueError(
                f"instruction {instruction!r}: this {self.meta['family']} policy was trained on {tasks}; "
                "train it on data of this task to use it here"
            )
        self.task = torch.tensor([tasks.index(instruction)]) if tasks else None
        self.gen = torch.Generator().manual_seed(self.seed)
        self.last_chunk: np.ndarray | None = None

    def _state_history(self, state: np.ndarray) -> np.ndarray:
        """The proprioception of the last ``n_obs`` *control steps* (as in training), not of the last calls: a call
        comes every chunk, so the earlier steps' commands are the previous chunk's tail (the start pose before any)."""
        past = [] if self.last_chunk is None else list(self.last_chunk[:-1])
        steps = ([state] * self.n_obs + past + [state])[-self.n_obs :]
        return (np.stack(steps) - self.mean) / self.std

    def infer(self, obs: PolicyObservation) -> np.ndarray:
        raw = np.asarray(obs.state, np.float32)
        hist = self._state_history(raw).astype(np.float32)
        state = hist[-1]
        imgs = torch.from_numpy(np.stack([obs.frames[v][-self.n_obs :] for v in self.spec.views]))[None]
        with torch.no_grad():
            if self.meta["family"] == "dp":
                pred = self.model.predict(imgs, torch.from_numpy(hist)[None], self.gen, task=self.task)[0, 1:16]
            else:
                pred = self.model.predict(imgs, torch.from_numpy(state)[None], task=self.task)[0]
        chunk = np.clip(pred.numpy() * self.std + self.mean, self.lo, self.hi)
        self.last_chunk = chunk
        return chunk

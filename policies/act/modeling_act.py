"""ACT (Zhao et al. 2023), scaled down for the twin: per-view CNN feature maps as tokens plus a state token and a latent
style token go through a transformer encoder; ``horizon`` learned queries decode the chunk (L1 loss). Training adds
ACT's CVAE encoder over the true chunk (KL weight 10); inference uses z = 0. The task enters as a learned embedding
of the instruction, one per instruction seen in training (``tasks`` in the config): the twin's four tasks share
scenes, so a policy without it cannot tell them apart — the compact stand-in for a language encoder."""

from __future__ import annotations

import torch
import torch.nn.functional as F
from diffusers import ConfigMixin, ModelMixin
from diffusers.configuration_utils import register_to_config
from torch import nn

from policies.act.configuration_act import ACTConfig
from policies.encoders import VisionEncoder, task_ids, view_tokens

__all__ = ["ACTModel"]


class ACTModel(ModelMixin, ConfigMixin):
    """The compact ACT; its settings and their defaults are ``ACTConfig``'s."""

    @register_to_config
    def __init__(
        self,
        action_dim: int = ACTConfig.action_dim,
        state_dim: int = ACTConfig.state_dim,
        horizon: int = ACTConfig.horizon,
        num_views: int = ACTConfig.num_views,
        image_size: int = ACTConfig.image_size,
        hidden: int = ACTConfig.hidden,
        layers: int = ACTConfig.layers,
        heads: int = ACTConfig.heads,
        latent_dim: int = ACTConfig.latent_dim,
        kl_weight: float = ACTConfig.kl_weight,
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
        tok = view_tokens(self.vision, images[:, :, -1:])[:, :, 0] + self.view_pos  # latest frame: [B, V, g·g, C]
        state_tok = self.state_in(state)[:, None]
        if self.task_in is not None:
            state_tok = state_tok + self.task_in(task_ids(task, B))[:, None]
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

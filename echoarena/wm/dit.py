"""IRASim-style latent video diffusion transformer with frame-level action conditioning ("Frame-Ada").

Shapes: latents ``x`` are ``[B, F, V, C, h, w]`` (frames, views, latent channels, latent height/width); actions are
``[B, F-k, action_dim]`` — action ``i`` conditions frame ``i + k``; frames ``0..k-1`` (``k = context_frames``, 1 in
IRASim) are the clean conditioning frames and get a learned *mask embedding* instead of an action. More than one
context frame (DIAMOND stacks 4, GameNGen gains 1 dB from 1 → 2) lets the model read motion, and lets an object the
last frame blurred be re-read from the one before.

How views are combined: each view is patchified on its own and gets a learned view embedding; the tokens of all
views of one frame form that frame's token set. Spatial attention runs over a frame's tokens (so views see each
other), temporal attention over the frames at one (view, patch) position. Blocks alternate spatial and temporal,
as in Latte/IRASim. Each frame's action embedding plus the timestep embedding drives the adaLN-Zero modulation of
that frame's tokens, so the conditioning is per frame, not pooled over the clip ("Video-Ada").

With ``concat_condition`` the conditioning latent is also concatenated channel-wise to every frame's latent before
patchifying (as Stable Video Diffusion conditions on its image): every token then holds the scene at its own place
in the clean frame, instead of having to fetch it through temporal attention. On the twin it drew the arm better but
let the small cubes fade sooner (README, "Seven ways to keep the cubes in view"), so the twin preset leaves it off.

With ``cond_noise_conditioning`` the model is also told how much Gaussian noise was added to its conditioning latent
(GameNGen's noise augmentation against autoregressive drift): in closed loop the conditioning frame is the model's own
last frame, with its errors, and a model trained on corrupted contexts, told their noise level, learns to repair them
instead of copying them into the next round. The level's embedding is added to every frame's conditioning vector.

``mlp_activation``: DiT's tanh-approximated GELU (the default, so checkpoints saved without the key keep it) or
the exact one, which PyTorch's CPU kernels evaluate faster (``benchmarks.dit_vs_irasim``, BENCHMARKS.md).

With ``anchor_condition`` the latent of the episode's *first* observation — the one real frame a closed-loop episode
has — is concatenated channel-wise to every frame as well (a one-frame memory, as Ctrl-World keeps history frames in
its context). The conditioning frame of a later round is the model's own output; where it has let an object the arm
never touched fade, the anchor still holds it in place, at that token's position. ``grown`` adds such inputs to a
trained model with zero weights, so the grown model starts out predicting exactly what the trained one did.

With ``map_channels`` > 0 every frame also carries end-effector maps (``echoarena.wm.ee_maps``: the commanded
tool-centre point drawn into each calibrated view, EnerVerse-AC's action maps), concatenated to its latent channels:
the action then reaches the tokens where the arm will be, rather than only through the per-frame adaLN vector.

With ``reproject_condition`` every predicted frame also carries, for the views whose camera rides on the arm, the
conditioning latent warped into that frame's camera pose through the table plane, and the warp's validity
(``echoarena.wm.reprojection``; C + 1 channels after the maps): where a table object will be seen from the moving
wrist is geometry, read off at its token instead of learnt from joint vectors.
"""

from __future__ import annotations

import torch
from diffusers import ConfigMixin, ModelMixin
from diffusers.configuration_utils import register_to_config
from diffusers.models.embeddings import TimestepEmbedding, Timesteps, get_1d_sincos_pos_embed_from_grid
from torch import nn

from echoarena.wm.fast_linear import Linear
from echoarena.wm.reprojection import warp_latent

__all__ = ["ActionDiT"]


def _sincos_2d(dim: int, h: int, w: int) -> torch.Tensor:
    """[h*w, dim] fixed 2-D sin-cos embedding (half the channels for rows, half for columns)."""
    gy, gx = torch.meshgrid(torch.arange(h, dtype=torch.float64), torch.arange(w, dtype=torch.float64), indexing="ij")
    ey = get_1d_sincos_pos_embed_from_grid(dim // 2, gy.reshape(-1), output_type="pt")
    ex = get_1d_sincos_pos_embed_from_grid(dim // 2, gx.reshape(-1), output_type="pt")
    return torch.cat([ey, ex], dim=1).float()


def _modulate(x: torch.Tensor, shift: torch.Tensor, scale: torch.Tensor, inplace: bool = False) -> torch.Tensor:
    """``x * (1 + scale) + shift``. Eager on a CPU each elementwise pass over the tokens costs about as much as a
    small matmul (``benchmarks.dit_vs_irasim``): ``inplace`` (inference, ``x`` a fresh LayerNorm output) overwrites
    ``x``, no new buffer; otherwise one ``addcmul`` pass, which autograd can differentiate."""
    return x.mul_(1 + scale).add_(shift) if inplace else torch.addcmul(shift, x, 1 + scale)


def _attention(q: torch.Tensor, k: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
    """Softmax attention written out: for the short sequences here (a frame's tokens, a position's 16 frames) two
    batched matmuls beat PyTorch's fused CPU kernel (``benchmarks.dit_vs_irasim``'s config, BENCHMARKS.md)."""
    w = torch.matmul(q, k.transpose(-2, -1)).mul_(q.shape[-1] ** -0.5)
    return torch.matmul(w.softmax(dim=-1), v)


class _Block(nn.Module):
    """One transformer block with adaLN-Zero; attends over axis ``-2`` of its [..., L, D] input."""

    def __init__(self, dim: int, heads: int, mlp_ratio: float, activation: str = "gelu_tanh"):
        super().__init__()
        self.heads, self.activation = heads, activation
        self.norm1 = nn.LayerNorm(dim, elementwise_affine=False, eps=1e-6)
        self.qkv = Linear(dim, 3 * dim)
        self.proj = Linear(dim, dim)
        self.norm2 = nn.LayerNorm(dim, elementwise_affine=False, eps=1e-6)
        hidden = int(dim * mlp_ratio)
        act = nn.GELU(approximate="tanh" if activation == "gelu_tanh" else "none")
        self.mlp = nn.Sequential(Linear(dim, hidden), act, Linear(hidden, dim))
        self.ada = nn.Sequential(nn.SiLU(), Linear(dim, 6 * dim))
        nn.init.zeros_(self.ada[1].weight)  # adaLN-Zero: every block starts as the identity
        nn.init.zeros_(self.ada[1].bias)

    def forward(self, x: torch.Tensor, c: torch.Tensor, over_frames: bool = False) -> torch.Tensor:
        """``x`` [B, F, N, D]: F frames of N tokens; attention runs over a frame's N tokens (spatial) or, with
        ``over_frames``, over the F frames at each token position (temporal). ``c`` [B, F, 1, D], each frame's
        conditioning: the modulation is computed per frame, then broadcast over its tokens. Everything but the
        attention is token-wise, so the temporal block needs no transposed copy of ``x``: only q, k, v are
        regrouped, as the attention's matmuls would copy them anyway. With gradients off (inference) the block
        works in place, ``x`` included: the caller passes a tensor it no longer needs (``t = block(t, …)``)."""
        inplace = not torch.is_grad_enabled()
        s1, sc1, g1, s2, sc2, g2 = self.ada(c).chunk(6, dim=-1)
        h = _modulate(self.norm1(x), s1, sc1, inplace)
        B, F, N, d = h.shape
        qkv = self.qkv(h).view(B, F, N, 3, self.heads, d // self.heads)
        if over_frames:  # [3, B, N, heads, F, dh]: sequences are token positions across frames
            q, k, v = qkv.permute(3, 0, 2, 4, 1, 5)
            a = _attention(q, k, v).permute(0, 3, 1, 2, 4).reshape(B, F, N, d)
        else:  # [3, B, F, heads, N, dh]: sequences are frames
            q, k, v = qkv.permute(3, 0, 1, 4, 2, 5)
            a = _attention(q, k, v).transpose(2, 3).reshape(B, F, N, d)
        if inplace:  # the same sums without a new buffer for each: x += g1 * proj(a); x += g2 * mlp(…)
            x = x.addcmul_(g1, self.proj(a))
            fc1, _, fc2 = self.mlp
            hidden = fc1(_modulate(self.norm2(x), s2, sc2, inplace=True))
            gelu = torch.ops.aten.gelu_(hidden, approximate="tanh" if self.activation == "gelu_tanh" else "none")
            return x.addcmul_(g2, fc2(gelu))
        x = torch.addcmul(x, g1, self.proj(a))  # x + g1 * proj(a), one pass
        return torch.addcmul(x, g2, self.mlp(_modulate(self.norm2(x), s2, sc2)))


class ActionDiT(ModelMixin, ConfigMixin):
    """Latent video DiT conditioned per frame on an action vector (see the module docstring for the shapes)."""

    @register_to_config
    def __init__(
        self,
        in_channels: int = 4,
        latent_height: int = 12,
        latent_width: int = 12,
        num_views: int = 2,
        num_frames: int = 16,
        patch_size: int = 2,
        hidden_size: int = 256,
        depth: int = 8,
        num_heads: int = 4,
        mlp_ratio: float = 4.0,
        action_dim: int = 8,
        learn_sigma: bool = False,
        concat_condition: bool = False,
        cond_noise_conditioning: bool = False,
        anchor_condition: bool = False,
        mlp_activation: str = "gelu_tanh",
        context_frames: int = 1,
        map_channels: int = 0,
        reproject_condition: bool = False,
    ):
        super().__init__()
        if not 1 <= context_frames < num_frames:
            raise ValueError(f"context_frames {context_frames}: must be at least 1 and below num_frames {num_frames}")
        if mlp_activation not in ("gelu_tanh", "gelu"):
            raise ValueError(f"mlp_activation {mlp_activation!r}: choose 'gelu_tanh' (DiT's, the default) or 'gelu'")
        if latent_height % patch_size or latent_width % patch_size:
            raise ValueError(f"latent size {latent_height}x{latent_width} is not divisible by patch {patch_size}")
        if hidden_size % num_heads or hidden_size % 4:
            raise ValueError(f"hidden_size {hidden_size} must be divisible by num_heads {num_heads} and by 4")
        p = patch_size
        self.gh, self.gw = latent_height // p, latent_width // p
        self.out_channels = in_channels * (2 if learn_sigma else 1)
        extra = map_channels + (in_channels + 1 if reproject_condition else 0)
        self.patch = Linear((in_channels * self.input_groups + extra) * p * p, hidden_size)
        self.register_buffer("pos_space", _sincos_2d(hidden_size, self.gh, self.gw), persistent=False)
        t_pos = get_1d_sincos_pos_embed_from_grid(hidden_size, torch.arange(num_frames, dtype=torch.float64), "pt")
        self.register_buffer("pos_time", t_pos.float(), persistent=False)
        self.view_embed = nn.Parameter(torch.zeros(num_views, hidden_size))
        nn.init.normal_(self.view_embed, std=0.02)
        self.t_proj = Timesteps(256, flip_sin_to_cos=True, downscale_freq_shift=0)
        self.t_embed = TimestepEmbedding(256, hidden_size)
        self.action_embed = nn.Sequential(Linear(action_dim, hidden_size), nn.SiLU(), Linear(hidden_size, hidden_size))
        self.mask_embed = nn.Parameter(torch.zeros(hidden_size))  # stands in for the conditioning frame's action
        if cond_noise_conditioning:  # the conditioning latent's noise std, embedded like a timestep (×1000)
            self.cond_level_embed = TimestepEmbedding(256, hidden_size)
            nn.init.zeros_(self.cond_level_embed.linear_2.weight)  # starts as no input: a DiT grown from one
            nn.init.zeros_(self.cond_level_embed.linear_2.bias)  # without it predicts what that one did
        self.blocks = nn.ModuleList([_Block(hidden_size, num_heads, mlp_ratio, mlp_activation) for _ in range(depth)])
        self.final_norm = nn.LayerNorm(hidden_size, elementwise_affine=False, eps=1e-6)
        self.final_ada = nn.Sequential(nn.SiLU(), Linear(hidden_size, 2 * hidden_size))
        self.final = Linear(hidden_size, p * p * self.out_channels)
        for m in (self.final_ada[1], self.final):
            nn.init.zeros_(m.weight)
            nn.init.zeros_(m.bias)

    @property
    def context_frames(self) -> int:
        """Clean conditioning frames at the start of every clip (1 for checkpoints saved without the key)."""
        return int(self.config.get("context_frames", 1))

    @property
    def map_channels(self) -> int:
        """Channels of per-frame end-effector maps each token also reads (0: none; ``echoarena.wm.ee_maps``)."""
        return int(self.config.get("map_channels", 0))

    @property
    def reprojects(self) -> bool:
        """Whether tokens also read the conditioning latent reprojected into each frame's camera pose."""
        return bool(self.config.get("reproject_condition", False))

    @property
    def input_groups(self) -> int:
        """Latents a token is patchified from: the frame itself, then the conditioning latent, then the anchor."""
        return 1 + int(self.config.concat_condition) + int(self.config.get("anchor_condition", False))

    def _input_blocks(self) -> tuple[int, int, int]:
        """Channels of the patch input's blocks, in order: the latent groups, the per-frame maps, the reprojection."""
        C = self.config.in_channels
        return C * self.input_groups, self.map_channels, (C + 1 if self.reprojects else 0)

    def grown(self, **flags: bool) -> ActionDiT:
        """A copy with extra conditioning inputs switched on (``anchor_condition=True``, ``cond_noise_conditioning=
        True``, ``reproject_condition=True``, more ``map_channels`` — maps of another kind after the ones it reads —
        or a wider ``action_dim`` whose extra channels come after the old ones: the chunk start's features of
        ``--state-conditioning``) whose new weights are zero: it predicts exactly what this model does until it is
        trained further."""
        allowed = {"anchor_condition", "cond_noise_conditioning", "map_channels", "action_dim", "reproject_condition"}
        if set(flags) - allowed:
            raise ValueError(f"grown: only {sorted(allowed)} can be added to a trained DiT, got {sorted(flags)}")
        if flags.get("action_dim", self.config.action_dim) < self.config.action_dim:
            raise ValueError(f"grown: action_dim can only grow (from {self.config.action_dim})")
        if flags.get("map_channels", self.map_channels) < self.map_channels:
            raise ValueError(f"grown: map_channels can only grow (from {self.map_channels}): maps cannot be dropped")
        kw = {k: v for k, v in self.config.items() if not k.startswith("_")}
        new = ActionDiT(**dict(kw, **flags))
        state = dict(self.state_dict())
        fresh = new.state_dict()
        # Patch input columns, channel-major: each input's block keeps its place in the order (latent groups, maps,
        # reprojection) and its old channels first; what is new within or between the blocks reads zero weights.
        pp = self.config.patch_size**2
        old_w, w = state["patch.weight"], torch.zeros_like(fresh["patch.weight"])
        o = n = 0
        for oc, nc in zip(self._input_blocks(), new._input_blocks(), strict=True):
            w[:, n * pp : (n + oc) * pp] = old_w[:, o * pp : (o + oc) * pp]
            o, n = o + oc, n + nc
        state["patch.weight"] = w
        old_a, new_a = state["action_embed.0.weight"], fresh["action_embed.0.weight"]
        if old_a.shape != new_a.shape:  # the chunk start's features come after the frame's: zeros
            a = torch.zeros_like(new_a)
            a[:, : old_a.shape[1]] = old_a
            state["action_embed.0.weight"] = a
        missing, unexpected = new.load_state_dict(state, strict=False)
        if unexpected or any(not k.startswith("cond_level_embed.") for k in missing):
            raise RuntimeError(f"grown: unexpected state mismatch (missing {missing}, unexpected {unexpected})")
        return new if self.dtype == new.dtype else new.to(self.dtype)

    def reembedded(self, action_dim: int) -> ActionDiT:
        """A copy that reads actions of another interface (``action_dim`` channels): every weight kept but the action
        MLP's input layer, whose weights start at zero (its bias kept), so the copy starts as this model shown its
        mean action and learns the new interface's actions from there; the video layers carry over."""
        kw = {k: v for k, v in self.config.items() if not k.startswith("_")}
        new = ActionDiT(**dict(kw, action_dim=int(action_dim)))
        state = dict(self.state_dict())
        state["action_embed.0.weight"] = torch.zeros_like(new.state_dict()["action_embed.0.weight"])
        new.load_state_dict(state)
        return new if self.dtype == new.dtype else new.to(self.dtype)

    def frame_conditioning(
        self, timestep: torch.Tensor, actions: torch.Tensor, cond_level: torch.Tensor | None = None
    ) -> torch.Tensor:
        """[B, F, D]: timestep embedding + (mask embedding for the k context frames, action embedding for the others),
        plus the conditioning latent's noise-level embedding when the model has one (level 0 when none is given)."""
        B = actions.shape[0]
        t = self.t_embed(self.t_proj(timestep.reshape(-1).expand(B)).to(actions.dtype))
        if self.config.cond_noise_conditioning:
            level = torch.zeros(B, device=actions.device) if cond_level is None else cond_level.reshape(-1).expand(B)
            t = t + self.cond_level_embed(self.t_proj(level.float() * 1000).to(actions.dtype))
        a = self.action_embed(actions)
        k = self.context_frames
        frame = torch.cat([self.mask_embed.expand(B, k, -1).to(a.dtype), a], dim=1)
        return frame + t[:, None, :]

    def forward(
        self,
        x: torch.Tensor,
        timestep: torch.Tensor,
        actions: torch.Tensor,
        cond_level: torch.Tensor | None = None,
        anchor: torch.Tensor | None = None,
        maps: torch.Tensor | None = None,
        reproject: torch.Tensor | None = None,
        reproject_source: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """``cond_level`` [B] or scalar: the std of the noise added to the conditioning latent(s); only a model built
        with ``cond_noise_conditioning`` takes one that is not zero. ``anchor`` [B, V, C, h, w]: the episode's first
        latent, required by (and only by) a model built with ``anchor_condition``. ``maps`` [B, F, V, map_channels,
        h, w]: every frame's end-effector maps, required by (and only by) a model built with ``map_channels`` > 0.
        ``reproject`` [B, F, V, h, w, 2]: each frame's grid_sample coordinates into the last context frame
        (``Reprojector.grids``; outside [-1, 1] where there is none), required by (and only by) a model built with
        ``reproject_condition``. ``reproject_source`` [B, V, C, h, w]: the latent those grids sample instead of the
        last context frame (an earlier real observation, the grids made from its camera pose)."""
        cfg = self.config
        has_anchor = bool(cfg.get("anchor_condition", False))
        if has_anchor != (anchor is not None):
            raise ValueError(
                "anchor: this DiT was built with anchor_condition=True and needs the episode's first latent "
                "[B, V, C, h, w]"
                if has_anchor
                else "anchor: this DiT has no anchor input (anchor_condition=False); pass none"
            )
        if cond_level is not None and not cfg.cond_noise_conditioning and bool((cond_level != 0).any()):
            raise ValueError(
                "cond_level: this DiT was not trained on noised conditioning frames (cond_noise_conditioning=False); "
                "pass no level, or use a model trained with `echoarena train --cond-noise`"
            )
        B, Fr, V, C, h, w = x.shape
        if (V, C, h, w) != (cfg.num_views, cfg.in_channels, cfg.latent_height, cfg.latent_width) or Fr > cfg.num_frames:
            raise ValueError(
                f"latents: expected [B, ≤{cfg.num_frames}, {cfg.num_views}, {cfg.in_channels}, {cfg.latent_height}, "
                f"{cfg.latent_width}], got {list(x.shape)}"
            )
        k = self.context_frames
        if Fr <= k:
            raise ValueError(f"latents: {Fr} frames; this DiT reads {k} context frame(s) and predicts the ones after")
        if actions.shape != (B, Fr - k, cfg.action_dim):
            raise ValueError(f"actions: expected [{B}, {Fr - k}, {cfg.action_dim}], got {list(actions.shape)}")
        p, gh, gw, D = cfg.patch_size, self.gh, self.gw, cfg.hidden_size
        if anchor is not None and anchor.shape != (B, V, C, h, w):
            raise ValueError(f"anchor: expected [{B}, {V}, {C}, {h}, {w}], got {list(anchor.shape)}")
        M = self.map_channels
        if (M > 0) != (maps is not None):
            raise ValueError(
                f"maps: this DiT reads {M} end-effector map channels per frame; pass maps [B, F, V, {M}, h, w]"
                if M
                else "maps: this DiT has no end-effector map input (map_channels=0); pass none"
            )
        if maps is not None and maps.shape != (B, Fr, V, M, h, w):
            raise ValueError(f"maps: expected [{B}, {Fr}, {V}, {M}, {h}, {w}], got {list(maps.shape)}")
        if self.reprojects != (reproject is not None):
            raise ValueError(
                f"reproject: this DiT reads the conditioning latent reprojected per frame; pass grids [B, F, V, {h}, "
                f"{w}, 2] (Reprojector.grids)"
                if self.reprojects
                else "reproject: this DiT has no reprojection input (reproject_condition=False); pass none"
            )
        if reproject is not None and reproject.shape != (B, Fr, V, h, w, 2):
            raise ValueError(f"reproject: expected [{B}, {Fr}, {V}, {h}, {w}, 2], got {list(reproject.shape)}")
        if reproject_source is not None and (reproject is None or reproject_source.shape != (B, V, C, h, w)):
            raise ValueError(
                f"reproject_source: expected [{B}, {V}, {C}, {h}, {w}] beside reproject grids, got "
                f"{list(reproject_source.shape)}" + ("" if reproject is not None else " and no grids")
            )
        groups = [x]
        if cfg.concat_condition:  # every frame also carries the (last) clean conditioning latent
            groups.append(x[:, k - 1 : k].expand_as(x))
        if anchor is not None:  # … and the episode's first latent
            groups.append(anchor[:, None].to(x.dtype).expand_as(x))
        C = len(groups) * C
        if maps is not None:  # … and the end-effector maps
            groups.append(maps.to(x.dtype))
            C += M
        if reproject is not None:  # … and the last context latent warped into each frame's pose (columns last)
            source = x[:, k - 1] if reproject_source is None else reproject_source.to(x.dtype)
            groups.append(warp_latent(source, reproject))
            C += cfg.in_channels + 1
        if len(groups) > 1:  # [B, F, V, groups*C (+ maps), h, w]
            x = torch.cat(groups, dim=3)
        # Patchify: [B, F, V, C, h, w] → tokens [B, F, V*gh*gw, D]
        t = x.reshape(B, Fr, V, C, gh, p, gw, p).permute(0, 1, 2, 4, 6, 3, 5, 7).reshape(B, Fr, V, gh * gw, C * p * p)
        t = self.patch(t) + self.pos_space + self.view_embed[None, None, :, None, :]
        t = t + self.pos_time[:Fr][None, :, None, None, :]
        N = V * gh * gw
        t = t.reshape(B, Fr, N, D)
        c = self.frame_conditioning(timestep, actions, cond_level)  # [B, F, D]
        for i, blk in enumerate(self.blocks):  # spatial, temporal, spatial, …; each frame's conditioning [B, F, 1, D]
            t = blk(t, c[:, :, None], over_frames=i % 2 == 1)
        shift, scale = self.final_ada(c).chunk(2, dim=-1)
        t = self.final(_modulate(self.final_norm(t), shift[:, :, None], scale[:, :, None]))
        out = t.reshape(B, Fr, V, gh, gw, self.out_channels, p, p).permute(0, 1, 2, 5, 3, 6, 4, 7)
        return out.reshape(B, Fr, V, self.out_channels, h, w)

    def flops_per_sample(self, frames: int | None = None) -> float:
        """Forward FLOPs of one clip (2 per multiply-add; attention and linear layers), for GFLOP/s reports."""
        cfg = self.config
        Fr = frames or cfg.num_frames
        N = cfg.num_views * self.gh * self.gw
        D, L = cfg.hidden_size, Fr * N
        hidden = int(D * cfg.mlp_ratio)
        linear = L * (3 * D * D + D * D + 2 * D * hidden)
        attn_spatial = 2 * Fr * N * N * D
        attn_temporal = 2 * N * Fr * Fr * D
        per_block_attn = [attn_spatial if i % 2 == 0 else attn_temporal for i in range(cfg.depth)]
        extra = self.map_channels + (cfg.in_channels + 1 if self.reprojects else 0)
        patch_io = L * D * cfg.patch_size**2 * (cfg.in_channels * (self.input_groups + 1) + extra)
        return 2.0 * (cfg.depth * linear + sum(per_block_attn) + patch_io)

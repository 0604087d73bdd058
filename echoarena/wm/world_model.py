"""The world model at inference: joint chunks in, predicted camera frames out, round after round.

``WorldModel.from_pretrained(folder)`` loads what ``echoarena train`` exports (VAE, DiT, DDPM config, action
interface). A *round* takes the current conditioning latent of each episode and 15 joint targets and samples 15
new latent frames with a few-step solver (DDIM or DPM-Solver++, built from the training DDPM's config — any diffusers
scheduler class can be passed instead); the conditioning frame is re-imposed after every solver step. The last
generated latent conditions the next round, so rounds chain without a decode/encode trip. Frames are decoded only
where asked (all of them for logging, or only the last few that a policy looks at). A model trained with
``--anchor`` also reads each episode's first latent, kept in its ``EpisodeState`` from ``start`` to the end.
Decoded frames keep the first observation's own detail where they have not changed from it (``detail_carry``).

Every episode owns its noise generator, so an episode's frames depend on its seed, not on which other episodes
share its batch.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
from diffusers import DDPMScheduler, SchedulerMixin

from echoarena import robots
from echoarena.chunks import ActionChunk
from echoarena.wm.detail_carry import DEFAULT_DETAIL_CARRY, carry_detail, check_detail_carry
from echoarena.wm.dit import ActionDiT
from echoarena.wm.interfaces import ActionInterface
from echoarena.wm.model_files import MODEL_FORMAT, default_model_path, model_folder
from echoarena.wm.sampling import DEFAULT_SAMPLER, DEFAULT_STEPS, SAMPLERS, denoise, make_sampler
from echoarena.wm.vae import FrameCodec

__all__ = [
    "WorldModel",
    "EpisodeState",
    "RoundResult",
    "make_sampler",
    "SAMPLERS",
    "default_model_path",
    "REPROJECT_FROM",
]

# what a reprojecting model's warp samples each round: the round's conditioning latent (training's), or the episode's
# first observation (``WorldModel.with_reproject_from``)
REPROJECT_FROM = ("round", "first")


@dataclass
class EpisodeState:
    """What the world model carries between rounds of one episode."""

    latent: torch.Tensor  # [V, C, h, w] the conditioning latent of the next round
    joints: np.ndarray  # [A] the joint targets the next chunk starts from
    generator: torch.Generator
    rounds: int = 0
    anchor: torch.Tensor | None = None  # [V, C, h, w] the first observation's latent (models with an anchor input)
    # [k-1, V, C, h, w] the latents before ``latent`` (oldest first) for a model with k > 1 context frames; an episode
    # starts with its first latent repeated, as it knows nothing earlier
    history: torch.Tensor | None = None
    # the first observation uint8 [V, H, W, 3] and its codec round trip, for ``WorldModel.detail_carry`` (None: off
    # when the episode started)
    first: np.ndarray | None = None
    first_decoded: np.ndarray | None = None
    # the first observation's latent and the joints it was seen from, for ``WorldModel.reproject_from == "first"``
    first_latent: torch.Tensor | None = None
    first_joints: np.ndarray | None = None

    def context(self) -> torch.Tensor:
        """The next round's conditioning latents [k, V, C, h, w] (k = 1 without history)."""
        return self.latent[None] if self.history is None else torch.cat([self.history, self.latent[None]])


@dataclass
class RoundResult:
    frames: np.ndarray | None  # uint8 [B, n_decoded, V, H, W, 3] (the last n_decoded of the round's frames)
    latents: torch.Tensor  # [B, 15, V, C, h, w]
    ee_poses: np.ndarray | None  # [H, arms, 4, 4] FK of the commanded joints (None when step(fk=False))
    timings: dict = field(default_factory=dict)


class WorldModel:
    def __init__(self, dit: ActionDiT, codec: FrameCodec, meta: dict, train_scheduler: dict, path: str = ""):
        if meta.get("format") != MODEL_FORMAT:
            raise ValueError(f"{path}: not an EchoArena world model (format {meta.get('format')!r})")
        self.dit = dit.eval().requires_grad_(False)
        self.codec = codec
        self.meta = meta
        self.path = path
        # A model carries the description of a robot the registry does not know (its kinematic file in robot/).
        self.embodiment = (
            robots.Embodiment.from_dict(meta["robot"], path) if meta.get("robot") else robots.get(meta["embodiment"])
        )
        self.cameras: list[str] = list(meta["cameras"])
        self.image_size = tuple(meta["image_size"])
        self.interface = ActionInterface.from_dict(meta["interface"], self.embodiment)
        self.train_scheduler = dict(train_scheduler)
        self.context_frames = int(self.dit.config.get("context_frames", 1))
        self.round_len = int(meta["num_frames"]) - self.context_frames
        self.residual = bool(meta.get("objective", {}).get("residual", False))
        self.mapper = None  # per-frame maps of the commanded joints (end-effector, robot), for a model that reads them
        if int(self.dit.config.get("map_channels", 0)):
            self.mapper = self._frame_maps(meta)
        self.reprojector = None  # the context latent warped into each frame's wrist pose, for a model that reads it
        if self.dit.config.get("reproject_condition", False):
            from echoarena.wm.reprojection import Reprojector

            c = self.dit.config
            self.reprojector = Reprojector(
                self.embodiment,
                meta["reprojection"]["mounts"],
                self.cameras,
                self.image_size,
                (c.latent_height, c.latent_width),
                self.interface.kinematics,
            )
        self.reproject_from = "round"
        self._forward = self.dit  # the DiT call the sampler makes; compile() and with_precision() rewire it
        self._compiled = None
        self.precision = "fp32"
        self.detail_carry = DEFAULT_DETAIL_CARRY

    def _frame_maps(self, meta: dict):
        """The map input the DiT was trained with, in its order: end-effector maps, then robot maps."""
        from echoarena.wm.ee_maps import EEMapper
        from echoarena.wm.robot_maps import RobotMapper, StackedMaps

        c = self.dit.config
        latent = (c.latent_height, c.latent_width)
        parts = []
        if meta.get("ee_maps") or not meta.get("robot_maps"):  # (models before robot maps: the maps were EE maps)
            calib, kin = meta["ee_maps"]["calibration"], self.interface.kinematics
            parts.append(EEMapper(self.embodiment, calib, self.cameras, self.image_size, latent, kin))
        if meta.get("robot_maps"):
            rig = meta["robot_maps"]
            parts.append(
                RobotMapper(
                    self.embodiment,
                    rig["calibration"],
                    rig["mounts"],
                    self.cameras,
                    self.image_size,
                    latent,
                    self.interface.kinematics,
                )
            )
        maps = parts[0] if len(parts) == 1 else StackedMaps(parts)
        if maps.channels != int(c.map_channels):
            raise ValueError(
                f"{self.path}: its DiT reads {c.map_channels} map channels, its echoarena.json describes "
                f"{maps.channels}; the export is inconsistent — export it again"
            )
        return maps

    def compile(self) -> WorldModel:
        """Compile the DiT forward with ``torch.compile`` (inductor; a C++ compiler must be installed): on this 2-core
        CPU faster at large batches (BENCHMARKS.md has the ratio), for tens of seconds of compiling at the first
        call and at each new batch size: worth it for a long leaderboard, not for a few rounds. Outputs equal eager
        ones to ~1e-5."""
        import torch._dynamo

        torch._dynamo.config.cache_size_limit = max(torch._dynamo.config.cache_size_limit, 32)
        self._compiled = torch.compile(self.dit, dynamic=False)
        self._wire_forward()
        return self

    def with_precision(self, precision: str) -> WorldModel:
        """``"bf16"``: the DiT's forward and the codec's convolutions in bfloat16 under CPU autocast, weights and
        every output float32 (``echoarena.wm.precision``): about twice as fast on a CPU with AMX, frames within
        bfloat16's rounding of float32's. ``"fp32"``: as loaded."""
        from echoarena.wm.precision import check_precision

        self.precision = check_precision(precision)
        self.codec.precision = precision
        self._wire_forward()
        return self

    def with_reproject_from(self, source: str) -> WorldModel:
        """Which latent a reprojecting model's warp samples in every round: ``"round"`` (the round's conditioning
        latent, as in training: after the first round the model's own last frame) or ``"first"`` (the episode's
        first observation, a real frame, warped from the pose it was seen from; the same in the first round)."""
        if source not in REPROJECT_FROM:
            raise ValueError(f"reproject_from {source!r}: choose one of {', '.join(REPROJECT_FROM)}")
        if source != "round" and self.reprojector is None:
            raise ValueError(f"reproject_from {source!r}: {self.path or 'this model'} reads no reprojected context")
        self.reproject_from = source
        return self

    def with_detail_carry(self, threshold: float) -> WorldModel:
        """Decoded frames get the first observation's residual where they still match its codec round trip, faded
        out by a difference of ``threshold`` × 255 (``echoarena.wm.detail_carry``); 0 decodes the latents as they are.
        Latents, and so every later round, are the same either way."""
        self.detail_carry = check_detail_carry(threshold)
        return self

    def _wire_forward(self) -> None:
        from echoarena.wm.precision import bf16_forward

        net = self._compiled if self._compiled is not None else self.dit
        self._forward = bf16_forward(net) if self.precision == "bf16" else net

    @classmethod
    def from_pretrained(
        cls, path: str | Path | None = None, dtype: torch.dtype = torch.float32, interface: str | None = None
    ) -> WorldModel:
        """Load an exported model (or a run folder's ``model/``); ``interface`` refuses a model of another one."""
        path = model_folder(path)
        if not (path / "echoarena.json").is_file():
            raise FileNotFoundError(
                f"--model {path}: no world model there (expected echoarena.json); "
                "pass a folder written by `echoarena train` (its OUT/model)"
            )
        meta = json.loads((path / "echoarena.json").read_text())
        if interface and meta.get("interface", {}).get("name") != interface:
            raise ValueError(
                f"--model {path} is a {meta.get('interface', {}).get('name')!r} model; this run "
                f"expects the {interface!r} interface"
            )
        dit = ActionDiT.from_pretrained(path / "dit", torch_dtype=dtype, low_cpu_mem_usage=False)
        codec = FrameCodec.from_pretrained(path / "vae")
        sched = DDPMScheduler.from_pretrained(path / "scheduler").config
        return cls(dit, codec, meta, sched, str(path))

    @property
    def interface_name(self) -> str:
        return self.interface.name

    # -- episodes ---------------------------------------------------------------------------------------------
    def _frames_to_views(self, frames: dict[str, np.ndarray] | np.ndarray, field_name: str) -> np.ndarray:
        """Conditioning images as {camera: uint8 [H, W, 3]} or an array [V, H, W, 3] → [V, H, W, 3] in model order."""
        H, W = self.image_size
        if isinstance(frames, dict):
            missing = [c for c in self.cameras if c not in frames]
            if missing:
                raise ValueError(f"{field_name}: missing view(s) {missing}; this model needs {self.cameras}")
            arr = np.stack([np.asarray(frames[c]) for c in self.cameras])
        else:
            arr = np.asarray(frames)
        if arr.shape != (len(self.cameras), H, W, 3) or arr.dtype != np.uint8:
            raise ValueError(
                f"{field_name}: expected uint8 [{len(self.cameras)}, {H}, {W}, 3] "
                f"(views {self.cameras}), got {arr.dtype} {list(arr.shape)}"
            )
        return arr

    def start(
        self, frames: list, joints: list | np.ndarray, seeds: list[int], recorded: bool = False
    ) -> list[EpisodeState]:
        """Begin episodes from their first observation (one per episode) and measured joints ``[A]`` each.
        ``recorded``: the joints come from a dataset, so they are checked for shape and finiteness, not limits."""
        if not (len(frames) == len(joints) == len(seeds)):
            raise ValueError(f"start: {len(frames)} observations, {len(joints)} joint states, {len(seeds)} seeds")
        views = np.stack([self._frames_to_views(f, f"frames[{i}]") for i, f in enumerate(frames)])
        B, V = views.shape[:2]
        lat = self.codec.encode(views.reshape(B * V, *views.shape[2:])).reshape(B, V, *self._latent_shape())
        # the round trip of the first frames, where decoded frames take back the detail the codec loses in them
        decoded = (
            self.codec.decode(lat.reshape(B * V, *lat.shape[2:])).reshape(views.shape) if self.detail_carry else None
        )
        states = []
        for b in range(B):
            j = self.embodiment.check_actions(joints[b], f"joints[{b}]", limits=not recorded)[0]
            anchor = lat[b].clone() if self.has_anchor else None
            k = self.context_frames
            history = lat[b][None].repeat(k - 1, 1, 1, 1, 1) if k > 1 else None
            gen = torch.Generator().manual_seed(int(seeds[b]))
            carry = {} if decoded is None else {"first": views[b].copy(), "first_decoded": decoded[b]}
            if self.reprojector is not None:
                carry |= {"first_latent": lat[b].clone(), "first_joints": j.copy()}
            states.append(EpisodeState(lat[b], j, gen, anchor=anchor, history=history, **carry))
        return states

    @property
    def has_anchor(self) -> bool:
        """Whether the DiT reads the episode's first latent beside its conditioning frame (``anchor_condition``)."""
        return bool(self.dit.config.get("anchor_condition", False))

    def _latent_shape(self) -> tuple[int, int, int]:
        c = self.dit.config
        return c.in_channels, c.latent_height, c.latent_width

    @torch.no_grad()
    def sample_latents(
        self,
        cond: torch.Tensor,
        features: torch.Tensor,
        generators: list[torch.Generator],
        steps: int = DEFAULT_STEPS,
        sampler: str | SchedulerMixin = DEFAULT_SAMPLER,
        strength: float = 1.0,
        cond_noise_level: float = 0.0,
        anchor: torch.Tensor | None = None,
        maps: torch.Tensor | None = None,
        reproject: torch.Tensor | None = None,
        reproject_source: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """``cond`` [B, V, C, h, w] (or [B, k, V, C, h, w], the last k latents, for a model with k context frames),
        ``features`` [B, R, dim] → sampled latents [B, R, V, C, h, w] (R = ``round_len``); ``anchor`` [B, V, C, h, w],
        the episodes' first latents, for a model with an anchor input (``has_anchor``); ``maps`` [B, R, V, M, h, w],
        the end-effector maps of the round's commanded joints, for a model that reads them (``mapper``);
        ``reproject`` [B, R, V, h, w, 2], each frame's warp into the conditioning frame (``reprojector``), or into
        ``reproject_source`` [B, V, C, h, w] where given (``reproject_from == "first"``).

        ``cond_noise_level`` > 0 (a model trained with ``--cond-noise``): noise of that std is added to the
        conditioning latent and the DiT is told so — it then treats the context as something to repair.

        ``strength`` < 1 starts from the "nothing moves" prediction (every frame = the conditioning frame) noised to
        that fraction of the schedule instead of from pure noise, and runs the last ``int(steps * strength)`` of the
        ``steps`` solver steps — diffusers' img2img convention (SDEdit). Where the model is unsure, a sample then
        stays near the conditioning frame instead of its blurred mean."""
        if steps < 1:
            raise ValueError(f"steps must be at least 1, got {steps}")
        if self.has_anchor and anchor is None:  # (before any noise is drawn from the episodes' generators)
            raise ValueError(f"{self.path or 'this model'} reads the episode's first latent: pass anchor")
        if (self.mapper is not None) != (maps is not None):
            raise ValueError(
                f"{self.path or 'this model'} reads end-effector maps: pass maps (WorldModel.step makes them)"
                if self.mapper is not None
                else "maps: this model has no end-effector map input"
            )
        if (self.reprojector is not None) != (reproject is not None):
            raise ValueError(
                f"{self.path or 'this model'} reads reprojected context: pass reproject (WorldModel.step makes it)"
                if self.reprojector is not None
                else "reproject: this model has no reprojection input"
            )
        if not 0.0 < strength <= 1.0:
            raise ValueError(f"strength must lie in (0, 1] (1 = from pure noise), got {strength:g}")
        sched = make_sampler(sampler, self.train_scheduler)
        sched.set_timesteps(steps)
        timesteps = sched.timesteps
        if strength < 1.0:
            run = int(steps * strength)
            if run < 1:
                raise ValueError(
                    f"strength {strength:g} × steps {steps} leaves no solver step: raise steps to at least "
                    f"{int(np.ceil(1 / strength))}"
                )
            timesteps = timesteps[steps - run :]
            if hasattr(sched, "set_begin_index"):
                sched.set_begin_index(steps - run)
        if cond_noise_level and not self.dit.config.get("cond_noise_conditioning", False):
            raise ValueError(
                f"cond_noise_level {cond_noise_level:g}: {self.path or 'this model'} was not trained on noised "
                "conditioning frames; use 0, or a model trained with `echoarena train --cond-noise`"
            )
        if not (np.isfinite(cond_noise_level) and cond_noise_level >= 0):
            raise ValueError(f"cond_noise_level must be a finite std ≥ 0, got {cond_noise_level:g}")
        if cond.dim() == 5:
            cond = cond[:, None]
        k = self.context_frames
        if cond.shape[1] != k:
            raise ValueError(f"cond: this model reads {k} context latent(s) per episode, got {cond.shape[1]}")
        B, R = features.shape[:2]
        shape = (R + k, *cond.shape[2:])
        dtype = self.dit.dtype
        x = torch.stack([torch.randn(shape, generator=g) for g in generators]).to(dtype)
        cond = cond.to(dtype)
        level = None
        if cond_noise_level:
            noise = torch.stack([torch.randn(cond.shape[1:], generator=g) for g in generators]).to(dtype)
            cond = cond + cond_noise_level * noise
            level = torch.full((B,), float(cond_noise_level))
        if strength < 1.0:  # the repeat-the-conditioning-frame prediction (zero in residual space), noised
            still = torch.zeros_like(x) if self.residual else cond[:, -1:].expand_as(x).clone()
            x = sched.add_noise(still, x, timesteps[:1].expand(B))
        if maps is not None:  # the context frames get none (they show the arm already), as in training
            maps = torch.cat([torch.zeros((B, k, *maps.shape[2:]), dtype=dtype), maps.to(dtype)], dim=1)
        if reproject is not None:  # nor a warp, as in training
            from echoarena.wm.reprojection import OUTSIDE

            none = torch.full((B, k, *reproject.shape[2:]), OUTSIDE, dtype=reproject.dtype)
            reproject = torch.cat([none, reproject], dim=1)
        x = denoise(
            self._forward,
            sched,
            timesteps,
            x,
            cond,
            features.to(dtype),
            level,
            anchor.to(dtype) if self.has_anchor else None,
            generators,
            maps,
            reproject,
            None if reproject_source is None else reproject_source.to(dtype),
        )
        out = x[:, k:].float()
        return out + cond[:, -1:].float() if self.residual else out

    def step(
        self,
        states: list[EpisodeState],
        chunks: list[np.ndarray | ActionChunk] | np.ndarray,
        steps: int = DEFAULT_STEPS,
        sampler: str | SchedulerMixin = DEFAULT_SAMPLER,
        decode_last: int | None = None,
        fk: bool = True,
        decode: list[np.ndarray] | None = None,
        strength: float = 1.0,
        cond_noise_level: float = 0.0,
    ) -> list[RoundResult]:
        """Advance each episode by its joint chunk ``[H, A]`` (any H ≥ 1: rounds of 15, the last padded by holding
        the final target and trimmed). Returns per episode the frames for its whole chunk (decoded: all, only the
        last ``decode_last``, or where ``decode[b]`` (bool [H]) is True), its latents and the FK end-effector poses
        of the commanded joints (``fk=False``: None, for a caller that has no use for them; None too for a robot
        without a kinematic model). Decoding is most of a round's cost on a CPU and does not touch the latents, so
        what is not decoded changes nothing that follows.

        Arrays are validated against the embodiment; ``ActionChunk``s were validated where they came in and are
        trusted. Each chunk's forward kinematics runs once (``ActionChunk`` caches it) for the interface features,
        the end-effector maps and ``ee_poses`` alike."""
        import time

        if len(chunks) != len(states):
            raise ValueError(f"step: {len(chunks)} action chunks for {len(states)} episodes")
        if decode is not None and (
            len(decode) != len(chunks) or any(len(m) != len(c) for m, c in zip(decode, chunks, strict=False))
        ):
            raise ValueError("step: decode needs one bool mask per episode, as long as its chunk")
        emb = self.embodiment
        checked = [ActionChunk.check(c, emb, f"actions[{i}]") for i, c in enumerate(chunks)]
        chunks = [c.actions for c in checked]
        task_space = self.interface.name != "joint"
        R = self.round_len
        n_rounds = [int(np.ceil(len(c) / R)) for c in chunks]
        lat_out: list[list[torch.Tensor]] = [[] for _ in states]
        t_dit = 0.0
        for r in range(max(n_rounds)):
            live = [b for b in range(len(states)) if r < n_rounds[b]]
            feats, conds, anchors, maps, grids, sources = [], [], [], [], [], []
            from_first = self.reprojector is not None and self.reproject_from == "first"
            for b in live:
                part = chunks[b][r * R : (r + 1) * R]
                pad = R - len(part)
                if pad:  # hold the final target
                    part = np.concatenate([part, np.repeat(part[-1:], pad, 0)])
                start = states[b].joints if r == 0 else chunks[b][r * R - 1]
                poses = None
                if task_space or self.mapper is not None or self.reprojector is not None:
                    ee = checked[b].ee_poses[r * R : (r + 1) * R]
                    ee = np.concatenate([ee, np.repeat(ee[-1:], pad, 0)]) if pad else ee
                    prev = (
                        self.interface.kinematics.fk_all(start, check=False)
                        if r == 0
                        else checked[b].ee_poses[r * R - 1 : r * R]
                    )
                    poses = np.concatenate([prev, ee])  # [R + 1, arms, 4, 4]: the start pose, then the round's
                feats.append(self.interface.features(part, start, check=False, poses=poses))
                if self.mapper is not None:
                    maps.append(self.mapper.maps(part, poses=poses[1:]))
                if from_first:  # the first observation, warped from where it was seen
                    st = states[b]
                    seen = self.interface.kinematics.fk_all(st.first_joints, check=False)
                    grids.append(self.reprojector.grids(st.first_joints, part, poses=np.concatenate([seen, poses[1:]])))
                    sources.append(st.first_latent)
                elif self.reprojector is not None:
                    grids.append(self.reprojector.grids(start, part, poses=poses))
                conds.append(states[b].context())
                anchors.append(states[b].anchor)
            t0 = time.perf_counter()
            lat = self.sample_latents(
                torch.stack(conds),
                torch.from_numpy(np.stack(feats)),
                [states[b].generator for b in live],
                steps,
                sampler,
                strength,
                cond_noise_level,
                torch.stack(anchors) if self.has_anchor else None,
                torch.from_numpy(np.stack(maps)) if maps else None,
                torch.from_numpy(np.stack(grids)) if grids else None,
                torch.stack(sources) if sources else None,
            )
            t_dit += time.perf_counter() - t0
            for i, b in enumerate(live):
                lat_out[b].append(lat[i])
                used = R if (r + 1) * R <= len(chunks[b]) else len(chunks[b]) - r * R  # frames this round keeps
                st = states[b]
                if st.history is not None:  # the k-1 latents before the new last one, across the round boundary
                    seq = torch.cat([st.context(), lat[i, :used]])
                    st.history = seq[-len(st.history) - 1 : -1].clone()
                st.latent = lat[i, used - 1]
                st.rounds += 1
        results = []
        t_vae = 0.0
        for b, st in enumerate(states):
            H = len(chunks[b])
            lat = torch.cat(lat_out[b])[:H]
            st.joints = chunks[b][-1]
            if decode is not None:
                pick = torch.from_numpy(np.flatnonzero(decode[b]))
            else:
                n = H if decode_last is None else min(decode_last, H)
                pick = torch.arange(H - n, H)
            frames = None
            if len(pick) > 0 or decode is not None:
                t0 = time.perf_counter()
                V, n = lat.shape[1], len(pick)
                flat = self.codec.decode(lat[pick].reshape(n * V, *lat.shape[2:])) if n else None
                frames = flat.reshape(n, V, *flat.shape[1:]) if n else np.zeros((0, V, *self.image_size, 3), np.uint8)
                if n and self.detail_carry and st.first is not None:
                    frames = carry_detail(frames, st.first, st.first_decoded, self.detail_carry)
                t_vae += time.perf_counter() - t0
            poses = checked[b].ee_poses if fk and emb.has_kinematics else None  # none without a kinematic model
            results.append(RoundResult(frames, lat, poses))
        for r_ in results:
            r_.timings = {"dit_s": t_dit, "vae_s": t_vae, "episodes": len(states)}
        return results

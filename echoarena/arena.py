"""The closed loop (EchoArena, supp. B.1), in one file: policies act on frames, an environment renders what happens.

    episode specs ──▶ env.reset ──▶ first frames ─┐
          ┌──────────────────────────────────────┘
          ▼
    for each live episode: PolicyObservation(last f frames of each of its v views, its last commanded joints,
          │                                  the instruction)  ──▶ policy.infer ──▶ [H, dof] joint chunk
          ▼                                  (checked once, here: shape, finite, limits, time — an ActionChunk;
          │                                   a failure ends only that episode)
    env.step(all chunks at once)  ──▶  one frame per executed action (the world model batches every episode
          │                             through one DiT forward per round of 15)
          ▼
    an ExecutedChunk (actions, their FK poses, frames + rendered mask, timings) ──▶ the record, the observers
          │                                                                          (the episode logger)
          ▼
    until the task's fixed episode length

Two environments implement the same interface: ``TwinEnvironment`` (MuJoCo ground truth) and
``WorldModelEnvironment`` (the learned simulator, in process). Both start an episode from the twin's scene for its
(task, seed), so the same episode runs in both from the same initial frame. Proprioception is the policy's own last
commanded joints in both (the world model has no joint sensor), so the two differ only in who renders the frames.
``LockstepEnvironment`` runs both at once on the same actions, each view from the one it is asked from and the
outcome the twin's: what a policy really does when it acts on generated frames.

A world-model episode may instead start from a dataset's own episode (``EpisodeSpec.scene``, ``echoarena.scenes``):
its recorded first frames and first state, its task text as the instruction and ``EpisodeSpec.length`` steps. Such
an episode has no twin behind it, so no ground truth; ``camera_map`` gives each policy the model's views under the
names it asks for.
"""

from __future__ import annotations

import concurrent.futures as cf
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from echoarena import robots
from echoarena.chunks import ActionChunk, ExecutedChunk
from echoarena.scenes import SceneSet, source_view, twin_scene_problem
from echoarena.twin.env import START_JOINTS, TwinConfig, TwinEnv, first_frames
from echoarena.twin.tasks import get_task
from echoarena.wm.detail_carry import DEFAULT_DETAIL_CARRY
from policies.base import Policy, PolicyError, PolicyObservation

__all__ = [
    "EpisodeSpec",
    "EpisodeRecord",
    "Environment",
    "EpisodeObserver",
    "TwinEnvironment",
    "WorldModelEnvironment",
    "LockstepEnvironment",
    "run_episodes",
    "resize_frame",
    "twin_scene_problem",
]


@dataclass(frozen=True)
class EpisodeSpec:
    task: str  # a twin task; for a dataset scene its task text, which is also the instruction
    seed: int
    policy: str  # the name the policy is reported under
    scene: int | None = None  # the dataset episode it starts from (a world model's scenes); None: the twin's scene
    length: int | None = None  # control steps; None: the twin task's episode length

    def __post_init__(self) -> None:
        if self.scene is not None and (self.length is None or self.length < 1):
            raise ValueError(f"scene {self.scene}: an episode from a dataset scene needs its length (≥ 1 steps)")

    @property
    def instruction(self) -> str:
        """What the policy is told: the twin task's instruction, or a dataset scene's task text."""
        return self.task if self.scene is not None else get_task(self.task).instruction

    @property
    def steps(self) -> int:
        """The episode's fixed length in control steps."""
        return self.length if self.length is not None else get_task(self.task).episode_steps


@dataclass
class EpisodeRecord:
    """Everything about one episode that logging and judging need."""

    spec: EpisodeSpec
    env: str  # "twin" or the world model's id
    instruction: str
    cameras: list[str]
    frames: dict[str, list[np.ndarray | None]]  # camera → [H, W, 3] per step, 0 = the initial observation;
    # None where a frame was not rendered (run_episodes' frame_every)
    commands: list[np.ndarray] = field(default_factory=list)  # joint targets, one per executed step
    ee_poses: list[np.ndarray] = field(default_factory=list)  # [arms, 4, 4] FK of each command
    chunks: list[int] = field(default_factory=list)  # chunk sizes, in order
    timings: dict[str, float] = field(default_factory=lambda: {"policy_s": 0.0, "env_s": 0.0})
    failure: str | None = None  # why the policy's episode ended early (shape, NaN, limits, timeout, error)
    outcome: dict | None = None  # ground truth (twin only)

    @property
    def steps(self) -> int:
        return len(self.commands)

    def summary(self) -> dict:
        """The episode as one result row: what ran, how far, its outcome (the twin's; None elsewhere until judged),
        how it ended, and where the time went. Rollouts write it as is; the leaderboard adds its verdicts."""
        scene = {} if self.spec.scene is None else {"scene": self.spec.scene}
        return {
            "policy": self.spec.policy,
            "task": self.spec.task,
            "seed": self.spec.seed,
            **scene,
            "env": self.env,
            "steps": self.steps,
            "success": None if self.outcome is None else self.outcome["success"],
            "partial_credit": None if self.outcome is None else self.outcome["partial_credit"],
            "failure": self.failure,
            "policy_s": round(self.timings["policy_s"], 3),
            "env_s": round(self.timings["env_s"], 3),
        }


class Environment(Protocol):
    """A batched simulator: many episodes step together."""

    name: str
    embodiment: robots.Embodiment
    cameras: list[str]

    def reset(self, specs: list[EpisodeSpec]) -> list[dict[str, np.ndarray]]:
        """Start the episodes; returns each one's first frame per camera."""
        ...

    def step(
        self, indices: list[int], chunks: list[ActionChunk], render: list[np.ndarray] | None = None
    ) -> list[dict[str, np.ndarray]]:
        """Execute ``chunks[k]`` (validated already) in episode ``indices[k]``; returns per episode
        {camera: [n, H, W, 3]}: a frame for every action (n = len(chunk)), or with ``render[k]`` (bool per action)
        only where it is True — what a frame costs (a MuJoCo render, a VAE decode) is paid only for frames someone
        looks at."""
        ...

    def outcome(self, index: int) -> dict | None:
        """Ground truth for the episode, where this environment knows it."""
        ...

    def start_joints(self, index: int) -> np.ndarray:
        """The joints episode ``index`` starts at (the policy's first proprioception): the twin's home pose, or a
        dataset scene's first state. Optional: an environment without it starts at the twin's."""
        ...

    def close(self) -> None:
        """Release the episodes (called once their outcomes are read)."""
        ...


class EpisodeObserver(Protocol):
    """Watches the closed loop: told of every executed chunk, in order, right after the environment ran it."""

    def on_chunk(self, index: int, record: EpisodeRecord, chunk: ExecutedChunk) -> None:
        """``record`` (episode ``index`` of the batch) already includes ``chunk``."""
        ...


class TwinEnvironment:
    """Ground truth: one MuJoCo twin per episode."""

    name = "twin"

    def __init__(self, config: TwinConfig | None = None):
        self.config = config or TwinConfig()
        self.embodiment = robots.get("panda")
        self.cameras = list(self.config.cameras)
        self._envs: list[TwinEnv] = []
        self._cache: dict[str, TwinEnv] = {}

    def reset(self, specs: list[EpisodeSpec]) -> list[dict[str, np.ndarray]]:
        self.close()
        self._envs = [TwinEnv(s.task, self.config) for s in specs]
        return [env.reset(s.seed).images for env, s in zip(self._envs, specs, strict=True)]

    def step(
        self, indices: list[int], chunks: list[ActionChunk], render: list[np.ndarray] | None = None
    ) -> list[dict[str, np.ndarray]]:
        out = []
        H, W = self.config.image_size
        for k, (i, chunk) in enumerate(zip(indices, chunks, strict=True)):
            obs = self._envs[i].step_chunk(chunk, render=None if render is None else render[k])
            shots = [o.images for o in obs if o.images]
            out.append(
                {
                    c: np.stack([im[c] for im in shots]) if shots else np.zeros((0, H, W, 3), np.uint8)
                    for c in self.cameras
                }
            )
        return out

    def outcome(self, index: int) -> dict | None:
        return self._envs[index].outcome().to_dict()

    def start_joints(self, index: int) -> np.ndarray:
        return START_JOINTS.copy()

    def close(self) -> None:
        for e in self._envs:
            e.close()
        self._envs = []


class WorldModelEnvironment:
    """The learned simulator: episodes start from the twin's first frame, or from a dataset scene's
    (``scenes``, for specs with a ``scene``), and then live in the world model."""

    def __init__(
        self,
        world_model,
        steps: int = 1,
        sampler: str = "ddim",
        twin: TwinConfig | None = None,
        scenes: SceneSet | None = None,
    ):
        self.wm = world_model
        self.name = f"wm:{world_model.interface_name}:{world_model.path}"
        self.embodiment = world_model.embodiment
        self.cameras = list(world_model.cameras)
        self.steps, self.sampler = steps, sampler
        self._twin = twin
        self.scenes = scenes
        self._states: list = []
        self._joints: list[np.ndarray] = []
        self.timings = {"dit_s": 0.0, "vae_s": 0.0}  # summed over every step, for benchmarks' time splits

    @property
    def image_size(self) -> tuple[int, int]:
        return tuple(self.wm.image_size)

    @property
    def twin(self) -> TwinConfig:
        """The twin scene this model's episodes start from, at its size and views (refused for a model the twin
        cannot render for)."""
        if self._twin is None:
            problem = twin_scene_problem(self.cameras, self.embodiment)
            if problem:
                raise ValueError(
                    f"{self.wm.path or 'this world model'}: {problem}; start its episodes from a dataset's scenes "
                    "(rollout --scenes DATASET, a leaderboard's scenes)"
                )
            self._twin = TwinConfig(image_size=self.image_size, cameras=tuple(self.cameras))
        return self._twin

    @classmethod
    def from_pretrained(
        cls,
        path: str | None = None,
        steps: int = 1,
        sampler: str = "ddim",
        compile_dit: bool = False,
        scenes: Callable[[object], SceneSet] | None = None,
        precision: str = "fp32",
        detail_carry: float = DEFAULT_DETAIL_CARRY,
    ) -> WorldModelEnvironment:
        """The world model in ``path`` (None: the shipped one) as an environment; ``compile_dit`` compiles its DiT;
        ``scenes(wm)`` builds the dataset scenes for the loaded model (its views, size and robot); ``precision``
        (``WorldModel.with_precision``) is fp32 or bf16; ``detail_carry`` is ``WorldModel.with_detail_carry``'s
        threshold."""
        from echoarena.wm.world_model import WorldModel

        wm = WorldModel.from_pretrained(path).with_precision(precision).with_detail_carry(detail_carry)
        return cls(wm.compile() if compile_dit else wm, steps, sampler, scenes=scenes(wm) if scenes else None)

    def reset(self, specs: list[EpisodeSpec]) -> list[dict[str, np.ndarray]]:
        firsts, joints = [], []
        for s in specs:
            if s.scene is None:
                firsts.append(first_frames(s.task, s.seed, self.twin))
                joints.append(START_JOINTS.copy())
                continue
            if self.scenes is None:
                raise ValueError(f"episode {s}: starts from dataset scene {s.scene}, and this environment has none")
            sc = self.scenes.scene(s.scene)
            firsts.append(dict(sc.frames))
            joints.append(sc.joints.copy())
        # a recorded first state is what happened: checked for shape and finiteness, not limits (as in fidelity)
        recorded = any(s.scene is not None for s in specs)
        self._states = self.wm.start(firsts, joints, [s.seed for s in specs], recorded=recorded)
        self._joints = joints
        return firsts

    def start_joints(self, index: int) -> np.ndarray:
        return self._joints[index].copy()

    def step(
        self, indices: list[int], chunks: list[ActionChunk], render: list[np.ndarray] | None = None
    ) -> list[dict[str, np.ndarray]]:
        res = self.wm.step(
            [self._states[i] for i in indices], chunks, steps=self.steps, sampler=self.sampler, fk=False, decode=render
        )
        for k in self.timings:
            self.timings[k] += res[0].timings[k]
        return [{c: r.frames[:, v] for v, c in enumerate(self.cameras)} for r in res]

    def outcome(self, index: int) -> dict | None:
        return None

    def close(self) -> None:
        self._states = []


class LockstepEnvironment:
    """The twin and a world model stepping the same episodes with the same chunks; the views named in ``generated``
    come from the world model, the others from the twin; the outcome is the twin's."""

    def __init__(self, twin, world_model, generated: tuple[str, ...]):
        unknown = [c for c in generated if c not in world_model.cameras]
        if unknown or list(twin.cameras) != list(world_model.cameras):
            raise ValueError(
                f"views {list(generated)}: the world model has {world_model.cameras}, the twin {twin.cameras}"
            )
        self.twin, self.wm, self.generated = twin, world_model, set(generated)
        self.name = "lockstep:" + ("+".join(generated) or "twin")
        self.embodiment, self.cameras = twin.embodiment, list(twin.cameras)

    def reset(self, specs) -> list[dict[str, np.ndarray]]:
        real, generated = self.twin.reset(specs), self.wm.reset(specs)
        return [self._mix(r, g) for r, g in zip(real, generated, strict=True)]

    def _mix(self, real: dict, generated: dict) -> dict:
        return {c: generated[c] if c in self.generated else real[c] for c in self.cameras}

    def step(self, indices, chunks, render=None) -> list[dict[str, np.ndarray]]:
        real = self.twin.step(indices, chunks, render)
        generated = self.wm.step(indices, chunks, render) if self.generated else real
        return [self._mix(r, g) for r, g in zip(real, generated, strict=True)]

    def outcome(self, index: int):
        return self.twin.outcome(index)

    def start_joints(self, index: int) -> np.ndarray:
        return self.twin.start_joints(index)

    def close(self) -> None:
        self.twin.close()
        self.wm.close()


def resize_frame(img: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """uint8 [H, W, 3] at ``size`` (height, width), bilinear; the frame itself when it has that size already."""
    if img.shape[:2] == tuple(size):
        return img
    from PIL import Image

    return np.asarray(Image.fromarray(img).resize((size[1], size[0]), Image.BILINEAR))


def _observation(
    policy: Policy, rec: EpisodeRecord, joints: np.ndarray, camera_map: Mapping[str, str] | None = None
) -> PolicyObservation:
    """What the policy sees: the last frames of each view it asks for, found under its own name, the environment
    view ``camera_map`` maps it to, or its LeRobot key's camera name (``echoarena.scenes.source_view``)."""
    spec = policy.spec
    frames, mask = {}, {}
    H, W = spec.image_size
    for view in spec.views:
        src = source_view(view, rec.cameras, camera_map or {})
        if src is not None:
            hist = rec.frames[src][-spec.frames :]  # always rendered (see _render_mask)
            hist = [hist[0]] * (spec.frames - len(hist)) + hist  # repeat the first frame until history exists
            frames[view] = np.stack([resize_frame(f, (H, W)) for f in hist])
            mask[view] = True
        else:  # VITA: a view the embodiment lacks is zero-padded and masked
            frames[view] = np.zeros((spec.frames, H, W, 3), np.uint8)
            mask[view] = False
    return PolicyObservation(frames, joints.copy(), rec.instruction, rec.steps, mask)


def _check_chunk(chunk, emb: robots.Embodiment, horizon: int) -> ActionChunk:
    """The policy's output, validated once for every layer below (``PolicyError`` ends the episode)."""
    a = np.asarray(chunk, dtype=np.float64)
    if a.ndim != 2 or a.shape[1] != emb.action_dim or not 1 <= a.shape[0] <= max(horizon, 1) * 4:
        raise PolicyError(f"returned shape {list(a.shape)}; expected [H, {emb.action_dim}] with H = {horizon}")
    try:
        return ActionChunk.check(a, emb, "policy actions")
    except ValueError as e:
        raise PolicyError(str(e)) from None


def _render_mask(n: int, done: int, length: int, history: int, frame_every: int, keep: set[int]) -> np.ndarray:
    """Which of a chunk's ``n`` frames (steps ``done+1 … done+n``) are rendered: every ``frame_every``-th step, the
    last ``history`` of the chunk (what the policy sees next; by induction the last ``history`` frames of the
    episode are then always there), the episode's last step, and the ``keep`` steps (a judge's)."""
    steps = np.arange(done + 1, done + n + 1)
    need = (steps % frame_every == 0) | (steps > done + n - history) | (steps == length)
    return need | np.isin(steps, sorted(keep))


def _append(rec: EpisodeRecord, done: ExecutedChunk) -> None:
    """Add an executed chunk to the record, step by step (``None`` for a frame that was not rendered)."""
    rec.timings["env_s"] += done.timings["env_s"]
    rec.chunks.append(len(done))
    rec.commands.extend(done.actions)
    rec.ee_poses.extend(done.ee_poses)
    for c in rec.cameras:
        rec.frames[c].extend(done.frame_list(c))


def run_episodes(
    env: Environment,
    specs: list[EpisodeSpec],
    make_policy: Callable[[EpisodeSpec], Policy],
    timeout_s: float = 60.0,
    observers: Sequence[EpisodeObserver] = (),
    frame_every: int = 1,
    keep_steps: Callable[[EpisodeSpec, int], list[int]] | None = None,
    camera_map: Mapping[str, str] | None = None,
) -> list[EpisodeRecord]:
    """Run every episode to its task's fixed length; returns their records in ``specs`` order.

    ``make_policy(spec)`` gives each episode its own policy instance (policies keep state between calls).
    Every observer's ``on_chunk(index, record, chunk)`` is called with each ``ExecutedChunk`` (the episode logger
    is one).
    ``frame_every`` > 1 renders only every k-th frame plus the frames the policy will look at, the last one and
    ``keep_steps(spec, length)`` (the frames a judge reads); ``record.frames`` holds ``None`` at the others. Nothing
    the policy, the judge or the simulation sees changes (the world model's noise is drawn per round, not per
    decoded frame; its latents are the same), so results equal ``frame_every=1``'s; only time and the logs' frame
    rate differ — except that a world model's VAE, decoding another batch of latents, may round a few pixels ±1
    (CPU kernels sum in an order that follows the batch shape).
    ``camera_map`` {policy view name: environment view} gives a policy that names its cameras otherwise (openpi's
    ``base_0_rgb``, LeRobot's ``observation.images.front``) the environment's views.
    """
    if frame_every < 1:
        raise ValueError(f"frame_every must be ≥ 1 (1 = every frame), got {frame_every}")
    emb = env.embodiment
    first = env.reset(specs)
    records = [
        EpisodeRecord(s, env.name, s.instruction, list(env.cameras), {c: [f[c]] for c in env.cameras})
        for s, f in zip(specs, first, strict=True)
    ]
    lengths = [s.steps for s in specs]
    pols = [make_policy(s) for s in specs]
    keeps = [set(keep_steps(s, n)) if keep_steps else set() for s, n in zip(specs, lengths, strict=True)]
    for pol, rec in zip(pols, records, strict=True):
        try:
            pol.reset(rec.instruction)
        except Exception as e:  # an unreachable server or a bad checkpoint ends this episode only
            rec.failure = f"policy reset failed: {e}"
    # proprioception = the last commanded joints, from where the episode starts
    start = getattr(env, "start_joints", None)
    joints = [start(i) if start else START_JOINTS.copy() for i in range(len(specs))]
    pool = cf.ThreadPoolExecutor(max_workers=1)
    try:
        while live := [i for i, r in enumerate(records) if r.failure is None and r.steps < lengths[i]]:
            idx, chunks, policy_s = [], [], []
            for i in live:
                rec, pol = records[i], pols[i]
                obs = _observation(pol, rec, joints[i], camera_map)
                t0 = time.perf_counter()
                try:
                    chunk = _check_chunk(pool.submit(pol.infer, obs).result(timeout=timeout_s), emb, pol.spec.horizon)
                except cf.TimeoutError:
                    rec.failure = f"policy timed out after {timeout_s:g} s"
                    pool.shutdown(wait=False, cancel_futures=True)  # abandon the stuck call's thread
                    pool = cf.ThreadPoolExecutor(max_workers=1)
                except PolicyError as e:
                    rec.failure = f"policy error: {e}"
                except Exception as e:  # a policy's own bug ends its episode, not the batch
                    rec.failure = f"policy raised {type(e).__name__}: {e}"
                dt = time.perf_counter() - t0
                rec.timings["policy_s"] += dt
                if rec.failure is None:
                    idx.append(i)
                    chunks.append(chunk.head(lengths[i] - rec.steps))
                    policy_s.append(dt)
            if not idx:
                continue
            masks = None
            if frame_every > 1:
                masks = [
                    _render_mask(len(ch), records[i].steps, lengths[i], pols[i].spec.frames, frame_every, keeps[i])
                    for i, ch in zip(idx, chunks, strict=True)
                ]
            t0 = time.perf_counter()
            frames = env.step(idx, chunks, masks) if masks is not None else env.step(idx, chunks)
            dt = (time.perf_counter() - t0) / len(idx)
            for k, (i, chunk, fr) in enumerate(zip(idx, chunks, frames, strict=True)):
                rec = records[i]
                rendered = np.ones(len(chunk), bool) if masks is None else masks[k]
                for c in env.cameras:
                    if len(fr[c]) != int(rendered.sum()):
                        raise RuntimeError(f"{env.name} returned {len(fr[c])} {c} frames for {rendered.sum()} asked")
                done = ExecutedChunk(rec.steps, chunk, fr, rendered, {"policy_s": policy_s[k], "env_s": dt})
                _append(rec, done)
                joints[i] = chunk.actions[-1].copy()
                for o in observers:
                    o.on_chunk(i, rec, done)
    finally:
        pool.shutdown(wait=False, cancel_futures=True)
        for pol in pols:  # a served policy's connection ends with its episode, not when it is collected
            try:
                getattr(pol, "close", lambda: None)()
            except Exception:  # closing a connection that already broke: nothing left to release
                pass
    for i, rec in enumerate(records):
        rec.outcome = env.outcome(i)
    env.close()  # a remote world model finishes and indexes its episodes here
    return records

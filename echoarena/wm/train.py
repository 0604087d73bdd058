"""DDPM training of the action-conditioned DiT on cached latents (``echoarena train``).

The recipe (IRASim / the paper's Table 1): 16-frame clips, frame 0 clean and masked, frames 1–15 noised at one
timestep per clip, epsilon prediction over 1000 linear-beta steps, loss on the predicted frames only, AdamW with a
constant learning rate, gradient clipping 0.1, EMA weights, seed 3407. Stages: ``pretrain`` on task-agnostic play,
then ``finetune`` (``--init`` the pre-trained run) on task episodes, each with its preset's learning rate.

A run folder holds ``config.json`` (what must match to resume), ``log.jsonl`` (loss, validation loss, time),
``checkpoint/`` (weights, EMA, optimiser and RNG states: resuming continues the exact same sequence of batches) and
``model/`` — the exported world model (VAE + EMA DiT in fp16 + scheduler + ``echoarena.json`` + model card),
refreshed at every checkpoint. Re-running the same command resumes; ``--max-minutes`` stops cleanly at a budget.

``train`` runs the stage in the order of this file: the run folder's settings are checked against the requested ones
(``_check_run_folder``); the model's views and image size are read from the training data's metadata and every set
checked against them (``_data_layout``: the preset gives the backbone and the recipe, not the layout); the datasets
are encoded and validation episodes held out (``_load_datasets``); the clip
banks, the action interface and the end-effector mapper are built (``_build_banks``), then the DiT, fresh or from
``--init`` (``_build_dit``). ``Objective`` holds what the DiT predicts and how the loss scores it; ``TrainerState``
holds what a step changes and saves it to ``checkpoint/`` (or continues from an export, ``_resume``); the loop logs,
validates on a fixed batch (``_validation_metrics``) and exports (``_Export``, ``export_model``).
"""

from __future__ import annotations

import json
import shutil
import sys
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F
from diffusers import DDPMScheduler, SchedulerMixin
from diffusers.training_utils import EMAModel
from tqdm import tqdm

from echoarena import robots
from echoarena.lr_schedules import LR_SCHEDULES, lr_at
from echoarena.provenance import git_commit, machine, shown_path
from echoarena.twin.calibration import dataset_calibration, dataset_mounts
from echoarena.twin.colours import shows_twin_objects
from echoarena.wm.dit import ActionDiT
from echoarena.wm.ee_maps import CHANNELS as EE_MAP_CHANNELS
from echoarena.wm.ee_maps import EEMapper
from echoarena.wm.interfaces import ActionInterface
from echoarena.wm.latents import LatentDataset, encode_dataset
from echoarena.wm.model_files import MODEL_FORMAT, model_folder
from echoarena.wm.precision import bf16_forward
from echoarena.wm.presets import Preset, get_preset
from echoarena.wm.reprojection import OUTSIDE, Reprojector
from echoarena.wm.robot_maps import RobotMapper, frame_maps
from echoarena.wm.robot_maps import channels as robot_map_channels
from echoarena.wm.sampling import DEFAULT_SAMPLER, DEFAULT_STEPS, denoise, make_sampler
from echoarena.wm.vae import FrameCodec

__all__ = ["TrainConfig", "train", "training_scheduler", "pushed_conditioning", "MODEL_FORMAT"]

STAGES = ("pretrain", "finetune")
PREDICTION_TYPES = ("epsilon", "v_prediction", "sample")
RESUME_WARMUP = 100  # optimiser steps over which the lr ramps back up after a resume from an fp16 export
_PATH_SETTINGS = ("data", "val_data", "vae", "init")  # compared by folder name: a new machine has other paths


def training_scheduler(prediction_type: str = "epsilon") -> DDPMScheduler:
    """IRASim's DDPM: 1000 steps, linear betas 1e-4…0.02, epsilon prediction (or v, per preset)."""
    return DDPMScheduler(
        num_train_timesteps=1000,
        beta_schedule="linear",
        beta_start=1e-4,
        beta_end=0.02,
        prediction_type=prediction_type,
        clip_sample=False,
    )


@dataclass
class TrainConfig:
    data: list[str]
    out: str
    vae: str
    preset: str = "twin"
    stage: str = "finetune"
    interface: str = "joint"
    init: str | None = None  # a run or model folder whose DiT (and normalisation) this stage starts from
    val_data: list[str] = field(default_factory=list)  # default: the last val_fraction of the training episodes
    val_fraction: float = 0.05
    embodiment: str | None = None  # default: the preset's; a registry name, a .urdf / MJCF .xml path, or from-data
    gripper_joints: str | None = None  # "NAME[,NAME]": the gripper's joints (a file) or action channels (from-data)
    ee_frame: str | None = None  # the end-effector frame of a robot file (default: see robots.from_file)
    steps: int | None = None  # default: the preset's for the stage
    batch_size: int | None = None
    lr: float | None = None
    # "constant" (the long runs' recipe: a resumed run with more --steps is the longer run), or "cosine" from --lr to 0
    # at --steps: a cool-down stage from an --init model, as train-policy's (the stable-then-decay schedule: most of
    # what a decay gains comes in its last steps, which a constant-lr run never takes).
    lr_schedule: str = "constant"
    seed: int | None = None
    object_weight: float | None = None  # default: the preset's
    concat_condition: bool | None = None  # default: the preset's (ActionDiT's concat_condition)
    patch_size: int | None = None  # default: the preset's (latent cells per token side)
    cond_noise: float | None = None  # default: the preset's (max std of the noise added to the conditioning latent)
    anchor: bool | None = None  # default: the preset's (ActionDiT's anchor_condition: the episode's first latent)
    pushforward: int | None = None  # default: the preset's (most model-made rounds before a clip's conditioning frame)
    prediction_type: str | None = None  # default: the preset's (epsilon, v_prediction, or sample: x-prediction)
    residual: bool | None = None  # default: the preset's (diffuse frames as differences from the conditioning latent)
    context_frames: int | None = None  # default: the preset's (clean frames a round is conditioned on; IRASim: 1)
    ee_maps: bool | None = None  # default: the preset's (end-effector maps in each calibrated view as DiT input)
    reproject: bool | None = None  # default: the preset's (the conditioning latent warped into each wrist pose)
    robot_maps: bool | None = None  # default: the preset's (the robot drawn at its commanded joints in each view)
    state_conditioning: bool | None = None  # default: the preset's (every frame also reads the chunk's start joints)
    still_clips: float | None = None  # default: the preset's (fraction of each batch that holds a resting arm still)
    ckpt_every: int = 200
    val_every: int = 200
    val_clips: int = 32
    cache: str | None = None
    # A world model this very run exported (fp16 EMA DiT), to continue from when OUT has no checkpoint: a fresh
    # machine resumes a long recipe from the small committed export instead of the run folder it no longer has.
    resume_from: str | None = None
    # Run the training forward/backward through torch.compile (inductor): the same model and loss, fused kernels.
    # On the twin recipe (benchmarks.train_step, BENCHMARKS.md) a step is 1.10× as fast at 1 thread and as fast at
    # 2, alone on the machine (fused kernels touch memory less, which matters more where other jobs share the cores);
    # the compile costs ~70 s at the first step of each leg. How the step is computed, not what it computes: not a
    # setting a resumed run must share.
    compile: bool = False
    # The forward pass's matmuls and attention in bfloat16 (torch.autocast on the CPU), its output, the loss, the
    # weights, gradients, optimiser and EMA in float32 (mixed precision). 2.3x per step at 1 thread on a CPU with AMX
    # (benchmarks.train_step); the gradient's direction the same to 1e-3 on the long run's export. How a step is
    # computed (a leg's command says it), not a setting a resumed run must share.
    bf16: bool = False

    def resolved(self) -> dict:
        """Everything that decides the run's result (what a resumed run must share)."""
        p = get_preset(self.preset)
        if self.stage not in STAGES:
            raise ValueError(f"--stage {self.stage!r}: choose pretrain or finetune")
        lr = self.lr
        if lr is None:
            lr = p.lr_pretrain if self.stage == "pretrain" else p.lr_finetune
            if lr is None:
                raise ValueError(f"--stage pretrain: the {p.name} preset has no pre-training stage (Table 1)")
        d = asdict(self)
        d.pop("cache")
        d.pop("resume_from")
        d.pop("compile")
        d.pop("bf16")
        d.update(
            steps=self.steps or (p.steps_pretrain if self.stage == "pretrain" else p.steps_finetune),
            batch_size=self.batch_size or p.batch_size,
            lr=lr,
            seed=p.seed if self.seed is None else self.seed,
            object_weight=p.object_weight if self.object_weight is None else float(self.object_weight),
            concat_condition=bool(
                p.model.get("concat_condition", False) if self.concat_condition is None else self.concat_condition
            ),
            patch_size=int(p.model["patch_size"] if self.patch_size is None else self.patch_size),
            cond_noise=float(p.cond_noise if self.cond_noise is None else self.cond_noise),
            anchor=bool(p.model.get("anchor_condition", False) if self.anchor is None else self.anchor),
            pushforward=int(p.pushforward if self.pushforward is None else self.pushforward),
            embodiment=self.embodiment or p.embodiment,
            data=[str(Path(x).resolve()) for x in self.data],
            val_data=[str(Path(x).resolve()) for x in self.val_data],
            vae=str(Path(self.vae).resolve()),
            init=str(Path(self.init).resolve()) if self.init else None,
            objective={
                "prediction_type": self.prediction_type or p.prediction_type,
                "residual": bool(p.residual if self.residual is None else self.residual),
            },
            context_frames=int(p.context_frames if self.context_frames is None else self.context_frames),
            ee_maps=bool(p.ee_maps if self.ee_maps is None else self.ee_maps),
            reproject=bool(p.reproject if self.reproject is None else self.reproject),
            robot_maps=bool(p.robot_maps if self.robot_maps is None else self.robot_maps),
            state_conditioning=bool(
                p.state_conditioning if self.state_conditioning is None else self.state_conditioning
            ),
            still_clips=float(p.still_clips if self.still_clips is None else self.still_clips),
        )
        if d["lr_schedule"] not in LR_SCHEDULES:
            raise ValueError(f"--lr-schedule {d['lr_schedule']!r}: choose {' or '.join(LR_SCHEDULES)}")
        if d["objective"]["prediction_type"] not in PREDICTION_TYPES:
            raise ValueError(
                f"--prediction-type {d['objective']['prediction_type']!r}: choose one of {', '.join(PREDICTION_TYPES)}"
                " (sample = x-prediction: the DiT predicts the clean frames)"
            )
        if not 1 <= d["context_frames"] <= 4:
            raise ValueError(
                f"--context-frames {d['context_frames']}: give how many clean frames condition a round, 1–4 "
                "(1: IRASim's single conditioning frame)"
            )
        if not (np.isfinite(d["still_clips"]) and 0.0 <= d["still_clips"] <= 0.5):
            raise ValueError(
                f"--still-clips {d['still_clips']:g}: give the fraction of each batch made of held-still clips, "
                "between 0 (off) and 0.5"
            )
        if d["context_frames"] > 1 and d["pushforward"]:
            raise ValueError("--pushforward: works with one context frame only; pass --context-frames 1 or drop it")
        if d["object_weight"] < 0 or not np.isfinite(d["object_weight"]):
            raise ValueError(f"--object-weight {d['object_weight']:g}: must be a finite number ≥ 0 (0 = plain MSE)")
        if not (np.isfinite(d["cond_noise"]) and 0.0 <= d["cond_noise"] <= 2.0):
            raise ValueError(
                f"--cond-noise {d['cond_noise']:g}: give the largest std of the noise added to the conditioning "
                "latent, between 0 (off) and 2 (the latents have unit std; GameNGen used up to 0.7)"
            )
        if not 0 <= d["pushforward"] <= 4:
            raise ValueError(
                f"--pushforward {d['pushforward']}: give how many rounds (0–4) the model may generate before a "
                "training clip's conditioning frame (0: off, the true frame as in IRASim)"
            )
        if d["patch_size"] < 1:
            raise ValueError(f"--patch-size {d['patch_size']}: must be a whole number ≥ 1 (latent cells a token spans)")
        if d["embodiment"] is None:
            raise ValueError(
                f"--embodiment is required with the {p.name} preset (a registry name, a .urdf or MJCF .xml, or "
                f"{robots.FROM_DATA})"
            )
        return d


# -- the run folder ------------------------------------------------------------------------------------------------


def _preset_patch(name: str | None) -> int | None:
    """The patch size a run of preset ``name`` had before it was a run setting (the preset's)."""
    try:
        return int(get_preset(name).model["patch_size"])
    except (KeyError, ValueError, TypeError):
        return None


def _legacy_settings(old: dict) -> dict:
    """Settings added to the recipe after a run started: what that run used, for a config that lacks them."""
    return {
        "object_weight": 0.0,
        "concat_condition": False,
        "patch_size": _preset_patch(old.get("preset")),
        "cond_noise": 0.0,
        "anchor": False,
        "pushforward": 0,
        "context_frames": 1,
        "ee_maps": False,
        "reproject": False,
        "robot_maps": False,
        "gripper_joints": None,
        "ee_frame": None,
        "state_conditioning": False,
        "still_clips": 0.0,
        "lr_schedule": "constant",
    }


def _own_export(rc: dict, resume_from: str | Path | None) -> bool:
    """Whether --init names the --resume-from export itself: a run whose committed export moved to a new folder
    (a default model shipped under its own name) goes on from there; where it first started is history then (its
    card keeps the stages), and the export's weights replace the init's anyway."""
    return bool(rc.get("init") and resume_from) and Path(rc["init"]).resolve() == Path(resume_from).resolve()


def _check_run_folder(run: Path, rc: dict, resume_from: str | None = None) -> None:
    """Refuse to resume a run folder whose checkpoint another recipe made: every setting but ``steps`` must match
    (``init`` too, unless it is the --resume-from export: ``_own_export``). A setting added to the recipe after a run
    started counts as what that run used (its legacy default)."""
    cfg_path = run / "config.json"
    if not (cfg_path.is_file() and (run / "checkpoint").is_dir()):
        return
    old = json.loads(cfg_path.read_text())
    legacy = _legacy_settings(old)
    free = {"steps"} | ({"init"} if _own_export(rc, resume_from) else set())
    diff = {k for k in rc if k not in free and old.get(k, legacy.get(k)) != rc[k]}
    if diff:
        raise ValueError(
            f"--out {run} holds a run with different settings ({', '.join(sorted(diff))}); "
            "resume it with the same arguments or pass a new --out"
        )


def _write_json_atomic(path: Path, obj: dict) -> None:
    tmp = path.with_suffix(path.suffix + ".tmp")
    tmp.write_text(json.dumps(obj, indent=1))
    tmp.replace(path)


def _truncate_log(path: Path, step: int) -> None:
    """Drop log entries past the checkpoint being resumed: those steps are run again, so the log stays one history.
    Earlier resumes that left such entries behind (a step number that goes back) are repaired the same way."""
    if not path.is_file():
        return
    keep: list[tuple[int, str]] = []
    for ln in path.read_text().splitlines():
        if not ln.strip():
            continue
        s = int(json.loads(ln).get("step", 0))
        while keep and keep[-1][0] >= s:  # a resume restarted here: the later lines are the run's history
            keep.pop()
        keep.append((s, ln))
    tmp = path.with_suffix(".tmp")
    tmp.write_text("".join(ln + "\n" for s, ln in keep if s <= step))
    tmp.replace(path)


# -- data: latent datasets, clip banks, the action interface -------------------------------------------------------


@dataclass(frozen=True)
class DataLayout:
    """What the training data fixes about the model, not the preset: its views (names and order) and their image
    size (height, width). The preset gives the backbone and the recipe only."""

    cameras: list[str]
    image_size: tuple[int, int]


def _dataset_layout(root: str, cameras: list[str] | None) -> DataLayout:
    """One dataset's views (``cameras`` where given, in that order, else all of its own) and their one image size,
    from its metadata; refused by name where a view is missing or two views differ in size."""
    from echoarena.data.lerobot_v3 import IMAGE_KEY_PREFIX, LeRobotV3Dataset

    ds = LeRobotV3Dataset(root)
    cams = list(cameras or ds.cameras)
    missing = [c for c in cams if c not in ds.cameras]
    if missing:
        raise ValueError(f"--data {root}: lacks the view(s) {missing} (it has {ds.cameras}; this run needs {cams})")
    sizes = {c: tuple(int(x) for x in ds.info["features"][IMAGE_KEY_PREFIX + c]["shape"][:2]) for c in cams}
    if len(set(sizes.values())) > 1:
        raise ValueError(
            f"--data {root}: its views differ in size ({', '.join(f'{c} {h}x{w}' for c, (h, w) in sizes.items())}); "
            "the world model takes every view at one size — resize them to one when recording"
        )
    return DataLayout(cams, sizes[cams[0]])


def _data_layout(rc: dict, codec: FrameCodec, init_meta: dict | None) -> DataLayout:
    """The model's views and image size, from the training data (the first --data set; an --init model's views and
    size where there is one), read from the metadata before anything is encoded. Every training and validation set
    must agree with it, and the codec's downsampling must divide the image size."""
    from echoarena.data.lerobot_v3 import LeRobotV3Dataset

    cams = list(init_meta["cameras"]) if init_meta else None
    first = _dataset_layout(rc["data"][0], cams)
    for k, d in enumerate(rc["data"][1:] + rc["val_data"]):
        lay = _dataset_layout(d, first.cameras)
        extra = sorted(set(LeRobotV3Dataset(d).cameras) - set(first.cameras))
        if k < len(rc["data"]) - 1 and extra and not init_meta:
            raise ValueError(
                f"--data {d}: has the view(s) {extra} beside {first.cameras}; {rc['data'][0]} has only "
                f"{first.cameras} — every training set must have the same views"
            )
        if lay.image_size != first.image_size:
            raise ValueError(
                f"--data {d}: frames are {lay.image_size[0]}x{lay.image_size[1]}, {rc['data'][0]}'s are "
                f"{first.image_size[0]}x{first.image_size[1]}; every training and validation set must have one size"
            )
    if init_meta and tuple(init_meta["image_size"]) != first.image_size:
        h, w = init_meta["image_size"]
        raise ValueError(
            f"--data {rc['data'][0]}: frames are {first.image_size[0]}x{first.image_size[1]}; the --init model "
            f"{rc['init']} was trained at {h}x{w}"
        )
    f = codec.downsample
    if first.image_size[0] % f or first.image_size[1] % f:
        raise ValueError(
            f"--data {rc['data'][0]}: frames are {first.image_size[0]}x{first.image_size[1]}, which the codec's "
            f"{f}x downsampling does not divide; record (or resize) to a multiple of {f} on both sides"
        )
    return first


def _check_data(ds: LatentDataset, layout: DataLayout, emb: robots.Embodiment, codec: FrameCodec) -> None:
    where = f"--data {ds.root}"
    if ds.cameras != layout.cameras:
        raise ValueError(f"{where}: cameras {ds.cameras} differ from {layout.cameras}")
    if ds.robot_type and ds.robot_type != emb.name:
        raise ValueError(f"{where}: was recorded on {ds.robot_type!r}; this run trains for {emb.name!r}")
    e = ds.episodes[0]
    if e.actions.shape[1] != emb.action_dim:
        raise ValueError(
            f"{where}: actions have {e.actions.shape[1]} channels; {emb.name} has {emb.action_dim} "
            f"({', '.join(emb.action_names)})"
        )
    h, w = e.latents.shape[-2:]
    if (h * codec.downsample, w * codec.downsample) != tuple(layout.image_size):
        raise ValueError(
            f"{where}: latents are {h}x{w}, not the {layout.image_size[0]}x{layout.image_size[1]} frames' "
            f"{codec.downsample}x downsampling; this codec does not fit the data"
        )


def _check_recording(root: str, emb: robots.Embodiment) -> None:
    """Refuse a dataset recorded on another robot, or with another action layout, from its metadata alone."""
    from echoarena.data.lerobot_v3 import LeRobotV3Dataset

    ds = LeRobotV3Dataset(root)
    where = f"--data {root}"
    if ds.robot_type and ds.robot_type != emb.name:
        raise ValueError(f"{where}: was recorded on {ds.robot_type!r}; this run trains for {emb.name!r}")
    width = (ds.info["features"].get("action") or {}).get("shape", [None])[0]
    if width is not None and width != emb.action_dim:
        raise ValueError(
            f"{where}: actions have {width} channels; {emb.name} has {emb.action_dim} ({', '.join(emb.action_names)})"
        )


def _load_datasets(
    rc: dict,
    codec: FrameCodec,
    layout: DataLayout,
    cache: str | None,
    emb: robots.Embodiment,
    progress: bool,
) -> tuple[list[LatentDataset], list[LatentDataset]]:
    """The training and validation sets as latents (encoded once, then read from ``cache``) of ``layout``'s views in
    its order, each checked against the layout and the embodiment. Without --val-data, validation holds out training
    episodes."""
    for d in rc["data"] + rc["val_data"]:  # the robot is checked from the metadata, before minutes of encoding
        _check_recording(d, emb)
    others = [d for d in rc["data"] if not shows_twin_objects(d)]
    if rc["object_weight"] > 0 and others:
        raise ValueError(
            f"--object-weight {rc['object_weight']:g}: the object cells come from the twin's colour masks, and "
            f"{', '.join(others)} is not the twin's scenes; pass --object-weight 0"
        )
    cache_dir = Path(cache) if cache else None
    cams = layout.cameras
    train_sets = [encode_dataset(d, codec, cams, cache_dir, progress) for d in rc["data"]]
    val_sets = [encode_dataset(d, codec, cams, cache_dir, progress) for d in rc["val_data"]]
    for ds in train_sets + val_sets:
        _check_data(ds, layout, emb, codec)
    if not val_sets:
        val_sets = _hold_out(train_sets, rc["val_fraction"])
    return train_sets, val_sets


def _report_outside_limits(sets: list[LatentDataset], emb: robots.Embodiment) -> dict:
    """Recorded joints (commands and states) outside the embodiment's limits: trained on as recorded — data is what
    happened, the limits are a contract on what a policy commands — and said once on stderr and in the model's
    metadata, so a user sees how far their data strays before a replay or a policy meets a limit."""
    reports = [emb.outside_limits(np.concatenate([e.actions, e.state])) for ds in sets for e in ds.episodes]
    stray = robots.merge_limit_reports(reports)
    if stray["values"]:
        print(
            f"train: {stray['values']} recorded joint values of {stray['episodes']} episode(s) lie outside the limits "
            f"(at most {stray['max_excess']:.2g} past; {stray['by_channel']}); trained on as recorded",
            file=sys.stderr,
        )
    return stray


def _hold_out(sets: list[LatentDataset], fraction: float) -> list[LatentDataset]:
    """Move the last ``fraction`` of each set's episodes (at least one; none of a single-episode set) out of it:
    the validation sets they make."""
    held = []
    for ds in sets:
        n = max(1, int(round(len(ds) * fraction))) if len(ds) > 1 else 0
        held.append(LatentDataset(ds.episodes[len(ds) - n :], ds.cameras, ds.robot_type, ds.root))
        ds.episodes = ds.episodes[: len(ds) - n]
    return [h for h in held if len(h)]


class _ClipBank:
    """Uniform random 16-frame windows over latent episodes, with their conditioning features."""

    def __init__(self, datasets: list[LatentDataset], interface: ActionInterface, clip_len: int, context: int = 1):
        self.eps = [e for d in datasets for e in d.episodes if e.latents.shape[0] >= clip_len]
        if not self.eps:
            raise ValueError(f"no episode is at least {clip_len} frames long")
        self.windows = np.array([e.latents.shape[0] - clip_len + 1 for e in self.eps])
        self.cum = np.cumsum(self.windows)
        self.it, self.L, self.k = interface, clip_len, context
        self.mapper = None  # an EEMapper: batches then carry end-effector maps
        self.reprojector: Reprojector | None = None  # batches then carry each frame's warp into the context frame
        self.robot_maps = False  # batches then carry each frame's robot maps (episodes' ``robot``; after EE maps)
        self._rest: np.ndarray | None = None  # (episode, frame) where the arm rests: the held-still clips' frames

    def __len__(self) -> int:
        """Windows of the recorded episodes; an index past them (``draw``) is a held-still clip (``rest_frames``)."""
        return int(self.cum[-1])

    def rest_frames(self) -> np.ndarray:
        """[N, 2] (episode, frame) where the arm is at rest: every episode's first frame, and frames whose joints
        moved less than 2e-3 since the one before and match the command that led there to 5e-3 (rad, or the
        gripper's unit). Held still from such a frame — its latent repeated, its start commanded throughout — the
        scene does not change: what ``echoarena fidelity --still`` asks of a model, taught from the data itself."""
        if self._rest is None:
            rows = []
            for k, e in enumerate(self.eps):
                st, ac = np.asarray(e.state, np.float64), np.asarray(e.actions, np.float64)
                n = min(len(st), len(ac) + 1, e.latents.shape[0])
                calm = np.zeros(n, bool)
                calm[0] = True
                if n > 1:
                    moved = np.abs(st[1:n] - st[: n - 1]).max(1)
                    lag = np.abs(ac[: n - 1] - st[1:n]).max(1)
                    calm[1:] = (moved < 2e-3) & (lag < 5e-3)
                rows += [(k, c) for c in np.flatnonzero(calm)]
            self._rest = np.asarray(rows, np.int64).reshape(-1, 2)
        return self._rest

    def draw(self, rng: np.random.Generator, size: int, still: float = 0.0) -> np.ndarray:
        """A batch of clip indices; with ``still`` > 0 each is, with that probability, a held-still clip instead (an
        index ``len(self) + r`` into ``rest_frames``). ``still`` 0 draws exactly what earlier runs drew."""
        idx = rng.integers(len(self), size=size)
        if still > 0:
            held = rng.random(size) < still
            idx[held] = len(self) + rng.integers(len(self.rest_frames()), size=int(held.sum()))
        return idx

    def _held(self, i: int) -> tuple[int, int] | None:
        """(episode, rest frame) of a held-still clip index; None for a recorded window."""
        return None if i < len(self) else tuple(int(v) for v in self.rest_frames()[i - len(self)])

    def _start(self, k: int, c: int) -> np.ndarray:
        """The chunk start at context frame ``c``: the joints last commanded before it (the episode's first joints at
        its start) — what the arena hands a round as its start."""
        e = self.eps[k]
        return np.asarray(e.actions[c - 1] if c >= 1 else e.state[0], np.float64)

    def _context_frame(self, i: int) -> tuple[int, int]:
        """(episode, last context frame) of clip ``i``."""
        k, s = self.locate(i)
        return k, s + self.k - 1

    def _start_raw(self, k: int, c: int) -> np.ndarray | None:
        return self.it.start_features(self._start(k, c)) if self.it.with_start else None

    def locate(self, i: int) -> tuple[int, int]:
        """(episode, first frame) of window ``i`` (of a held-still clip: its rest frame, less the context)."""
        held = self._held(i)
        if held is not None:
            return held[0], held[1] - self.k + 1
        k = int(np.searchsorted(self.cum, i, side="right"))
        return k, int(i - (self.cum[k - 1] if k else 0))

    def recorded(self, k: int, s: int) -> int:
        """The index of episode ``k``'s recorded window from frame ``s``: ``locate``'s inverse, so that everything a
        clip is conditioned on (``batch``, ``maps``, ``grids``) can be had for any window of the data."""
        if not 0 <= s < self.windows[k]:
            raise IndexError(f"episode {k} has no {self.L}-frame window from frame {s}")
        return int((self.cum[k - 1] if k else 0) + s)

    def _raw(self, k: int, s: int) -> np.ndarray:
        """The actions of episode ``k``'s window from frame ``s`` that move it past its context frames, as the
        interface's raw features [L-context, D] (from the state at the last context frame)."""
        return self.it.raw_features(self._window_commands(k, s), self.eps[k].state[s + self.k - 1], check=False)

    def _window_commands(self, k: int, s: int) -> np.ndarray:
        """The recorded joint targets that move episode ``k``'s window from frame ``s`` past its context frames."""
        return np.asarray(self.eps[k].actions[s + self.k - 1 : s + self.L - 1])

    def _commands(self, i: int) -> np.ndarray:
        """The joint targets that move clip ``i`` past its context frames [L-context, A] (a held clip: its start)."""
        k, s = self.locate(i)
        if self._held(i) is not None:
            return np.repeat(self._start(k, s + self.k - 1)[None], self.L - self.k, 0)
        return self._window_commands(k, s)

    def clip(self, i: int) -> tuple[torch.Tensor, np.ndarray, torch.Tensor]:
        held = self._held(i)
        k, s = self.locate(i)
        e = self.eps[k]
        if held is not None:  # the rest frame's latent throughout, its start commanded throughout
            c = held[1]
            lat = e.latents[c : c + 1].float().expand(self.L, *e.latents.shape[1:]).clone()
            raw = self.it.raw_features(self._commands(i), self._start(k, c), check=False)
            objs = e.objects[c : c + 1].expand(self.L, *e.objects.shape[1:]) if e.objects is not None else None
        else:
            lat = e.latents[s : s + self.L].float()
            raw = self._raw(k, s)
            objs = e.objects[s : s + self.L] if e.objects is not None else None
        obj = objs.clone() if objs is not None else torch.zeros(lat.shape[:2] + lat.shape[3:], dtype=torch.bool)
        return lat, raw, obj

    def batch(self, idx: np.ndarray) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Latents [B, T, V, C, h, w], normalised features [B, T-context, D], object cells bool [B, T, V, h, w]."""
        lats, feats, objs = zip(*(self.clip(int(i)) for i in idx), strict=True)
        starts = [self._start_raw(*self._context_frame(int(i))) for i in idx]
        feats = torch.from_numpy(np.stack([self.it.conditioning(f, st) for f, st in zip(feats, starts, strict=True)]))
        return torch.stack(lats), feats, torch.stack(objs)

    def maps(self, idx: np.ndarray) -> torch.Tensor | None:
        """Per-frame maps [B, T, V, M, h, w] of the windows — end-effector maps, then robot maps (``StackedMaps``'s
        order) — zero on the context frames, which show the arm."""
        if self.mapper is None and not self.robot_maps:
            return None
        out = []
        for i in idx:
            parts = [self.mapper.maps(self._commands(int(i)))] if self.mapper is not None else []
            if self.robot_maps:
                parts.append(self._robot(int(i)))
            m = np.concatenate(parts, axis=2) if len(parts) > 1 else parts[0]
            out.append(np.concatenate([np.zeros((self.k, *m.shape[1:]), m.dtype), m]))
        return torch.from_numpy(np.stack(out))

    def _robot(self, i: int) -> np.ndarray:
        """Robot maps [L-context, V, R, h, w] of clip ``i``'s predicted frames, from its episode's cached ones (frame
        f: the robot at the command that led to f); a held-still clip: its rest frame's, throughout."""
        held = self._held(i)
        if held is not None:
            e, c = self.eps[held[0]], held[1]
            m = np.repeat(e.robot[c : c + 1], self.L - self.k, 0)
        else:
            k, s = self.locate(i)
            m = self.eps[k].robot[s + self.k : s + self.L]
        return m.astype(np.float32) / 255.0

    def grids(self, idx: np.ndarray) -> torch.Tensor | None:
        """Reprojection grids [B, T, V, h, w, 2] of the windows: each predicted frame's camera pose (its commanded
        joints) warped back into the last context frame's (the chunk start's); the context frames get none."""
        if self.reprojector is None:
            return None
        out = []
        for i in idx:
            g = self.reprojector.grids(self._start(*self._context_frame(int(i))), self._commands(int(i)))
            out.append(np.concatenate([np.full((self.k, *g.shape[1:]), OUTSIDE, g.dtype), g]))
        return torch.from_numpy(np.stack(out))

    def anchors(self, idx: np.ndarray) -> torch.Tensor:
        """The first latent of each window's episode [B, V, C, h, w] (what the arena has: the first observation)."""
        return torch.stack([self.eps[self.locate(int(i))[0]].latents[0].float() for i in idx])


@dataclass
class _Banks:
    """The training clips and the validation clips (None: no validation episodes), which share the action interface
    and, with --ee-maps, the end-effector mapper."""

    train: _ClipBank
    val: _ClipBank | None
    mapper: EEMapper | None
    reprojector: Reprojector | None = None
    robot_mapper: RobotMapper | None = None

    @property
    def interface(self) -> ActionInterface:
        return self.train.it

    def use(self, interface: ActionInterface) -> None:
        """Normalise both banks' actions with ``interface`` (a resumed run's own)."""
        self.train.it = interface
        if self.val:
            self.val.it = interface


def _build_banks(
    train_sets: list[LatentDataset],
    val_sets: list[LatentDataset],
    rc: dict,
    preset: Preset,
    emb: robots.Embodiment,
    init_meta: dict | None,
    latent_hw: tuple[int, int],
    image_size: tuple[int, int],
    cache: Path | None = None,
    progress: bool = False,
) -> _Banks:
    """Clip banks of ``context_frames`` clean frames and one round of predicted ones, their action interface (the
    --init model's normalisation, or one fitted on 512 random training windows) and, with --ee-maps, their mapper."""
    if _same_interface(init_meta, rc):
        interface = ActionInterface.from_dict(init_meta["interface"], emb)
        if interface.with_start and not rc["state_conditioning"]:
            raise ValueError(
                f"--init {rc['init']}: its DiT reads the chunk's start joints; pass --state-conditioning to continue "
                "from it"
            )
        interface.with_start = rc["state_conditioning"]  # grown onto it (the DiT's new input columns start at zero)
    else:
        interface = ActionInterface(rc["interface"], emb, with_start=rc["state_conditioning"])
    K = rc["context_frames"]
    L = preset.num_frames + K - 1  # K clean frames, then a round of num_frames - 1 predicted ones
    bank = _ClipBank(train_sets, interface, L, K)
    if interface.mean is None:
        fit_rng = np.random.default_rng(rc["seed"])
        interface.fit(np.concatenate([bank.clip(int(i))[1] for i in fit_rng.integers(len(bank), size=512)]))
    val_bank = _ClipBank(val_sets, interface, L, K) if val_sets else None
    mapper = None
    if rc["ee_maps"]:
        mapper = _ee_mapper(rc, image_size, emb, init_meta, train_sets[0].cameras, latent_hw, interface)
        bank.mapper = mapper
        if val_bank:
            val_bank.mapper = mapper
    reprojector = None
    if rc["reproject"]:
        reprojector = _reprojector(rc, image_size, emb, init_meta, train_sets[0].cameras, latent_hw, interface)
        bank.reprojector = reprojector
        if val_bank:
            val_bank.reprojector = reprojector
    robot_mapper = None
    if rc["robot_maps"]:
        robot_mapper = _robot_mapper(rc, image_size, emb, init_meta, train_sets[0].cameras, latent_hw, interface)
        for ds in train_sets + val_sets:
            for e, m in zip(ds.episodes, frame_maps(ds, robot_mapper, cache, progress), strict=True):
                e.robot = m
        for b in (bank, val_bank):
            if b is not None:
                b.robot_maps = True
    return _Banks(bank, val_bank, mapper, reprojector, robot_mapper)


def _rig(rc: dict, image_size: tuple[int, int], init_meta: dict | None, key: str, field: str, read, flag: str) -> dict:
    """The cameras' geometry a run's inputs need (``read``: the calibration or the mounts of a dataset): the --init
    model's (its ``meta[key][field]``), or the one all --data sets share."""
    if init_meta and init_meta.get(key):
        return init_meta[key][field]
    rigs = [read(d, tuple(image_size)) for d in rc["data"]]
    if any(r != rigs[0] for r in rigs[1:]):
        raise ValueError(f"{flag}: the --data sets carry different camera {field}; train on one rig")
    return rigs[0]


def _ee_mapper(
    rc: dict,
    image_size: tuple[int, int],
    emb: robots.Embodiment,
    init_meta: dict | None,
    cameras: list[str],
    latent_hw: tuple[int, int],
    interface: ActionInterface,
) -> EEMapper:
    """The end-effector maps of --ee-maps, in the --init model's camera calibration or the one all --data sets share."""
    calib = _rig(rc, image_size, init_meta, "ee_maps", "calibration", dataset_calibration, "--ee-maps")
    return EEMapper(emb, calib, cameras, tuple(image_size), latent_hw, interface.kinematics)


def _reprojector(
    rc: dict,
    image_size: tuple[int, int],
    emb: robots.Embodiment,
    init_meta: dict | None,
    cameras: list[str],
    latent_hw: tuple[int, int],
    interface: ActionInterface,
) -> Reprojector:
    """The warps of --reproject, in the --init model's camera mounts or the ones all --data sets share."""
    mounts = _rig(rc, image_size, init_meta, "reprojection", "mounts", dataset_mounts, "--reproject")
    return Reprojector(emb, mounts, cameras, tuple(image_size), latent_hw, interface.kinematics)


def _robot_mapper(
    rc: dict,
    image_size: tuple[int, int],
    emb: robots.Embodiment,
    init_meta: dict | None,
    cameras: list[str],
    latent_hw: tuple[int, int],
    interface: ActionInterface,
) -> RobotMapper:
    """The robot maps of --robot-maps: the --init model's rig, or the fixed cameras' calibration and the mounted
    cameras' mounts that all --data sets share."""
    calib = _rig(rc, image_size, init_meta, "robot_maps", "calibration", dataset_calibration, "--robot-maps")
    mounts = _rig(rc, image_size, init_meta, "robot_maps", "mounts", dataset_mounts, "--robot-maps")
    return RobotMapper(emb, calib, mounts, cameras, tuple(image_size), latent_hw, interface.kinematics)


def _map_channels(rc: dict, latent_hw: tuple[int, int], image_size: tuple[int, int]) -> int:
    """The DiT's per-frame map channels this run's inputs fill: end-effector maps, then robot maps."""
    fold = int(image_size[0]) // int(latent_hw[0])
    return (EE_MAP_CHANNELS if rc["ee_maps"] else 0) + (robot_map_channels(fold) if rc["robot_maps"] else 0)


# -- the DiT: fresh, or grown from an --init model -----------------------------------------------------------------


def _load_init(init: str) -> tuple[Path, dict]:
    model = model_folder(init)
    if not (model / "echoarena.json").is_file():
        raise FileNotFoundError(
            f"--init {init}: no world model there (expected echoarena.json or model/echoarena.json)"
        )
    return model, json.loads((model / "echoarena.json").read_text())


def _initial_model(rc: dict) -> tuple[Path | None, dict | None]:
    """The --init model's folder and metadata (None, None without --init). A model of another interface gives its
    video layers: its action input layer is learned anew (``ActionDiT.reembedded``), its normalisation refitted, so
    every interface of a comparison can start from the same pre-training."""
    if not rc["init"]:
        return None, None
    return _load_init(rc["init"])


def _same_interface(init_meta: dict | None, rc: dict) -> bool:
    return bool(init_meta) and init_meta["interface"]["name"] == rc["interface"]


def _build_dit(
    rc: dict,
    preset: Preset,
    codec: FrameCodec,
    cameras: list[str],
    latent_hw: tuple[int, int],
    banks: _Banks,
    init_dir: Path | None,
    image_size: tuple[int, int] = (0, 0),
) -> ActionDiT:
    """The DiT this stage trains on latents [V, C, h, w] of ``cameras``: the --init model's (grown by the inputs
    this run adds), or a fresh one of the preset's architecture with this run's settings, seeded."""
    lat_h, lat_w = latent_hw
    if lat_h % rc["patch_size"] or lat_w % rc["patch_size"]:
        raise ValueError(
            f"--patch-size {rc['patch_size']}: the VAE's latents are {lat_h}x{lat_w}, which it does not divide; "
            "pick a divisor of both"
        )
    if init_dir is not None:
        return _dit_from_init(init_dir, rc, cameras, latent_hw, banks.interface, image_size)
    torch.manual_seed(rc["seed"])
    return ActionDiT(
        in_channels=codec.latent_channels,
        latent_height=lat_h,
        latent_width=lat_w,
        num_views=len(cameras),
        num_frames=banks.train.L,
        action_dim=banks.interface.dim,
        **dict(
            preset.model,
            concat_condition=rc["concat_condition"],
            patch_size=rc["patch_size"],
            cond_noise_conditioning=rc["cond_noise"] > 0,
            anchor_condition=rc["anchor"],
            context_frames=rc["context_frames"],
            map_channels=_map_channels(rc, latent_hw, image_size),
            reproject_condition=rc["reproject"],
        ),
    )


def _dit_from_init(
    init_dir: Path,
    rc: dict,
    cameras: list[str],
    latent_hw: tuple[int, int],
    interface: ActionInterface,
    image_size: tuple[int, int] = (0, 0),
) -> ActionDiT:
    """The --init model's DiT, refused by name where it does not fit this data or run; the conditioning inputs this
    run adds (--cond-noise, --anchor, --ee-maps) are grown onto it with zero weights, so it starts as the model it
    grows from. An input it has cannot be dropped."""
    lat_h, lat_w = latent_hw
    model = ActionDiT.from_pretrained(init_dir / "dit", torch_dtype=torch.float32, low_cpu_mem_usage=False)
    init_meta = json.loads((init_dir / "echoarena.json").read_text())
    theirs = init_meta["interface"]
    if theirs["name"] != interface.name:  # another interface's pre-training: its action input is learned anew
        model = model.reembedded(interface.dim)
    want = {"num_views": len(cameras), "latent_height": lat_h, "latent_width": lat_w}
    if model.config["action_dim"] not in (interface.dim, interface.frame_dim):
        want["action_dim"] = interface.dim
    bad = {k: (model.config[k], v) for k, v in want.items() if model.config[k] != v}
    if bad:
        raise ValueError(f"--init {rc['init']}: its DiT does not fit this data: {bad} (model, data)")
    has = bool(model.config.get("concat_condition", False))
    if has != rc["concat_condition"]:
        raise ValueError(
            f"--init {rc['init']}: its DiT has concat_condition={has}, this run asks for "
            f"{rc['concat_condition']}; pass --{'' if has else 'no-'}concat-condition to continue from it"
        )
    has_level = bool(model.config.get("cond_noise_conditioning", False))
    if has_level and rc["cond_noise"] == 0:
        raise ValueError(
            f"--init {rc['init']}: its DiT was trained on noised conditioning frames; pass --cond-noise S > 0 "
            "to continue from it"
        )
    has_anchor = bool(model.config.get("anchor_condition", False))
    if has_anchor and not rc["anchor"]:
        raise ValueError(f"--init {rc['init']}: its DiT reads an anchor frame; pass --anchor to continue from it")
    grow = {}  # inputs this run adds, with zero weights: the grown model starts as the one it grows from
    if rc["cond_noise"] > 0 and not has_level:
        grow["cond_noise_conditioning"] = True
    if rc["anchor"] and not has_anchor:
        grow["anchor_condition"] = True
    has_maps = int(model.config.get("map_channels", 0)) > 0
    has_robot = bool(init_meta.get("robot_maps"))
    has_ee = has_maps and (bool(init_meta.get("ee_maps")) or not has_robot)  # (older models: maps were EE maps)
    if has_ee and not rc["ee_maps"]:
        raise ValueError(f"--init {rc['init']}: its DiT reads end-effector maps; pass --ee-maps to continue from it")
    if has_robot and not rc["robot_maps"]:
        raise ValueError(f"--init {rc['init']}: its DiT reads robot maps; pass --robot-maps to continue from it")
    if rc["ee_maps"] and not has_ee and has_robot:
        raise ValueError(
            f"--ee-maps: --init {rc['init']} reads robot maps but no end-effector maps, and those come first in the "
            "map input; train from a model with end-effector maps, or drop --ee-maps"
        )
    if (rc["ee_maps"] and not has_ee) or (rc["robot_maps"] and not has_robot):
        grow["map_channels"] = _map_channels(rc, latent_hw, image_size)
    has_warp = bool(model.config.get("reproject_condition", False))
    if has_warp and not rc["reproject"]:
        raise ValueError(f"--init {rc['init']}: its DiT reads reprojected context; pass --reproject to go on from it")
    if rc["reproject"] and not has_warp:
        grow["reproject_condition"] = True
    if model.config["action_dim"] != interface.dim:  # --state-conditioning grown on: the start's columns
        grow["action_dim"] = interface.dim
    if grow:
        torch.manual_seed(rc["seed"])
        model = model.grown(**grow)
    K = rc["context_frames"]
    if int(model.config.get("context_frames", 1)) != K:
        raise ValueError(
            f"--init {rc['init']}: its DiT reads {model.config.get('context_frames', 1)} context frame(s), this "
            f"run asks for {K}; pass --context-frames {model.config.get('context_frames', 1)} to continue from it"
        )
    if model.config["patch_size"] != rc["patch_size"]:
        raise ValueError(
            f"--init {rc['init']}: its DiT has patch size {model.config['patch_size']}, this run asks for "
            f"{rc['patch_size']}; pass --patch-size {model.config['patch_size']} to continue from it"
        )
    return model


# -- the objective -------------------------------------------------------------------------------------------------


@dataclass
class Objective:
    """What the DiT learns and how its error is scored, for training, validation and pushforward alike: the DDPM
    ``scheduler`` and what it predicts (epsilon, v, or the clean frames), ``residual`` frames (differences from the
    last conditioning latent), the ``context_frames`` K that lead a clip clean and unscored, the extra weight on
    object cells, and the conditioning's training augmentations (noise up to ``cond_noise``, the episode's first
    latent as ``anchor``, up to ``pushforward`` model-made rounds before the conditioning frame)."""

    prediction_type: str
    residual: bool
    context_frames: int
    object_weight: float
    cond_noise: float
    anchor: bool
    pushforward: int
    scheduler: DDPMScheduler
    rollout_sampler: SchedulerMixin  # the arena's default sampler: what the --pushforward rounds are made with

    @classmethod
    def of_run(cls, rc: dict) -> Objective:
        sched = training_scheduler(rc["objective"]["prediction_type"])
        sampler = make_sampler(DEFAULT_SAMPLER, dict(sched.config))
        sampler.set_timesteps(DEFAULT_STEPS)
        return cls(
            prediction_type=rc["objective"]["prediction_type"],
            residual=rc["objective"]["residual"],
            context_frames=rc["context_frames"],
            object_weight=rc["object_weight"],
            cond_noise=rc["cond_noise"],
            anchor=rc["anchor"],
            pushforward=rc["pushforward"],
            scheduler=sched,
            rollout_sampler=sampler,
        )

    def pred_target(
        self,
        net: ActionDiT,
        x0: torch.Tensor,
        a: torch.Tensor,
        t: torch.Tensor,
        noise: torch.Tensor,
        cond_gen: torch.Generator | None = None,
        anchor: torch.Tensor | None = None,
        cond: torch.Tensor | None = None,
        maps: torch.Tensor | None = None,
        reproject: torch.Tensor | None = None,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """The DiT's prediction and its target for the predicted frames (the conditioning frames are not scored).

        ``cond_gen`` (training with --cond-noise S): each clip's conditioning latent gets Gaussian noise, drawn from
        it, of a std drawn from U[0, S], and the model is told that std. ``cond`` [B, 1, V, C, h, w] (training with
        --pushforward) replaces the clip's true first latent with the model's own prediction of it. Either way
        residual targets are taken from the latent it was given, so what it learns is to repair the context's
        errors, not to carry them on. Validation keeps it clean."""
        K = self.context_frames
        cond, level = (x0[:, :K] if cond is None else cond), None
        if cond_gen is not None:
            level = torch.rand(len(x0), generator=cond_gen) * self.cond_noise
            shape = (len(x0), K, *x0.shape[2:])
            cond = cond + level.view(-1, 1, 1, 1, 1, 1) * torch.randn(shape, generator=cond_gen)
        z = x0.clone()
        if self.residual:  # predicted frames as differences from the last conditioning frame
            z[:, K:] = x0[:, K:] - cond[:, -1:]
        zt = self.scheduler.add_noise(z, noise, t)
        zt[:, :K] = cond  # the conditioning frames are not diffused
        kw = {} if anchor is None else {"anchor": anchor}
        if maps is not None:
            kw["maps"] = maps
        if reproject is not None:
            kw["reproject"] = reproject
        pred = net(zt, t, a, **kw) if level is None else net(zt, t, a, cond_level=level, **kw)
        if self.prediction_type == "epsilon":
            target = noise
        elif self.prediction_type == "sample":  # x-prediction (JiT): the clean (residual) frames themselves
            target = z
        else:
            target = self.scheduler.get_velocity(z, noise, t)
        return pred[:, K:], target[:, K:]

    def object_cells(self, obj: torch.Tensor) -> torch.Tensor:
        """Latent cells where a task object is (target frame) or was (last conditioning frame): [B, T-K, V, 1, h, w]."""
        K = self.context_frames
        return (obj[:, K:] | obj[:, K - 1 : K]).unsqueeze(3).float()

    def weighted(self, pred: torch.Tensor, target: torch.Tensor, obj: torch.Tensor) -> torch.Tensor:
        """The loss: the mean squared error, with the object cells weighted ``1 + object_weight``."""
        if self.object_weight <= 0:
            return F.mse_loss(pred, target)
        # A cube covers one or two of the 144 cells of a 12×12 latent view: with a plain mean the DiT can smear it
        # away at almost no cost. Weight the cells where an object is (target frame) or was (conditioning frame).
        w = 1.0 + self.object_weight * self.object_cells(obj)
        err = (pred - target) ** 2
        return (w * err).sum() / (w.sum() * err.shape[3])

    def batch_loss(
        self,
        model: ActionDiT,
        bank: _ClipBank,
        idx: np.ndarray,
        rng: np.random.Generator,
        gen: torch.Generator,
        net: Callable[..., torch.Tensor] | None = None,
    ) -> torch.Tensor:
        """The training loss on the clips ``idx`` of ``bank``: their timesteps, noise and conditioning augmentations
        drawn from ``rng`` and ``gen`` (in an order a resumed run repeats exactly). ``net``: what computes the
        scored prediction (``model`` compiled, with --compile); the pushforward rounds always run ``model``."""
        x0, a, obj = bank.batch(idx)
        anchor = bank.anchors(idx) if self.anchor else None
        cond = None
        if self.pushforward:
            cond = pushed_conditioning(
                model, bank, idx, x0, anchor, self.pushforward, rng, gen, self.rollout_sampler, self.residual
            )[0]
        t = torch.randint(0, self.scheduler.config.num_train_timesteps, (len(x0),), generator=gen)
        noise = torch.randn(x0.shape, generator=gen)
        pred, target = self.pred_target(
            model if net is None else net,
            x0,
            a,
            t,
            noise,
            cond_gen=gen if self.cond_noise > 0 else None,
            anchor=anchor,
            cond=cond,
            maps=bank.maps(idx),
            reproject=bank.grids(idx),
        )
        return self.weighted(pred, target, obj)


@torch.no_grad()
def pushed_conditioning(
    model: ActionDiT,
    bank: _ClipBank,
    idx: np.ndarray,
    x0: torch.Tensor,
    anchor: torch.Tensor | None,
    max_rounds: int,
    rng: np.random.Generator,
    gen: torch.Generator,
    sampler,
    residual: bool,
) -> tuple[torch.Tensor, list[int]]:
    """``--pushforward K``: the conditioning latents [B, 1, V, C, h, w] of the clips ``idx`` (latents ``x0``) as the
    model itself predicts them, and each clip's number of rounds k.

    Each clip draws k in 0..K (at most the whole rounds before its first frame) and its conditioning latent becomes
    what the model predicts for that frame after k closed-loop rounds from the true frame k rounds earlier — with the
    arena's sampler and the episode's actions (and whatever else the clip reads: the chunk start, its maps, its warps
    into the round's own context frame), each round conditioned on the last one's final frame, exactly as
    ``WorldModel.step`` chains them (tests check the two agree). The loss still scores the true frames: the model
    learns to pull its own drifted context back to the data (the pushforward trick of neural PDE solvers; Diffusion
    Forcing's motivation)."""
    L, R = bank.L, bank.L - 1
    locs = [bank.locate(int(i)) for i in idx]
    draws = rng.integers(0, max_rounds + 1, size=len(idx))
    # A held-still clip (--still-clips) has no rounds before it: it keeps its rest frame.
    ks = [
        0 if bank._held(int(i)) is not None else min(int(d), s // R)
        for i, d, (_, s) in zip(idx, draws, locs, strict=True)
    ]
    cond = x0[:, 0].clone()
    was_training = model.training
    model.eval()
    for m in range(1, max(ks) + 1):  # round m of every clip that has at least m
        rows = [b for b, k in enumerate(ks) if k >= m]
        # Each round is a recorded window of the same episode, conditioned on all that the clip itself is: its
        # features (with the chunk start under --state-conditioning), maps and warps into its own context frame.
        widx = np.array([bank.recorded(locs[b][0], locs[b][1] - R * (ks[b] - m + 1)) for b in rows])
        true, feats, _ = bank.batch(widx)
        c_in = true[:, 0] if m == 1 else cond[rows]
        x = torch.randn((len(rows), L, *c_in.shape[1:]), generator=gen)
        x = denoise(
            model,
            sampler,
            sampler.timesteps,
            x,
            c_in,
            feats,
            anchor=None if anchor is None else anchor[rows],
            maps=bank.maps(widx),
            reproject=bank.grids(widx),
        )
        cond[rows] = x[:, -1] + c_in if residual else x[:, -1]
    model.train(was_training)
    return cond[:, None], ks


# -- the trainer state: checkpoint, resume ------------------------------------------------------------------------


def _ema(model: ActionDiT, preset: Preset) -> EMAModel:
    return EMAModel(model.parameters(), decay=preset.ema_decay, use_ema_warmup=True, inv_gamma=1.0, power=2 / 3)


def _adamw(model: ActionDiT, lr: float) -> torch.optim.AdamW:
    return torch.optim.AdamW(model.parameters(), lr=lr, weight_decay=0.0)


@dataclass
class TrainerState:
    """Everything a training step changes, and what ``checkpoint/`` saves so that a resumed run continues the exact
    same sequence of batches: the live DiT, its EMA, the optimiser, the batch (numpy) and noise (torch) generators,
    the action normalisation, the step and the wall time of the earlier legs. ``warm_from`` is the step a resume
    from an fp16 export started at (the lr warms up from there); ``legs`` the earlier legs of the run that reached
    this one only as exports."""

    model: ActionDiT
    ema: EMAModel
    opt: torch.optim.AdamW
    rng: np.random.Generator
    gen: torch.Generator
    interface: ActionInterface
    step: int = 0
    elapsed: float = 0.0
    warm_from: int | None = None
    legs: list | None = None

    @classmethod
    def start(cls, model: ActionDiT, interface: ActionInterface, preset: Preset, rc: dict) -> TrainerState:
        """Step 0 of a run: the EMA starts at the model's weights, the generators at the run's seed."""
        model.train()
        ema, opt = _ema(model, preset), _adamw(model, rc["lr"])
        return cls(
            model, ema, opt, np.random.default_rng(rc["seed"]), torch.Generator().manual_seed(rc["seed"]), interface
        )

    def elapsed_since(self, t_start: float) -> float:
        """Seconds of training so far: the earlier legs' and this leg's since ``t_start``."""
        return self.elapsed + time.time() - t_start

    def optimiser_step(self, loss: torch.Tensor, lr: float, grad_clip: float) -> torch.Tensor:
        """Back-propagate ``loss``, clip the gradient, step the optimiser and the EMA; returns the gradient norm.
        ``lr``: this step's scheduled rate (``scheduled_lr``)."""
        if self.warm_from is not None:  # after a resume from an export: ramp the lr back up
            lr = lr * min(1.0, (self.step - self.warm_from + 1) / RESUME_WARMUP)
        for g in self.opt.param_groups:
            g["lr"] = lr
        self.opt.zero_grad(set_to_none=True)
        loss.backward()
        gnorm = torch.nn.utils.clip_grad_norm_(self.model.parameters(), grad_clip)
        self.opt.step()
        self.ema.step(self.model.parameters())
        self.step += 1
        return gnorm

    def save(self, run: Path, t_start: float) -> None:
        """Write ``run/checkpoint`` (atomically: a process killed meanwhile leaves the previous one)."""
        ckpt, tmp = run / "checkpoint", run / "checkpoint.tmp"
        shutil.rmtree(tmp, ignore_errors=True)
        self.model.save_pretrained(tmp / "dit", safe_serialization=True)
        torch.save(
            {
                "step": self.step,
                "elapsed": self.elapsed_since(t_start),
                "ema": self.ema.state_dict(),
                "optim": self.opt.state_dict(),
                "numpy_rng": self.rng.bit_generator.state,
                "torch_rng": self.gen.get_state(),
                "interface": self.interface.to_dict(),
                "warmup_from": self.warm_from,
                "resumed_from": self.legs,
            },
            tmp / "trainer.pt",
        )
        if ckpt.exists():
            shutil.rmtree(run / "checkpoint.old", ignore_errors=True)
            ckpt.replace(run / "checkpoint.old")
        tmp.replace(ckpt)
        shutil.rmtree(run / "checkpoint.old", ignore_errors=True)

    def load(self, ckpt: Path, emb: robots.Embodiment) -> None:
        """Continue from the checkpoint folder ``ckpt`` exactly where it was saved."""
        state = torch.load(ckpt / "trainer.pt", weights_only=False)
        self.model.load_state_dict(ActionDiT.from_pretrained(ckpt / "dit", low_cpu_mem_usage=False).state_dict())
        self.ema.load_state_dict(state["ema"])
        self.opt.load_state_dict(state["optim"])
        self.rng.bit_generator.state = state["numpy_rng"]
        self.gen.set_state(state["torch_rng"])
        self.step, self.elapsed = state["step"], state["elapsed"]
        self.interface = ActionInterface.from_dict(state["interface"], emb)
        self.warm_from, self.legs = state.get("warmup_from"), state.get("resumed_from")

    def restore_export(
        self, source: str, export: Path, meta: dict, preset: Preset, rc: dict, emb: robots.Embodiment
    ) -> None:
        """Continue from the fp16 export ``export`` (``source`` as --resume-from named it, ``meta`` its
        echoarena.json) that this very run made: its step, wall time, EMA weights and action normalisation."""
        saved = ActionDiT.from_pretrained(export / "dit", torch_dtype=torch.float32, low_cpu_mem_usage=False)
        want = {k: v for k, v in self.model.config.items() if not k.startswith("_")}
        got = {k: saved.config.get(k) for k in want}
        if got != want:
            bad = sorted(k for k in want if got[k] != want[k])
            raise ValueError(f"--resume-from {source}: its DiT differs from this run's in {', '.join(bad)}")
        self.model.load_state_dict(saved.state_dict())
        # The export holds the EMA weights only: they become both the live and the averaged weights; the optimiser
        # starts afresh (its state is never committed), with RESUME_WARMUP steps of lr warm-up so Adam's first,
        # full-size updates do not throw the weights off; the EMA's decay continues where the run left it.
        self.ema, self.opt = _ema(self.model, preset), _adamw(self.model, rc["lr"])
        step = int(meta["train"]["step"])
        self.step = step
        self.elapsed = float(meta["train"].get("minutes", 0.0)) * 60
        self.ema.optimization_step = step
        self.rng = np.random.default_rng([rc["seed"], step])  # a resumed leg draws its own, reproducible batches
        self.gen = torch.Generator().manual_seed(rc["seed"] * 1_000_003 + step)
        self.interface = ActionInterface.from_dict(meta["interface"], emb)
        self.warm_from = step
        self.legs = [
            {
                "from": str(source),
                "step": step,
                "minutes": meta["train"].get("minutes"),
                "commit": meta["train"].get("commit"),
                "command": meta["train"].get("command"),
            },
            *(meta["train"].get("resumed_from") or []),
        ]


def _check_resumable(export: Path, meta: dict, rc: dict) -> None:
    """Refuse to continue from an export that another recipe, data or codec made: the resumed run must be the same
    run. Paths are compared by their folder names (the export was made on another machine); the codec by its bytes."""
    old = dict(meta.get("train", {}).get("config") or {})
    if not old:
        raise ValueError(f"--resume-from {export}: its echoarena.json records no training config; use --init instead")

    def names(v):
        if v is None:
            return None
        return [Path(x).name for x in v] if isinstance(v, list) else Path(v).name

    old = {**_legacy_settings(old), **old}  # settings newer than the export: what it was trained with
    free = {"steps", "out", "ckpt_every", "val_every"} | ({"init"} if _own_export(rc, export) else set())
    diff = sorted(
        k
        for k in rc
        if k not in free  # cadence, not the result; the init when it is this export (_own_export)
        and (names(old.get(k)) != names(rc[k]) if k in _PATH_SETTINGS else old.get(k) != rc[k])
    )
    if diff:
        raise ValueError(
            f"--resume-from {export}: that model was trained with other settings ({', '.join(diff)}); resume with "
            "the command in its README.md (paths may differ) or start it with --init as a new stage"
        )
    if (Path(rc["vae"]) / "config.json").is_file() and (export / "vae" / "config.json").is_file():
        from diffusers import AutoencoderKL

        from echoarena.wm.vae.codec import latent_fingerprint

        def encodes(folder: Path) -> str:
            return latent_fingerprint(AutoencoderKL.from_pretrained(folder, low_cpu_mem_usage=False))

        if encodes(Path(rc["vae"])) != encodes(export / "vae"):  # a decoder fine-tuned since is the same latents
            raise ValueError(
                f"--resume-from {export}: --vae {rc['vae']} is not the codec that model was trained on (another "
                "encoder or latent scale; a decoder-only fine-tune of that codec would do)"
            )
    step = int(meta["train"].get("step", 0))
    if step >= rc["steps"]:
        raise ValueError(f"--resume-from {export}: it already has {step} steps; pass --steps above {step}")


def _resume(
    state: TrainerState, run: Path, resume_from: str | None, rc: dict, preset: Preset, emb: robots.Embodiment
) -> None:
    """Continue ``state`` from the run folder's checkpoint, or (none there) from ``resume_from``, an export of this
    run; the log loses the steps that are run again, and a resume from an export is logged."""
    log_path = run / "log.jsonl"
    if (run / "checkpoint").is_dir():
        state.load(run / "checkpoint", emb)
        _truncate_log(log_path, state.step)
    elif resume_from:
        export = model_folder(resume_from)
        if not (export / "echoarena.json").is_file():
            raise FileNotFoundError(f"--resume-from {resume_from}: no exported world model there")
        meta = json.loads((export / "echoarena.json").read_text())
        _check_resumable(export, meta, rc)
        state.restore_export(resume_from, export, meta, preset, rc, emb)
        _truncate_log(log_path, state.step)
        with log_path.open("a") as f:
            f.write(
                json.dumps({"step": state.step, "resumed_from": str(resume_from), "time_s": round(state.elapsed, 1)})
                + "\n"
            )


# -- validation ----------------------------------------------------------------------------------------------------


@dataclass
class _ValidationBatch:
    """A fixed validation batch: the same clips, timesteps and noise at every evaluation."""

    latents: torch.Tensor
    feats: torch.Tensor
    objects: torch.Tensor
    t: torch.Tensor
    noise: torch.Tensor
    anchors: torch.Tensor | None
    maps: torch.Tensor | None
    grids: torch.Tensor | None = None

    @classmethod
    def draw(cls, bank: _ClipBank, clips: int, anchor: bool) -> _ValidationBatch:
        vidx = np.random.default_rng(12345).integers(len(bank), size=clips)
        vx, va, vo = bank.batch(vidx)
        vg = torch.Generator().manual_seed(12345)
        vt = torch.randint(0, 1000, (len(vx),), generator=vg)
        vn = torch.randn(vx.shape, generator=vg)
        return cls(vx, va, vo, vt, vn, bank.anchors(vidx) if anchor else None, bank.maps(vidx), bank.grids(vidx))


@torch.no_grad()
def _validation_metrics(state: TrainerState, objective: Objective, val: _ValidationBatch | None) -> dict:
    """The training loss of the EMA weights on the fixed validation batch, and the plain MSE on its object cells
    alone — the cells a 12×12 latent gives a cube are too few to move the first, so the second says whether it is
    kept."""
    if val is None:
        return {"val_loss": None}
    model, ema = state.model, state.ema
    ema.store(model.parameters())
    ema.copy_to(model.parameters())
    model.eval()
    try:
        losses, obj_err, obj_n = [], 0.0, 0.0
        for i in range(0, len(val.latents), 8):
            sl = slice(i, i + 8)
            pred, target = objective.pred_target(
                model,
                val.latents[sl],
                val.feats[sl],
                val.t[sl],
                val.noise[sl],
                anchor=None if val.anchors is None else val.anchors[sl],
                maps=None if val.maps is None else val.maps[sl],
                reproject=None if val.grids is None else val.grids[sl],
            )
            losses.append(float(objective.weighted(pred, target, val.objects[sl])))
            cells = objective.object_cells(val.objects[sl])
            obj_err += float((((pred - target) ** 2) * cells).sum())
            obj_n += float(cells.sum()) * pred.shape[3]
    finally:
        ema.restore(model.parameters())
        model.train()
    out = {"val_loss": round(float(np.mean(losses)), 5)}
    if obj_n:
        out["val_object_loss"] = round(obj_err / obj_n, 5)
    return out


# -- the exported world model --------------------------------------------------------------------------------------


def _robot_description(emb: robots.Embodiment) -> dict:
    """What a model records of a robot the registry does not know: its description and its kinematic file (URDF or
    MJCF) at robot/ — or, for a robot described from a dataset's metadata, the description alone (names, limits)."""
    if emb.urdf is None:
        return emb.to_dict()
    return dict(emb.to_dict(), urdf=f"robot/{Path(emb.urdf).name}", source_urdf=str(emb.urdf))


def _model_metadata(
    preset: Preset, emb: robots.Embodiment, layout: DataLayout, banks: _Banks, interface: ActionInterface, rc: dict
) -> dict:
    """The export's echoarena.json without its ``train`` record (filled in at each export); the views and image size
    are the training data's."""
    return {
        "format": MODEL_FORMAT,
        "preset": preset.name,
        "embodiment": emb.name,
        # A robot the registry does not know travels with the model: its description, and its kinematic file copied
        # into robot/ (export_model), so every command that loads the model knows the robot.
        "robot": None if robots.is_registered(emb) else _robot_description(emb),
        "cameras": list(layout.cameras),
        "image_size": list(layout.image_size),
        "num_frames": banks.train.L,
        "context_frames": rc["context_frames"],
        "ee_maps": banks.mapper.to_dict() if banks.mapper else None,
        "reprojection": banks.reprojector.to_dict() if banks.reprojector else None,
        "robot_maps": banks.robot_mapper.to_dict() if banks.robot_mapper else None,
        "interface": interface.to_dict(),
        "objective": {
            "prediction_type": rc["objective"]["prediction_type"],
            "residual": rc["objective"]["residual"],
            "object_weight": rc["object_weight"],
            "cond_noise": rc["cond_noise"],
            "anchor": rc["anchor"],
            "pushforward": rc["pushforward"],
        },
        "control_hz": emb.control_hz,
        "train": {},
    }


@dataclass
class _Export:
    """What ``run/model`` records beside the weights: the metadata, the codec it ships, and how the run was made
    (``commit``: the code this leg of the run started from — the tree may change while it trains)."""

    run: Path
    codec_dir: Path
    meta: dict
    rc: dict
    preset: Preset
    command: str
    commit: str
    train_clips: int
    init_meta: dict | None

    def write(self, state: TrainerState, t_start: float, last: dict) -> None:
        """Export the EMA DiT at ``state``'s step, with ``last`` (the latest log entry) on its card."""
        self.meta["train"] = {
            "step": state.step,
            "minutes": state.elapsed_since(t_start) / 60,
            "commit": self.commit,
            "machine": machine(),
            "train_clips": self.train_clips,
            "grad_clip": self.preset.grad_clip,
            "ema_decay": self.preset.ema_decay,
            "config": self.rc,
            "val_loss": last.get("val_loss"),
            "val_object_loss": last.get("val_object_loss"),
            "command": self.command,
            "resumed_from": state.legs,
        }
        card = _model_card(self.meta, self.rc, last, self.command, self.init_meta)
        export_model(self.run, state.model, state.ema, self.codec_dir, self.meta, card)


def export_model(run: Path, model: ActionDiT, ema: EMAModel, codec_dir: Path, meta: dict, card: str) -> Path:
    """Write ``run/model``: VAE, EMA DiT in fp16, scheduler, echoarena.json and the model card (atomically)."""
    tmp, out = run / "model.tmp", run / "model"
    shutil.rmtree(tmp, ignore_errors=True)
    # A separate copy holds the EMA weights in fp16, so the live model and its optimiser are never touched.
    # without the folder a resumed model was loaded from (diffusers keeps it as _name_or_path): no machine's path ships
    shipped = ActionDiT.from_config({k: v for k, v in model.config.items() if k != "_name_or_path"})
    weights = dict(model.state_dict())
    for (name, _), shadow in zip(model.named_parameters(), ema.shadow_params, strict=True):
        weights[name] = shadow
    shipped.load_state_dict(weights)
    shipped.half().save_pretrained(tmp / "dit", safe_serialization=True)
    shutil.copytree(codec_dir, tmp / "vae", ignore=shutil.ignore_patterns("training.json"))
    if (meta.get("robot") or {}).get("source_urdf"):  # the robot's kinematic file, where the description says it is
        (tmp / "robot").mkdir()
        shutil.copy2(meta["robot"]["source_urdf"], tmp / meta["robot"]["urdf"])
    training_scheduler(meta["objective"]["prediction_type"]).save_pretrained(tmp / "scheduler")
    (tmp / "echoarena.json").write_text(json.dumps(meta, indent=1))
    (tmp / "README.md").write_text(card)
    if out.exists():
        old = run / "model.old"
        shutil.rmtree(old, ignore_errors=True)
        out.replace(old)
        tmp.replace(out)
        shutil.rmtree(old, ignore_errors=True)
    else:
        tmp.replace(out)
    return out


def _model_card(meta: dict, cfg: dict, log_tail: dict, command: str, init_meta: dict | None) -> str:
    lines = [
        f"# EchoArena world model — {meta['preset']} preset, `{meta['interface']['name']}` interface",
        "",
        "An IRASim-style latent video DiT conditioned frame by frame on actions "
        f"({meta['interface']['name']}), for the {meta['embodiment']} embodiment with views "
        f"{', '.join(meta['cameras'])} at {meta['image_size'][0]}x{meta['image_size'][1]}.",
        "",
        "## How it was made",
        f"- Command: `{command}`",
        f"- Commit: `{meta['train']['commit']}`",
        f"- Stage: {cfg['stage']}" + (f", initialised from `{shown_path(cfg['init'])}`" if cfg["init"] else ""),
        *(
            [
                f"- Previous stage ({init_meta['train']['config']['stage']}, {init_meta['train']['step']} steps, "
                f"{init_meta['train']['minutes']:.1f} min): `{init_meta['train'].get('command', '')}` on "
                f"{', '.join(f'`{shown_path(d)}`' for d in init_meta['train']['config']['data'])}"
                + (
                    f"; a `{init_meta['interface']['name']}` model, whose action input layer this stage learned anew "
                    f"(zero weights) for `{cfg['interface']}`"
                    if init_meta["interface"]["name"] != cfg["interface"]
                    else ""
                )
            ]
            if init_meta
            else []
        ),
        *(
            f"- Resumed at step {leg['step']} from the fp16 export `{leg['from']}` (its EMA weights; a fresh "
            f"optimiser with {RESUME_WARMUP} steps of lr warm-up); that leg: `{leg.get('command') or ''}` at commit "
            f"`{leg.get('commit') or '?'}`"
            for leg in (meta["train"].get("resumed_from") or [])
        ),
        f"- Data: {', '.join(f'`{shown_path(d)}`' for d in cfg['data'])} ({meta['train']['train_clips']} clip windows)",
        f"- Seed {cfg['seed']}, {meta['train']['step']}/{cfg['steps']} steps of batch {cfg['batch_size']}, "
        f"lr {cfg['lr']:g}"
        + (" on a cosine to 0 at the last step" if cfg.get("lr_schedule") == "cosine" else "")
        + f", grad clip {meta['train']['grad_clip']}, EMA {meta['train']['ema_decay']}",
        f"- Objective: DDPM, {meta['objective']['prediction_type']}"
        + (", residual frames (differences from the conditioning latent)" if meta["objective"]["residual"] else "")
        + (
            f", object-weighted loss (×{1 + meta['objective']['object_weight']:g} on latent cells with a task object)"
            if meta["objective"].get("object_weight")
            else ""
        ),
        "- Conditioning frame: the clip's first frame, "
        + (
            f"noised in training with a std drawn from U[0, {cfg['cond_noise']:g}] that the DiT is told (GameNGen)"
            if cfg.get("cond_noise")
            else "clean (IRASim)"
        )
        + (", also concatenated to every frame's latent channels" if cfg.get("concat_condition") else "")
        + (
            f"; in training, the model's own prediction of it after up to {cfg['pushforward']} closed-loop rounds "
            "(pushforward)"
            if cfg.get("pushforward")
            else ""
        ),
        *(
            ["- Anchor: the episode's first latent concatenated to every frame's channels (a one-frame memory)"]
            if cfg.get("anchor")
            else []
        ),
        *(
            [
                f"- Context: the last {cfg['context_frames']} frames condition each round (the first one repeated "
                "at the start)"
            ]
            if cfg.get("context_frames", 1) > 1
            else []
        ),
        *(
            [
                "- End-effector maps: the commanded tool-centre point (and its point on the table, and the gripper "
                f"opening) drawn into the calibrated view(s) {', '.join(meta['ee_maps']['calibration'])} of every "
                "predicted frame, concatenated to its latent (EnerVerse-AC)"
            ]
            if meta.get("ee_maps")
            else []
        ),
        *(
            [
                "- Reprojected context: for the camera(s) on the arm "
                f"({', '.join(meta['reprojection']['mounts'])}), the conditioning latent warped through the table "
                "plane into every predicted frame's camera pose (FK of its commanded joints), with the warp's "
                "validity, concatenated to its latent"
            ]
            if meta.get("reprojection")
            else []
        ),
        *(
            [
                "- Robot maps: the robot drawn by MuJoCo from its URDF at every predicted frame's commanded joints "
                f"into the view(s) {', '.join([*meta['robot_maps']['calibration'], *meta['robot_maps']['mounts']])} "
                "(its silhouette at full resolution folded into each latent cell, its depth and which link), "
                "concatenated to its latent after any end-effector maps"
            ]
            if meta.get("robot_maps")
            else []
        ),
        *(
            [
                "- State: every frame's action features are followed by the chunk start's (the joints last "
                "commanded), so holding still reads as a target equal to the start"
            ]
            if cfg.get("state_conditioning")
            else []
        ),
        *(
            [
                f"- Held-still clips: {cfg['still_clips']:.0%} of each batch, a frame where the recorded arm rests "
                "repeated with its joints commanded throughout (the scene must not change)"
            ]
            if cfg.get("still_clips")
            else []
        ),
        *(
            [f"- DiT tokens: patch size {cfg['patch_size']} (latent cells a token spans a side)"]
            if "patch_size" in cfg
            else []
        ),
        f"- Wall time {meta['train']['minutes']:.1f} min on {meta['train']['machine']}",
        "",
        "## Metrics",
        f"- Validation loss (EMA weights, the training loss on predicted frames): {log_tail.get('val_loss', 'n/a')}",
        *(
            [f"- Validation MSE on the latent cells that hold a task object: {log_tail['val_object_loss']}"]
            if "val_object_loss" in log_tail
            else []
        ),
        "",
        "<!-- fidelity:begin -->",
        "Fidelity: not measured yet (`echoarena fidelity --model THIS_FOLDER --data HELD_OUT --out f.json --card`).",
        "<!-- fidelity:end -->",
        "",
    ]
    return "\n".join(lines)


# -- the stage -----------------------------------------------------------------------------------------------------


def compiled_forward(model: ActionDiT) -> Callable[..., torch.Tensor]:
    """``model``'s forward through torch.compile: it shares the model's parameters, so the optimiser, the EMA and the
    checkpoints keep working on ``model`` itself. Inductor writes C++ kernels on a CPU: refused, by name, where
    there is no compiler to build them (the first step would fail with a long traceback instead)."""
    if not torch.cuda.is_available() and not any(shutil.which(c) for c in ("g++", "c++", "clang++")):
        raise RuntimeError(
            "--compile: torch.compile needs a C++ compiler on a CPU machine (g++ or clang++) and none is on PATH; "
            "install one (e.g. apt install g++) or train without --compile"
        )
    return torch.compile(model)


def _embodiment(rc: dict, preset: Preset) -> robots.Embodiment:
    """The robot the run trains for. Its action layout, not the preset's, sizes the DiT's action input: the preset
    gives the backbone and the recipe, the robot and the data give the layout.

    A registry name; a URDF or MJCF file, with --gripper-joints and --ee-frame (``robots.from_file``; a declared
    gripper is its joints' positions, unless the data's action has a single channel for its several joints: then one
    value in [0, 1]); or ``from-data``: described by the first training set's metadata (``robots.from_dataset``).
    Whatever the robot cannot do with the run's settings is refused here, before any encoding."""
    name, grip, frame = rc["embodiment"], rc.get("gripper_joints"), rc.get("ee_frame")
    if name == robots.FROM_DATA:
        if frame:
            raise ValueError(
                f"--ee-frame {frame}: a robot described from the data has no kinematic model, so no frames; pass "
                "--embodiment PATH.urdf or PATH.xml to name one"
            )
        emb = robots.from_dataset(rc["data"][0], gripper_joints=grip)
    elif Path(name).suffix.lower() in robots.ROBOT_FILES:
        if not Path(name).is_file():
            raise FileNotFoundError(f"--embodiment {name}: no such file; give the path of a .urdf or MJCF .xml")
        from echoarena.data.lerobot_v3 import LeRobotV3Dataset

        emb = robots.from_file(name, gripper_joints=grip, ee_frame=frame)
        width = (LeRobotV3Dataset(rc["data"][0]).info["features"].get("action") or {}).get("shape", [None])[0]
        g = emb.arms[0].gripper
        if g is not None and g.dim > 1 and width == emb.action_dim - g.dim + 1:
            emb = robots.from_file(name, gripper_joints=grip, ee_frame=frame, gripper_channels="value")
    else:
        if grip or frame:
            raise ValueError(
                f"--gripper-joints/--ee-frame: the registry's {name!r} has its own (`echoarena robots`); they describe "
                "a robot given as a .urdf / .xml file or from-data"
            )
        emb = robots.get(name)
    ActionInterface(rc["interface"], emb)  # ee_pose / ee_delta need a kinematic model: refused by name
    if rc["ee_maps"] and not emb.has_kinematics:
        raise ValueError(
            f"--ee-maps: draws end-effector poses, and {emb.name!r} has no kinematic model; pass --embodiment "
            "PATH.urdf or PATH.xml, or drop --ee-maps"
        )
    if rc.get("robot_maps") and emb.urdf is None:
        raise ValueError(
            f"--robot-maps: draws the robot from its URDF, and {emb.name!r} has none; pass --embodiment "
            "PATH.urdf or PATH.xml, or drop --robot-maps"
        )
    if rc.get("reproject") and not emb.has_kinematics:
        raise ValueError(
            f"--reproject: moves the wrist camera by forward kinematics, and {emb.name!r} has no kinematic model; "
            "pass --embodiment PATH.urdf or PATH.xml, or drop --reproject"
        )
    if not robots.is_registered(emb):
        print(
            f"train: robot {emb.name}, {emb.action_dim} action channels ({', '.join(emb.action_names)}); "
            f"{emb.description}",
            file=sys.stderr,
        )
    return emb


def scheduled_lr(rc: dict, step: int) -> float:
    """The learning rate of the optimiser step after ``step`` steps: --lr, or with --lr-schedule cosine a half cosine
    from --lr to 0 at the run's last step (0-based ``step`` of ``rc["steps"]``; a config without the key: constant)."""
    return lr_at(rc["lr"], rc.get("lr_schedule", "constant"), step, rc["steps"])


def train(
    cfg: TrainConfig,
    progress: bool = True,
    max_minutes: float | None = None,
    command: str = "",
    stop_after: int | None = None,
) -> dict:
    """Run (or resume) one training stage; returns the last log entry. ``max_minutes`` and ``stop_after`` (a step of
    the ``steps``-long schedule: an A/B arm matched in steps to another) end this leg cleanly, checkpointed."""
    commit = git_commit()  # the code this leg runs: read first, as the tree may change while data is encoded
    rc = cfg.resolved()
    if stop_after is not None and not 1 <= stop_after <= rc["steps"]:
        raise ValueError(f"--stop-after {stop_after}: give a step count between 1 and --steps ({rc['steps']})")
    preset = get_preset(rc["preset"])
    emb = _embodiment(rc, preset)
    run = Path(cfg.out)
    run.mkdir(parents=True, exist_ok=True)
    _check_run_folder(run, rc, cfg.resume_from)
    codec_dir = Path(rc["vae"])
    codec = FrameCodec.from_pretrained(codec_dir)
    init_dir, init_meta = _initial_model(rc)
    layout = _data_layout(rc, codec, init_meta)
    train_sets, val_sets = _load_datasets(rc, codec, layout, cfg.cache, emb, progress)
    stray = _report_outside_limits(train_sets + val_sets, emb)
    cams = layout.cameras
    latent_hw = tuple(train_sets[0].episodes[0].latents.shape[-2:])
    cache = Path(cfg.cache) if cfg.cache else None
    banks = _build_banks(
        train_sets, val_sets, rc, preset, emb, init_meta, latent_hw, layout.image_size, cache, progress
    )
    model = _build_dit(rc, preset, codec, cams, latent_hw, banks, init_dir, layout.image_size)
    state = TrainerState.start(model, banks.interface, preset, rc)
    objective = Objective.of_run(rc)
    _resume(state, run, cfg.resume_from, rc, preset, emb)
    banks.use(state.interface)
    net = compiled_forward(state.model) if cfg.compile else None
    if cfg.bf16:
        net = bf16_forward(net if net is not None else state.model)  # (a compiled module has no truth value)
    _write_json_atomic(run / "config.json", rc)
    val = _ValidationBatch.draw(banks.val, cfg.val_clips, rc["anchor"]) if banks.val else None
    meta = _model_metadata(preset, emb, layout, banks, state.interface, rc)
    meta["recorded_outside_limits"] = stray
    export = _Export(run, codec_dir, meta, rc, preset, command, commit, len(banks.train), init_meta)

    last: dict = {}  # the latest log entry, with the latest validation metrics

    def save(t_start: float) -> None:
        state.save(run, t_start)
        export.write(state, t_start, last)

    t0 = time.time()
    total = rc["steps"]
    bar = tqdm(total=total, initial=state.step, desc=f"train {rc['stage']}", disable=not progress, dynamic_ncols=True)
    loss_avg = None
    started = state.step
    with (run / "log.jsonl").open("a") as log:
        while state.step < min(total, stop_after or total):
            idx = banks.train.draw(state.rng, rc["batch_size"], rc["still_clips"])
            loss = objective.batch_loss(state.model, banks.train, idx, state.rng, state.gen, net=net)
            if not torch.isfinite(loss):
                raise RuntimeError(f"loss became {float(loss)} at step {state.step}; lower --lr (now {rc['lr']:g})")
            gnorm = state.optimiser_step(loss, scheduled_lr(rc, state.step), preset.grad_clip)
            step = state.step
            loss_f = loss.item()
            loss_avg = loss_f if loss_avg is None else 0.95 * loss_avg + 0.05 * loss_f
            bar.update(1)
            bar.set_postfix(loss=f"{loss_avg:.4f}")
            entry = {
                "step": step,
                "loss": round(loss_f, 5),
                "grad_norm": round(float(gnorm), 4),
                "time_s": round(state.elapsed_since(t0), 1),
            }
            if rc["lr_schedule"] != "constant":
                entry["lr"] = float(f"{state.opt.param_groups[0]['lr']:.4g}")
            if step % cfg.val_every == 0 or step == total:
                entry.update(_validation_metrics(state, objective, val))
            last.update(entry)
            if step % 10 == 0 or "val_loss" in entry:
                log.write(json.dumps(entry) + "\n")
                log.flush()
            out_of_time = max_minutes is not None and time.time() - t0 > max_minutes * 60
            at_stop = step == stop_after and step < total
            if step % cfg.ckpt_every == 0 or step == total or out_of_time or at_stop:
                if "val_loss" not in entry:
                    entry.update(_validation_metrics(state, objective, val))
                    last.update(entry)
                save(t0)
            if at_stop:
                print(f"stopped at step {step}/{total} (--stop-after); the same command resumes", file=sys.stderr)
                break
            if out_of_time:
                print(
                    f"stopped at step {step}/{total} after {max_minutes:g} min; the same command resumes",
                    file=sys.stderr,
                )
                break
    bar.close()
    if state.step >= total and not (run / "model").is_dir():
        save(t0)
    if stop_after is not None and started >= stop_after:
        print(f"{run} is at step {started}, at or past --stop-after {stop_after}: nothing to do", file=sys.stderr)
    return last

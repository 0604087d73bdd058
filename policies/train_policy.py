"""``echoarena train-policy``: behaviour cloning of the compact ACT / Diffusion Policy models on twin episodes.

Samples are (episode, t): the views at t (and t−1 for DP's two observation frames), the *commanded* joints before t
as proprioception (what the arena gives a policy: its own last command; the home pose at t = 0), and the next
commands as targets (ACT: ``a[t : t+15]``; DP: ``a[t-1 : t+15]``, of which the arena executes the last 15, as DP's
executed slice starts at ``n_obs − 1``). Only successful episodes are used unless ``--all-episodes``.

Actions and joints are normalised as each paper does: ACT by mean and standard deviation, DP by min–max to [−1, 1]
(its sampler clips to that range); DP's checkpoints hold the EMA of its weights, as in its paper. Checkpoints are
written at each ``--save-at`` budget, so one run yields policies of several skill levels; the run's state is saved
every ``--ckpt-every`` steps, and the same command resumes it (with more ``--steps`` if asked).
"""

from __future__ import annotations

import json
import sys
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import torch
from diffusers.training_utils import EMAModel
from PIL import Image
from tqdm import tqdm

from echoarena.data.lerobot_v3 import LeRobotV3Dataset
from echoarena.lr_schedules import LR_SCHEDULES, lr_at
from echoarena.twin.env import START_JOINTS
from policies.act import ACTModel, check_act_options
from policies.diffusion import DPModel, resolve_dp_options
from policies.learned import MODEL_CLASSES

__all__ = ["PolicyTrainConfig", "train_policy"]


@dataclass
class PolicyTrainConfig:
    family: str
    data: list[str]
    out: str
    steps: int = 4000
    save_at: list[int] = field(default_factory=list)
    batch_size: int = 32
    lr: float = 3e-4
    image_size: int = 64
    seed: int = 3407
    all_episodes: bool = False
    hidden: int = 96
    shift: int = 4  # random-shift augmentation in pixels (DP's random crop; 0 = off)
    pool: str | None = None  # DP only: how an image's feature map becomes features (default spatial_softmax)
    downsample: int | None = None  # DP only: the vision encoder's stride (default 8: an 8×8 map at 64 px)
    state_steps: int | None = None  # DP only: proprioception steps it sees, of its 2 (default 2, as in the paper)
    backbone: str | None = None  # DP only: unet (DP-C, default) or transformer (DP-T, reads observation tokens)
    ckpt_every: int = 500  # resumable state every N steps (and at each budget); the same command resumes
    vision_init: str | None = None  # a trained policy folder whose vision encoder this one starts from
    init: str | None = None  # a trained policy folder (same family and shape) whose weights this run starts from
    lr_schedule: str = "constant"  # or "cosine": lr decays to 0 at --steps (a cool-down of a constant-lr run)

    def __post_init__(self) -> None:
        if self.family not in MODEL_CLASSES:
            raise ValueError(f"--family {self.family!r}: choose dp or act")
        if self.steps < 1:
            raise ValueError(f"--steps must be at least 1, got {self.steps}")
        if self.ckpt_every < 1:
            raise ValueError(f"--ckpt-every must be at least 1, got {self.ckpt_every}")
        if self.image_size % 16 or not 32 <= self.image_size <= 256:
            raise ValueError(f"--image-size {self.image_size}: give a multiple of 16 in [32, 256] (default 64)")
        if not 0 <= self.shift < self.image_size // 4:
            raise ValueError(f"--shift {self.shift}: give 0 (off) up to {self.image_size // 4 - 1} pixels")
        if self.family == "act":
            check_act_options(self.pool, self.downsample, self.state_steps, self.backbone)
        if self.family == "dp":
            self.backbone, self.pool, self.downsample, self.state_steps = resolve_dp_options(
                self.backbone, self.pool, self.downsample, self.state_steps, self.image_size
            )
        if self.lr_schedule not in LR_SCHEDULES:
            raise ValueError(f"--lr-schedule {self.lr_schedule!r}: choose {' or '.join(LR_SCHEDULES)}")
        if self.init is not None:
            self.init = str(Path(self.init))
            if not (Path(self.init) / "policy.json").is_file():
                raise ValueError(
                    f"--init {self.init}: no trained policy there (expected policy.json); pass a folder written by "
                    "`echoarena train-policy` (its OUT/step-N)"
                )
            if self.vision_init is not None:
                raise ValueError("--init already gives every weight, the vision encoder's too; drop --vision-init")
        if self.vision_init is not None:
            self.vision_init = str(Path(self.vision_init))
            if not (Path(self.vision_init) / "policy.json").is_file():
                raise ValueError(
                    f"--vision-init {self.vision_init}: no trained policy there (expected policy.json); pass a "
                    "folder written by `echoarena train-policy` (its OUT/step-N)"
                )
        bad = [s for s in self.save_at if not 1 <= s <= self.steps]
        if bad:
            raise ValueError(f"--save-at {bad}: budgets must lie in [1, --steps={self.steps}]")


def _resize(frames: np.ndarray, s: int) -> np.ndarray:
    return np.stack([np.asarray(Image.fromarray(f).resize((s, s), Image.BILINEAR)) for f in frames])


def _random_shift(imgs: np.ndarray, pad: int, rng: np.random.Generator) -> np.ndarray:
    """uint8 [B, V, f, s, s, 3]: each (sample, view) moved by up to ``pad`` pixels (edge-padded, then cropped back; the
    same shift for its frames). With a few hundred demonstrations a from-scratch CNN memorises where things sit in
    the image; DP's random crop and DrQ's shift are the standard cure."""
    B, V, f, s = imgs.shape[:4]
    padded = np.pad(imgs, ((0, 0), (0, 0), (0, 0), (pad, pad), (pad, pad), (0, 0)), mode="edge")
    out = np.empty_like(imgs)
    dy, dx = rng.integers(0, 2 * pad + 1, size=(2, B, V))
    for b in range(B):
        for v in range(V):
            out[b, v] = padded[b, v, :, dy[b, v] : dy[b, v] + s, dx[b, v] : dx[b, v] + s]
    return out


class _Samples:
    def __init__(self, cfg: PolicyTrainConfig):
        self.views: list[np.ndarray] = []  # per episode: uint8 [T, V, s, s, 3]
        self.prev_cmd: list[np.ndarray] = []  # per episode: [T, A] the command before each frame
        self.cmds: list[np.ndarray] = []
        self.task_of: list[str] = []  # per episode: its instruction
        cams = None
        for root in cfg.data:
            ds = LeRobotV3Dataset(root)
            cams = cams or ds.cameras
            if ds.cameras != cams:
                raise ValueError(f"--data {root}: cameras {ds.cameras} differ from {cams}")
            for e in range(len(ds)):
                if not cfg.all_episodes and not ds.episodes[e].get("success", False):
                    continue
                a = ds.arrays(e)["action"].astype(np.float32)
                if a.shape[1] != len(START_JOINTS):
                    raise ValueError(f"--data {root}: actions have {a.shape[1]} channels; the twin's Panda has 8")
                self.views.append(np.stack([_resize(ds.video(e, c), cfg.image_size) for c in cams], axis=1))
                self.cmds.append(a)
                self.task_of.append(ds.episodes[e]["tasks"][0])
                self.prev_cmd.append(np.concatenate([START_JOINTS[None].astype(np.float32), a[:-1]]))
        if not self.cmds:
            raise ValueError("--data: no (successful) episodes to learn from; pass --all-episodes to use failures")
        self.cameras = cams
        self.tasks = sorted(set(self.task_of))
        self.task_id = np.array([self.tasks.index(t) for t in self.task_of])
        allc = np.concatenate(self.cmds)
        if cfg.family == "dp":
            # Diffusion Policy normalises to [-1, 1] by min–max (Chi et al.): its sampler clips x0 to [-1, 1], so a
            # z-score would clip every joint beyond one standard deviation (open-loop error above "hold still").
            lo, hi = allc.min(0), allc.max(0)
            self.mean, self.std = (hi + lo) / 2, np.maximum((hi - lo) / 2, 1e-3)
        else:  # ACT normalises by mean and standard deviation (Zhao et al.)
            self.mean, self.std = allc.mean(0), np.maximum(allc.std(0), 1e-3)
        self.index = [(e, t) for e, c in enumerate(self.cmds) for t in range(len(c))]
        self.shift = cfg.shift

    def norm(self, x: np.ndarray) -> np.ndarray:
        return (x - self.mean) / self.std

    def batch(self, rng: np.random.Generator, n: int, family: str, horizon: int):
        imgs, states, targets, tasks = [], [], [], []
        for i in rng.integers(len(self.index), size=n):
            e, t = self.index[i]
            tasks.append(self.task_id[e])
            T = len(self.cmds[e])
            if family == "dp":
                obs_t = [max(t - 1, 0), t]
                imgs.append(self.views[e][obs_t].transpose(1, 0, 2, 3, 4))  # [V, 2, s, s, 3]
                states.append(self.norm(self.prev_cmd[e][obs_t]))
                idx = np.clip(np.arange(t - 1, t - 1 + horizon), 0, T - 1)
            else:
                imgs.append(self.views[e][t][:, None])  # [V, 1, s, s, 3]
                states.append(self.norm(self.prev_cmd[e][t]))
                idx = np.clip(np.arange(t, t + horizon), 0, T - 1)
            targets.append(self.norm(self.cmds[e][idx]))
        imgs = np.stack(imgs)
        if self.shift:
            imgs = _random_shift(imgs, self.shift, rng)
        return (
            torch.from_numpy(imgs),
            torch.from_numpy(np.stack(states)).float(),
            torch.from_numpy(np.stack(targets)).float(),
            torch.from_numpy(np.array(tasks)),
        )


def _save(
    model,
    samples: _Samples,
    cfg: PolicyTrainConfig,
    folder: Path,
    step: int,
    loss: float,
    minutes: float,
    command: str,
    commit: str,
    init_steps: int = 0,
):
    import copy

    folder.mkdir(parents=True, exist_ok=True)
    # fp16 on disk (a few MB to ship); the policy computes in fp32 (LearnedPolicy upcasts)
    copy.deepcopy(model).to(torch.float16).save_pretrained(folder, safe_serialization=True)
    meta = {
        "family": cfg.family,
        "cameras": samples.cameras,
        "image_size": cfg.image_size,
        "action_mean": samples.mean.tolist(),
        "action_std": samples.std.tolist(),
        "step": step,
        "init_steps": init_steps,  # steps the --init weights had trained before this run's (0 without --init)
        "train": asdict(cfg),
        "loss": loss,
        "minutes": round(minutes, 1),
        "episodes": len(samples.cmds),
        "tasks": samples.tasks,
        "commit": commit,
        "command": command or _command(cfg),
    }
    (folder / "policy.json").write_text(json.dumps(meta, indent=1))
    (folder / "README.md").write_text(
        f"# {cfg.family.upper()} twin policy — {step} steps\n\n"
        f"- Command: `{command or _command(cfg)}`\n"
        f"- Commit: `{commit}`\n"
        f"- Data: {len(samples.cmds)} {'' if cfg.all_episodes else 'successful '}episodes; seed {cfg.seed}; "
        f"batch {cfg.batch_size}, lr {cfg.lr:g}, images {cfg.image_size}², random shift ±{cfg.shift} px"
        + (
            (
                f"; backbone {cfg.backbone}"
                + (f", image features: {cfg.pool}" if cfg.backbone == "unet" else ", feature-map tokens")
                + f", encoder stride {cfg.downsample}; proprioception steps {cfg.state_steps}"
            )
            if cfg.family == "dp"
            else ""
        )
        + (f"; vision encoder initialised from `{cfg.vision_init}`" if cfg.vision_init else "")
        + (
            f"; every weight and the normalisation initialised from `{cfg.init}` ({init_steps} steps before this run's)"
            if cfg.init
            else ""
        )
        + ("; lr cosine to 0 at the last step" if cfg.lr_schedule == "cosine" else "")
        + "\n"
        f"- Tasks (one learned embedding each): {'; '.join(samples.tasks)}\n"
        f"- Training loss at this budget: {loss:.4f} ({minutes:.1f} min)\n"
        "- Twin success rates: see BENCHMARKS.md (`python -m benchmarks.reference_policies`)\n"
    )


def _command(cfg: PolicyTrainConfig) -> str:
    """The CLI line equivalent to ``cfg`` (for runs started from Python)."""
    d = PolicyTrainConfig(cfg.family, cfg.data, cfg.out)
    extra = [
        f"--{k.replace('_', '-')} {','.join(map(str, v)) if isinstance(v, list) else v}"
        for k, v in asdict(cfg).items()
        if k not in ("family", "data", "out", "all_episodes") and v != getattr(d, k)
    ]
    return " ".join(
        ["echoarena train-policy", f"--family {cfg.family}", f"--data {' '.join(cfg.data)}", f"--out {cfg.out}"]
        + extra
        + (["--all-episodes"] if cfg.all_episodes else [])
    )


def _init_vision(model, folder: Path) -> None:
    """Start ``model``'s vision CNN from another trained policy's (ACT's and DP's are the same ``VisionEncoder``).
    Why: a diffusion loss trains the encoder slowly — from scratch, DP does not yet look at the cube after ten
    thousand steps here (BENCHMARKS.md "Does a policy look?"), where ACT, same data and CNN, follows it. Started
    from ACT-6000's, DP-T follows the cube after 4000 steps (README, "Learned policies")."""
    meta = json.loads((folder / "policy.json").read_text())
    src = MODEL_CLASSES[meta["family"]].from_pretrained(folder, torch_dtype=torch.float32, low_cpu_mem_usage=False)
    theirs, ours = src.vision.state_dict(), model.vision.state_dict()
    c = src.config
    stride = (c.get("downsample", 16), model.config.get("downsample", 16))  # ACT's is always 16
    if c.hidden != model.config.hidden or stride[0] != stride[1] or set(theirs) != set(ours):
        raise ValueError(
            f"--vision-init {folder}: its vision encoder (width {c.hidden}, stride {stride[0]}) does not fit this "
            f"model's (width {model.config.hidden}, stride {stride[1]}); pass --hidden {c.hidden} and "
            f"--downsample {stride[0]}, or another folder"
        )
    model.vision.load_state_dict(theirs)


def _init_weights(model, samples: _Samples, folder: Path) -> int:
    """Start every weight from a trained policy of the same family and shape, and keep its normalisation (the
    weights read actions in its units): a second stage, e.g. a cosine cool-down of a constant-lr run."""
    meta = json.loads((folder / "policy.json").read_text())
    src = MODEL_CLASSES[meta["family"]].from_pretrained(folder, torch_dtype=torch.float32, low_cpu_mem_usage=False)
    ours = {k: v for k, v in model.config.items() if not k.startswith("_")}
    theirs = {k: src.config.get(k) for k in ours}
    diff = sorted(k for k in ours if theirs[k] != ours[k])
    if MODEL_CLASSES[meta["family"]] is not type(model) or diff or meta["cameras"] != samples.cameras:
        what = ", ".join(f"{k} {theirs[k]!r} here {ours[k]!r}" for k in diff) or f"cameras {meta['cameras']}"
        raise ValueError(
            f"--init {folder}: a {meta['family']} policy of another shape ({what}); pass the same --family, "
            "--hidden, --image-size, DP options and data tasks/cameras as its run, or use --vision-init"
        )
    model.load_state_dict(src.state_dict())
    samples.mean = np.asarray(meta["action_mean"], np.float32)
    samples.std = np.asarray(meta["action_std"], np.float32)
    return int(meta["step"]) + int(meta.get("init_steps", 0))  # the steps those weights had seen


def _lr_at(cfg: PolicyTrainConfig, step: int) -> float:
    """The learning rate of optimiser step ``step`` (1-based): constant, or a cosine from --lr to 0 at --steps."""
    return lr_at(cfg.lr, cfg.lr_schedule, step - 1, cfg.steps)


# Settings that may differ between the legs of one run: how long it goes and how often it saves.
_LEG_SETTINGS = ("steps", "save_at", "ckpt_every")


def _settings(cfg: PolicyTrainConfig) -> dict:
    return {k: v for k, v in asdict(cfg).items() if k not in _LEG_SETTINGS}


def train_policy(
    cfg: PolicyTrainConfig, progress: bool = True, command: str = "", max_minutes: float | None = None
) -> dict:
    """Train, or resume the run in ``cfg.out`` where its last checkpoint left it (the same settings; more steps may
    be asked for). Each budget's folder is written once; resumed steps continue the same random streams, so a run
    split into legs gives the weights of one straight run."""
    from echoarena.provenance import git_commit

    commit = git_commit()  # the code this run started from (the tree may change while it trains)
    out = Path(cfg.out)
    state_path, cfg_path = out / "train_state.pt", out / "train_config.json"
    st = None
    if state_path.is_file():  # a resume: refuse other settings before the minutes of loading the data
        old = json.loads(cfg_path.read_text())
        defaults = asdict(PolicyTrainConfig(cfg.family, cfg.data, cfg.out))  # a field newer than the run
        diff = sorted(k for k, v in _settings(cfg).items() if old.get(k, defaults[k]) != v)
        if diff:
            raise ValueError(
                f"--out {out} holds a run with other settings ({', '.join(diff)}); resume it with the same "
                "arguments (only --steps, --save-at and --ckpt-every may change) or pass a new --out"
            )
        st = torch.load(state_path, weights_only=False)
        if st["step"] >= cfg.steps:
            raise ValueError(f"--steps {cfg.steps}: {out} is already at step {st['step']}; ask for more steps")
    torch.manual_seed(cfg.seed)
    rng = np.random.default_rng(cfg.seed)
    samples = _Samples(cfg)
    V = len(samples.cameras)
    if cfg.family == "act":
        model = ACTModel(num_views=V, image_size=cfg.image_size, hidden=cfg.hidden, horizon=15, tasks=samples.tasks)
    else:
        model = DPModel(
            num_views=V,
            image_size=cfg.image_size,
            hidden=cfg.hidden,
            horizon=16,
            tasks=samples.tasks,
            pool=cfg.pool,
            downsample=cfg.downsample,
            state_steps=cfg.state_steps,
            backbone=cfg.backbone,
        )
    if cfg.vision_init and st is None:
        _init_vision(model, Path(cfg.vision_init))
    init_steps = 0
    if cfg.init:  # on a resume too: the normalisation is the init's (its weights come from train_state.pt)
        init_steps = _init_weights(model, samples, Path(cfg.init))
    horizon = model.config.horizon
    opt = torch.optim.AdamW(model.parameters(), lr=cfg.lr, weight_decay=1e-4)
    # Diffusion Policy samples from an EMA of its weights (Chi et al.: warm-up power 0.75, decay up to 0.9999);
    # the raw weights of a short run sample little better than the mean. ACT uses none.
    ema = EMAModel(model.parameters(), decay=0.9999, use_ema_warmup=True, power=0.75) if cfg.family == "dp" else None
    saves = sorted(set(cfg.save_at) | {cfg.steps})
    start, avg, elapsed = 0, None, 0.0
    if st is not None:
        model.load_state_dict(st["model"])
        opt.load_state_dict(st["optim"])
        if ema is not None:
            ema.load_state_dict(st["ema"])
        rng.bit_generator.state = st["numpy_rng"]
        torch.set_rng_state(st["torch_rng"])
        start, avg, elapsed = st["step"], st["avg"], st["elapsed"]
        commit = st["commit"] if st["commit"] == commit else f"{st['commit']} (resumed at step {start} from {commit})"
    out.mkdir(parents=True, exist_ok=True)
    cfg_path.write_text(json.dumps(_settings(cfg), indent=1))

    def checkpoint(step: int) -> None:
        tmp = state_path.with_suffix(".tmp")
        torch.save(
            {
                "step": step,
                "avg": avg,
                "elapsed": elapsed + time.time() - t0,
                "commit": commit,
                "model": model.state_dict(),
                "optim": opt.state_dict(),
                "ema": ema.state_dict() if ema is not None else None,
                "numpy_rng": rng.bit_generator.state,
                "torch_rng": torch.get_rng_state(),
            },
            tmp,
        )
        tmp.replace(state_path)

    t0 = time.time()
    model.train()
    step = start
    bar = tqdm(range(start + 1, cfg.steps + 1), desc=f"train-policy {cfg.family}", disable=not progress)
    for step in bar:
        imgs, state, target, task = samples.batch(rng, cfg.batch_size, cfg.family, horizon)
        for group in opt.param_groups:
            group["lr"] = _lr_at(cfg, step)
        loss = model.loss(imgs, state, target, task)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(model.parameters(), 1.0)
        opt.step()
        if ema is not None:
            ema.step(model.parameters())
        v = loss.item()
        avg = v if avg is None else 0.98 * avg + 0.02 * v
        if step in saves:
            model.eval()
            if ema is not None:
                ema.store(model.parameters())
                ema.copy_to(model.parameters())
            minutes = (elapsed + time.time() - t0) / 60
            _save(model, samples, cfg, out / f"step-{step}", step, avg, minutes, command, commit, init_steps)
            if ema is not None:
                ema.restore(model.parameters())
            model.train()
        out_of_time = max_minutes is not None and time.time() - t0 > max_minutes * 60
        if step % cfg.ckpt_every == 0 or step in saves or out_of_time:
            checkpoint(step)
        if out_of_time and step < cfg.steps:
            print(
                f"stopped at step {step}/{cfg.steps} after {max_minutes:g} min; the same command resumes",
                file=sys.stderr,
            )
            break
    done = [s for s in saves if s <= step]
    return {
        "saved": [str(out / f"step-{s}") for s in done],
        "step": step,
        "loss": avg,
        "minutes": (elapsed + time.time() - t0) / 60,
    }

"""``echoarena train-judge``: the judge trained on labelled episodes (rendered, VAE round trips and world-model
replays) — the twin's task episodes with their four latched stages, or a lab's own dataset with each episode's
recorded success — its abstention threshold calibrated on validation episodes for a target accuracy of its confident
verdicts."""

from __future__ import annotations

import json
import math
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F

from echoarena.judge.episodes import (
    dataset_cameras,
    judge_world_model,
    load_episodes,
    replay_cache_dir,
    replay_through,
    rubric_of,
    vae_roundtrip,
    with_commands,
)
from echoarena.judge.evaluation import agreement
from echoarena.judge.inference import FrameJudge, predict_stages
from echoarena.judge.model import POOLS, JudgeNet, frame_positions
from echoarena.provenance import git_commit

__all__ = ["calibrate_threshold", "JudgeTrainConfig", "sample_clip", "train_judge"]


@dataclass
class JudgeTrainConfig:
    data: list[str]
    val_data: list[str]
    out: str
    vae: str | None = None  # the world model's VAE: half the training clips are VAE round trips
    steps: int = 800
    batch_size: int = 32
    lr: float = 1e-3
    weight_decay: float = 1e-4
    num_frames: int = 6
    width: int = 16
    seed: int = 0
    roundtrip_p: float = 0.5
    # World model folders: each training episode is also replayed open loop through one of them (in turn), so a judge
    # shared by several arenas has seen each one's frames equally.
    world_models: list[str] = field(default_factory=list)
    generated_p: float = 0.5  # share of training clips that are those generated frames (when world_models is set)
    # The training datasets whose episodes are replayed (default: all of ``data``). Leave out the world models' own
    # training data: their replays of it are truer than anything an arena episode gets.
    replay_data: list[str] | None = None
    # Where the replays are kept between trainings (None: ECHOARENA_CACHE's judge-replays); keyed by the world
    # model's weights, the episode's first frame, joints and actions, and the seed, so a hit is the same replay.
    replay_cache: str | None = None
    target_accuracy: float = 0.95  # of the confident verdicts on the validation episodes
    # The least share of validation episodes left confident (0: no floor): caps the threshold, see calibrate_threshold
    min_coverage: float = 0.0
    jitter: int = 3  # frames a sampled position may move in training
    cameras: list[str] | None = None  # the views the judge reads (default: the first training dataset's)
    # Commanded joint vectors read beside the frames (0: frames alone). In closed loop the world model can draw a
    # grasp that the actions did not make; the commands say where the gripper went and when it closed.
    command_steps: int = 0
    pool: str = "mean"  # how a frame's feature map is read: "mean", or "keypoints" (where, too): JudgeNet's POOLS
    extra: dict = field(default_factory=dict)


def sample_clip(
    e: dict, k: int, jitter: int, rng: np.random.Generator, roundtrip_p: float, generated_p: float = 0.0
) -> np.ndarray:
    if "generated" in e and rng.random() < generated_p:
        return e["generated"]
    if "roundtrip" in e and rng.random() < roundtrip_p:
        return e["roundtrip"]
    n = len(e["frames"])
    pos = frame_positions(n, k)
    pos[:-1] = np.clip(pos[:-1] + rng.integers(-jitter, jitter + 1, k - 1), 0, n - 1)
    return e["frames"][np.sort(pos)]


def calibrate_threshold(p_success: np.ndarray, y: np.ndarray, target: float, min_coverage: float = 0.0) -> float:
    """The lowest confidence threshold whose confident verdicts reach ``target`` accuracy on validation, capped at
    the highest that still leaves at least ``min_coverage`` of the episodes confident.

    The cap is for ranking: a leaderboard's rates are read from the episodes its judge decides, and a judge that
    abstains on most of them ranks each policy on the few it finds easy (a biased sample); one that decides nearly
    all of them errs in both directions, and errors that both ways partly cancel in a rate."""
    if not 0.0 <= min_coverage <= 1.0:
        raise ValueError(f"min_coverage {min_coverage}: must be in [0, 1] (the share of episodes left confident)")
    conf_of = np.maximum(p_success, 1 - p_success)
    grid = [float(round(t, 2)) for t in np.arange(0.5, 0.995, 0.01)]
    chosen = 0.99
    for t in grid:
        conf = conf_of >= t
        if conf.sum() == 0:
            break
        if ((p_success[conf] >= 0.5) == (y[conf] >= 0.5)).mean() >= target:
            chosen = t
            break
    if min_coverage > 0:
        widest = max([t for t in grid if (conf_of >= t).mean() >= min_coverage], default=0.5)
        chosen = min(chosen, widest)
    return chosen


def train_judge(cfg: JudgeTrainConfig, progress: bool = True, command: str = "") -> dict:
    t0 = time.perf_counter()
    if cfg.command_steps < 0:
        raise ValueError(f"--command-steps {cfg.command_steps}: give 0 (frames alone) or a number of commands to read")
    if not 0.0 <= cfg.min_coverage <= 1.0:
        raise ValueError(f"--min-coverage {cfg.min_coverage}: must be in [0, 1] (a share of the validation episodes)")
    if cfg.pool not in POOLS:
        raise ValueError(f"--pool {cfg.pool!r}: choose from {', '.join(POOLS)}")
    cams = tuple(cfg.cameras) if cfg.cameras else dataset_cameras(cfg.data[0])
    wms = [judge_world_model(w, cams) for w in cfg.world_models]  # refused before anything runs or is written
    replay = set(cfg.replay_data if cfg.replay_data is not None else cfg.data)
    unknown = replay - set(cfg.data)
    if unknown:
        raise ValueError(f"--replay-data {sorted(unknown)}: not among --data {cfg.data}; name datasets of --data")
    out = Path(cfg.out)
    out.mkdir(parents=True, exist_ok=True)
    torch.manual_seed(cfg.seed)
    rng = np.random.default_rng(cfg.seed)
    train = load_episodes(cfg.data, cams)
    stages = rubric_of(train)
    try:
        val = load_episodes(cfg.val_data, cams, stages)
    except ValueError as err:
        raise ValueError(f"--val-data: {err}") from None
    tasks = sorted({e["task"] for e in train})
    unseen = sorted({e["task"] for e in val} - set(tasks))
    if unseen:
        raise ValueError(f"--val-data {cfg.val_data}: tasks {unseen} are in no --data episode; the judge knows {tasks}")
    H, W = train[0]["frames"].shape[2:4]
    if cfg.vae:
        vae_roundtrip(train + val, cfg.vae, cfg.num_frames)
    replayed = [e for e in train if e["root"] in replay] + val
    cache = replay_cache_dir()
    for m, wm in enumerate(wms):
        replay_through(replayed[m :: len(wms)], wm, cfg.num_frames, seed=cfg.seed, cache=cfg.replay_cache or cache)
    reads = {}  # the command input's config (none for a judge of frames alone)
    if cfg.command_steps:
        with_commands(train + val, cfg.command_steps)
        every = np.concatenate([e["commands"] for e in train])
        reads = {
            "command_steps": cfg.command_steps,
            "command_dim": int(every.shape[1]),
            "command_mean": tuple(round(float(v), 6) for v in every.mean(0)),
            "command_std": tuple(round(float(v), 6) for v in every.std(0)),
        }
    net = JudgeNet(
        **reads,
        num_views=len(cams),
        num_frames=cfg.num_frames,
        tasks=tuple(tasks),
        width=cfg.width,
        pool=cfg.pool,
        image_size=(H, W),
        cameras=cams,
        stages=stages,
    )
    opt = torch.optim.AdamW(net.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    sched = torch.optim.lr_scheduler.LambdaLR(opt, lambda s: 0.5 * (1 + math.cos(math.pi * min(s / cfg.steps, 1))))
    # Balance success and failure in each batch: the rubric's last stage is what the leaderboard counts.
    succ = [i for i, e in enumerate(train) if e["y"][-1] > 0.5]
    fail = [i for i, e in enumerate(train) if e["y"][-1] <= 0.5]
    if not succ or not fail:
        raise ValueError("the judge needs both successful and failed training episodes")
    log = []
    from tqdm import tqdm

    bar = tqdm(range(cfg.steps), disable=not progress, desc="judge")
    for step in bar:
        idx = np.r_[rng.choice(succ, cfg.batch_size // 2), rng.choice(fail, cfg.batch_size - cfg.batch_size // 2)]
        x = np.stack(
            [sample_clip(train[i], cfg.num_frames, cfg.jitter, rng, cfg.roundtrip_p, cfg.generated_p) for i in idx]
        )
        x = torch.from_numpy(x).float().div(255)
        x = (x * torch.empty(len(idx), 1, 1, 1, 1, 1).uniform_(0.85, 1.15)).clamp(0, 1)  # lighting jitter
        y = torch.from_numpy(np.stack([train[i]["y"] for i in idx]))
        t = torch.tensor([tasks.index(train[i]["task"]) for i in idx])
        c = torch.from_numpy(np.stack([train[i]["commands"] for i in idx])) if cfg.command_steps else None
        loss = F.binary_cross_entropy_with_logits(net(x, t, c), y)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        sched.step()
        if step % 50 == 0 or step == cfg.steps - 1:
            log.append({"step": step, "loss": round(loss.item(), 5)})
            bar.set_postfix(loss=f"{loss.item():.3f}")
    net.eval()
    p = predict_stages(net, val, cfg.num_frames)
    y = np.stack([e["y"] for e in val])
    # Calibrate on every kind of frame the judge was trained for: world-model frames are decoded latents, never
    # renders, and (with a world model) its own generations are what the arena shows the judge.
    sources = ["frames"] + (["roundtrip"] if cfg.vae else []) + (["generated"] if wms else [])
    pred = {src: p if src == "frames" else predict_stages(net, val, cfg.num_frames, src) for src in sources}
    calib_p = np.concatenate([pred[src][:, -1] for src in sources])  # success, the rubric's last stage
    calib_y = np.concatenate([y[:, -1]] * len(sources))
    threshold = calibrate_threshold(calib_p, calib_y, cfg.target_accuracy, cfg.min_coverage)
    net.register_to_config(threshold=threshold)
    net.save_pretrained(out)
    judge = FrameJudge(net, str(out))
    truth = [bool(v) for v in y[:, -1]]
    metrics = {
        "val_raw": agreement([judge.verdict(r) for r in p], truth),
        "val_stage_accuracy": {s: float(((p[:, k] >= 0.5) == (y[:, k] >= 0.5)).mean()) for k, s in enumerate(stages)},
        "threshold": threshold,
    }
    if cfg.vae:
        metrics["val_vae_roundtrip"] = agreement([judge.verdict(r) for r in pred["roundtrip"]], truth)
    if wms:
        metrics["val_generated"] = agreement([judge.verdict(r) for r in pred["generated"]], truth)

    result = {
        "config": asdict(cfg),
        "commit": git_commit(),
        "command": command,
        "parameters": sum(p.numel() for p in net.parameters()),
        "rubric": list(stages),
        "cameras": list(cams),
        "tasks": tasks,
        "train_episodes": len(train),
        "val_episodes": len(val),
        "wall_s": round(time.perf_counter() - t0, 1),
        "metrics": metrics,
        "log": log,
    }
    (out / "judge.json").write_text(json.dumps(result, indent=2))
    return result

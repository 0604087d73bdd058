"""The automatic judge of world-model episodes: a small classifier that reads only frames and says which rubric
stages an episode reached — or that it is unsure.

A world-model episode has no simulator state, so its success must be read off the generated video (seed 001 used
people; WorldEval and Ctrl-World a VLM). ``JudgeNet`` sees ``num_frames`` frames of every view spread over the
episode (stages latch, so a grasp seen mid-episode counts even if the cube is later dropped), encodes each with a
small shared CNN, pools over time, and predicts the four latched stages of the twin rubric (reach the source, grasp,
reach the destination, complete) for the episode's task. It is trained on twin episodes whose stages come from
simulator state; half of the training frames are passed through the world model's own VAE first, so the judge has
seen the blur it will meet in generated frames. With ``--world-model`` it also learns from generated frames
themselves: each training episode's recorded joint targets replayed open loop through that world model from its first
frame, labelled with what the twin says happened (``replay_through``) — the frames the judge will actually read.

It abstains: ``unsure`` when the success probability is inside the band calibrated on held-out episodes so that
the confident verdicts reach ``target_accuracy``. Its agreement with ground truth and its coverage are measured on
held-out twin episodes by ``echoarena judge-eval`` (and reported beside every leaderboard).
"""

from __future__ import annotations

import json
import math
import re
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import torch
import torch.nn as nn
import torch.nn.functional as F
from diffusers import ConfigMixin, ModelMixin
from diffusers.configuration_utils import register_to_config

from echoarena.twin.tasks import STAGES, TASKS

__all__ = [
    "default_judge_path",
    "JudgeNet",
    "FrameJudge",
    "JudgeTrainConfig",
    "train_judge",
    "evaluate_judge",
    "frame_positions",
]


def default_judge_path() -> Path:
    """The shipped judge (trained by ``make twin-judge``), beside the shipped world model."""
    return Path(__file__).parent / "models" / "twin-judge"


def frame_positions(n_frames: int, k: int) -> np.ndarray:
    """``k`` indices spread over an episode of ``n_frames`` frames (0 is the initial observation), the last included."""
    return np.clip(np.round(np.linspace(1 / k, 1, k) * (n_frames - 1)).astype(int), 0, n_frames - 1)


def _rendered_at(frames, i: int, camera: str) -> np.ndarray:
    """Frame ``i``, or the last rendered one before it where the closed loop skipped frames (only an episode cut
    short by a policy failure reaches this: the loop renders the frames ``steps_read`` names)."""
    for k in range(i, -1, -1):
        if frames[k] is not None:
            return frames[k]
    raise ValueError(f"frames[{camera!r}]: no rendered frame at or before {i}")


class JudgeNet(ModelMixin, ConfigMixin):
    @register_to_config
    def __init__(
        self,
        num_views: int = 2,
        num_frames: int = 6,
        tasks: tuple[str, ...] = tuple(TASKS),
        width: int = 16,
        hidden: int = 128,
        image_size: tuple[int, int] = (96, 96),
        cameras: tuple[str, ...] = ("side", "wrist"),
        threshold: float = 0.8,
    ):
        super().__init__()
        w = width

        def block(i, o):
            return nn.Sequential(nn.Conv2d(i, o, 4, 2, 1), nn.GroupNorm(4, o), nn.GELU())

        self.encoder = nn.Sequential(block(3, w), block(w, 2 * w), block(2 * w, 4 * w), block(4 * w, 4 * w))
        self.view_proj = nn.Linear(num_views * 4 * w, hidden)
        self.task_embed = nn.Embedding(len(tasks), hidden)
        self.time_embed = nn.Parameter(torch.zeros(num_frames, hidden))
        self.head = nn.Sequential(nn.Linear(2 * hidden, hidden), nn.GELU(), nn.Linear(hidden, len(STAGES)))

    def forward(self, frames: torch.Tensor, task: torch.Tensor) -> torch.Tensor:
        """``frames`` uint8 or float [B, T, V, H, W, 3], ``task`` long [B] → stage logits [B, 4]."""
        B, T, V, H, W, _ = frames.shape
        x = frames.float().div(255.0) if frames.dtype == torch.uint8 else frames
        x = x.reshape(B * T * V, H, W, 3).permute(0, 3, 1, 2) * 2 - 1
        f = self.encoder(x).mean(dim=(2, 3)).reshape(B, T, -1)
        f = self.view_proj(f) + self.time_embed[None, :T] + self.task_embed(task)[:, None]
        pooled = torch.cat([f.max(dim=1).values, f[:, -1]], dim=-1)  # any time (latched stages) + the final state
        return self.head(F.gelu(pooled))


class FrameJudge:
    """Verdicts for episodes from their frames: ``{"success", "unsure", "p_success", "stages", "partial_credit"}``."""

    def __init__(self, net: JudgeNet, path: str = ""):
        self.net = net.eval().requires_grad_(False)
        self.path = path
        self.tasks = list(net.config.tasks)
        self.cameras = list(net.config.cameras)

    @classmethod
    def from_pretrained(cls, path: str | Path) -> FrameJudge:
        path = Path(path)
        if not (path / "config.json").is_file():
            raise FileNotFoundError(
                f"--judge {path}: no judge there (expected config.json from `echoarena train-judge`)"
            )
        return cls(JudgeNet.from_pretrained(path, low_cpu_mem_usage=False), str(path))

    @property
    def threshold(self) -> float:
        return float(self.net.config.threshold)

    def steps_read(self, spec, episode_steps: int) -> list[int]:
        """The frame indices this judge reads of an episode of ``episode_steps`` actions (frame 0 = the first
        observation): the closed loop renders them even when it skips others."""
        return frame_positions(episode_steps + 1, self.net.config.num_frames).tolist()

    def _clip(self, frames: dict[str, list | np.ndarray], task: str) -> np.ndarray:
        if task not in self.tasks:
            raise ValueError(f"task {task!r}: this judge knows {self.tasks}")
        missing = [c for c in self.cameras if c not in frames]
        if missing:
            raise ValueError(f"frames: missing camera(s) {missing}; the judge reads {self.cameras}")
        n = len(frames[self.cameras[0]])
        pos = frame_positions(n, self.net.config.num_frames)
        H, W = self.net.config.image_size
        views = []
        for c in self.cameras:
            v = np.stack([np.asarray(_rendered_at(frames[c], i, c)) for i in pos])
            if v.shape[1:] != (H, W, 3):
                raise ValueError(f"frames[{c!r}] are {v.shape[1:]}; the judge reads {H}x{W} RGB")
            views.append(v)
        return np.stack(views, axis=1)  # [T, V, H, W, 3]

    @torch.no_grad()
    def judge(self, episodes: list[tuple[dict[str, list | np.ndarray], str]], batch: int = 32) -> list[dict]:
        """``episodes``: (camera → frames in time order, task) each → one verdict each."""
        out = []
        for b in range(0, len(episodes), batch):
            part = episodes[b : b + batch]
            x = torch.from_numpy(np.stack([self._clip(f, t) for f, t in part]))
            task = torch.tensor([self.tasks.index(t) for _, t in part])
            p = torch.sigmoid(self.net(x, task)).numpy()
            out += [self._verdict(row) for row in p]
        return out

    def _verdict(self, p: np.ndarray) -> dict:
        ps = float(p[STAGES.index("complete")])
        unsure = max(ps, 1 - ps) < self.threshold
        stages = {s: round(float(v), 4) for s, v in zip(STAGES, p, strict=True)}
        return {
            "judge": "frames",
            "success": None if unsure else ps >= 0.5,
            "unsure": unsure,
            "p_success": round(ps, 4),
            "stages": stages,
            "partial_credit": 0.25 * sum(v >= 0.5 for v in p),
        }


# -- training ------------------------------------------------------------------------------------------------------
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
    target_accuracy: float = 0.95  # of the confident verdicts on the validation episodes
    jitter: int = 3  # frames a sampled position may move in training
    extra: dict = field(default_factory=dict)


def _load(datasets: list[str], cameras: tuple[str, ...]) -> list[dict]:
    """Every task episode with its frames and latched stages (task-agnostic play episodes have no rubric)."""
    from echoarena.data.lerobot_v3 import LeRobotV3Dataset

    eps = []
    for root in datasets:
        ds = LeRobotV3Dataset(root)
        for i in range(len(ds)):
            e = ds.episode(i)
            task = e.extra.get("twin_task")
            if task not in TASKS or "stages" not in e.extra:
                continue
            stages = json.loads(e.extra["stages"]) if isinstance(e.extra["stages"], str) else e.extra["stages"]
            eps.append(
                {
                    "frames": np.stack([e.images[c] for c in cameras], axis=1),  # [N, V, H, W, 3]
                    "task": task,
                    "y": np.array([float(stages[s]) for s in STAGES], np.float32),
                    "source": f"{root}#{i}",
                    "root": root,
                    "action": np.asarray(e.action, np.float32),
                    "state0": np.asarray(e.state[0], np.float32),
                }
            )
    if not eps:
        raise ValueError(f"{datasets}: no twin task episodes with stages to learn from")
    return eps


def _roundtrip(eps: list[dict], vae: str, k: int) -> None:
    """Precompute each episode's canonical clip passed through the VAE (what generated frames look like)."""
    from echoarena.wm.vae import FrameCodec

    codec = FrameCodec.from_pretrained(vae)
    for e in eps:
        pos = frame_positions(len(e["frames"]), k)
        clip = e["frames"][pos]  # [k, V, H, W, 3]
        flat = clip.reshape(-1, *clip.shape[2:])
        e["roundtrip"] = codec.decode(codec.encode(flat)).reshape(clip.shape)


def _world_model(path: str | Path):
    """The world model whose replays the judge learns from or is scored on, refused early and by its flag's name."""
    from echoarena.wm.world_model import WorldModel

    try:
        wm = WorldModel.from_pretrained(path)
    except FileNotFoundError as err:
        raise FileNotFoundError(str(err).replace("--model", "--world-model", 1)) from None
    if tuple(wm.cameras) != ("side", "wrist"):
        raise ValueError(f"--world-model {path}: renders {list(wm.cameras)}; the judge reads ['side', 'wrist']")
    return wm


def replay_through(eps: list[dict], world_model, k: int, seed: int = 0, batch: int = 16) -> None:
    """Each episode's recorded joint targets replayed open loop through ``world_model`` from its recorded first
    frame and joints, decoding only the ``k`` frames the judge reads (``e["generated"]``, [k, V, H, W, 3]).

    The twin's verdict on those actions is the label: where the generated video loses what happened (a cube that
    fades, a grasp that is not drawn), a judge trained on it learns to be unsure there instead of guessing from the
    blur. Open loop is the closest thing to a closed-loop arena episode that has ground truth."""
    wm = _world_model(world_model) if isinstance(world_model, (str, Path)) else world_model
    for b in range(0, len(eps), batch):
        part = eps[b : b + batch]
        states = wm.start(
            [e["frames"][0] for e in part], [e["state0"] for e in part], [seed + b + i for i in range(len(part))]
        )
        chunks, masks = [], []
        for e in part:
            n = len(e["frames"])
            chunk = e["action"][: n - 1]  # frame i + 1 is the observation after action i
            mask = np.zeros(len(chunk), bool)
            mask[frame_positions(n, k) - 1] = True
            chunks.append(chunk)
            masks.append(mask)
        for e, res in zip(part, wm.step(states, chunks, decode=masks, fk=False), strict=True):
            e["generated"] = np.asarray(res.frames)  # frames at the judge's positions, in order


def _sample(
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


def _predict(net: JudgeNet, eps: list[dict], k: int, source: str = "frames") -> np.ndarray:
    """p(stage) per episode from its rendered ``frames``, their VAE ``roundtrip`` or the world model's ``generated``."""
    tasks = list(net.config.tasks)
    with torch.no_grad():
        out = []
        for b in range(0, len(eps), 32):
            part = eps[b : b + 32]
            x = np.stack(
                [e[source] if source != "frames" else e["frames"][frame_positions(len(e["frames"]), k)] for e in part]
            )
            t = torch.tensor([tasks.index(e["task"]) for e in part])
            out.append(torch.sigmoid(net(torch.from_numpy(x), t)).numpy())
    return np.concatenate(out)


def _calibrate(p_success: np.ndarray, y: np.ndarray, target: float) -> float:
    """The lowest confidence threshold whose confident verdicts reach ``target`` accuracy on validation."""
    for t in np.arange(0.5, 0.995, 0.01):
        conf = np.maximum(p_success, 1 - p_success) >= t
        if conf.sum() == 0:
            break
        if ((p_success[conf] >= 0.5) == (y[conf] >= 0.5)).mean() >= target:
            return float(round(t, 2))
    return 0.99


def agreement(verdicts: list[dict], truth: list[bool]) -> dict:
    """How the judge's verdicts compare with ground truth: accuracy of confident ones, coverage, confusions."""
    conf = [(v["success"], t) for v, t in zip(verdicts, truth, strict=True) if not v["unsure"]]
    n = len(truth)
    tp = sum(p and t for p, t in conf)
    tn = sum((not p) and (not t) for p, t in conf)
    fp = sum(p and not t for p, t in conf)
    fn = sum((not p) and t for p, t in conf)
    return {
        "episodes": n,
        "confident": len(conf),
        "coverage": len(conf) / n if n else None,
        "accuracy_confident": (tp + tn) / len(conf) if conf else None,
        "accuracy_all_forced": sum((v["p_success"] >= 0.5) == t for v, t in zip(verdicts, truth, strict=True)) / n
        if n
        else None,
        "true_positive": tp,
        "true_negative": tn,
        "false_positive": fp,
        "false_negative": fn,
    }


def train_judge(cfg: JudgeTrainConfig, progress: bool = True, command: str = "") -> dict:
    t0 = time.perf_counter()
    wms = [_world_model(w) for w in cfg.world_models]  # refused before anything runs or is written
    replay = set(cfg.replay_data if cfg.replay_data is not None else cfg.data)
    unknown = replay - set(cfg.data)
    if unknown:
        raise ValueError(f"--replay-data {sorted(unknown)}: not among --data {cfg.data}; name datasets of --data")
    out = Path(cfg.out)
    out.mkdir(parents=True, exist_ok=True)
    torch.manual_seed(cfg.seed)
    rng = np.random.default_rng(cfg.seed)
    cams = ("side", "wrist")
    train, val = _load(cfg.data, cams), _load(cfg.val_data, cams)
    H, W = train[0]["frames"].shape[2:4]
    if cfg.vae:
        _roundtrip(train + val, cfg.vae, cfg.num_frames)
    replayed = [e for e in train if e["root"] in replay] + val
    for m, wm in enumerate(wms):
        replay_through(replayed[m :: len(wms)], wm, cfg.num_frames, seed=cfg.seed)
    net = JudgeNet(num_views=len(cams), num_frames=cfg.num_frames, width=cfg.width, image_size=(H, W), cameras=cams)
    opt = torch.optim.AdamW(net.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    sched = torch.optim.lr_scheduler.LambdaLR(opt, lambda s: 0.5 * (1 + math.cos(math.pi * min(s / cfg.steps, 1))))
    # Balance success and failure in each batch: the rubric's last stage is what the leaderboard counts.
    succ = [i for i, e in enumerate(train) if e["y"][-1] > 0.5]
    fail = [i for i, e in enumerate(train) if e["y"][-1] <= 0.5]
    if not succ or not fail:
        raise ValueError("the judge needs both successful and failed training episodes")
    tasks = list(net.config.tasks)
    log = []
    from tqdm import tqdm

    bar = tqdm(range(cfg.steps), disable=not progress, desc="judge")
    for step in bar:
        idx = np.r_[rng.choice(succ, cfg.batch_size // 2), rng.choice(fail, cfg.batch_size - cfg.batch_size // 2)]
        x = np.stack(
            [_sample(train[i], cfg.num_frames, cfg.jitter, rng, cfg.roundtrip_p, cfg.generated_p) for i in idx]
        )
        x = torch.from_numpy(x).float().div(255)
        x = (x * torch.empty(len(idx), 1, 1, 1, 1, 1).uniform_(0.85, 1.15)).clamp(0, 1)  # lighting jitter
        y = torch.from_numpy(np.stack([train[i]["y"] for i in idx]))
        t = torch.tensor([tasks.index(train[i]["task"]) for i in idx])
        loss = F.binary_cross_entropy_with_logits(net(x, t), y)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        sched.step()
        if step % 50 == 0 or step == cfg.steps - 1:
            log.append({"step": step, "loss": round(loss.item(), 5)})
            bar.set_postfix(loss=f"{loss.item():.3f}")
    net.eval()
    p = _predict(net, val, cfg.num_frames)
    y = np.stack([e["y"] for e in val])
    # Calibrate on every kind of frame the judge was trained for: world-model frames are decoded latents, never
    # renders, and (with a world model) its own generations are what the arena shows the judge.
    sources = ["frames"] + (["roundtrip"] if cfg.vae else []) + (["generated"] if wms else [])
    pred = {src: p if src == "frames" else _predict(net, val, cfg.num_frames, src) for src in sources}
    calib_p = np.concatenate([pred[src][:, STAGES.index("complete")] for src in sources])
    calib_y = np.concatenate([y[:, -1]] * len(sources))
    threshold = _calibrate(calib_p, calib_y, cfg.target_accuracy)
    net.register_to_config(threshold=threshold)
    net.save_pretrained(out)
    judge = FrameJudge(net, str(out))
    truth = [bool(v) for v in y[:, -1]]
    metrics = {
        "val_raw": agreement([judge._verdict(r) for r in p], truth),
        "val_stage_accuracy": {s: float(((p[:, k] >= 0.5) == (y[:, k] >= 0.5)).mean()) for k, s in enumerate(STAGES)},
        "threshold": threshold,
    }
    if cfg.vae:
        metrics["val_vae_roundtrip"] = agreement([judge._verdict(r) for r in pred["roundtrip"]], truth)
    if wms:
        metrics["val_generated"] = agreement([judge._verdict(r) for r in pred["generated"]], truth)
    from echoarena.wm.train import _git_commit

    result = {
        "config": asdict(cfg),
        "commit": _git_commit(),
        "command": command,
        "parameters": sum(p.numel() for p in net.parameters()),
        "train_episodes": len(train),
        "val_episodes": len(val),
        "wall_s": round(time.perf_counter() - t0, 1),
        "metrics": metrics,
        "log": log,
    }
    (out / "judge.json").write_text(json.dumps(result, indent=2))
    return result


def evaluate_judge(judge: FrameJudge, datasets: list[str], world_models: list[str] | None = None) -> dict:
    """Agreement with simulator ground truth on twin episodes the judge never saw, overall and per task — on the
    rendered frames, and (``world_models``) on each model's open-loop replay of the same episodes, the frames an
    arena shows the judge."""
    eps = _load(datasets, tuple(judge.cameras))
    unknown = sorted({e["task"] for e in eps} - set(judge.tasks))
    if unknown:
        raise ValueError(f"--data {datasets}: tasks {unknown} are not this judge's ({judge.tasks})")
    truth = [bool(e["y"][-1]) for e in eps]
    k = judge.net.config.num_frames

    def scored(source: str) -> dict:
        verdicts = [judge._verdict(p) for p in _predict(judge.net, eps, k, source)]
        per_task = {}
        for task in sorted({e["task"] for e in eps}):
            idx = [i for i, e in enumerate(eps) if e["task"] == task]
            per_task[task] = agreement([verdicts[i] for i in idx], [truth[i] for i in idx])
        return {"overall": agreement(verdicts, truth), "per_task": per_task}

    out = {"judge": judge.path, "data": datasets, **scored("frames")}
    models = {w: _world_model(w) for w in world_models or []}  # all refused before any replay runs
    for wm, model in models.items():
        replay_through(eps, model, k)
        out.setdefault("generated", {})[wm] = scored("generated")
    return out


def write_card(judge_dir: str | Path, evaluation: dict, command: str) -> Path:
    """The judge's model card: how it was made (from its judge.json) and its measured agreement with ground truth."""
    d = Path(judge_dir)
    train = json.loads((d / "judge.json").read_text())
    c, m = train["config"], train["metrics"]
    old_card = (d / "README.md").read_text() if (d / "README.md").is_file() else ""

    def origin(root: str) -> str:
        gen = Path(root) / "meta" / "echoarena_generation.json"
        keys = (
            [v["key"] for v in json.loads(gen.read_text()).values() if isinstance(v, dict) and "key" in v]
            if gen.is_file()
            else []
        )
        if not keys:  # the folder is gone (a later checkout re-scoring the judge): keep how the card described it
            said = re.search(rf"`{re.escape(root)}` \(`echoarena twin generate [^`]*`[^)]*\)", old_card)
            return said.group(0) if said else f"`{root}`"
        k = keys[0]
        from echoarena.twin.generate import GenerateConfig

        size = k.get("image_size")
        flag = "" if size is None or tuple(size) == GenerateConfig.image_size else f" --image-size {size[0]}x{size[1]}"
        return (
            f"`{root}` (`echoarena twin generate --task all --episodes {k['episodes']} --seed {k['seed']}{flag}`, "
            f"{len(keys)} tasks, success ratio {k['success_ratio']})"
        )

    held_out = "; ".join(origin(x) for x in evaluation["data"])

    def f(x):
        return "—" if x is None else f"{x:.3f}"

    def table(ev: dict) -> list[str]:
        header = [
            "| task | episodes | coverage (confident share) | accuracy when confident | accuracy if forced | "
            "false successes | missed successes |",
            "|---|---|---|---|---|---|---|",
        ]
        return header + [
            f"| {t} | {a['episodes']} | {f(a['coverage'])} | {f(a['accuracy_confident'])} | "
            f"{f(a['accuracy_all_forced'])} | {a['false_positive']} | {a['false_negative']} |"
            for t, a in [("all", ev["overall"]), *ev["per_task"].items()]
        ]

    generated = []
    for wm, ev in (evaluation.get("generated") or {}).items():
        generated += [
            "",
            f"### The same episodes replayed open loop through the world model `{wm}`",
            "",
            "Each episode's recorded joint targets, from its first frame, generated by the world model; the twin's "
            "outcome is the truth. These are the frames an arena shows the judge.",
            "",
            *table(ev),
        ]
    wms = c.get("world_models") or []
    replayed = ", ".join(f"`{r}`" for r in c.get("replay_data") or c["data"])
    mix = (
        f"the episodes of {replayed} and the validation episodes replayed open loop through the world model"
        + (
            f"s {', '.join(f'`{w}`' for w in wms)} (each episode through one of them in turn)"
            if len(wms) > 1
            else f" `{wms[0]}`"
        )
        + f", a replayed episode's clip being its generation {c['generated_p']:.0%} of the time; of the other "
        "clips "
        if wms
        else ""
    ) + (
        f"{c['roundtrip_p']:.0%} passed through the VAE `{c['vae']}`, the rest as rendered"
        if c["vae"]
        else "all as rendered"
    )
    wm_eval = "--world-model " + " ".join(evaluation["generated"]) if evaluation.get("generated") else ""
    text = "\n".join(
        [
            "# Twin frame judge",
            "",
            f"Reads an episode's frames ({c['num_frames']} of each of the side and wrist views, spread over the "
            "episode) and predicts the four latched rubric stages. It is confident only when "
            f"max(p, 1 − p) ≥ {m['threshold']:.2f} for p = p(success), and says `unsure` otherwise; the threshold "
            f"was calibrated on the validation episodes for {c['target_accuracy']:.0%} accuracy"
            + (
                ", as rendered"
                + (", through the VAE's round trip" if c["vae"] else "")
                + (" and as generated by the world model." if c.get("world_models") else ".")
            ),
            "",
            "## How it was made",
            "",
            f"- Command: `{command}`",
            f"- Training data: {'; '.join(origin(d) for d in c['data'])} ({train['train_episodes']} twin task "
            "episodes, stages from "
            f"simulator state); {mix}",
            f"- Validation (threshold calibration): {'; '.join(origin(d) for d in c['val_data'])} "
            f"({train['val_episodes']} episodes)",
            f"- {c['steps']} AdamW steps, batch {c['batch_size']}, lr {c['lr']}, seed {c['seed']}; "
            f"{train['parameters'] / 1e3:.0f}k parameters; {train['wall_s'] / 60:.1f} min; commit {train['commit']}",
            "",
            f"## Agreement with ground truth on held-out twin episodes ({held_out})",
            "",
            f"`echoarena judge-eval --judge {d} --data {' '.join(evaluation['data'])}"
            + (f" {wm_eval}" if wm_eval else "")
            + " --card`",
            "",
            "### Rendered frames",
            "",
            *table(evaluation),
            *generated,
            "",
            "Measured by `echoarena judge-eval`; `judge_eval.json` holds the numbers. On world-model frames it can "
            "only be as right as the video is; the leaderboard report shows the paired twin-vs-arena agreement per "
            "episode.",
            "",
        ]
    )
    (d / "README.md").write_text(text)
    return d / "README.md"

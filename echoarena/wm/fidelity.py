"""Open-loop fidelity (``echoarena fidelity``): replay held-out episodes' joint actions through the world model.

Each held-out episode starts from its recorded first frame and joints; its recorded joint targets go through the
world model in rounds of 15 (the last generated frame conditions the next round). Every predicted frame is scored
against the recorded one, beside two references computed on the same frames:

- ``repeat``: the baseline that predicts "nothing moves" — the conditioning frame repeated;
- ``vae``: the VAE's own reconstruction of the recorded frame, the ceiling the DiT cannot pass.

With ``--still`` each episode is also rolled out with the arm commanded to hold its first joints: nothing in the
scene moves then, so every generated frame should equal the first one. What it loses there (``still``: PSNR and
object IoU against the first frame) is drift — the model's own errors fed back round after round — apart from
whatever it gets wrong about the arm and the objects it touches.

With ``--frames N`` the first N episodes are also drawn (``frames_path``: a JPEG beside the report): per episode and
view, the recorded frames above the predicted ones at every ``FRAME_STRIDE``-th step — what the numbers summarise
(the arm a blur, an object smeared into the hand), seen before anything is tuned.
"""

from __future__ import annotations

import json
import re
import sys
import time
from collections import Counter
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
from tqdm import tqdm

from echoarena import robots
from echoarena.chunks import ActionChunk
from echoarena.data.lerobot_v3 import IMAGE_KEY_PREFIX, LeRobotV3Dataset
from echoarena.twin.colours import shows_twin_objects
from echoarena.wm.detail_carry import DEFAULT_DETAIL_CARRY
from echoarena.wm.metrics_image import object_iou, psnr, ssim
from echoarena.wm.world_model import WorldModel

__all__ = ["FRAME_STRIDE", "FidelityConfig", "frames_path", "run_fidelity"]

FRAME_STRIDE = 3  # steps between the columns of the --frames sheet (16 columns for 3 rounds of 15)


@dataclass
class FidelityConfig:
    data: str
    out: str
    model: str | None = None
    rounds: int = 3
    episodes: int | None = None
    sampler: str = "ddim"
    steps: int = 1
    strength: float = 1.0  # < 1: start from the noised repeat-frame prediction (WorldModel.sample_latents)
    cond_noise_level: float = 0.0  # > 0: a --cond-noise model's conditioning latent noised to this std, and told
    seed: int = 0
    batch_size: int = 8
    summary_only: bool = False  # leave the per-episode rows out of the JSON (what a shipped card keeps)
    still: bool = False  # also roll each episode out with the arm holding still (the drift probe, module docstring)
    frames: int = 0  # write the first N episodes' recorded and predicted frames side by side (``frames_path``)
    precision: str = "fp32"  # bf16: the DiT and codec under CPU autocast (WorldModel.with_precision)
    # decoded frames keep the first observation's detail where unchanged (WorldModel.with_detail_carry; 0: off)
    detail_carry: float = DEFAULT_DETAIL_CARRY
    # a reprojecting model's warp source each round: "round" (as trained) or "first" (WorldModel.with_reproject_from)
    reproject_from: str = "round"


def _mean(x: list[float]) -> float:
    return round(float(np.mean(x)), 3) if len(x) else float("nan")


def _task_of(ds: LeRobotV3Dataset, e: int) -> str:
    return ds.episodes[e].get("twin_task") or ds.episodes[e]["tasks"][0]


def _left_out(too_short: dict[str, int], frames: int, rounds: int, quote: str = "") -> str:
    """What --rounds left out (episodes shorter than its frames), said the same way on stderr and the card."""
    shown = ", ".join(f"{n} episode(s) of {quote}{t}{quote}" for t, n in sorted(too_short.items()))
    return f"Left out, shorter than the {frames} frames of {rounds} rounds: {shown}"


def _rollout(wm: WorldModel, cfg: FidelityConfig, firsts: list, joints: list, seeds: list[int], chunks: list) -> list:
    """Episodes from their recorded first frames and joints through ``chunks``, with the run's sampler settings;
    recorded data is replayed as it is, even a hair past a joint limit (``evaluate`` reports how far)."""
    return wm.step(
        wm.start(firsts, joints, seeds, recorded=True),
        [ActionChunk.recorded(c, wm.embodiment, f"episode actions[{i}]") for i, c in enumerate(chunks)],
        steps=cfg.steps,
        sampler=cfg.sampler,
        strength=cfg.strength,
        cond_noise_level=cfg.cond_noise_level,
    )


def evaluate(wm: WorldModel, ds: LeRobotV3Dataset, cfg: FidelityConfig, progress: bool = True) -> dict:
    """Per-episode, per-step PSNR/SSIM of the model, the repeat baseline and the VAE ceiling (and object IoU on
    the twin's scenes)."""
    R = wm.round_len
    T = cfg.rounds * R
    missing = [c for c in wm.cameras if c not in ds.cameras]
    if missing:
        raise ValueError(f"--data {ds.root}: lacks the model's view(s) {missing} (it has {ds.cameras})")
    sizes = {c: tuple(ds.info["features"][IMAGE_KEY_PREFIX + c]["shape"][:2]) for c in wm.cameras}
    wrong = {c: f"{h}x{w}" for c, (h, w) in sizes.items() if (h, w) != tuple(wm.image_size)}
    if wrong:
        raise ValueError(
            f"--data {ds.root}: views {wrong}; the model takes {wm.image_size[0]}x{wm.image_size[1]} (the size of "
            "the data it was trained on)"
        )
    if ds.info.get("robot_type") not in (None, "", wm.embodiment.name):
        raise ValueError(
            f"--data {ds.root}: recorded on {ds.info['robot_type']!r}; the model is for {wm.embodiment.name!r}"
        )
    long_enough = {e: int(ds.episodes[e]["length"]) >= T + 1 for e in range(len(ds))}
    eligible = [e for e, ok in long_enough.items() if ok]
    # tasks whose episodes are too short for the rounds are left out entirely: say which, or a table hides them
    too_short = dict(Counter(_task_of(ds, e) for e, ok in long_enough.items() if not ok))
    if cfg.episodes:
        eligible = eligible[: cfg.episodes]
    if not eligible:
        raise ValueError(
            f"--data {ds.root}: no episode has the {T + 1} frames that {cfg.rounds} rounds need ("
            + ", ".join(f"{t}: {n} shorter" for t, n in sorted(too_short.items()))
            + "); pass fewer --rounds"
        )
    objects = shows_twin_objects(ds.root)  # object IoU needs the twin's colour masks; PSNR/SSIM apply everywhere
    rows, strays, sheets = [], [], []
    t_model = 0.0
    bar = tqdm(total=len(eligible), desc="fidelity", disable=not progress, dynamic_ncols=True)
    for i in range(0, len(eligible), cfg.batch_size):
        batch = eligible[i : i + cfg.batch_size]
        gts, firsts, joints, chunks = [], [], [], []
        for e in batch:
            video = np.stack([ds.video(e, c)[: T + 1] for c in wm.cameras], axis=1)  # [T+1, V, H, W, 3]
            arr = ds.arrays(e)
            gts.append(video)
            firsts.append(video[0])
            joints.append(arr["observation.state"][0])
            chunks.append(arr["action"][:T])
            strays.append(
                wm.embodiment.outside_limits(np.concatenate([arr["observation.state"][:1], arr["action"][:T]]))
            )
        t0 = time.perf_counter()
        seeds = [cfg.seed + e for e in batch]
        results = _rollout(wm, cfg, firsts, joints, seeds, chunks)
        t_model += time.perf_counter() - t0
        # --still: the same scenes, the arm told to hold its first joints, so every frame should be the first
        stills = [None] * len(batch)
        if cfg.still:
            stills = _rollout(wm, cfg, firsts, joints, seeds, [np.repeat(np.asarray(j)[None], T, 0) for j in joints])
        for e, gt, res, still in zip(batch, gts, results, stills, strict=True):
            target = gt[1:]  # [T, V, H, W, 3]
            V = target.shape[1]
            rec = wm.codec.decode(wm.codec.encode(target.reshape(T * V, *target.shape[2:]))).reshape(target.shape)
            rep = np.broadcast_to(gt[:1], target.shape)
            row = {"episode": e, "task": _task_of(ds, e)}
            for name, pred in (("model", res.frames), ("repeat", rep), ("vae", rec)):
                row[f"psnr_{name}"] = psnr(pred, target).tolist()  # [T][V]
                row[f"ssim_{name}"] = ssim(np.ascontiguousarray(pred), target).tolist()
                if objects:
                    row[f"objects_{name}"] = object_iou(np.asarray(pred), target).tolist()
            if still is not None:
                first = np.broadcast_to(gt[:1], target.shape)
                row["psnr_still"] = psnr(still.frames, first).tolist()
                if objects:
                    row["objects_still"] = object_iou(still.frames, np.ascontiguousarray(first)).tolist()
            rows.append(row)
            if len(sheets) < cfg.frames:
                sheets.append(_sheet(gt, res.frames))
        bar.update(len(batch))
    bar.close()
    return {
        "rows": rows,
        "model_seconds": t_model,
        "frames": len(eligible) * T * len(wm.cameras),
        "recorded_outside_limits": robots.merge_limit_reports(strays),
        "sheets": sheets,
        "too_short": too_short,
    }


def _sheet(recorded: np.ndarray, predicted: np.ndarray) -> np.ndarray:
    """One episode's block of the --frames sheet: for each view, its recorded frames [T+1, V, H, W, 3] in one row
    and the predicted ones [T, V, H, W, 3] (after the shared first frame) below, every FRAME_STRIDE-th step."""
    pred = np.concatenate([recorded[:1], np.asarray(predicted)], 0)
    cols = list(range(0, len(pred), FRAME_STRIDE))
    rows = [np.concatenate([x[s, v] for s in cols], 1) for v in range(recorded.shape[1]) for x in (recorded, pred)]
    return np.concatenate(rows, 0).astype(np.uint8)


def frames_path(out: str | Path) -> Path:
    """Where ``--frames`` writes its sheet: beside the JSON report, as the plot is."""
    out = Path(out)
    return out.with_name(out.stem + "-frames.jpg")


def _write_sheets(sheets: list[np.ndarray], path: Path) -> None:
    from PIL import Image

    gap = np.full((6, sheets[0].shape[1], 3), 255, np.uint8)
    img = np.concatenate([x for b in sheets for x in (b, gap)][:-1], 0)
    Image.fromarray(img).save(path, quality=90)


def summarise(rows: list[dict], cameras: list[str], R: int, rounds: int) -> dict:
    T = R * rounds
    out: dict = {"episodes": len(rows), "views": cameras, "round_len": R, "rounds": rounds}
    for metric in ("psnr", "ssim", "objects"):
        for name in ("model", "repeat", "vae", "still"):
            if not rows or any(f"{metric}_{name}" not in r for r in rows):
                continue  # rows from before the metric existed, or a probe that was not run
            a = np.array([r[f"{metric}_{name}"] for r in rows], dtype=np.float64)  # [N, T, V]; objects: NaN = none

            def m(x):
                return round(float(np.nanmean(x)), 3) if np.isfinite(x).any() else None

            out[f"{metric}_{name}_per_step"] = [m(a[:, t]) for t in range(a.shape[1])]
            out[f"{metric}_{name}_step{R}"] = m(a[:, R - 1])
            out[f"{metric}_{name}_rollout"] = m(a)  # every frame of all rounds
            out[f"{metric}_{name}_step{T}"] = m(a[:, T - 1])
            out[f"{metric}_{name}_per_view_rollout"] = {c: m(a[:, :, v]) for v, c in enumerate(cameras)}
            if metric == "objects":  # where the objects go, view by view (a moving wrist view loses them first)
                out[f"{metric}_{name}_per_view_per_step"] = {
                    c: [m(a[:, t, v]) for t in range(a.shape[1])] for v, c in enumerate(cameras)
                }
    tasks = sorted({r["task"] for r in rows})

    def task_mean(metric: str, name: str, where: str, task: str) -> float | None:
        """One task's mean of a metric at step R or over the rollout; object IoU's NaN (no object in view) left out."""
        vals = [np.asarray(r[f"{metric}_{name}"], np.float64) for r in rows if r["task"] == task]
        vals = [v[R - 1] if where == f"step{R}" else v for v in vals]
        if metric == "psnr":
            return _mean([float(np.mean(v)) for v in vals])
        flat = np.concatenate([v.ravel() for v in vals])
        return round(float(np.nanmean(flat)), 3) if np.isfinite(flat).any() else None

    # per task: a failure in one task (a cube repainted as the gripper reaches it) shows here, open loop
    pairs = [(m, n) for m in ("psnr", "objects") for n in ("model", "repeat") if all(f"{m}_{n}" in r for r in rows)]
    out["per_task"] = {
        t: {f"{m}_{n}_{k}": task_mean(m, n, k, t) for m, n in pairs for k in (f"step{R}", "rollout")} for t in tasks
    }
    return out


def _plot(summary: dict, path: Path, title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(10, 3.6))
    R, T = summary["round_len"], summary["round_len"] * summary["rounds"]
    steps = np.arange(1, T + 1)
    for ax, metric in zip(axes, ("psnr", "ssim"), strict=True):
        for name, style in (("model", "-"), ("repeat", "--"), ("vae", ":")):
            label = {"model": "world model", "repeat": "repeat first frame", "vae": "VAE reconstruction"}[name]
            ax.plot(steps, summary[f"{metric}_{name}_per_step"], style, label=label)
        for r in range(1, summary["rounds"]):
            ax.axvline(r * R + 0.5, color="grey", lw=0.5)
        ax.set_xlabel("predicted step")
        ax.set_ylabel("PSNR (dB)" if metric == "psnr" else "SSIM")
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8)
    fig.suptitle(title, fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def update_card(model_dir: Path, summary: dict, cfg: FidelityConfig, command: str) -> None:
    card = model_dir / "README.md"
    if not card.is_file():
        return
    R, T = summary["round_len"], summary["round_len"] * summary["rounds"]

    def pair(key: str) -> str | None:
        a, b = summary.get(f"{key}_step{R}"), summary.get(f"{key}_step{T}")
        return None if a is None or b is None else f"{a:.2f} / {b:.2f}"

    still, still_psnr, still_objects = None, pair("psnr_still"), pair("objects_still")
    if still_psnr:
        still = f"Arm held still (`--still`, drift): PSNR against the first frame at step {R} / {T} {still_psnr} dB"
        still += f", object IoU {still_objects}." if still_objects else "."
    body = "\n".join(
        [
            f"Fidelity on `{cfg.data}` ({summary['episodes']} held-out episodes, {cfg.sampler} {cfg.steps} steps"
            + (f" at strength {cfg.strength:g}" if cfg.strength < 1 else "")
            + (f", conditioning noised to std {cfg.cond_noise_level:g}" if cfg.cond_noise_level else "")
            + (f", detail carry {cfg.detail_carry:g}" if cfg.detail_carry else ", frames as decoded (no detail carry)")
            + (", the wrist warp from the first observation" if cfg.reproject_from == "first" else "")
            + ", "
            f"seed {cfg.seed}), from `{command}`:",
            "",
            "| | world model | repeat first frame | VAE ceiling |",
            "|---|---|---|---|",
            *[
                f"| {label} | {summary[f'{m}_model_{k}']:.2f} | {summary[f'{m}_repeat_{k}']:.2f} | "
                f"{summary[f'{m}_vae_{k}']:.2f} |"
                for m, k, label in (
                    ("psnr", f"step{R}", f"PSNR at step {R} (dB)"),
                    ("psnr", "rollout", f"PSNR over the {summary['rounds']}-round rollout (dB)"),
                    ("psnr", f"step{T}", f"PSNR at step {T} (dB)"),
                    ("ssim", f"step{R}", f"SSIM at step {R}"),
                    ("ssim", "rollout", "SSIM over the rollout"),
                    ("objects", f"step{R}", f"object IoU at step {R}"),
                    ("objects", "rollout", "object IoU over the rollout"),
                )
                if summary.get(f"{m}_model_{k}") is not None
            ],
            *(["", still] if still else []),
            *(
                ["", _left_out(summary["episodes_too_short"], T + 1, summary["rounds"], "`") + "."]
                if summary.get("episodes_too_short")
                else []
            ),
            "",
            "Object IoU: overlap of each task object's colour mask (the reference policies' own segmentation) between "
            "the frame and ground truth — whether the cubes and target are where they are, which PSNR barely sees.",
        ]
    )
    card.write_text(with_fidelity_section(card.read_text(), body))


def with_fidelity_section(card: str, body: str) -> str:
    """A world model card with its fidelity section (between the markers ``train`` writes) replaced by ``body``."""
    return re.sub(
        r"<!-- fidelity:begin -->.*<!-- fidelity:end -->",
        lambda _: f"<!-- fidelity:begin -->\n{body}\n<!-- fidelity:end -->",
        card,
        flags=re.S,
    )


def run_fidelity(cfg: FidelityConfig, progress: bool = True, update_card_: bool = False, command: str = "") -> dict:
    if cfg.rounds < 1:
        raise ValueError(f"--rounds must be at least 1, got {cfg.rounds}")
    if cfg.frames < 0:
        raise ValueError(f"--frames must be 0 (no sheet) or a number of episodes to draw, got {cfg.frames}")
    wm = WorldModel.from_pretrained(cfg.model).with_precision(cfg.precision).with_detail_carry(cfg.detail_carry)
    wm.with_reproject_from(cfg.reproject_from)
    ds = LeRobotV3Dataset(cfg.data)
    t0 = time.time()
    ev = evaluate(wm, ds, cfg, progress)
    summary = summarise(ev["rows"], wm.cameras, wm.round_len, cfg.rounds)
    summary["model"] = wm.path
    train = wm.meta.get("train") or {}
    summary["model_step"] = train.get("step")  # which export of a run this measured
    # … and how it was trained, so a table of reports (benchmarks.recipe_ab) needs nothing but the reports
    summary["model_training"] = {k: train.get(k) for k in ("step", "minutes", "commit", "command", "val_object_loss")}
    summary["interface"] = wm.interface_name
    summary["sampler"], summary["steps"], summary["strength"] = cfg.sampler, cfg.steps, cfg.strength
    summary["cond_noise_level"] = cfg.cond_noise_level
    summary["detail_carry"] = cfg.detail_carry
    summary["reproject_from"] = cfg.reproject_from
    summary["generated_view_frames_per_s"] = round(ev["frames"] / ev["model_seconds"], 2)
    summary["wall_s"] = round(time.time() - t0, 1)
    summary["episodes_too_short"] = ev["too_short"]
    if ev["too_short"]:
        print("fidelity: " + _left_out(ev["too_short"], cfg.rounds * wm.round_len + 1, cfg.rounds), file=sys.stderr)
    stray = summary["recorded_outside_limits"] = ev["recorded_outside_limits"]
    if stray["values"]:
        print(
            f"fidelity: {stray['values']} recorded joint values of {stray['episodes']} episode(s) lie outside the "
            f"limits (at most {stray['max_excess']:.2g} past; {stray['by_channel']}); replayed as recorded",
            file=sys.stderr,
        )
    out = Path(cfg.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    report = {"config": asdict(cfg), "command": command, "summary": summary}
    if ev["sheets"]:
        _write_sheets(ev["sheets"], frames_path(out))
        summary["frames"] = {
            "path": frames_path(out).name,
            "episodes": [r["episode"] for r in ev["rows"][: len(ev["sheets"])]],
            "views": list(wm.cameras),
            "steps": list(range(0, cfg.rounds * wm.round_len + 1, FRAME_STRIDE)),
        }
    if not cfg.summary_only:
        report["episodes"] = ev["rows"]
    out.write_text(json.dumps(report, indent=1))
    _plot(summary, out.with_suffix(".png"), f"{wm.path} — {wm.interface_name}, {cfg.sampler} {cfg.steps} steps")
    if update_card_:
        update_card(Path(wm.path), summary, cfg, command)
    return report

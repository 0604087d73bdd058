"""The codec's model card, written through every training stage still on disk (``--init`` chains) and its
held-out round trip."""

from __future__ import annotations

import json
from pathlib import Path

__all__ = ["codec_card", "earlier_stages", "stage_records"]


def _record(folder: Path) -> dict | None:
    f = folder / "training.json"
    return json.loads(f.read_text()) if f.is_file() else None


def stage_records(vae: str | Path) -> list[tuple[str, dict]]:
    """Every training stage of the codec in ``vae``, latest first, as (path, record): its own ``training.json``,
    then the earlier stages that record carries (``earlier``, written by ``train-vae`` from its ``--init``), or —
    for records made before it carried them — each ``config.init`` still on disk. A folder continued in place
    (``--init`` naming the folder the result was later copied into) would lead back to itself: the walk stops at
    a folder it has seen, so the card lists what is known instead of looping."""
    stages: list[tuple[str, dict]] = []
    seen: set[Path] = set()
    here: Path | None = Path(vae)
    while here is not None and here.resolve() not in seen and (rec := _record(here)) is not None:
        seen.add(here.resolve())
        stages.append((str(here), rec))
        if "earlier" in rec:
            return stages + [(e["path"], e) for e in rec["earlier"]]
        init = rec["config"].get("init")
        here = Path(init) if init else None
    return stages


def earlier_stages(init: str | Path | None) -> list[dict]:
    """What a stage trained from ``init`` carries of its history: every stage of ``init`` (``stage_records``),
    each record with its path and without its own ``earlier``, so the history survives ``init`` being moved,
    replaced or absent on another machine."""
    if not init:
        return []
    return [{"path": path, **{k: v for k, v in rec.items() if k != "earlier"}} for path, rec in stage_records(init)]


def codec_card(vae: str | Path, held_out: dict | None = None) -> str:
    """The codec's model card (README.md) from its training stages (``stage_records``) plus a held-out round trip
    from ``evaluate_vae``."""
    stages = stage_records(vae)
    if not stages:
        raise ValueError(f"--vae {vae}: no training.json, so no card (a codec made by `echoarena train-vae` has one)")
    c = stages[0][1]["config"]
    lines = [
        "# EchoArena frame codec (diffusers AutoencoderKL)",
        "",
        f"{c['downsample']}× spatial downsampling, {c['latent_channels']} latent channels, width {c['width']}; "
        f"frames {stages[0][1]['metrics']['image_size'][0]}×{stages[0][1]['metrics']['image_size'][1]}, "
        f"{stages[0][1]['metrics']['params']:,} parameters, scaling factor "
        f"{stages[0][1]['metrics']['scaling_factor']:.4f}. Load with `AutoencoderKL.from_pretrained(THIS_FOLDER)` "
        "or pass it as `--vae` to `echoarena train`.",
        "",
        "## How it was made (latest stage first)",
    ]
    for i, (path, rec) in enumerate(stages):
        cfg, m = rec["config"], rec["metrics"]
        what = "decoder only" if cfg.get("decoder_only") else "encoder and decoder"
        lines += [
            f"{i + 1}. `{path}`: {m['steps']} of {cfg['steps']} steps of batch {cfg['batch_size']}, lr {cfg['lr']:g} "
            f"(one-cycle), seed {cfg['seed']}, object weight {cfg['object_weight']:g}, {what}"
            + (f", latent noise up to {cfg['latent_noise']:g}" if cfg.get("latent_noise") else "")
            + (
                f", {cfg['latent_blend']:g} of each batch decoded from blends of latents up to {cfg['blend_gap']} "
                "frames apart"
                if cfg.get("latent_blend")
                else ""
            )
            + f"; {m['minutes']:.1f} min",
            f"   - Command: `{rec.get('command') or 'not recorded'}`",
            f"   - Commit: `{rec.get('commit') or 'not recorded'}`; machine: {rec.get('machine') or 'not recorded'}",
            f"   - Data: {', '.join(f'`{d}`' for d in rec['data'])} ({m['train_frames']} training frames)",
            f"   - Validation ({m['val_frames']} frames held out of those datasets): PSNR {m['val_psnr_db']} dB, "
            f"object IoU {m['val_object_iou']}",
        ]
    if any(not rec.get("command") for _, rec in stages):
        lines += [
            "",
            "Stages without a recorded command predate `train-vae` recording it; for the twin's codec, `make "
            "twin-codec` (Makefile) replays every stage with the commands it was trained with.",
        ]
    if held_out:
        lines += [
            "",
            "## Held-out round trip",
            f"`echoarena vae-eval --vae THIS_FOLDER --data {' '.join(held_out['data'])}` ({held_out['frames']} "
            f"frames): PSNR {held_out['psnr_db']} dB, object IoU {held_out['object_iou']}.",
        ]
        blend = held_out.get("blend")
        if blend:
            lines += [
                "",
                f"The mean of two frames' latents ({blend['gap']} frames apart in one view, {blend['pairs']} pairs; "
                "what a world model's one-step sample is where it is unsure) decoded against the mean of their "
                f"pixels: PSNR {blend['psnr_db']} dB, object IoU {blend['object_iou']}, "
                f"{blend['foreign_object_px']} pixels a frame in the colour of a task object neither frame shows.",
            ]
    return "\n".join(lines) + "\n"

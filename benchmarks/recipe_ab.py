"""The world-model recipe A/B as one table: every arm of ``scripts/recipe-ab.sh`` beside the base arm.

Reads each arm's training log (steps, seconds per step) and fidelity report(s) from the A/B folder and prints a
Markdown table — open-loop PSNR and object IoU at the end of the first round, over the 3-round rollout and at its
last step, beside the repeat-the-first-frame baseline and the codec's ceiling — or writes it into a file between
``<!-- recipe-ab:begin -->`` and ``<!-- recipe-ab:end -->``.

    python -m benchmarks.recipe_ab --runs runs/ab-recipe [--write README.md]
"""

from __future__ import annotations

import argparse
import json
import re
from pathlib import Path

ARMS = {  # name → what differs from the base arm (the flags are scripts/recipe-ab.sh's)
    "base": "base: 4× codec (`runs/codec/ds4-c8-w8-3k`), patch 4, v-prediction of residual frames, 1 context frame",
    "codec8": "8× codec, 4 channels (`runs/ab-vae/ds8-c4-w8`), patch 2 (`--vae … --patch-size 2`)",
    "base-dec": "base, decoded by the decoder-fine-tuned codec (`runs/codec/ds4-c8-w8-dec`, same latents)",
    "xpred": "x-prediction of residual frames (`--prediction-type sample`)",
    "xpred-abs": "x-prediction of the frames themselves (`--prediction-type sample --no-residual`)",
    "ctx2": "2 context frames (`--context-frames 2`)",
    "maps": "end-effector maps in the side view (`--ee-maps`)",
}


def _seconds_per_step(run: Path) -> float | None:
    log = run / "log.jsonl"
    if not log.is_file():
        return None
    rows = [json.loads(ln) for ln in log.read_text().splitlines() if ln.strip()]
    rows = [r for r in rows if "time_s" in r]
    if len(rows) < 2:
        return None
    a, b = rows[0], rows[-1]
    return (b["time_s"] - a["time_s"]) / max(1, b["step"] - a["step"])


def _fmt(x: float | None, nd: int = 2) -> str:
    return "–" if x is None else f"{x:.{nd}f}"


def table(runs: Path) -> str:
    lines = [
        f"From `{runs}` (`python -m benchmarks.recipe_ab --runs {runs}`); fidelity on the 24 held-out episodes, "
        "3 rounds of 15 frames, DDIM at the steps shown; each cell is model / repeat-the-first-frame, and for object "
        "IoU (the codec's ceiling) after it. s/step: the training log's, one thread, beside other jobs on 2 cores.",
        "",
        "| arm | steps | s/step | sampler steps | PSNR step 15 (dB) | PSNR rollout | PSNR step 45 "
        "| object IoU step 15 | IoU rollout | IoU step 45 |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for name, what in ARMS.items():
        reports = sorted(runs.glob(f"{name}.fidelity*.json"))
        run = runs / (name if name != "base-dec" else "base")
        if not reports:
            continue
        meta = json.loads((runs / name / "model" / "echoarena.json").read_text())
        sps = _seconds_per_step(run)
        for rep in reports:
            s = json.loads(rep.read_text())["summary"]
            R, T = s["round_len"], s["round_len"] * s["rounds"]

            def pair(metric: str, key: str, ceiling: bool = False, _s=s) -> str:
                out = f"{_fmt(_s.get(f'{metric}_model_{key}'))} / {_fmt(_s.get(f'{metric}_repeat_{key}'))}"
                return out + (f" ({_fmt(_s.get(f'{metric}_vae_{key}'))})" if ceiling else "")

            lines.append(
                f"| {what} | {meta['train']['step']} | {_fmt(sps, 1)} | {s['steps']} | "
                f"{pair('psnr', f'step{R}')} | {pair('psnr', 'rollout')} | {pair('psnr', f'step{T}')} | "
                f"{pair('objects', f'step{R}', True)} | {pair('objects', 'rollout', True)} | "
                f"{pair('objects', f'step{T}', True)} |"
            )
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--runs", default="runs/ab-recipe", help="the A/B folder (scripts/recipe-ab.sh's OUT)")
    ap.add_argument("--write", help="replace the table between the recipe-ab markers in this file")
    args = ap.parse_args()
    text = table(Path(args.runs))
    print(text)
    if args.write:
        path = Path(args.write)
        doc = path.read_text()
        pattern = r"<!-- recipe-ab:begin -->.*<!-- recipe-ab:end -->"
        if not re.search(pattern, doc, flags=re.S):
            raise SystemExit(f"--write {path}: no <!-- recipe-ab:begin --> … <!-- recipe-ab:end --> markers")
        path.write_text(
            re.sub(pattern, lambda _: f"<!-- recipe-ab:begin -->\n{text}\n<!-- recipe-ab:end -->", doc, flags=re.S)
        )


if __name__ == "__main__":
    main()

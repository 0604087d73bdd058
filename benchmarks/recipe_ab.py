"""The world-model recipe A/B as one table: every arm of ``scripts/recipe-ab.sh`` beside the base arm.

Reads each arm's training log (steps, seconds per step) and fidelity report(s) from the A/B folder and prints a
Markdown table — open-loop PSNR and object IoU at the end of the first round, over the 3-round rollout and at its
last step, beside the repeat-the-first-frame baseline and the codec's ceiling — or writes it into a file between
``<!-- recipe-ab:begin -->`` and ``<!-- recipe-ab:end -->``.

    python -m benchmarks.recipe_ab --runs runs/ab-recipe [--write README.md]
    python -m benchmarks.recipe_ab --long benchmarks/results/wm-long [--write README.md]

``--long`` tables the long run's fidelity reports instead (``DIR/fidelity-STEP-stepsK.json``: the export of step
STEP measured with K sampler steps; the summaries are committed under ``benchmarks/results/wm-long``, a few KB each),
between ``<!-- long-run:begin -->`` and ``<!-- long-run:end -->``, so its sampler-step sweep reads off the files that
measured it on any checkout.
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


def _cells(s: dict) -> str:
    """A fidelity summary's six table cells: PSNR and object IoU at the end of the first round, over the rollout and
    at its last step, each as model / repeat-the-first-frame (object IoU with the codec's ceiling after it)."""
    R, T = s["round_len"], s["round_len"] * s["rounds"]

    def pair(metric: str, key: str, ceiling: bool = False) -> str:
        out = f"{_fmt(s.get(f'{metric}_model_{key}'))} / {_fmt(s.get(f'{metric}_repeat_{key}'))}"
        return out + (f" ({_fmt(s.get(f'{metric}_vae_{key}'))})" if ceiling else "")

    keys = (f"step{R}", "rollout", f"step{T}")
    return " | ".join([pair("psnr", k) for k in keys] + [pair("objects", k, True) for k in keys])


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
            lines.append(f"| {what} | {meta['train']['step']} | {_fmt(sps, 1)} | {s['steps']} | {_cells(s)} |")
    return "\n".join(lines)


def _long_reports(folder: Path) -> list[tuple[int, int, dict]]:
    """(model step, sampler steps, report) of each ``fidelity-STEP-stepsK.json`` in ``folder``, in that order."""
    out = []
    for rep in folder.glob("fidelity-*-steps*.json"):
        m = re.fullmatch(r"fidelity-(\d+)-steps(\d+)\.json", rep.name)
        if m:
            d = json.loads(rep.read_text())
            out.append((d["summary"].get("model_step") or int(m[1]), d["summary"]["steps"], d))
    return sorted(out, key=lambda r: (r[0], r[1]))


def long_table(folder: Path) -> str:
    reports = _long_reports(folder)
    lines = [
        f"From `{folder}` (`python -m benchmarks.recipe_ab --long {folder}`): the long run's exports, each measured "
        "by the `echoarena fidelity` command below the table on the same held-out episodes (3 rounds of 15 frames, "
        "DDIM); each cell is model / repeat-the-first-frame, and for object IoU (the codec's ceiling) after it.",
        "",
        "| training step | sampler steps | PSNR step 15 (dB) | PSNR rollout | PSNR step 45 | object IoU step 15 "
        "| IoU rollout | IoU step 45 | episodes |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for step, k, d in reports:
        lines.append(f"| {step} | {k} | {_cells(d['summary'])} | {d['summary']['episodes']} |")
    lines += ["", "Commands:", ""] + [f"- `{d['command']}`" for _, _, d in reports]
    return "\n".join(lines)


def _write(path: Path, name: str, text: str) -> None:
    doc = path.read_text()
    pattern = rf"<!-- {name}:begin -->.*<!-- {name}:end -->"
    if not re.search(pattern, doc, flags=re.S):
        raise SystemExit(f"--write {path}: no <!-- {name}:begin --> … <!-- {name}:end --> markers")
    path.write_text(re.sub(pattern, lambda _: f"<!-- {name}:begin -->\n{text}\n<!-- {name}:end -->", doc, flags=re.S))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--runs", default="runs/ab-recipe", help="the A/B folder (scripts/recipe-ab.sh's OUT)")
    ap.add_argument(
        "--long", help="table the long run's fidelity reports in this folder instead (benchmarks/results/wm-long)"
    )
    ap.add_argument("--write", help="replace the table between its markers (recipe-ab or long-run) in this file")
    args = ap.parse_args()
    name, text = ("long-run", long_table(Path(args.long))) if args.long else ("recipe-ab", table(Path(args.runs)))
    print(text)
    if args.write:
        _write(Path(args.write), name, text)


if __name__ == "__main__":
    main()

"""The world-model recipe A/B as one table: every arm of ``scripts/recipe-ab.sh`` beside the base arm.

Reads each arm's training log (steps, seconds per step) and fidelity report(s) from the A/B folder and prints a
Markdown table — open-loop PSNR and object IoU at the end of the first round, over the 3-round rollout and at its
last step, beside the repeat-the-first-frame baseline and the codec's ceiling — or writes it into a file between
``<!-- recipe-ab:begin -->`` and ``<!-- recipe-ab:end -->``.

    python -m benchmarks.recipe_ab --runs runs/ab-recipe [--write README.md]
    python -m benchmarks.recipe_ab --long benchmarks/results/wm-long [--write README.md]
    python -m benchmarks.recipe_ab --long benchmarks/results/wm-objects --marker long-run-objects [--write README.md]

``--long`` tables the long run's fidelity reports instead (``DIR/fidelity-STEP-stepsK.json``: the export of step
STEP measured with K sampler steps; the summaries are committed under ``benchmarks/results/wm-long``, a few KB each),
between ``<!-- long-run:begin -->`` and ``<!-- long-run:end -->`` (``--marker NAME``: another block, one per long
run), so its sampler-step sweep reads off the files that
measured it on any checkout.

``--continued`` tables a continuation A/B (``scripts/continue-ab.sh``: arms trained on from the long run's export,
each differing in one setting; ``DIR/ARM.json`` their fidelity reports, ``start.json`` the export they started
from), between ``<!-- continue-ab:begin -->`` and ``<!-- continue-ab:end -->``. Its reports carry how each model was
trained (``summary.model_training``), so the table needs nothing but the committed files. Both long tables split
object IoU by view as well: the side view (which the judge and the servos' first look use) and, with the arm held
still (``fidelity --still``), side / wrist — where a model drifts shows there, not in the mean.

``--shipped`` tables the shipped world models' own cards (``echoarena/models/twin-*/fidelity.json``, which ``make
ship-twin-joint ship-twin-baselines`` write), between ``<!-- shipped-models:begin -->`` and ``<!-- shipped-models:end
-->``: what the three arenas each keep of the objects on the same held-out episodes.

    python -m benchmarks.recipe_ab --shipped [--write README.md]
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


def _minus(x: float | None, y: float | None) -> float | None:
    return None if x is None else x - (y or 0)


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


def _view_cells(s: dict) -> str:
    """Object IoU by view over the rollout (model / repeat: the side view, then the wrist view), and held still
    (side / wrist, rollout)."""
    side = s.get("objects_model_per_view_rollout", {}).get("side")
    rep = s.get("objects_repeat_per_view_rollout", {}).get("side")
    wrist = s.get("objects_model_per_view_rollout", {}).get("wrist")
    wrist_rep = s.get("objects_repeat_per_view_rollout", {}).get("wrist")
    still = s.get("objects_still_per_view_rollout") or {}
    still_cell = f"{_fmt(still.get('side'))} / {_fmt(still.get('wrist'))}" if still else "–"
    return f"{_fmt(side)} / {_fmt(rep)} | {_fmt(wrist)} / {_fmt(wrist_rep)} | {still_cell}"


VIEW_HEADER = "| side-view IoU rollout | wrist-view IoU rollout | still IoU side / wrist |"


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
    """(model step, sampler steps, report) of each ``fidelity-STEP-stepsK[-carryT].json`` in ``folder``, in that
    order (a report's detail carry, ``echoarena.wm.detail_carry``, after its sampler steps; before it existed, 0)."""
    out = []
    for rep in folder.glob("fidelity-*-steps*.json"):
        m = re.fullmatch(r"fidelity-(\d+)-steps(\d+)(-carry[\d.]+)?\.json", rep.name)
        if m:
            d = json.loads(rep.read_text())
            out.append((d["summary"].get("model_step") or int(m[1]), d["summary"]["steps"], d))
    return sorted(out, key=lambda r: (r[0], r[1], r[2]["summary"].get("detail_carry", 0.0)))


def long_table(folder: Path, marker: str = "long-run") -> str:
    reports = _long_reports(folder)
    flag = "" if marker == "long-run" else f" --marker {marker}"
    lines = [
        f"From `{folder}` (`python -m benchmarks.recipe_ab --long {folder}{flag}`): the run's exports, each measured "
        "by the `echoarena fidelity` command below the table on the same held-out episodes (3 rounds of 15 frames, "
        "DDIM); each cell is model / repeat-the-first-frame, and for object IoU (the codec's ceiling) after it.",
        "",
        "| training step | sampler steps | detail carry | PSNR step 15 (dB) | PSNR rollout | PSNR step 45 "
        "| object IoU step 15 | IoU rollout | IoU step 45 " + VIEW_HEADER + " episodes |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for step, k, d in reports:
        s = d["summary"]
        carry = s.get("detail_carry", 0.0)
        lines.append(f"| {step} | {k} | {carry:g} | {_cells(s)} | {_view_cells(s)} | {s['episodes']} |")
    lines += ["", "Commands:", ""] + [f"- `{d['command']}`" for _, _, d in reports]
    return "\n".join(lines)


CONTINUED = {  # report name → the arm (scripts/continue-ab.sh's), in the table's order
    "start": "the plain long run's step-2957 export they start from "
    "(`echoarena/models/twin-joint-pretrain` at 07df288)",
    "plain": "plain MSE, as the first long run trained",
    "objw20": "object cells weighted 21× (`--object-weight 20`)",
    "state-still": "the chunk's start beside every frame's action, 10% held-still clips "
    "(`--state-conditioning --still-clips 0.1`)",
}


REPROJECTED = {  # report name → the arm (scripts/reproject-ab.sh's)
    "start": "the objects long run's step-1401 export they start from "
    "(`echoarena/models/twin-joint-pretrain` at 96c8f01)",
    "objects": "the long run's recipe (`--object-weight 20 --state-conditioning --still-clips 0.1`)",
    "reproject": "the same, with the wrist view's conditioning latent reprojected into every frame's pose "
    "(`--reproject`)",
}
ROBOT_MAPS = {  # report name → the arm (scripts/robot-maps-ab.sh's)
    "start": "the long run's step-1000 export they start from (`echoarena/models/twin-joint-pretrain` at 442b101)",
    "recipe": "the long run's recipe (`--object-weight 20 --state-conditioning --still-clips 0.1 --reproject`)",
    "robot-maps": "the same, with the robot drawn at every frame's commanded joints into each view (`--robot-maps`)",
}
ANCHOR = {  # report name → the arm (scripts/anchor-ab.sh's)
    "start": "the shipped joint model they start from (`echoarena/models/twin-joint`, the long run's step 7300)",
    "recipe": "the long run's recipe (`--object-weight 20 --state-conditioning --still-clips 0.1 --reproject`)",
    "anchor": "the same, with every frame also shown the episode's first latent (`--anchor`)",
}
COOLDOWN = {  # report name → the arm (the long run at its constant lr, and a cool-down branch of it)
    "start": "the long run's step-729 export both arms start from (`echoarena/models/twin-joint-next` at c21905e)",
    "constant": "the long run itself, on at its constant lr 4e-4 (`runs/ab-push/control`, its optimiser kept)",
    "cool": "a cool-down stage from the export (`--init`, a fresh optimiser): lr 2e-4 → 0 on a cosine over its "
    "480 steps (`--lr-schedule cosine`, `make twin-world-model-cool`)",
    "cool-1209": "the same cool-down from the constant arm's step-1209 export (`make twin-world-model-cool "
    "WM_COOL_RUN=runs/wm-cool-1209`; steps added: of its 480)",
    "constant-2677": "the long run itself, on to step 2677 (from step 1209 one `make twin-world-model-long` leg "
    "of 40 min with `--bf16` on a new machine, resumed from the committed export: a fresh optimiser; steps added: "
    "from step 729)",
    "cool-2677": "the same cool-down from that step-2677 export (`make twin-world-model-cool "
    "WM_COOL_RUN=runs/wm-cool-2677`, with `--bf16`; steps added: of its 480)",
    "cool-push-2677": "the same cool-down with 100 more `push_blue_target` episodes in the plain tasks' colours "
    "added to its data (`echoarena twin generate --task push_blue_target --episodes 100 --seed 720000 --out "
    "data/twin_push`)",
}
SIDE_BY_SIDE = (
    "every arm trained on from the same export, at one thread, side by side, for the same wall time; fidelity on "
    "the same 12 held-out episodes"
)
AB_ARMS = {  # arms → (their reports, what made them as the table cites it, how they were matched)
    "anchor": (ANCHOR, "`bash scripts/anchor-ab.sh`", SIDE_BY_SIDE),
    "continue": (CONTINUED, "`bash scripts/continue-ab.sh`", SIDE_BY_SIDE),
    "reproject": (REPROJECTED, "`bash scripts/reproject-ab.sh`", SIDE_BY_SIDE),
    "robot-maps": (ROBOT_MAPS, "`bash scripts/robot-maps-ab.sh`", SIDE_BY_SIDE),
    "cooldown": (
        COOLDOWN,
        "each arm's command below",
        "both arms trained on from the same step for the same 480 steps, one after the other, nothing else heavy on "
        "the machine, at two threads; fidelity on all 24 held-out episodes (its first 12 hold no push scene)",
    ),
}


def _out_folder(command: str | None) -> str | None:
    """The run folder a training command writes (its ``--out``): an arm whose run is the start's own goes on from
    the start's step and minutes, where an ``--init`` arm counts from zero."""
    words = (command or "").split()
    return words[words.index("--out") + 1] if "--out" in words[:-1] else None


PUSH_HEADER = " `push_blue_target` IoU rollout |"


def _push_cell(summary: dict) -> str:
    """The push scenes' object IoU over the rollout: where the arena loses the objects, read apart."""
    return _fmt(summary.get("per_task", {}).get("push_blue_target", {}).get("objects_model_rollout"), 3)


def continued_table(folder: Path, arms: str = "continue") -> str:
    table, made_by, matched = AB_ARMS[arms]
    per_task = arms == "cooldown"  # its reports read all 24 held-out episodes, the push scenes among them
    flag = "" if arms == "continue" else f" --arms {arms}"
    lines = [
        f"From `{folder}` (`python -m benchmarks.recipe_ab --continued {folder}{flag}`, after "
        f"{made_by}): {matched} (3 rounds of 15 frames, one DDIM "
        "step); "
        "each cell is model / repeat-the-first-frame, and for object IoU (the codec's ceiling) after it. "
        "Object-cell MSE: the EMA model's plain latent MSE on the validation clips' object cells (the training "
        "log's `val_object_loss`).",
        "",
        "| arm | steps added | minutes | object-cell MSE | PSNR step 15 (dB) | PSNR rollout | PSNR step 45 "
        "| object IoU step 15 | IoU rollout | IoU step 45 " + VIEW_HEADER + (PUSH_HEADER if per_task else ""),
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|" + ("---|" if per_task else ""),
    ]
    commands = []
    start_rep = folder / "start.json"
    start = (json.loads(start_rep.read_text())["summary"].get("model_training") or {}) if start_rep.is_file() else {}
    for name, what in table.items():
        rep = folder / f"{name}.json"
        if not rep.is_file():
            continue
        d = json.loads(rep.read_text())
        s, tr = d["summary"], d["summary"].get("model_training") or {}
        out = _out_folder(tr.get("command"))
        same_run = name != "start" and out is not None and out == _out_folder(start.get("command"))
        since = start if same_run else {}
        added = "–" if name == "start" else _fmt(_minus(tr.get("step"), since.get("step")), 0)
        minutes = "–" if name == "start" else _fmt(_minus(tr.get("minutes"), since.get("minutes")), 0)
        mse = _fmt(tr.get("val_object_loss"), 3)
        push = f" {_push_cell(s)} |" if per_task else ""
        lines.append(f"| {what} | {added} | {minutes} | {mse} | {_cells(s)} | {_view_cells(s)} |{push}")
        if tr.get("command"):
            commands.append(f"- {name}: `{tr['command']}`")
        commands.append(f"- {name}, fidelity: `{d['command']}`")
    return "\n".join(lines + ["", "Commands:", ""] + commands)


SHIPPED = ("twin-joint", "twin-ee_pose", "twin-ee_delta")


def shipped_table(models: Path = Path("echoarena/models")) -> str:
    """The shipped arenas' fidelity cards side by side: object IoU where gate 4 reads it, the push scenes (where the
    objects are lost) apart, the least margin over repeating the first frame, PSNR, and the held-still drift."""
    reports = [(name, json.loads((models / name / "fidelity.json").read_text())) for name in SHIPPED]
    s0 = reports[0][1]["summary"]
    lines = [
        f"{s0['episodes']} held-out episodes (`{reports[0][1]['config']['data']}`), {s0['rounds']} rounds; the "
        f"codec's ceiling {s0['objects_vae_step15']:.3f} at step 15, {s0['objects_vae_rollout']:.3f} over the "
        f"rollout, {s0['objects_vae_step45']:.3f} at step 45:",
        "",
        "| shipped model | object IoU step 15 | over the rollout | step 45 | `push_blue_target` over the rollout "
        f"| least margin over repeating the first frame | PSNR over the rollout (repeat {s0['psnr_repeat_rollout']:.2f}"
        " dB) | held still, step 45 |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for name, d in reports:
        s = d["summary"]
        margin = min(m - r for m, r in zip(s["objects_model_per_step"], s["objects_repeat_per_step"], strict=True))
        push = s.get("per_task", {}).get("push_blue_target", {}).get("objects_model_rollout")
        lines.append(
            f"| `{name}` | {s['objects_model_step15']:.3f} | {s['objects_model_rollout']:.3f} | "
            f"{s['objects_model_step45']:.3f} | {_fmt(push, 3)} | {margin:+.3f} | {s['psnr_model_rollout']:.2f} dB | "
            f"{s['objects_still_step45']:.3f} |"
        )
    return "\n".join(lines + ["", "Commands:", ""] + [f"- `{d['command']}`" for _, d in reports])


DECODERS = (  # (label, codec folder as vae-eval named it, fidelity report in the folder or its path, closed-loop id)
    (
        "`twin-codec`: the codec the DiT was trained on",
        "echoarena/models/twin-codec",
        "benchmarks/results/wm-cool/cool-2677.json",
        None,
    ),
    (
        "its decoder fine-tuned on noised latents: `twin-codec-next` to its fourth stage (at commit 71a16e1), the "
        "shipped arenas' decoder",
        "echoarena/models/twin-codec-next",
        "cool-2677-codec-next.json",
        "codec-next",
    ),
    (
        "that decoder, 600 steps more with half of each batch decoded from blends (`--latent-blend 0.5`; "
        "`twin-codec-next` since, its fifth stage)",
        "runs/codec/dec-blend",
        "cool-2677-dec-blend.json",
        "dec-blend",
    ),
)


def decoder_table(folder: Path) -> str:
    """One DiT (the step-2677 cool-down) decoded by each codec of DECODERS: the codec's own round trip and its
    decoding of latent means (``vae-eval.jsonl``: the output of ``echoarena vae-eval``), the world model's object IoU
    open loop (the fidelity reports) and closed loop (``closed-loop-objects.json``)."""
    evals = {}
    for ln in (folder / "vae-eval.jsonl").read_text().splitlines():
        if ln.strip():
            e = json.loads(ln)
            evals[e["vae"]] = e
    loop_file = folder / "closed-loop-objects.json"
    loop = json.loads(loop_file.read_text()) if loop_file.is_file() else {"rows": []}
    by_id = {r["env"]: r for r in loop["rows"]}
    lines = [
        f"From `{folder}` (`python -m benchmarks.recipe_ab --decoders {folder}`): the step-2677 cool-down's DiT "
        "(`runs/wm-cool-2677`) decoded by each codec (`echoarena swap-decoder` on a copy; the same latents). Codec: "
        "round trip of every 5th held-out frame, and the mean of the latents of two frames 4 apart in one view "
        "decoded against the mean of their pixels (foreign: pixels a frame in the colour of a task object neither "
        "frame shows). World model: all 24 held-out episodes, 3 rounds, one DDIM step; closed loop: "
        "`benchmarks.closed_loop_objects`, 4 re-looking servos × 4 tasks × 4 episodes, objects gone from the last "
        "side-view frame (the twin: "
        + (f"{by_id['twin']['objects_lost_episodes']} of {by_id['twin']['episodes']}" if "twin" in by_id else "–")
        + ").",
        "",
        "| decoder | round trip PSNR / object IoU | latent mean: PSNR / object IoU / foreign px | object IoU step 15 "
        "| over the rollout (ceiling) | step 45 | `push_blue_target` over the rollout | PSNR over the rollout "
        "| held still, step 45 | closed loop: objects gone (repainted) |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    commands = []
    for label, vae, report, loop_id in DECODERS:
        e = evals.get(vae, {})
        b = e.get("blend") or {}
        rep = Path(report) if "/" in report else folder / report
        s = json.loads(rep.read_text())["summary"] if rep.is_file() else None
        r = by_id.get(loop_id) if loop_id else None
        codec = f"{_fmt(e.get('psnr_db'))} / {_fmt(e.get('object_iou'), 3)}"
        blend = f"{_fmt(b.get('psnr_db'))} / {_fmt(b.get('object_iou'), 3)} / {_fmt(b.get('foreign_object_px'), 1)}"
        if s:
            push = s.get("per_task", {}).get("push_blue_target", {}).get("objects_model_rollout")
            wm = (
                f"{s['objects_model_step15']:.3f} | {s['objects_model_rollout']:.3f} ({s['objects_vae_rollout']:.3f})"
                f" | {s['objects_model_step45']:.3f} | {_fmt(push, 3)} | {s['psnr_model_rollout']:.2f} dB | "
                f"{s['objects_still_step45']:.3f}"
            )
            commands.append(f"- `{json.loads(rep.read_text())['command']}`")
        else:
            wm = " | ".join(["–"] * 6)
        closed = f"{r['objects_lost_episodes']} of {r['episodes']} ({r['lost_repainted']})" if r else "–"
        lines.append(f"| {label} | {codec} | {blend} | {wm} | {closed} |")
    if evals:
        data = " ".join(next(iter(evals.values()))["data"])
        commands.insert(0, f"- `echoarena vae-eval --vae {' '.join(evals)} --data {data} > {folder}/vae-eval.jsonl`")
    if loop.get("command"):
        commands.append(f"- `{loop['command']}`")
    return "\n".join(lines + ["", "Commands:", ""] + commands)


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
    ap.add_argument(
        "--continued", help="table a continuation A/B's reports in this folder instead (benchmarks/results/wm-continue)"
    )
    ap.add_argument(
        "--arms",
        choices=sorted(AB_ARMS),
        default="continue",
        help="with --continued: whose arms (default continue)",
    )
    ap.add_argument("--shipped", action="store_true", help="table the shipped world models' fidelity cards instead")
    ap.add_argument("--decoders", help="table one DiT decoded by several codecs, from this folder's reports")
    ap.add_argument(
        "--write", help="replace the table between its markers (recipe-ab, long-run or continue-ab) in this file"
    )
    ap.add_argument("--marker", help="the markers to write between (default: long-run, continue-ab or reproject-ab)")
    args = ap.parse_args()
    if args.shipped:
        name, text = args.marker or "shipped-models", shipped_table()
    elif args.decoders:
        name, text = args.marker or "decoder-ab", decoder_table(Path(args.decoders))
    elif args.continued:
        default = "continue-ab" if args.arms == "continue" else f"{args.arms}-ab"
        name, text = args.marker or default, continued_table(Path(args.continued), args.arms)
    elif args.long:
        marker = args.marker or "long-run"
        name, text = marker, long_table(Path(args.long), marker)
    else:
        name, text = "recipe-ab", table(Path(args.runs))
    print(text)
    if args.write:
        _write(Path(args.write), name, text)


if __name__ == "__main__":
    main()

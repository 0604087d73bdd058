"""Which of the arena's generated views misleads a policy: the twin and the world model in lockstep, the policy shown
a mix of their views, MuJoCo deciding the outcome.

    python -m benchmarks.view_swap --policies act-cool-1000 act-cool-4000 --json benchmarks/results/view-swap.json

``benchmarks.replay_split`` found that the arena renders the learned checkpoints' own twin actions well enough for
the judge to keep their order, and that closed loop, reacting to generated frames, they lose it. Here each episode
runs in the twin and in the world model at once, on the same scene (the headline's seeds) and the same actions: the
policy's chunk is executed by both, and the policy sees each view from one of them — every view generated (the
arena's closed loop, with the twin recording what those actions really did), only the side view generated, only
the wrist view, or none (the twin itself, the reference). The outcome is always the twin's, so no judge is involved:
a condition's success rate is what the policy really achieves when it acts on those frames. The view whose
generated frames alone take most of the success away is the one the world model must get right for this policy.

With every view generated the policy's frames are an arena episode's, so the shipped judge also reads them: its
verdict beside MuJoCo's outcome of the very same actions says, episode by episode, how far the arena's reading of
its own closed loop is from what the policy did.
"""

from __future__ import annotations

import os
from collections import defaultdict
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

from benchmarks.common import add_write, command_of, parser, publish

os.environ.setdefault("MUJOCO_GL", "egl")

SEED = 100000  # the headline's scene seeds
CONDITIONS = {"none": (), "side": ("side",), "wrist": ("wrist",), "both": ("side", "wrist")}


def run_cell(policy: str, task: str, episodes: int, condition: str, ctx: dict) -> list[dict]:
    """One policy's episodes on one task under one condition: one row per scene seed."""
    import torch

    from echoarena.arena import EpisodeSpec, LockstepEnvironment, TwinEnvironment, WorldModelEnvironment, run_episodes
    from echoarena.twin.env import TwinConfig
    from policies import registry

    torch.set_num_threads(1)
    wm = WorldModelEnvironment.from_pretrained(
        ctx["model"], ctx["steps"], ctx["sampler"], precision=ctx["precision"], detail_carry=ctx["detail_carry"]
    )
    wm.wm.with_reproject_from(ctx["reproject_from"])
    twin = TwinEnvironment(TwinConfig(image_size=wm.image_size, cameras=tuple(wm.cameras)))
    env = LockstepEnvironment(twin, wm, CONDITIONS[condition])
    specs = [EpisodeSpec(task, SEED + k, policy) for k in range(episodes)]
    # every view generated: the frames are an arena episode's, so the judge's verdict on them is the arena's
    judge = _judge(ctx.get("judge")) if condition == "both" else None
    recs = run_episodes(
        env,
        specs,
        lambda s: registry.make(s.policy, s.seed, env.embodiment),
        frame_every=3,
        keep_steps=judge.steps_read if judge else None,
    )
    verdicts = judge.judge([(r.frames, r.spec.task, r.commands) for r in recs]) if judge else [None] * len(recs)
    rows = []
    for r, v in zip(recs, verdicts, strict=True):
        if r.failure:
            raise RuntimeError(f"{policy} {task} seed {r.spec.seed}: {r.failure}")
        row = {"policy": policy, "task": task, "seed": r.spec.seed, "condition": condition}
        row["success"] = bool(r.outcome["success"])
        if v is not None:  # None: undecided
            row["judged"] = None if v["unsure"] else bool(v["success"])
        rows.append(row)
    return rows


def _judge(path: str | None = None):
    """The judge of the "both" condition: ``--judge`` (a trained judge or an ensemble), else the default one."""
    from echoarena.judge import default_judge_path
    from echoarena.judge.ensemble import load_judge

    return load_judge(path or default_judge_path())


def summarise(rows: list[dict]) -> list[dict]:
    """Per policy and condition: the twin's success rate over the episodes run."""
    by = defaultdict(list)
    for r in rows:
        by[r["policy"], r["condition"]].append(r["success"])
    pols = list(dict.fromkeys(r["policy"] for r in rows))
    judged = defaultdict(list)
    for r in rows:
        if r.get("judged") is not None:
            judged[r["policy"]].append(r["judged"])
    return [
        {"policy": p, "episodes": max(len(by[p, c]) for c in CONDITIONS)}
        | {c: (float(np.mean(by[p, c])) if by[p, c] else None) for c in CONDITIONS}
        | {"both_judged": float(np.mean(judged[p])) if judged[p] else None, "both_decided": len(judged[p])}
        for p in pols
    ]


def table(
    summary: list[dict], conditions: list[str], episodes: int, tasks: list[str], model: str, reproject_from: str
) -> str:
    names = {
        "none": "twin views (reference)",
        "side": "side generated",
        "wrist": "wrist generated",
        "both": "both generated (the arena's closed loop)",
    }
    lines = [
        "## Which generated view misleads a policy: the twin and the arena in lockstep",
        "",
        f"Each episode ({episodes} scenes per task: {', '.join(tasks)}; the headline's seeds) runs in the twin and in "
        f"`{model}`"
        + (
            " (its wrist warp from the first observation, `--reproject-from first`)"
            if reproject_from == "first"
            else ""
        )
        + " at once on the same actions; the policy sees the views named from the world model and the others "
        "from the twin; the outcome is the twin's. Success rate per condition; with both views generated, also the "
        "judge's verdict on those frames (the arena's own reading of the same episodes; decided ones in brackets).",
        "",
        "| policy | "
        + " | ".join(names[c] for c in conditions)
        + (" | both generated, judged |" if "both" in conditions else " |"),
        "|---|" + "---|" * (len(conditions) + ("both" in conditions)),
    ]
    for s in summary:
        cells = ["—" if s[c] is None else f"{s[c]:.2f}" for c in conditions]
        if "both" in conditions:
            j = s["both_judged"]
            cells.append(("—" if j is None else f"{j:.2f}") + f" ({s['both_decided']})")
        lines.append(f"| {s['policy']} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def build_parser():
    from echoarena.twin.tasks import TASKS

    ap = parser(__doc__)
    ap.add_argument("--policies", nargs="+", required=True, help="the policies to run (registry names)")
    ap.add_argument("--model", default=None, help="the world model (default: the shipped joint model)")
    ap.add_argument(
        "--judge",
        default=None,
        help="the judge of the 'both' condition, a trained judge or an ensemble folder (default: the shipped judge; "
        "the headline's is echoarena/models/twin-judge-ens)",
    )
    ap.add_argument("--episodes", type=int, default=12, help="scenes per policy and task (default 12, the headline's)")
    ap.add_argument("--tasks", nargs="*", default=list(TASKS))
    ap.add_argument("--conditions", nargs="*", default=list(CONDITIONS), choices=list(CONDITIONS))
    ap.add_argument("--precision", default="auto", help="fp32, bf16 or auto (bf16 where the CPU has AMX)")
    ap.add_argument(
        "--reproject-from",
        choices=["round", "first"],
        default="round",
        help="a reprojecting model's wrist warp source (WorldModel.with_reproject_from; default round, as trained)",
    )
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--json", type=Path, help="also write the rows and the summary here")
    ap.add_argument(
        "--twin-run",
        type=Path,
        help="a leaderboard run folder (or its carried rows, benchmarks/results/headline-carry) whose twin episodes "
        "of the same scenes are the ground truth: the both-generated episodes' rank figures against them, as "
        "EVALUATION.md shows them (needs --conditions both)",
    )
    add_write(ap)
    return ap


def main() -> None:
    from echoarena.wm.detail_carry import DEFAULT_DETAIL_CARRY
    from echoarena.wm.precision import resolve_precision

    ap = build_parser()
    args = ap.parse_args()
    if args.episodes < 1:
        raise SystemExit(f"--episodes {args.episodes}: give at least 1")
    if args.twin_run is not None and not (args.twin_run / "episodes.jsonl").is_file():
        raise SystemExit(f"--twin-run {args.twin_run}: no episodes.jsonl there (a leaderboard run folder)")
    if args.twin_run is not None and "both" not in args.conditions:
        raise SystemExit("--twin-run compares the both-generated episodes: add both to --conditions")
    ctx = {
        "model": args.model,
        "steps": 1,
        "sampler": "ddim",
        "precision": resolve_precision(args.precision),
        "detail_carry": DEFAULT_DETAIL_CARRY,
        "reproject_from": args.reproject_from,
        "judge": args.judge,
    }
    cells = [(p, t, c) for c in args.conditions for p in args.policies for t in args.tasks]
    rows: list[dict] = []
    with ProcessPoolExecutor(args.workers) as pool:
        futures = [pool.submit(run_cell, p, t, args.episodes, c, ctx) for p, t, c in cells]
        for (p, t, c), f in zip(cells, futures, strict=True):
            rows += f.result()
            print(f"{c} {p} {t}: {sum(r['success'] for r in rows[-args.episodes :])}/{args.episodes}", flush=True)
    summary = summarise(rows)
    command = command_of("benchmarks.view_swap", ap, args)
    model = args.model or "echoarena/models/twin-joint"
    body = table(summary, args.conditions, args.episodes, args.tasks, model, args.reproject_from)
    from echoarena.judge import default_judge_path
    from echoarena.provenance import weights_id
    from echoarena.wm.world_model import model_folder

    # the weights it ran (and judged with), so a report on a run with other weights can say so (EVALUATION.md)
    weights = {"world_model": weights_id(model_folder(args.model))}
    if "both" in args.conditions:
        weights["judge"] = weights_id(args.judge or default_judge_path())
    record = {"command": command, "weights": weights, "summary": summary, "rows": rows}
    if args.twin_run is not None:
        from echoarena.evaluation_document import closed_loop_truth_report
        from echoarena.leaderboard import load_rows

        twin = [r for r in load_rows(args.twin_run) if r["env"] == "twin"]
        body += "\n" + "\n".join(closed_loop_truth_report(twin, record, args.json or Path("(not written)")))
    publish(args, "view-swap", body, command, record)


if __name__ == "__main__":
    main()

"""Where the arena's closed loop loses the ranking: the twin's own actions replayed through the world model, judged.

    python -m benchmarks.replay_split --run runs/headline --json benchmarks/results/replay-split.json \
        --write BENCHMARKS.md

Through the codec alone the learned checkpoints keep their order (``benchmarks.codec_twin``); the ``joint`` arena's
closed loop does not. Between the two sit the world model's dynamics, the policies' reactions to the frames it
generates, and the judge's reading of those frames. This benchmark takes them apart on the headline's own episodes:

- **judge, twin frames**: the judge reading the twin's logged frames of each episode (where the log skipped the
  frame the judge reads, the last one logged before it, as the judge does for any skipped frame) — the judge alone;
- **replay**: each twin episode's recorded joint commands sent to the world model chunk by chunk as the twin executed
  them (the same scene, the same first frame), and the judge's verdict on what it generates — the arena with the
  policy's reactions taken out: the same actions, so the twin's outcome is the right answer for each episode;
- **closed loop**: the headline's arena episodes on the same scenes (from ``--run``'s rows).

Rates are over each column's decided episodes; Pearson and MMRV are of the per-policy rates (pooled over the tasks)
against the twin's on the same scenes, for every policy and for the learned checkpoints alone. If the replay keeps
the order where the closed loop does not, the policies' reactions to generated frames are what bound it; if the
replay loses it too, the world model does not render what the actions did (or the judge misreads it), whatever
the policy. The side view's task objects kept (≥ a quarter of their first-frame pixels in the last frame) are
counted for each, as ``EVALUATION.md``'s closed-loop table does.
"""

from __future__ import annotations

import json
import os
from collections import defaultdict
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

from benchmarks.common import add_write, command_of, parser, publish

os.environ.setdefault("MUJOCO_GL", "egl")

KEPT = 0.25  # an object is kept when ≥ this share of its first-frame pixels is in the last frame
MIN_PIXELS = 8  # episodes with fewer task-object pixels at the start are not counted (EVALUATION.md's rule)


class ReplayPolicy:
    """A policy that plays back a recorded episode's joint commands, chunk by chunk as they were executed."""

    def __init__(self, commands: np.ndarray, chunks: list[int], embodiment: str, views: tuple[str, ...], size):
        from policies.base import PolicySpec

        if sum(chunks) != len(commands):
            raise ValueError(f"chunks sum to {sum(chunks)} steps, the commands hold {len(commands)}")
        self.commands, self.chunks = commands, chunks
        self.spec = PolicySpec("replay", max(chunks), 1, views, tuple(size), embodiment, description="replay")
        self._next = 0

    def reset(self, instruction: str) -> None:
        self._next = 0

    def infer(self, obs) -> np.ndarray:
        start = sum(self.chunks[: self._next])
        n = self.chunks[self._next]
        self._next += 1
        return self.commands[start : start + n]


def _chunks(markers: list[dict], steps: int) -> list[int]:
    """Chunk sizes from an episode log's round markers (cumulative steps at each round's end)."""
    ends = [int(m["steps"]) for m in markers]
    sizes = [b - a for a, b in zip([0, *ends], ends, strict=False)]
    if sum(sizes) != steps or any(s < 1 for s in sizes):
        raise ValueError(f"round markers {ends} do not cover the episode's {steps} steps")
    return sizes


def _side_kept(views: dict[str, tuple[np.ndarray, np.ndarray]], task: str) -> bool | None:
    """Are the task's objects still in the side view's last frame? None: too few of them at the start to tell."""
    from echoarena.twin.tasks import get_task
    from echoarena.wm.metrics_image import first_last_object_pixels

    first, last = first_last_object_pixels({"side": views["side"]}, get_task(task).objects)["side"]
    return None if first < MIN_PIXELS else last / first >= KEPT


def _verdict(v: dict) -> bool | None:
    return None if v["unsure"] else bool(v["success"])


def run_unit(items: list[dict], ctx: dict) -> list[dict]:
    """One batch of twin episodes (one task): the judge on their logged frames, then their replay through the
    world model, judged. One row per episode."""
    import torch

    from echoarena.arena import EpisodeSpec, WorldModelEnvironment, run_episodes
    from echoarena.judge import default_judge_path
    from echoarena.judge.ensemble import load_judge
    from storage.recover import read_episode

    torch.set_num_threads(ctx["threads"])
    judge = load_judge(ctx["judge"] or default_judge_path())  # the run's: a trained judge or an ensemble
    env = WorldModelEnvironment.from_pretrained(
        ctx["model"], ctx["steps"], ctx["sampler"], precision=ctx["precision"], detail_carry=ctx["detail_carry"]
    )
    logs, twin_frames = [], []
    for it in items:
        c = read_episode(Path(ctx["run"]) / it["mcap"], decode=True)
        if not c.complete:
            raise RuntimeError(f"{it['mcap']}: the episode log is incomplete ({c.error})")
        logs.append((c.commands, _chunks(c.round_markers, len(c.commands))))
        twin_frames.append({cam: [c.initial_frames[cam], *c.frames[cam]] for cam in c.cameras})
    on_twin = judge.judge([(f, it["task"], log[0]) for f, it, log in zip(twin_frames, items, logs, strict=True)])
    specs = [EpisodeSpec(it["task"], it["seed"], it["policy"]) for it in items]
    by_spec = dict(zip(specs, logs, strict=True))
    emb = env.embodiment.name
    recs = run_episodes(
        env,
        specs,
        lambda s: ReplayPolicy(*by_spec[s], emb, tuple(env.cameras), env.wm.image_size),
        frame_every=ctx["frame_every"],
        keep_steps=judge.steps_read,
    )
    replayed = judge.judge([(r.frames, r.spec.task, r.commands) for r in recs])
    rows = []
    for it, rec, tf, vt, vr in zip(items, recs, twin_frames, on_twin, replayed, strict=True):
        if rec.failure:
            raise RuntimeError(f"{it['policy']} {it['task']} {it['seed']}: the replay failed: {rec.failure}")
        last = next(f for f in reversed(rec.frames["side"]) if f is not None)
        twin_last = next(f for f in reversed(tf["side"]) if f is not None)
        rows.append(
            {
                "policy": it["policy"],
                "task": it["task"],
                "seed": it["seed"],
                "twin": it["success"],
                "judge_on_twin": _verdict(vt),
                "replay": _verdict(vr),
                "replay_p": vr["p_success"],
                "twin_kept": _side_kept({"side": (tf["side"][0], twin_last)}, it["task"]),
                "replay_kept": _side_kept({"side": (rec.frames["side"][0], last)}, it["task"]),
            }
        )
    return rows


def _rate(values: list) -> tuple[float | None, int]:
    """The success rate over the decided (non-None) values, and how many were decided."""
    decided = [v for v in values if v is not None]
    return (float(np.mean(decided)) if decided else None), len(decided)


def summarise(rows: list[dict], closed: dict[tuple, dict]) -> list[dict]:
    """Per policy: each column's rate over its decided episodes, and the side view's objects kept."""
    by = defaultdict(list)
    for r in rows:
        by[r["policy"]].append(r)
    out = []
    for policy, rs in by.items():
        loop = [closed.get((r["policy"], r["task"], r["seed"]), {}) for r in rs]
        s = {"policy": policy, "episodes": len(rs)}
        for name, values in (
            ("twin", [r["twin"] for r in rs]),
            ("judge_on_twin", [r["judge_on_twin"] for r in rs]),
            ("replay", [r["replay"] for r in rs]),
            ("closed_loop", [c.get("success") for c in loop]),
        ):
            s[name], s[f"{name}_decided"] = _rate(values)
        for name, values in (
            ("twin_kept", [r["twin_kept"] for r in rs]),
            ("replay_kept", [r["replay_kept"] for r in rs]),
            ("closed_loop_kept", [c.get("kept") for c in loop]),
        ):
            s[name], _ = _rate(values)
        # episode by episode: how often the replay's verdict is the twin's outcome (the same actions)
        both = [(r["replay"], r["twin"]) for r in rs if r["replay"] is not None]
        s["replay_agrees"] = float(np.mean([a == b for a, b in both])) if both else None
        out.append(s)
    return out


def agreement(summary: list[dict], learned: set[str]) -> dict[str, dict[str, float | None]]:
    """Pearson and MMRV of each column's per-policy rates against the twin's, all policies and learned alone."""
    from echoarena.metrics import mmrv, pearson

    out = {}
    for group, pols in (("all", [s for s in summary]), ("learned", [s for s in summary if s["policy"] in learned])):
        for col in ("judge_on_twin", "replay", "closed_loop"):
            have = [s for s in pols if s[col] is not None]
            key = f"{group}:{col}"
            if len(have) < 3:
                out[key] = {"pearson": None, "mmrv": None, "policies": len(have)}
                continue
            real, proxy = [s["twin"] for s in have], [s[col] for s in have]
            out[key] = {"pearson": pearson(real, proxy), "mmrv": mmrv(real, proxy), "policies": len(have)}
    return out


def _f(x: float | None, d: int = 2) -> str:
    return "—" if x is None or x != x else f"{x:.{d}f}"


def table(summary: list[dict], agree: dict, arena: str, episodes: int, tasks: list[str]) -> str:
    lines = [
        "## Replayed through the arena: the twin's actions, the world model's frames, the judge's verdict",
        "",
        f"The headline's twin episodes ({episodes} scenes per task: {', '.join(tasks)}), each one's recorded joint "
        f"commands replayed through the `{arena}` world model chunk by chunk as the twin executed them, and judged "
        "from the frames it generates: the arena without the policy's reactions to its frames. Beside it, the judge "
        "on the twin's own logged frames (the judge alone) and the headline's closed-loop arena episodes on the same "
        "scenes. Rates over each column's decided episodes (n decided in brackets); agrees: the replay's decided "
        "verdicts that are the twin's outcome. Objects kept: side-view episodes whose task objects keep ≥ a quarter "
        "of their first-frame pixels in the last frame.",
        "",
        "| policy | twin | judge, twin frames | replay (decided) | closed loop (decided) | replay agrees | "
        "objects kept: twin / replay / closed loop |",
        "|---|---|---|---|---|---|---|",
    ]
    for s in summary:
        lines.append(
            f"| {s['policy']} | {_f(s['twin'])} | {_f(s['judge_on_twin'])} | {_f(s['replay'])} "
            f"({s['replay_decided']}) | {_f(s['closed_loop'])} ({s['closed_loop_decided']}) | "
            f"{_f(s['replay_agrees'])} | {_f(s['twin_kept'])} / {_f(s['replay_kept'])} / "
            f"{_f(s['closed_loop_kept'])} |"
        )
    lines += ["", "| against the twin | judge, twin frames | replay | closed loop |", "|---|---|---|---|"]
    for group, label in (("all", "every policy"), ("learned", "learned checkpoints")):
        for metric in ("pearson", "mmrv"):
            cells = [_f(agree[f"{group}:{c}"][metric]) for c in ("judge_on_twin", "replay", "closed_loop")]
            n = agree[f"{group}:replay"]["policies"]
            lines.append(
                f"| {metric.upper() if metric == 'mmrv' else 'Pearson'}, {label} ({n}) | " + " | ".join(cells) + " |"
            )
    return "\n".join(lines)


def _closed_loop(rows: list[dict], arena: str) -> dict[tuple, dict]:
    """(policy, task, seed) → the headline's arena episode: its verdict (None: undecided) and objects kept."""
    out = {}
    for r in rows:
        if r["env"] != arena or r.get("failure"):
            continue
        side = (r.get("object_pixels") or {}).get("side")
        kept = None if not side or side[0] < MIN_PIXELS else side[1] / side[0] >= KEPT
        out[(r["policy"], r["task"], r["seed"])] = {
            "success": None if r.get("unsure") else bool(r["success"]),
            "kept": kept,
        }
    return out


def with_mcap(twin: list[dict], run: Path, mcap_from: list[Path]) -> tuple[list[dict], list[dict]]:
    """The twin rows whose commands can be read: their MCAP file in ``run`` or, for a run carried here as its rows, the
    same episode recorded again in ``mcap_from`` with the same outcome. With a re-recording, scenes whose episode here
    ended otherwise (the twin is not bit for bit the same across CPUs) are left out and returned, named — their file
    holds other commands than the row's outcome came from; a row with no file that no re-recording holds stops the
    run, saying how to get them."""
    from echoarena.leaderboard import _key, load_rows, rerecorded_rows

    twin, again = rerecorded_rows(twin, run, mcap_from)
    if again:
        print(again, flush=True)
    kept = [r for r in twin if r.get("mcap") and (run / r["mcap"]).is_file()]
    recorded = {_key(r) for s in mcap_from for r in load_rows(s)}  # a file missing here despite these: it differed
    differed = [r for r in twin if r not in kept and _key(r) in recorded]
    missing = [r for r in twin if r not in kept and _key(r) not in recorded]
    if kept and differed and not missing:
        left_out = [{k: r[k] for k in ("policy", "task", "seed")} for r in differed]
        print(
            f"{len(left_out)} of {len(twin)} scenes left out, their re-recording ended otherwise: "
            + ", ".join(f"{r['policy']} {r['task']} {r['seed']}" for r in left_out),
            flush=True,
        )
        return kept, left_out
    missing += differed
    if not twin or missing:
        raise SystemExit(
            f"--run {run}: {len(missing)} twin episodes have no MCAP log (the run needs mcap = true; for a run "
            "carried here as its rows, record its twin episodes again and pass that run as --mcap-from)"
        )
    return twin, []


def build_parser():
    from echoarena.twin.tasks import TASKS

    ap = parser(__doc__)
    ap.add_argument("--run", type=Path, required=True, help="a leaderboard run folder with MCAP logs (the headline's)")
    ap.add_argument(
        "--mcap-from",
        type=Path,
        nargs="*",
        default=[],
        help="runs that recorded the run's twin episodes again (a run carried here as its rows has no MCAP files): an "
        "episode's file is taken from them where its outcome and length are the row's",
    )
    ap.add_argument("--arena", default="joint", help="the world model id in the run's config (default joint)")
    ap.add_argument("--episodes", type=int, default=12, help="scenes per policy and task (default 12, the headline's)")
    ap.add_argument("--tasks", nargs="*", default=list(TASKS))
    ap.add_argument("--policies", nargs="*", default=None, help="default: every policy of the run")
    ap.add_argument("--batch", type=int, default=16, help="episodes per world-model batch")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--threads", type=int, default=1, help="torch threads per worker")
    ap.add_argument("--json", type=Path, help="also write the rows and the summary here")
    add_write(ap)
    return ap


def main() -> None:
    from echoarena.leaderboard_report import _is_learned

    ap = build_parser()
    args = ap.parse_args()
    cfg_file, rows_file = args.run / "config.json", args.run / "episodes.jsonl"
    if not cfg_file.is_file() or not rows_file.is_file():
        raise SystemExit(f"--run {args.run}: not a leaderboard run (no config.json / episodes.jsonl)")
    cfg = json.loads(cfg_file.read_text())
    entry = next((w for w in cfg["world_models"] if w["id"] == args.arena), None)
    if entry is None or entry.get("url"):
        ids = [w["id"] for w in cfg["world_models"] if not w.get("url")]
        raise SystemExit(f"--arena {args.arena}: the run's local world models are {ids}")
    rows = [json.loads(line) for line in rows_file.read_text().splitlines() if line.strip()]
    seed0 = int(cfg["seed"])
    pols = args.policies or list(dict.fromkeys(cfg["policies"]))
    twin = [
        r
        for r in rows
        if r["env"] == "twin"
        and r["policy"] in pols
        and r["task"] in args.tasks
        and seed0 <= r["seed"] < seed0 + args.episodes
        and not r.get("failure")
    ]
    twin, left_out = with_mcap(twin, args.run, args.mcap_from)
    ctx = {
        "run": str(args.run),
        "model": entry.get("path"),
        "judge": cfg.get("judge"),
        "steps": cfg["steps"],
        "sampler": cfg["sampler"],
        "precision": cfg["precision"],
        "detail_carry": cfg["detail_carry"],
        "frame_every": cfg["frame_every"],
        "threads": args.threads,
    }
    by_task = defaultdict(list)
    for r in twin:
        by_task[r["task"]].append(
            {k: r[k] for k in ("policy", "task", "seed", "mcap")} | {"success": bool(r["success"])}
        )
    units = [v[i : i + args.batch] for v in by_task.values() for i in range(0, len(v), args.batch)]
    out: list[dict] = []
    with ProcessPoolExecutor(args.workers) as pool:
        for k, rs in enumerate(pool.map(run_unit, units, [ctx] * len(units))):
            out += rs
            print(f"unit {k + 1}/{len(units)}: {rs[0]['task']}, {len(rs)} episodes", flush=True)
    out.sort(key=lambda r: (pols.index(r["policy"]), args.tasks.index(r["task"]), r["seed"]))
    summary = summarise(out, _closed_loop(rows, args.arena))
    summary.sort(key=lambda s: pols.index(s["policy"]))
    agree = agreement(summary, {p for p in pols if _is_learned(p)})
    command = command_of("benchmarks.replay_split", ap, args)
    body = table(summary, agree, args.arena, args.episodes, args.tasks)
    from echoarena.judge import default_judge_path
    from echoarena.provenance import weights_id
    from echoarena.wm.world_model import model_folder

    # the weights replayed through and judging, so a report on a run with other weights can say so (EVALUATION.md)
    weights = {
        "world_model": weights_id(model_folder(entry.get("path"))),
        "judge": weights_id(cfg.get("judge") or default_judge_path()),
    }
    record = {"arena": args.arena, "weights": weights, "summary": summary, "agreement": agree, "rows": out}
    if left_out:
        record["left_out"] = left_out
        body += (
            f"\n\n{len(left_out)} of {len(out) + len(left_out)} scenes are left out: the run was carried here as its "
            "rows, and their twin episodes recorded again on this machine ended otherwise (the twin is not bit for "
            "bit the same across CPUs), so their commands are not the ones the row's outcome came from."
        )
    publish(args, "replay-split", body, command, record)


if __name__ == "__main__":
    main()

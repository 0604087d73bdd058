"""The judge alone: judges reading the twin's own logged frames of a leaderboard run's scenes, against MuJoCo.

    python -m benchmarks.judge_on_twin --run runs/headline-twin-mcap-all \
        --judges echoarena/models/twin-judge runs/judge-kp --json benchmarks/results/judge-on-twin.json

On the headline's scenes the shipped judge, reading the twin's rendered frames (no world model anywhere), already
ranks the whole pool with MMRV 0.15 against MuJoCo's outcomes (``benchmarks.replay_split``'s "judge, twin frames"):
the arena cannot rank better than its judge reads. This benchmark compares candidate judges on exactly that test —
the run's twin episodes (each one's frames as its MCAP file logged them; where the log skipped a frame the judge
reads, the last one logged before it, as the judge does for any skipped frame; a run that logs JPEG, the default,
hands it JPEG's q92 round trip of them), never trained on — so a judge is
chosen by how it ranks a pool, not only by its accuracy on scripted held-out episodes.

Per judge: each policy's rate over its decided episodes, how many it left undecided, its false and missed successes
(by policy family and task), and Pearson / MMRV of the per-policy rates against the twin's on the same scenes, for
every policy and for the learned checkpoints alone.

With ``--env ARENA`` the judges read that arena's closed-loop episodes of the run instead (the generated frames its
MCAP logs hold: the frames the arena showed its judge), and the truth is the twin's outcome on the same scene — the
arena's own ranking, as each judge would make it, without running the arena again. The run's live verdicts come
beside them as the judge ``live`` (the judge that ran, on the unlogged frames): a judge of the run re-reading the
log should give nearly the same, which checks the log's round trip.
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


def _verdict(v: dict) -> bool | None:
    return None if v["unsure"] else bool(v["success"])


def run_unit(items: list[dict], ctx: dict) -> list[dict]:
    """One batch of twin episodes: every judge's verdict on their logged frames. One row per episode."""
    import torch

    from echoarena.judge.ensemble import load_judge
    from storage.recover import read_episode

    torch.set_num_threads(ctx["threads"])
    judges = {j: load_judge(j) for j in ctx["judges"]}
    inputs = []
    for it in items:
        c = read_episode(Path(ctx["run"]) / it["mcap"], decode=True)
        if not c.complete:
            raise RuntimeError(f"{it['mcap']}: the episode log is incomplete ({c.error})")
        frames = {cam: [c.initial_frames[cam], *c.frames[cam]] for cam in c.cameras}
        inputs.append((frames, it["task"], np.asarray(c.commands)))
    rows = [dict(it) for it in items]
    for name, judge in judges.items():
        for row, v in zip(rows, judge.judge(inputs), strict=True):
            row[name] = _verdict(v)
            row[f"{name}:p"] = round(float(v["p_success"]), 4)
    for row in rows:
        row.pop("mcap")
    return rows


def arena_items(rows: list[dict], run: Path, env: str, policies: list[str]) -> tuple[list[dict], dict[tuple, dict]]:
    """An arena's logged episodes of the run as work items, each with the twin's outcome on its scene as the truth,
    and the run's live verdict on each (as the pseudo-judge ``live``). Refused by name where an episode has no log
    or its scene no twin episode."""
    twin = {(r["policy"], r["task"], r["seed"]): r for r in rows if r["env"] == "twin" and not r.get("failure")}
    arena = [r for r in rows if r["env"] == env and r["policy"] in policies and not r.get("failure")]
    if not arena:
        envs = sorted({r["env"] for r in rows} - {"twin"})
        raise SystemExit(f"--env {env}: the run has no episodes in that arena (its arenas: {', '.join(envs)})")
    nolog = [r for r in arena if not r.get("mcap") or not (run / r["mcap"]).is_file()]
    notwin = [r for r in arena if (r["policy"], r["task"], r["seed"]) not in twin]
    if nolog or notwin:
        raise SystemExit(
            f"--env {env}: {len(nolog)} of {len(arena)} episodes have no MCAP log here and {len(notwin)} have no twin "
            "episode on their scene in the run (run the arena here with mcap = true and --twin-from, as "
            "`make headline-joint` does)"
        )
    items, live = [], {}
    for r in arena:
        key = (r["policy"], r["task"], r["seed"])
        items.append(
            {"policy": key[0], "task": key[1], "seed": key[2], "mcap": r["mcap"]}
            | {"success": bool(twin[key]["success"])}
        )
        v = r.get("judge") or {}
        live[key] = {"live": None if r.get("unsure") else bool(r["success"]), "live:p": float(v.get("p_success", 0.5))}
    return items, live


def carried_rows(source: Path, run: Path, env: str, judges: list[str], items: list[dict]) -> list[dict]:
    """The rows of an earlier record of this benchmark (``--rows-from``), refused unless it read the same run's
    episodes in the same env; each judge's columns carried, or an ensemble's computed from its members' stored p."""
    from benchmarks.judge_closed_loop import rows_from
    from echoarena.judge.ensemble import JudgeEnsemble, load_judge
    from echoarena.provenance import shown_path, weights_id

    try:
        record = json.loads(Path(source).read_text())
        record_run, record_env, rows = record["run"], record["env"], record["rows"]
    except (OSError, ValueError, KeyError, TypeError) as err:
        raise SystemExit(f"--rows-from {source}: not a record of this benchmark ({err})") from None
    if Path(record_run) != Path(run) or record_env != env:
        raise SystemExit(f"--rows-from {source}: it read {record_run} (env {record_env}), not {run} (env {env})")
    want = {(it["policy"], it["task"], it["seed"]) for it in items}
    have = {(r["policy"], r["task"], r["seed"]) for r in rows}
    if want != have:
        raise SystemExit(
            f"--rows-from {source}: its {len(have)} episodes are not the run's {len(want)} (the run changed since; "
            "read the logs again, without --rows-from)"
        )
    loaded = {j: load_judge(j) for j in judges}
    stored = record.get("judges") or {}
    for j, judge in loaded.items():  # a column carried, or mixed from members', must be of today's weights
        read = [m.path for m in judge.members] if isinstance(judge, JudgeEnsemble) and j not in stored else [j]
        for folder in read:
            name = j if folder == j else shown_path(folder)
            if name in stored and stored[name] != weights_id(folder):
                raise SystemExit(
                    f"--rows-from {source}: its {name} verdicts are of {stored[name]}, not of {weights_id(folder)} "
                    "(retrained since; read the logs again, without --rows-from)"
                )
    try:
        return rows_from({"rows": rows}, loaded, Path(source))
    except ValueError as err:
        raise SystemExit(str(err)) from None


def summarise(rows: list[dict], judges: list[str], learned: set[str]) -> dict:
    """Per judge: per-policy rates and counts, errors by family and task, and the ranking's agreement."""
    from echoarena.metrics import mmrv, pearson

    by_policy = defaultdict(list)
    for r in rows:
        by_policy[r["policy"]].append(r)
    out = {}
    for j in judges:
        policies, errors = [], defaultdict(lambda: {"false_successes": 0, "missed_successes": 0, "undecided": 0})
        for policy, rs in by_policy.items():
            decided = [r for r in rs if r[j] is not None]
            policies.append(
                {
                    "policy": policy,
                    "episodes": len(rs),
                    "twin": float(np.mean([r["success"] for r in rs])),
                    "judge": float(np.mean([r[j] for r in decided])) if decided else None,
                    "decided": len(decided),
                    "false_successes": sum(r[j] is True and not r["success"] for r in rs),
                    "missed_successes": sum(r[j] is False and r["success"] for r in rs),
                }
            )
            for r in rs:
                e = errors[f"{'learned' if policy in learned else 'scripted'} {r['task']}"]
                e["false_successes"] += r[j] is True and not r["success"]
                e["missed_successes"] += r[j] is False and r["success"]
                e["undecided"] += r[j] is None
        agree = {}
        for group, pols in (("all", policies), ("learned", [p for p in policies if p["policy"] in learned])):
            have = [p for p in pols if p["judge"] is not None]
            real, proxy = [p["twin"] for p in have], [p["judge"] for p in have]
            ok = len(have) >= 3
            agree[group] = {
                "pearson": pearson(real, proxy) if ok else None,
                "mmrv": mmrv(real, proxy) if ok else None,
                "policies": len(have),
            }
            # every episode by its p(success) >= 0.5, the unsure band ignored (the leaderboard's forced rate)
            real = [p["twin"] for p in pols]
            forced = [float(np.mean([r[f"{j}:p"] >= 0.5 for r in by_policy[p["policy"]]])) for p in pols]
            ok = len(pols) >= 3
            agree[f"{group}:forced"] = {
                "pearson": pearson(real, forced) if ok else None,
                "mmrv": mmrv(real, forced) if ok else None,
                "policies": len(pols),
            }
        decided = [r for r in rows if r[j] is not None]
        out[j] = {
            "policies": policies,
            "errors": dict(sorted(errors.items())),
            "agreement": agree,
            "episodes": len(rows),
            "undecided": len(rows) - len(decided),
            "accuracy_decided": float(np.mean([r[j] == r["success"] for r in decided])) if decided else None,
            "accuracy_forced": float(np.mean([(r[f"{j}:p"] >= 0.5) == r["success"] for r in rows])),
        }
    return out


def _f(x: float | None, d: int = 2) -> str:
    return "—" if x is None or x != x else f"{x:.{d}f}"


def _pm(a: dict) -> str:
    return f"{_f(a['pearson'])} / {_f(a['mmrv'], 3)}"


def table(summary: dict, run: str, env: str = "twin") -> str:
    judges = list(summary)
    lines = (
        [
            "## The judge alone: candidate judges on the twin's own frames of a run's scenes",
            "",
            f"Each judge reads the twin's logged frames of `{run}`'s episodes (no world model); MuJoCo's outcome is "
            "the truth. Rates over each judge's decided episodes; forced: every episode by its p(success) ≥ 0.5, "
            "the unsure band ignored.",
            "",
        ]
        if env == "twin"
        else [
            f"## Candidate judges on the `{env}` arena's own frames of a run's episodes",
            "",
            f"Each judge reads the generated frames `{run}`'s `{env}` episodes logged (the arena's closed loop, as it "
            "ran); the twin's outcome on the same scene is the truth, so each judge's column is the arena's ranking "
            "as it would make it. `live`: the verdicts the run's judge gave as the episodes ran. Rates over each "
            "judge's decided episodes; forced: every episode by its p(success) ≥ 0.5, the unsure band ignored.",
            "",
        ]
    ) + [
        "| policy | twin | " + " | ".join(f"`{j}`" for j in judges) + " |",
        "|---|---|" + "---|" * len(judges),
    ]
    first = summary[judges[0]]["policies"]
    for k, p in enumerate(first):
        cells = [f"{_f(summary[j]['policies'][k]['judge'])} ({summary[j]['policies'][k]['decided']})" for j in judges]
        lines.append(f"| {p['policy']} | {_f(p['twin'])} | " + " | ".join(cells) + " |")
    lines += ["", "| | " + " | ".join(f"`{j}`" for j in judges) + " |", "|---|" + "---|" * len(judges)]
    for label, get in (
        ("Pearson, all policies", lambda s: _f(s["agreement"]["all"]["pearson"])),
        ("MMRV, all policies", lambda s: _f(s["agreement"]["all"]["mmrv"], 3)),
        ("Pearson, learned alone", lambda s: _f(s["agreement"]["learned"]["pearson"])),
        ("MMRV, learned alone", lambda s: _f(s["agreement"]["learned"]["mmrv"], 3)),
        ("Pearson / MMRV, all, forced", lambda s: _pm(s["agreement"]["all:forced"])),
        ("Pearson / MMRV, learned, forced", lambda s: _pm(s["agreement"]["learned:forced"])),
        ("accuracy when decided", lambda s: _f(s["accuracy_decided"], 3)),
        ("accuracy if forced", lambda s: _f(s["accuracy_forced"], 3)),
        ("undecided", lambda s: f"{s['undecided']} of {s['episodes']}"),
        ("false successes", lambda s: str(sum(e["false_successes"] for e in s["errors"].values()))),
        ("missed successes", lambda s: str(sum(e["missed_successes"] for e in s["errors"].values()))),
    ):
        lines.append(f"| {label} | " + " | ".join(get(summary[j]) for j in judges) + " |")
    lines += ["", "Errors by policy family and task (false / missed successes, undecided):", ""]
    lines += ["| family, task | " + " | ".join(f"`{j}`" for j in judges) + " |", "|---|" + "---|" * len(judges)]
    for key in summary[judges[0]]["errors"]:
        cells = []
        for j in judges:
            e = summary[j]["errors"][key]
            cells.append(f"{e['false_successes']} / {e['missed_successes']} / {e['undecided']}")
        lines.append(f"| {key} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def build_parser():
    ap = parser(__doc__)
    ap.add_argument(
        "--run",
        type=Path,
        required=True,
        help="a leaderboard run whose twin episodes were logged to MCAP (e.g. runs/headline-twin-mcap-all)",
    )
    ap.add_argument("--judges", nargs="+", required=True, help="judge folders to compare")
    ap.add_argument(
        "--env",
        default="twin",
        help="whose logged episodes the judges read: the twin's (default; MuJoCo's outcome the truth) or an arena's "
        "id in the run (its generated frames; the twin's outcome on the same scene the truth)",
    )
    ap.add_argument("--policies", nargs="*", default=None, help="default: every policy of the run")
    ap.add_argument("--batch", type=int, default=24, help="episodes per unit of work")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--threads", type=int, default=1, help="torch threads per worker")
    ap.add_argument("--json", type=Path, help="also write the rows and the summary here")
    ap.add_argument(
        "--rows-from",
        type=Path,
        help="an earlier record of this benchmark on the same run and env: its rows carried (no log is read again), "
        "an ensemble judge scored from its members' stored p (benchmarks.judge_closed_loop's rule)",
    )
    add_write(ap)
    return ap


def main() -> None:
    from echoarena.judge.ensemble import is_judge_folder
    from echoarena.leaderboard import load_rows
    from echoarena.leaderboard_report import _is_learned
    from echoarena.provenance import weights_id

    ap = build_parser()
    args = ap.parse_args()
    cfg_file, rows_file = args.run / "config.json", args.run / "episodes.jsonl"
    if not cfg_file.is_file() or not rows_file.is_file():
        raise SystemExit(f"--run {args.run}: not a leaderboard run (no config.json / episodes.jsonl)")
    for j in args.judges:
        if not is_judge_folder(j):
            raise SystemExit(
                f"--judges {j}: no trained judge, ensemble or geometric judge there (make one with `echoarena "
                "train-judge`, `echoarena judge-ensemble` or `echoarena judge-geometric`)"
            )
    cfg = json.loads(cfg_file.read_text())
    ids_file = args.run / "model_ids.json"
    run_judge = json.loads(ids_file.read_text()).get("judge") if ids_file.is_file() else None
    rows = load_rows(args.run)  # the run's own reader: a torn last line is dropped, a relabel's row wins
    pols = args.policies or list(dict.fromkeys(cfg["policies"]))
    twin = [r for r in rows if r["env"] == "twin" and r["policy"] in pols and not r.get("failure")]
    missing = [r for r in twin if not r.get("mcap") or not (args.run / r["mcap"]).is_file()]
    if args.env == "twin" and (not twin or missing):
        raise SystemExit(
            f"--run {args.run}: {len(missing)} of {len(twin)} twin episodes have no MCAP log (run the leaderboard "
            "with mcap = true, as echoarena/configs/leaderboard-headline-twin-mcap-all.toml does)"
        )
    items = [{k: r[k] for k in ("policy", "task", "seed", "mcap")} | {"success": bool(r["success"])} for r in twin]
    live: dict[tuple, dict] = {}
    if args.env != "twin":
        items, live = arena_items(rows, args.run, args.env, pols)
    ctx = {"run": str(args.run), "judges": [str(j) for j in args.judges], "threads": args.threads}
    if args.rows_from:
        out = carried_rows(args.rows_from, args.run, args.env, ctx["judges"], items)
    else:
        units = [items[i : i + args.batch] for i in range(0, len(items), args.batch)]
        out = []
        with ProcessPoolExecutor(args.workers) as pool:
            for k, rs in enumerate(pool.map(run_unit, units, [ctx] * len(units))):
                out += rs
                print(f"unit {k + 1}/{len(units)}: {len(rs)} episodes", flush=True)
    for r in out:
        r.update(live.get((r["policy"], r["task"], r["seed"]), {}))
    out.sort(key=lambda r: (pols.index(r["policy"]), r["task"], r["seed"]))
    names = ctx["judges"] + (["live"] if live else [])
    summary = summarise(out, names, {p for p in pols if _is_learned(p)})
    command = command_of("benchmarks.judge_on_twin", ap, args)
    body = table(summary, str(args.run), args.env)
    record = {
        "run": str(args.run),
        "env": args.env,
        "judges": {j: weights_id(j) for j in ctx["judges"]} | ({"live": run_judge} if live else {}),
        "summary": summary,
        "rows": out,
    }
    publish(args, "judge-on-twin" if args.env == "twin" else f"judge-on-arena-{args.env}", body, command, record)


if __name__ == "__main__":
    main()

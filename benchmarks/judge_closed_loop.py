"""How well a judge reads the arena's own closed loop: its verdicts on closed-loop episodes whose real outcome MuJoCo
knows, per policy, as rates and as a ranking.

    python -m benchmarks.judge_closed_loop --data data/judge_closed_loop_headline \
        --judges echoarena/models/twin-judge runs/judge-cl --json benchmarks/results/judge-closed-loop.json

``--data`` holds episodes written by ``echoarena judge-episodes``: each ran in the twin and in the world model on
the same actions, the policy shown only the world model's frames (an arena episode), MuJoCo's outcome recorded.
Each judge reads the same stored frames, so judges are compared on identical episodes, and the world model runs
once for all of them. Per policy: the real closed-loop success rate (MuJoCo's), each judge's rate over its decided
episodes and its undecided share; over all episodes, its false and missed successes; and the Pearson and MMRV of
its per-policy rates against the real ones, for every policy and for the learned checkpoints alone. A judge that
reads the closed loop right turns the arena's ranking into the ranking of what the policies did on its frames.
"""

from __future__ import annotations

import itertools
import json
import os
from collections import defaultdict
from pathlib import Path

import numpy as np

from benchmarks.common import add_write, command_of, parser, publish

os.environ.setdefault("MUJOCO_GL", "egl")


def judge_rows(data: list[Path], judges: dict[str, object]) -> list[dict]:
    """One row per stored episode: policy, task, seed, MuJoCo's outcome and each judge's verdict (None: undecided)."""
    from echoarena.judge.closed_loop_episodes import labelled_closed_loop

    rows = []
    for root in data:
        for episode, facts in labelled_closed_loop(root):
            row = dict(facts)
            for name, judge in judges.items():
                v = judge.judge([episode])[0]
                row[name] = None if v["unsure"] else bool(v["success"])
                row[f"{name}:p"] = v["p_success"]
            rows.append(row)
    return rows


def forget_ensembles(record: dict, paths: list[str]) -> set[str]:
    """Drop from ``record``'s rows the stored columns of each ensemble among ``paths`` whose members' verdicts the
    rows hold, so that ``rows_from`` scores it again from them: it may have been calibrated again (other weights,
    another threshold) since the rows were written. Returns the columns dropped."""
    from echoarena.judge.ensemble import ENSEMBLE_FILE, JudgeEnsemble
    from echoarena.provenance import shown_path

    rows = record.get("rows") or []
    stored = set(rows[0]) if rows else set()
    dropped: set[str] = set()
    for p in paths:
        name = shown_path(p)
        if f"{name}:p" not in stored or not (Path(p) / ENSEMBLE_FILE).is_file():
            continue
        if all(f"{shown_path(m)}:p" in stored for m in JudgeEnsemble.member_paths(p)):
            for r in rows:
                r.pop(name, None)
                r.pop(f"{name}:p", None)
            dropped |= {name, f"{name}:p"}
    return dropped


def _data_of(record: dict) -> list[str]:
    """The --data of an earlier run's record (kept in it; older records name it only in their command)."""
    if record.get("data"):
        return list(record["data"])
    words = record.get("command", "").split()
    if "--data" not in words:
        return []
    rest = words[words.index("--data") + 1 :]
    return list(itertools.takewhile(lambda w: not w.startswith("--"), rest))


def episodes_weights(data: list[str]) -> dict[str, str]:
    """The world model whose closed loop the stored episodes are (its ``PATH sha256:HASH``), where every dataset's
    record names one and the same; empty when they differ or were written before the weights were recorded."""
    from echoarena.judge.closed_loop_episodes import ORIGIN_FILE

    ids = set()
    for d in data:
        path = Path(d) / "meta" / ORIGIN_FILE
        calls = json.loads(path.read_text()) if path.is_file() else [{}]
        ids |= {c.get("world_model_id") for c in calls}
    return {"world_model": ids.pop()} if len(ids) == 1 and None not in ids else {}


def rows_from(record: dict, judges: dict[str, object], source: Path) -> list[dict]:
    """An earlier run's rows, with each named judge's columns: carried where the rows hold them; an ensemble whose
    members all have p columns there, scored from those (its p(success) is their weighted mean, from p rounded to
    4 decimals, then its own threshold); any other judge refused, since only the stored episodes could score it."""
    from echoarena.judge.ensemble import JudgeEnsemble
    from echoarena.provenance import shown_path

    rows = [dict(r) for r in record["rows"]]
    for name, judge in judges.items():
        if rows and f"{name}:p" in rows[0]:
            continue
        members = [shown_path(m.path) for m in judge.members] if isinstance(judge, JudgeEnsemble) else []
        missing = [m for m in members if f"{m}:p" not in rows[0]] if rows else members
        if not members or missing:
            raise ValueError(
                f"--judges {name}: {source} holds no verdicts of it"
                + (f" nor of its members {missing}" if missing else "")
                + "; score it on the episodes themselves (--data, without --rows-from)"
            )
        for r in rows:
            p = float(sum(w * r[f"{m}:p"] for w, m in zip(judge.weights, members, strict=True)))
            unsure = max(p, 1 - p) < judge.threshold
            r[name] = None if unsure else p >= 0.5
            r[f"{name}:p"] = round(p, 4)
    return rows


def summarise(rows: list[dict], judges: list[str]) -> list[dict]:
    """Per policy: the real rate and each judge's rate over its decided episodes."""
    by = defaultdict(list)
    for r in rows:
        by[r["policy"]].append(r)
    out = []
    for policy, rs in by.items():
        s = {"policy": policy, "episodes": len(rs), "real": float(np.mean([r["success"] for r in rs]))}
        for j in judges:
            decided = [r[j] for r in rs if r[j] is not None]
            s[j] = float(np.mean(decided)) if decided else None
            s[f"{j}:decided"] = len(decided)
            # every episode's p(success), undecided ones included: with calibrated probabilities an unbiased rate
            s[f"{j}:p"] = float(np.mean([r[f"{j}:p"] for r in rs])) if all(f"{j}:p" in r for r in rs) else None
        out.append(s)
    return out


def auc(p: list[float], success: list[bool]) -> float | None:
    """The probability that a successful episode gets a higher p(success) than a failed one (ties count half): how
    well the judge tells the two apart episode by episode, whatever its threshold (None: one kind is missing)."""
    p, y = np.asarray(p, dtype=np.float64), np.asarray(success, dtype=bool)
    pos, neg = p[y], p[~y]
    if not len(pos) or not len(neg):
        return None
    return float((pos[:, None] > neg[None]).mean() + 0.5 * (pos[:, None] == neg[None]).mean())


def judge_totals(rows: list[dict], judges: list[str], learned: set[str] | None = None) -> dict[str, dict]:
    """Over every episode: each judge's undecided share, false successes and missed successes, and the AUC of its
    p(success) against MuJoCo's outcome (over every episode, and over the ``learned`` checkpoints' alone)."""
    out = {}
    mine = [r for r in rows if r["policy"] in (learned or set())]
    for j in judges:
        decided = [r for r in rows if r[j] is not None]
        has_p = bool(rows) and f"{j}:p" in rows[0]
        out[j] = {
            "auc": auc([r[f"{j}:p"] for r in rows], [r["success"] for r in rows]) if has_p else None,
            "auc_learned": auc([r[f"{j}:p"] for r in mine], [r["success"] for r in mine]) if has_p else None,
            "episodes": len(rows),
            "undecided": 1 - len(decided) / len(rows) if rows else None,
            "false_successes": sum(r[j] and not r["success"] for r in decided),
            "missed_successes": sum((not r[j]) and r["success"] for r in decided),
            "accuracy_decided": float(np.mean([r[j] == r["success"] for r in decided])) if decided else None,
        }
    return out


def _ranked(real: list[float], proxy: list[float]) -> dict:
    """Pearson and MMRV of ``proxy`` against ``real`` (None under three policies: no ranking to speak of)."""
    from echoarena.metrics import mmrv, pearson

    if len(real) < 3:
        return {"pearson": None, "mmrv": None, "policies": len(real)}
    return {"pearson": pearson(real, proxy), "mmrv": mmrv(real, proxy), "policies": len(real)}


def agreement(summary: list[dict], judges: list[str], learned: set[str]) -> dict[str, dict]:
    """Pearson and MMRV of each judge's per-policy rates against the real ones: every policy, and learned alone."""
    out = {}
    for group, pols in (("all", summary), ("learned", [s for s in summary if s["policy"] in learned])):
        for j in [*judges, *(f"{j}:p" for j in judges)]:
            have = [s for s in pols if s.get(j) is not None]
            out[f"{group}:{j}"] = _ranked([s["real"] for s in have], [s[j] for s in have])
    return out


def twin_rates(run: Path, policies: list[str], tasks: set[str]) -> dict[str, float]:
    """Each policy's twin success rate in a leaderboard run (its ground truth: every twin episode of the tasks the
    closed-loop episodes cover), so each judge's arena rates can be ranked against it as the headline does."""
    from echoarena.leaderboard import load_rows

    by = defaultdict(list)
    for r in load_rows(run):
        if r["env"] == "twin" and r["policy"] in policies and r["task"] in tasks and r["success"] is not None:
            by[r["policy"]].append(bool(r["success"]))
    return {p: float(np.mean(v)) for p, v in by.items()}


def agreement_with_twin(
    summary: list[dict], judges: list[str], twin: dict[str, float], learned: set[str] | None = None
) -> dict[str, dict]:
    """Pearson and MMRV against the twin's rates: of the real closed-loop rates and of each judge's; where the
    policies mix ``learned`` checkpoints with scripted ones, the same on the learned alone (keys ``learned:COL``)."""
    out = {}
    groups = [("", summary)]
    mine = [s for s in summary if s["policy"] in (learned or set())]
    if mine and len(mine) < len(summary):
        groups.append(("learned:", mine))
    for prefix, pols in groups:
        for col in ["real", *judges, *(f"{j}:p" for j in judges)]:
            have = [s for s in pols if s.get(col) is not None and s["policy"] in twin]
            out[prefix + col] = _ranked([twin[s["policy"]] for s in have], [s[col] for s in have])
    return out


def _f(x: float | None, d: int = 2) -> str:
    return "—" if x is None or x != x else f"{x:.{d}f}"


def table(
    summary: list[dict],
    totals: dict,
    agree: dict,
    judges: list[str],
    data: list[str],
    twin: dict[str, float] | None = None,
    vs_twin: dict[str, dict] | None = None,
    twin_run: str = "",
) -> str:
    from echoarena.evaluation_document import judge_policy_table

    lines = [
        "## The judge on the arena's own closed loop",
        "",
        f"Closed-loop arena episodes from `{'`, `'.join(data)}` (`echoarena judge-episodes`: the policy sees only "
        "the world model's frames; MuJoCo, in lockstep on the same actions, gives the real outcome). Real rate and "
        "each judge's rate over its decided episodes (decided episodes in brackets) and p̄, its mean p(success) "
        "over every episode, undecided ones included (a rate that needs no abstention if p is calibrated).",
        "",
        *judge_policy_table(summary, judges, twin),
    ]
    lines += [
        "",
        "| judge | undecided | false successes | missed successes | accuracy when decided | "
        "Pearson / MMRV, every policy | Pearson / MMRV, learned | the same of p̄, every policy | "
        "AUC of p, every episode / learned |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for j in judges:
        t, a, lrn, soft = totals[j], agree[f"all:{j}"], agree[f"learned:{j}"], agree.get(f"all:{j}:p", {})
        lines.append(
            f"| `{j}` | {_f(t['undecided'])} | {t['false_successes']} | {t['missed_successes']} | "
            f"{_f(t['accuracy_decided'])} | {_f(a['pearson'])} / {_f(a['mmrv'], 3)} ({a['policies']}) | "
            f"{_f(lrn['pearson'])} / {_f(lrn['mmrv'], 3)} ({lrn['policies']}) | "
            f"{_f(soft.get('pearson'))} / {_f(soft.get('mmrv'), 3)} | "
            f"{_f(t.get('auc'))} / {_f(t.get('auc_learned'))} |"
        )
    if twin and vs_twin:
        lines += [
            "",
            f"Against the twin's rates (`{twin_run}`, every twin episode of these policies and tasks): "
            + "; ".join(
                f"{'MuJoCo on the arena closed loop' if c == 'real' else f'`{c}`'.replace(':p`', '` p̄')} Pearson "
                f"{_f(vs_twin[c]['pearson'])} / MMRV {_f(vs_twin[c]['mmrv'], 3)}"
                for c in ["real", *judges, *(f"{j}:p" for j in judges)]
            )
            + ".",
        ]
        if "learned:real" in vs_twin:
            lines[-1] += (
                " The learned checkpoints alone: "
                + "; ".join(
                    f"{'MuJoCo' if c == 'real' else f'`{c}`'.replace(':p`', '` p̄')} Pearson "
                    f"{_f(vs_twin['learned:' + c]['pearson'])} / MMRV {_f(vs_twin['learned:' + c]['mmrv'], 3)}"
                    for c in ["real", *judges, *(f"{j}:p" for j in judges)]
                )
                + "."
            )
    return "\n".join(lines)


def build_parser():
    ap = parser(__doc__)
    ap.add_argument("--data", nargs="+", type=Path, help="datasets written by echoarena judge-episodes")
    ap.add_argument(
        "--rows-from",
        type=Path,
        help="instead of --data: an earlier --json of this benchmark, its episodes' verdicts carried; an ensemble "
        "of judges it scored is scored from their stored p(success) (seconds, not the hour the episodes take)",
    )
    ap.add_argument("--judges", nargs="+", default=None, help="judge folders (default: the shipped judge)")
    ap.add_argument(
        "--twin-run", type=Path, help="a leaderboard run whose twin rates rank them too (e.g. runs/headline)"
    )
    ap.add_argument("--json", type=Path, help="also write the rows and the summary here")
    add_write(ap, "the markdown file whose section this result replaces (e.g. BENCHMARKS.md)")
    return ap


def main() -> None:
    from echoarena.judge import default_judge_path
    from echoarena.judge.ensemble import load_judge
    from echoarena.leaderboard_report import _is_learned
    from echoarena.provenance import shown_path

    ap = build_parser()
    args = ap.parse_args()
    if bool(args.data) == bool(args.rows_from):
        ap.error("give --data (judge the stored episodes) or --rows-from (an earlier --json's rows), one of them")
    for d in args.data or []:
        if not (d / "meta" / "info.json").is_file():
            ap.error(f"--data {d}: no LeRobot dataset there (write one with `echoarena judge-episodes --out {d}`)")
    paths = args.judges or [str(default_judge_path())]
    origin: list[str] = []
    if args.rows_from:
        try:
            record = json.loads(args.rows_from.read_text())
            stored = set(record["rows"][0]) if record["rows"] else set()
        except (OSError, ValueError, KeyError, TypeError, IndexError) as err:
            ap.error(f"--rows-from {args.rows_from}: not a --json of this benchmark ({err})")
        # a judge whose verdicts the rows hold is carried, not loaded (its folder may be gone from this machine),
        # except an ensemble here that can be scored again from its members' stored verdicts
        stored -= forget_ensembles(record, paths)
        judges = {shown_path(p): None if f"{shown_path(p)}:p" in stored else load_judge(p) for p in paths}
        data = _data_of(record)
        origin = [*record.get("origin", []), record.get("command", str(args.rows_from))]
        weights = record.get("weights", {})
        try:
            rows = rows_from(record, judges, args.rows_from)
        except ValueError as err:
            ap.error(str(err))
    else:
        judges = {shown_path(p): load_judge(p) for p in paths}
        data = [str(d) for d in args.data]
        weights = episodes_weights(data)
        rows = judge_rows(args.data, judges)
    names = list(judges)
    if not rows:
        ap.error(f"{data}: no episodes")
    summary = summarise(rows, names)
    learned = {s["policy"] for s in summary if _is_learned(s["policy"])}
    totals = judge_totals(rows, names, learned)
    agree = agreement(summary, names, learned)
    twin = vs_twin = None
    if args.twin_run:
        twin = twin_rates(args.twin_run, [s["policy"] for s in summary], {r["task"] for r in rows})
        vs_twin = agreement_with_twin(summary, names, twin, learned)
    body = table(summary, totals, agree, names, data, twin, vs_twin, str(args.twin_run))
    if origin:
        body += (
            "\n\nRows (episodes, MuJoCo's outcomes, the judges' stored verdicts) carried from "
            + " then ".join(f"`{c}`" for c in origin)
            + "; an ensemble is scored from its members' stored p(success)."
        )
    command = command_of("benchmarks.judge_closed_loop", ap, args)
    publish(
        args,
        "The judge on the arena's own closed loop",
        body,
        command,
        {
            "origin": origin,  # the earlier commands whose rows these are (--rows-from), oldest first
            "data": data,
            "weights": weights,  # the world model whose closed loop these episodes are, where recorded
            "summary": summary,
            "totals": totals,
            "agreement": agree,
            "twin": twin,
            "vs_twin": vs_twin,
            "rows": rows,
        },
    )


if __name__ == "__main__":
    main()

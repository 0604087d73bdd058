"""The leaderboard's report: success rates, how faithfully each world model ranks the policies, and the evidence.

From the episode rows alone (``OUT/episodes.jsonl``) — so the report is rebuilt, never edited — this writes
``results.json`` (every number), ``report.md`` and ``report.html`` (tables, the arena-vs-ground-truth scatter with
the identity line, per-policy success with Wilson intervals). Human labels in the store override the frame judge on
world-model episodes (never on the twin's ground truth); episodes the judge was unsure about and nobody labelled are
left out of the world model's decided-only rates, counted, and bound the rates both ways (all fail / all succeed);
beside them, the expected rate (the judge's mean p(success) over every episode, none left out) is ranked too.
Every rate weighs the tasks equally.
"""

from __future__ import annotations

import base64
import html
import io
import json
import re
from collections import defaultdict
from pathlib import Path

import numpy as np

from echoarena.ground_truth import REAL_ENV
from echoarena.metrics import bradley_terry, mmrv, paired_wins, pearson, rank_agreement, wilson

__all__ = ["write_report", "effective_outcome", "expected_outcome", "pooled", "judge_quality", "LabelError"]


class LabelError(ValueError):
    """A human label where none may go (on ground truth); the service answers it with a 4xx."""


def effective_outcome(row: dict, labels: list[dict] | None = None) -> tuple[bool | None, str]:
    """(success or None if undecided, who decided). A twin episode's outcome is what the simulator measured and
    takes no label (``LabelError`` names the field); an arena episode takes its latest human label, else the judge's
    verdict, else it is undecided."""
    if row["env"] == REAL_ENV:  # a measured trial of a lab's own evaluation: ground truth too
        if labels:
            raise LabelError("labels: measured ground truth takes no human label: label world-model episodes only")
        return bool(row["success"]), "measured"
    if row["env"] == "twin":
        if labels:
            raise LabelError(
                f"labels: episode {row.get('episode_id', '?')} is a twin (ground-truth) episode; its outcome is the "
                "simulator's and takes no human label: label world-model episodes only"
            )
        return bool(row["success"]), "simulator"
    if labels:
        lab = max(labels, key=lambda x: x.get("created", 0))
        return bool(lab["success"]), "human"
    if row.get("unsure"):
        return None, "unsure"
    return (None if row["success"] is None else bool(row["success"])), "judge"


def expected_outcome(row: dict, labels: list[dict] | None = None) -> float | None:
    """An arena episode's probability of success with no abstention: a person's label (1 or 0), else the judge's
    p(success), 0 for an episode a policy error cut short (never a success, whatever the frames say), None when nobody
    judged it. Averaged per task this is the judge's expected success rate, which uses the episodes the decided-only
    rate leaves out (``benchmarks.judge_closed_loop`` ranks the learned checkpoints better with it than with the
    judge's decided verdicts)."""
    if labels:
        return float(bool(max(labels, key=lambda x: x.get("created", 0))["success"]))
    if row.get("failure"):
        return 0.0
    p = (row.get("judge") or {}).get("p_success")
    if p is not None:
        return float(p)
    return None if row.get("success") is None else float(bool(row["success"]))


def _rate(outcomes: list[bool]) -> dict:
    r, lo, hi = wilson(sum(outcomes), len(outcomes))
    return {"rate": None if not outcomes else r, "lo": lo, "hi": hi, "n": len(outcomes), "successes": sum(outcomes)}


def _wilson_eff(p: float, n_eff: float, z: float = 1.959964) -> tuple[float, float]:
    """Wilson's interval for a rate estimated with the precision of ``n_eff`` trials (a stratified mean)."""
    den = 1 + z * z / n_eff
    centre = (p + z * z / (2 * n_eff)) / den
    half = z * np.sqrt(p * (1 - p) / n_eff + z * z / (4 * n_eff * n_eff)) / den
    return (0.0 if p == 0 else max(0.0, centre - half)), (1.0 if p == 1 else min(1.0, centre + half))


def pooled(cells: dict[str, list[bool | None]], tasks: list[str]) -> dict:
    """A policy's rate over ``tasks`` with each task weighted equally, from its outcomes per task (None =
    undecided), beside the bounds with the undecided counted all-fail and all-succeed.

    The decided-only rate needs a decided episode in every task: dropping undecided episodes must not change the task
    mix (the judge would choose the sample), so a task with none leaves the rate undefined (None) rather than
    letting the other tasks stand in for it. Its interval is Wilson's at the stratified mean's effective trial count
    T² / Σ 1/n_t (the plain Wilson interval when every task has the same count)."""
    per = {t: cells.get(t, []) for t in tasks}
    dec = {t: [v for v in o if v is not None] for t, o in per.items()}
    n, und = sum(len(v) for v in dec.values()), sum(len(o) - len(dec[t]) for t, o in per.items())
    out: dict = {"n": n, "successes": int(sum(sum(v) for v in dec.values())), "undecided": und}
    if tasks and all(dec.values()):
        rate = float(np.mean([np.mean(v) for v in dec.values()]))
        lo, hi = _wilson_eff(rate, len(tasks) ** 2 / sum(1 / len(v) for v in dec.values()))
        out |= {"rate": rate, "lo": lo, "hi": hi}
    else:
        out |= {"rate": None, "lo": 0.0, "hi": 1.0}
    if tasks and all(per.values()):
        out["rate_undecided_fail"] = float(np.mean([np.mean([bool(v) for v in o]) for o in per.values()]))
        out["rate_undecided_success"] = float(np.mean([np.mean([v is not False for v in o]) for o in per.values()]))
    else:
        out["rate_undecided_fail"] = out["rate_undecided_success"] = None
    return out


def _is_learned(name: str) -> bool:
    """A policy from a checkpoint (a shipped learned reference policy or a train-policy folder), not a scripted servo,
    a built-in or a policy server."""
    from policies import registry
    from policies.remote import is_remote

    if is_remote(name):
        return False
    try:
        return registry.get(name).folder is not None
    except ValueError:
        return False


def truth_env(cfg) -> str:
    """The env name of a leaderboard's ground truth in its rows and results: ``twin``, or ``real`` (measured)."""
    return REAL_ENV if cfg.ground_truth else "twin"


def fmt(x, nd=2) -> str:
    return "—" if x is None or (isinstance(x, float) and np.isnan(x)) else f"{x:.{nd}f}"


def judge_quality(judge_dir: str | None) -> dict | None:
    """What the judge in ``judge_dir`` (the shipped one if None) is known to get right, from its evaluation file."""
    from echoarena.judge import default_judge_path
    from echoarena.provenance import shown_path

    d = Path(judge_dir) if judge_dir else default_judge_path()
    for name in ("judge_eval.json", "judge.json"):
        f = d / name
        if f.is_file():
            data = json.loads(f.read_text())
            return {
                "file": shown_path(f),
                "overall": data.get("overall") or data.get("metrics", {}).get("val_raw"),
                "per_task": data.get("per_task"),
                "generated": data.get("generated") or {},  # world model folder → agreement on its replays
            }
    return None


# How the undecided arena episodes enter a comparison: left out (the headline), or counted as failures / successes.
UNDECIDED_RULES = {"decided": None, "undecided_fail": False, "undecided_success": True}


def _strata(cells: dict[str, list[bool | None]], tasks: list[str], rule: str) -> list[np.ndarray] | None:
    """One array of outcomes per task under an undecided rule, or None when a task has no trial under it."""
    fill = UNDECIDED_RULES[rule]
    out = []
    for t in tasks:
        o = [v if v is not None else fill for v in cells.get(t, [])]
        o = [v for v in o if v is not None]
        if not o:
            return None
        out.append(np.array(o, float))
    return out


def _expected_strata(cells: dict[str, list[float | None]], tasks: list[str]) -> list[np.ndarray] | None:
    """One array of expected outcomes (p(success)) per task, or None when a task has none or any episode in it has
    no judgement (a dataset scene nobody judged): every episode counts, so none may be missing."""
    out = []
    for t in tasks:
        o = cells.get(t, [])
        if not o or any(v is None for v in o):
            return None
        out.append(np.array(o, float))
    return out


FORCED_RATE = "each task's share of arena episodes with p(success) >= 0.5 (labels as 1/0), tasks equal"
EXPECTED_RATE = "each task's mean p(success) over every arena episode (labels as 1/0), tasks equal"


def _expected_comparison(cfg, pols: list[str], twin_cells: dict, arena: dict, rate: str = EXPECTED_RATE) -> dict | None:
    """The rank metrics of the arena's expected rates (the judge's mean p(success) over every episode, no abstention)
    against the ground truth, on every policy both sides rate, and on the learned checkpoints alone where the pool
    mixes them with scripted policies."""
    pols = [p for p in pols if arena[p] is not None]
    if len(pols) < 3:
        return None

    def block(names: list[str]) -> dict:
        ra = rank_agreement([twin_cells[p] for p in names], [arena[p] for p in names], n_boot=cfg.bootstrap)
        real = np.array([np.mean([v.mean() for v in twin_cells[p]]) for p in names])
        proxy = np.array([np.mean([v.mean() for v in arena[p]]) for p in names])
        return {
            "policies": len(names),
            "pearson": ra.pearson,
            "spearman": ra.spearman,
            "kendall": ra.kendall,
            "mmrv": ra.mmrv,
            "intervals": ra.intervals,
            "bootstrap_nan_fraction": ra.nan_fraction,
            "noise_floor": ra.noise_floor,
            "bias": float((proxy - real).mean()),
            "mean_abs_error": float(np.abs(proxy - real).mean()),
        }

    out = block(pols) | {"rate": rate}
    learned = [p for p in pols if _is_learned(p)]
    if 3 <= len(learned) < len(pols):
        out["learned"] = block(learned) | {"names": learned}
    return out


def compute(cfg, rows: list[dict], labels: dict[str, list[dict]]) -> dict:
    """Every number of the report from the episode rows and the arena episodes' human labels.

    Rates weigh each task equally on both sides, so the judge's abstentions cannot change the task mix; the rank
    metrics come with their bootstrap intervals (``echoarena.metrics.rank_agreement``), the noise floor (a perfect
    arena with the same trial counts), and the same metrics with the undecided episodes counted all-fail and
    all-succeed."""
    gt = truth_env(cfg)
    if cfg.ground_truth:  # measured rates: one row per real trial, in place of twin episodes
        from echoarena.ground_truth import load_ground_truth, truth_rows

        truth = load_ground_truth(cfg.ground_truth, list(cfg.policies), list(cfg.tasks))
        rows = [r for r in rows if r["env"] != "twin"] + truth_rows(truth)
    envs = [gt] + [w.id for w in cfg.world_models]
    tasks = list(cfg.tasks)
    outcome: dict[str, dict[str, dict[tuple, bool]]] = {e: defaultdict(dict) for e in envs}
    cells: dict[str, dict[str, dict[str, list[bool | None]]]] = {
        e: defaultdict(lambda: defaultdict(list)) for e in envs
    }
    undecided: dict[str, int] = defaultdict(int)
    decided_by: dict[str, dict[str, int]] = {e: defaultdict(int) for e in envs}
    failures: dict[str, dict[str, int]] = {e: defaultdict(int) for e in envs}
    expected: dict[str, dict[str, dict[str, list[float | None]]]] = {
        e: defaultdict(lambda: defaultdict(list)) for e in envs[1:]
    }
    for r in rows:
        if r["env"] not in outcome or r["policy"] not in cfg.policies or r["task"] not in cfg.tasks:
            continue
        s, who = effective_outcome(r, labels.get(r.get("episode_id", ""), []))
        if r["env"] in expected:
            expected[r["env"]][r["policy"]][r["task"]].append(expected_outcome(r, labels.get(r.get("episode_id", ""))))
        decided_by[r["env"]][who] += 1
        if r.get("failure"):
            failures[r["env"]][r["failure"].split(":")[0]] += 1
        cells[r["env"]][r["policy"]][r["task"]].append(s)
        if s is None:
            undecided[r["env"]] += 1
            continue
        outcome[r["env"]][r["policy"]][(r["task"], r["seed"])] = s

    rates: dict = {}
    for e in envs:
        rates[e] = {}
        for p in cfg.policies:
            per_task = {t: _rate([v for (tt, _), v in outcome[e][p].items() if tt == t]) for t in tasks}
            for t in tasks:
                per_task[t]["undecided"] = sum(v is None for v in cells[e][p].get(t, []))
            pooled_all = pooled(cells[e][p], tasks)
            pooled_all["rate_unweighted"] = _rate(list(outcome[e][p].values()))["rate"]
            if e in expected:
                strata = _expected_strata(expected[e][p], tasks)
                pooled_all["p_mean"] = None if strata is None else float(np.mean([v.mean() for v in strata]))
            rates[e][p] = {"all": pooled_all, "tasks": per_task}

    comparisons = {}
    twin_cells = {p: _strata(cells[gt][p], tasks, "decided") for p in cfg.policies}
    for e in envs[1:]:
        arena_cells = {rule: {p: _strata(cells[e][p], tasks, rule) for p in cfg.policies} for rule in UNDECIDED_RULES}
        pols = [p for p in cfg.policies if twin_cells[p] is not None and arena_cells["decided"][p] is not None]
        comp: dict = {
            "policies": len(pols),
            "policies_without_rate": [
                p for p in cfg.policies if twin_cells[p] is not None and arena_cells["decided"][p] is None
            ],
            "twin_trials": sum(len(outcome[gt][p]) for p in pols),
            "arena_trials": sum(len(outcome[e][p]) for p in pols),
            "undecided": undecided[e],
            "decided_by": dict(decided_by[e]),
            "policy_failures": dict(failures[e]),
            "pooling": "each task weighted equally on both sides",
        }
        if len(pols) >= 3:
            ra = rank_agreement(
                [twin_cells[p] for p in pols], [arena_cells["decided"][p] for p in pols], n_boot=cfg.bootstrap
            )
            comp |= {
                "pearson": ra.pearson,
                "spearman": ra.spearman,
                "kendall": ra.kendall,
                "mmrv": ra.mmrv,
                "intervals": ra.intervals,
                "interval_method": ra.method,
                "bootstrap_nan_fraction": ra.nan_fraction,
                "noise_floor": ra.noise_floor,
            }
            bounds = {}
            for rule in ("undecided_fail", "undecided_success"):
                bp = [p for p in cfg.policies if twin_cells[p] is not None and arena_cells[rule][p] is not None]
                if len(bp) < 3:
                    continue
                rb = rank_agreement(
                    [twin_cells[p] for p in bp], [arena_cells[rule][p] for p in bp], n_boot=cfg.bootstrap
                )
                bounds[rule] = {
                    "policies": len(bp),
                    "pearson": rb.pearson,
                    "mmrv": rb.mmrv,
                    "intervals": {k: rb.intervals[k] for k in ("pearson", "mmrv")},
                    "noise_floor": rb.noise_floor,
                }
            comp["undecided_bounds"] = bounds
            real = np.array([rates[gt][p]["all"]["rate"] for p in pols])
            proxy = np.array([rates[e][p]["all"]["rate"] for p in pols])
            comp["bias"] = float((proxy - real).mean())
            comp["mean_abs_error"] = float(np.abs(proxy - real).mean())
            # episode by episode, on the scenes both ran: does the arena's verdict match the twin's?
            pairs = [(outcome[gt][p][k], v) for p in pols for k, v in outcome[e][p].items() if k in outcome[gt][p]]
            comp["paired_episode_agreement"] = float(np.mean([a == b for a, b in pairs])) if pairs else None
            comp["paired_episodes"] = len(pairs)
            per_task = {}
            for t in tasks:
                r_t = [rates[gt][p]["tasks"][t]["rate"] for p in pols]
                s_t = [rates[e][p]["tasks"][t]["rate"] for p in pols]
                ok = [(a, b) for a, b in zip(r_t, s_t, strict=True) if a is not None and b is not None]
                if len(ok) >= 3:
                    a, b = np.array(ok).T
                    per_task[t] = {"pearson": pearson(a, b), "mmrv": mmrv(a, b), "bias": float((b - a).mean())}
            comp["per_task"] = per_task
            # the same figures on the learned checkpoints alone: what a lab ranking its own runs needs the arena to
            # get right, which the scripted servos' wide spread can hide
            learned = [p for p in pols if _is_learned(p)]
            if 3 <= len(learned) < len(pols):
                agree = [
                    outcome[gt][p][k] == v for p in learned for k, v in outcome[e][p].items() if k in outcome[gt][p]
                ]
                rl = rank_agreement(
                    [twin_cells[p] for p in learned], [arena_cells["decided"][p] for p in learned], n_boot=cfg.bootstrap
                )
                comp["learned"] = {
                    "policies": len(learned),
                    "names": learned,
                    "twin_trials": sum(len(outcome[gt][p]) for p in learned),
                    "arena_trials": sum(len(outcome[e][p]) for p in learned),
                    "undecided": sum(v is None for p in learned for vs in cells[e][p].values() for v in vs),
                    "pearson": rl.pearson,
                    "spearman": rl.spearman,
                    "kendall": rl.kendall,
                    "mmrv": rl.mmrv,
                    "intervals": rl.intervals,
                    "bootstrap_nan_fraction": rl.nan_fraction,
                    "noise_floor": rl.noise_floor,
                    "bias": float(np.mean([rates[e][p]["all"]["rate"] - rates[gt][p]["all"]["rate"] for p in learned])),
                    "paired_episode_agreement": float(np.mean(agree)) if agree else None,
                }
        rated = [p for p in cfg.policies if twin_cells[p] is not None]
        expected_cells = {p: _expected_strata(expected[e][p], tasks) for p in rated}
        comp["p_mean"] = _expected_comparison(cfg, rated, twin_cells, expected_cells)
        # Every episode by the judge's best guess, its unsure band ignored: where the judge abstains most on the
        # episodes of some policies, leaving them out moves those policies' rates; guessing them does not.
        forced_cells = {
            p: None if c is None else [(v >= 0.5).astype(float) for v in c] for p, c in expected_cells.items()
        }
        comp["p_forced"] = _expected_comparison(cfg, rated, twin_cells, forced_cells, FORCED_RATE)
        comparisons[e] = comp

    ab = {}
    for e in envs:
        pols = [p for p in cfg.policies if outcome[e][p]]
        if len(pols) >= 2:
            names, wins = paired_wins({p: {k: float(v) for k, v in outcome[e][p].items()} for p in pols})
            strengths = bradley_terry(wins)
            ab[e] = {"strength": dict(zip(names, map(float, strengths), strict=True)), "decided_pairs": int(wins.sum())}
    source = cfg.ground_truth or "twin"
    return {
        "rates": rates,
        "comparisons": comparisons,
        "bradley_terry": ab,
        "ground_truth": {"env": gt, "source": source},
    }


def _plots(cfg, res: dict) -> dict[str, bytes]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out = {}
    gt = res["ground_truth"]["env"]
    wms = [w.id for w in cfg.world_models]
    fig, axes = plt.subplots(1, max(len(wms), 1), figsize=(4.2 * max(len(wms), 1), 4.2), squeeze=False)
    for ax, e in zip(axes[0], wms, strict=False):
        xs, ys, names = [], [], []
        for p in cfg.policies:
            a, b = res["rates"][gt][p]["all"], res["rates"][e][p]["all"]
            if a["rate"] is not None and b["rate"] is not None:
                xs.append(a["rate"])
                ys.append(b["rate"])
                names.append(p)
                ax.errorbar(
                    a["rate"],
                    b["rate"],
                    xerr=[[a["rate"] - a["lo"]], [a["hi"] - a["rate"]]],
                    yerr=[[b["rate"] - b["lo"]], [b["hi"] - b["rate"]]],
                    fmt="o",
                    ms=4,
                    alpha=0.8,
                    lw=0.8,
                )
                ax.annotate(
                    p.replace("servo-", ""),
                    (a["rate"], b["rate"]),
                    fontsize=7,
                    xytext=(3, 3),
                    textcoords="offset points",
                )
        ax.plot([0, 1], [0, 1], "k--", lw=0.8, label="identity")
        c = res["comparisons"].get(e, {})
        ax.set_title(f"{e}: Pearson {fmt(c.get('pearson'))}, MMRV {fmt(c.get('mmrv'), 3)}", fontsize=9)
        ax.set_xlabel(f"{gt} success rate (ground truth)")
        ax.set_ylabel(f"arena success rate ({e})")
        ax.set_xlim(-0.03, 1.03)
        ax.set_ylim(-0.03, 1.03)
        ax.set_aspect("equal")
        ax.legend(fontsize=7, loc="upper left")
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110)
    plt.close(fig)
    out["scatter.png"] = buf.getvalue()

    envs = [gt, *wms]
    fig, ax = plt.subplots(figsize=(max(6, 0.9 * len(cfg.policies) * len(envs) / 2), 3.8))
    width = 0.8 / len(envs)
    for k, e in enumerate(envs):
        vals = [res["rates"][e][p]["all"] for p in cfg.policies]
        x = np.arange(len(cfg.policies)) + (k - (len(envs) - 1) / 2) * width
        y = [v["rate"] if v["rate"] is not None else 0 for v in vals]
        err = [[max(0, (v["rate"] or 0) - v["lo"]) for v in vals], [max(0, v["hi"] - (v["rate"] or 0)) for v in vals]]
        ax.bar(x, y, width, yerr=err, capsize=2, label=e, error_kw={"lw": 0.7})
    ax.set_xticks(
        np.arange(len(cfg.policies)), [p.replace("servo-", "") for p in cfg.policies], rotation=30, fontsize=8
    )
    ax.set_ylabel("success rate (95% Wilson)")
    ax.set_ylim(0, 1.05)
    ax.legend(fontsize=8, ncols=len(envs))
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110)
    plt.close(fig)
    out["success.png"] = buf.getvalue()
    return out


RANK_HEADER = [
    "| world model | policies | trials (twin / arena) | Pearson | Spearman | Kendall | MMRV | noise floor: Pearson / "
    "MMRV | bias | episode agreement | undecided |",
    "|---|---|---|---|---|---|---|---|---|---|---|",
]


def floor_cell(floor: dict | None, missing: str = "—") -> str:
    """A perfect arena's median Pearson / MMRV with these trial counts, and their central 95% ranges."""
    if not floor or "pearson" not in floor:
        return missing
    p, m = floor["pearson"], floor["mmrv"]
    return (
        f"{fmt(p['median'])} [{fmt(p['lo'])}, {fmt(p['hi'])}] / "
        f"{fmt(m['median'], 3)} [{fmt(m['lo'], 3)}, {fmt(m['hi'], 3)}]"
    )


def rank_rows(comparisons: dict, wms: list[str], missing: str = "—") -> list[str]:
    """One table row per world model: the rank metrics with their bootstrap intervals and the noise floor beside
    them (report and EVALUATION.md); then, where the pool mixes learned checkpoints with scripted policies, a row per
    world model on the learned ones alone."""
    out = []
    rows = [(e, comparisons.get(e, {})) for e in wms]
    rows += [(f"{e}, learned only", comparisons[e]["learned"]) for e in wms if comparisons.get(e, {}).get("learned")]
    for e, c in rows:
        iv = c.get("intervals", {})

        def cell(k, nd=2, c=c, iv=iv):
            if c.get(k) is None:
                return missing
            lo, hi = iv.get(k, (None, None))
            return f"{fmt(c[k], nd)} [{fmt(lo, nd)}, {fmt(hi, nd)}]"

        out.append(
            f"| {e} | {c.get('policies', 0)} | {c.get('twin_trials', 0)} / {c.get('arena_trials', 0)} | "
            f"{cell('pearson')} | {cell('spearman')} | {cell('kendall')} | {cell('mmrv', 3)} | "
            f"{floor_cell(c.get('noise_floor'), missing)} | "
            f"{fmt(c.get('bias'), 3)} | {fmt(c.get('paired_episode_agreement'))} | {c.get('undecided', 0)} |"
        )
    return out


BOUNDS_HEADER = [
    "| world model | undecided | undecided counted as | policies | Pearson | MMRV | noise floor: Pearson / MMRV |",
    "|---|---|---|---|---|---|---|",
]


def bounds_rows(comparisons: dict, wms: list[str], missing: str = "—") -> list[str]:
    """Per world model, Pearson and MMRV with the undecided episodes left out (the headline) and counted all-fail
    and all-succeed: how much the judge's abstentions can move the ranking."""
    out = []
    for e in wms:
        c = comparisons.get(e, {})
        if c.get("pearson") is None:
            continue
        variants = [("left out", c)] + [
            (name, c.get("undecided_bounds", {}).get(rule))
            for rule, name in (("undecided_fail", "failures"), ("undecided_success", "successes"))
        ]
        for name, v in variants:
            if not v:
                out.append(f"| {e} | {c.get('undecided', 0)} | {name} | — | {missing} | {missing} | {missing} |")
                continue
            iv = v.get("intervals", {})
            pi, mi = iv.get("pearson", (None, None)), iv.get("mmrv", (None, None))
            out.append(
                f"| {e} | {c.get('undecided', 0)} | {name} | {v.get('policies', c.get('policies'))} | "
                f"{fmt(v['pearson'])} [{fmt(pi[0])}, {fmt(pi[1])}] | {fmt(v['mmrv'], 3)} [{fmt(mi[0], 3)}, "
                f"{fmt(mi[1], 3)}] | {floor_cell(v.get('noise_floor'), missing)} |"
            )
    return out


EXPECTED_HEADER = [
    "| world model | policies | rate | Pearson | MMRV | noise floor: Pearson / MMRV | bias |",
    "|---|---|---|---|---|---|---|",
]
EXPECTED_NOTE = (
    "Expected rate: each task's mean of the judge's p(success) over every arena episode (a person's label counts as "
    "1 or 0, an episode a policy error cut short as 0), tasks weighted equally — no episode left out, where the "
    "decided-only rate above drops the ones the judge abstained on. Forced rate: each task's share of every arena "
    "episode whose p(success) is at least 0.5 — the judge's best guess on the episodes it was unsure of, where the "
    "decided-only rate leaves them out. The twin's side is its measured outcomes."
)


def expected_rows(comparisons: dict, wms: list[str], missing: str = "—") -> list[str]:
    """Per world model, the rank metrics of its expected rates (``p_mean``) beside its decided-only ones, on the
    whole pool and on the learned checkpoints alone."""
    out = []
    for e in wms:
        c = comparisons.get(e, {})
        x, f = c.get("p_mean"), c.get("p_forced") or {}
        if not x:
            continue
        for pool, d, fd, dec in (
            ("", x, f, c),
            (", learned only", x.get("learned"), f.get("learned"), c.get("learned")),
        ):
            if not d:
                continue
            kinds = [("expected (all episodes)", d)] + ([("forced (all episodes, p ≥ 0.5)", fd)] if fd else [])
            for name, v in kinds + [("decided only", dec or {})]:
                iv = v.get("intervals", {})
                pi, mi = iv.get("pearson", (None, None)), iv.get("mmrv", (None, None))
                out.append(
                    f"| {e}{pool} | {v.get('policies', 0)} | {name} | "
                    + (
                        f"{fmt(v['pearson'])} [{fmt(pi[0])}, {fmt(pi[1])}] | {fmt(v['mmrv'], 3)} [{fmt(mi[0], 3)}, "
                        f"{fmt(mi[1], 3)}] | {floor_cell(v.get('noise_floor'), missing)} | {fmt(v.get('bias'), 3)} |"
                        if v.get("pearson") is not None or v.get("mmrv") is not None
                        else f"{missing} | {missing} | {missing} | {missing} |"
                    )
                )
    return out


INTERVALS_NOTE = (
    "Intervals: 95% basic bootstrap (the resamples' spread reflected about the estimate, which undoes the bias a "
    "percentile interval inherits from resampling already-noisy trials), resampling trials within each policy and "
    "task on both sides; resamples where a metric is undefined are counted (results.json: bootstrap_nan_fraction) and "
    "left out, and an interval is shown as — when more than 2.5% of them were. Noise floor: the median and central "
    "95% range a perfect arena (its rates equal to the twin's) would score with the same trial counts, simulated from "
    "the twin's outcomes — the part of the gap to Pearson 1 / MMRV 0 that is sampling alone. Success rates weigh "
    "each task equally on both sides, so episodes the judge left undecided cannot change the task mix."
)


def _markdown(cfg, res: dict, meta: dict) -> str:
    wms = [w.id for w in cfg.world_models]
    gt = res["ground_truth"]["env"]
    truth = (
        f"measured rates from `{cfg.ground_truth}` (column `{gt}`)"
        if cfg.ground_truth
        else f"{cfg.twin_episodes} twin episodes per policy and task"
    )
    if getattr(cfg, "scenes", None):
        arena = (
            f"arena: every policy once per scene in each world model, the scenes the episodes of `{cfg.scenes}` "
            f"({cfg.episode_steps} steps each; judged by "
            f"{f'`{cfg.judge}`' if cfg.judge else 'no judge — every episode undecided unless a person labels it'})"
        )
    else:
        arena = (
            f"arena: {cfg.episodes} per policy and task in each world model, from the same scene seeds ({cfg.seed}…)"
        )
    L = [
        f"# Leaderboard `{cfg.name}`",
        "",
        f"{len(cfg.policies)} policies × {len(cfg.tasks)} tasks; ground truth: {truth}; {arena}. Sampler "
        f"{cfg.sampler}, {cfg.steps} step(s) per round"
        + (f", the world models in {cfg.precision} (CPU autocast)" if cfg.precision != "fp32" else "")
        + (f", detail carry {cfg.detail_carry:g} (echoarena.wm.detail_carry)" if cfg.detail_carry else "")
        + (
            ", the wrist warp from each episode's first observation (reproject_from = first)."
            if getattr(cfg, "reproject_from", "round") == "first"
            else "."
        ),
        "",
    ]
    L += [
        "## How faithfully each arena ranks the policies",
        "",
        *RANK_HEADER,
    ]
    L += rank_rows(res["comparisons"], wms)
    L += [
        "",
        INTERVALS_NOTE + " MMRV as in SimplerEnv (lower is better); bias = mean(arena − twin) success rate; episode "
        "agreement = share of paired episodes (same scene seed) where the arena's verdict equals the twin's; "
        "undecided = episodes the judge was unsure about and no person labelled.",
        "",
        "### The undecided episodes, bounded both ways",
        "",
        *BOUNDS_HEADER,
        *bounds_rows(res["comparisons"], wms),
        "",
    ]
    if any(res["comparisons"].get(e, {}).get("p_mean") for e in wms):
        L += [
            "### The judge's expected rate: every episode, none left out",
            "",
            *EXPECTED_HEADER,
            *expected_rows(res["comparisons"], wms),
            "",
            EXPECTED_NOTE,
            "",
        ]
    L += [
        f"Human labels used: {meta.get('human_labels', 0)} (on world-model episodes only; a twin episode's outcome "
        "is the simulator's)."
        + (
            f" {meta['twin_labels_ignored']} label(s) found on twin episodes were ignored."
            if meta.get("twin_labels_ignored")
            else ""
        ),
        "",
    ]
    if meta.get("judge_quality"):
        jq = meta["judge_quality"].get("overall") or {}
        L += [
            f"Frame judge (`{meta['model_ids'].get('judge')}`): on held-out twin episodes it was confident on "
            f"{fmt(jq.get('coverage'))} of them with accuracy {fmt(jq.get('accuracy_confident'))} "
            f"({jq.get('episodes')} episodes; from `{meta['judge_quality']['file']}`).",
            "",
        ]
    L += [
        "## Success rates (95% Wilson intervals)",
        "",
        "Each task weighted equally; in a world model, the rate of its decided episodes, then how many were "
        "undecided and the rate with them counted all-fail – all-succeed.",
        "",
        "| policy | " + " | ".join([gt, *wms]) + " |",
        "|---" * (len(wms) + 2) + "|",
    ]
    for p in cfg.policies:
        cells = []
        for e in [gt, *wms]:
            v = res["rates"][e][p]["all"]
            cell = f"{fmt(v['rate'])} [{fmt(v['lo'])}, {fmt(v['hi'])}] (n={v['n']})"
            if e != gt and v.get("undecided"):
                cell += (
                    f"; {v['undecided']} undecided: {fmt(v.get('rate_undecided_fail'))}–"
                    f"{fmt(v.get('rate_undecided_success'))}"
                )
            cells.append(cell)
        L.append(f"| {p} | " + " | ".join(cells) + " |")
    L += ["", "### Per task", ""]
    for t in cfg.tasks:
        L += [f"**{t}**", "", "| policy | " + " | ".join([gt, *wms]) + " |", "|---" * (len(wms) + 2) + "|"]
        for p in cfg.policies:
            L.append(
                f"| {p} | "
                + " | ".join(
                    f"{fmt(res['rates'][e][p]['tasks'][t]['rate'])} (n={res['rates'][e][p]['tasks'][t]['n']})"
                    for e in [gt, *wms]
                )
                + " |"
            )
        L.append("")
    L += [
        "## Paired A/B (Bradley–Terry on identical scenes)",
        "",
        "Strength on a log scale (mean 0), fitted on the episodes where one policy succeeded and the other did not "
        "from the same initial scene.",
        "",
        "| policy | " + " | ".join([gt, *wms]) + " |",
        "|---" * (len(wms) + 2) + "|",
    ]
    for p in cfg.policies:
        L.append(
            f"| {p} | "
            + " | ".join(fmt(res["bradley_terry"].get(e, {}).get("strength", {}).get(p)) for e in [gt, *wms])
            + " |"
        )
    L += [
        "",
        "## Run",
        "",
        "- Models: " + "; ".join(f"{k}: `{v}`" for k, v in meta["model_ids"].items()),
        f"- Episodes run now: {meta['ran']}, wall {meta['wall_s']:.0f} s; episodes in the store: {meta['rows']}.",
        "- Episode MCAP files: `mcap/` (open in Foxglove, or `echoarena inspect FILE`); every row in "
        "`episodes.jsonl`; config in `config.json`.",
        "",
    ]
    return "\n".join(L)


def _html(md_text: str, plots: dict[str, bytes], cfg) -> str:
    """A self-contained page: report.md rendered by the same markdown renderer as any viewer (CommonMark with
    tables, raw HTML off), the plots inline after the sections they illustrate."""
    from markdown_it import MarkdownIt

    def with_plot(m: re.Match) -> str:
        title = m.group(1)
        if "ranks" in title:
            return m.group(0) + _img(plots["scatter.png"], "arena vs ground truth")
        if title.startswith("Success"):
            return m.group(0) + _img(plots["success.png"], "success rates")
        return m.group(0)

    body = re.sub(
        r"<h2>(.*?)</h2>", with_plot, MarkdownIt("commonmark", {"html": False}).enable("table").render(md_text)
    )
    style = (
        "body{font-family:system-ui,sans-serif;max-width:1100px;margin:2em auto;padding:0 1em}"
        "table{border-collapse:collapse;margin:1em 0;font-size:0.9em}td,th{border:1px solid #ccc;padding:3px 8px}"
        "th{background:#f3f3f3}img{max-width:100%}code{background:#f6f6f6;padding:0 2px}"
    )
    return (
        f"<!doctype html><html><head><meta charset='utf-8'><title>EchoArena leaderboard {html.escape(cfg.name)}"
        f"</title><style>{style}</style></head><body>{body}</body></html>"
    )


def _img(png: bytes, alt: str) -> str:
    return f"<img alt='{alt}' src='data:image/png;base64,{base64.b64encode(png).decode()}'>"


def write_report(
    out: Path, cfg, rows: list[dict], model_ids: dict, index=None, wall_s: float = 0.0, ran: int = 0
) -> dict:
    labels, twin_labels = {}, 0
    if index is not None:
        for r in rows:
            if not r.get("episode_id"):
                continue
            lab = index.labels(r["episode_id"])
            if r["env"] == "twin":  # ground truth takes no label; one stored before the service refused them is shown
                twin_labels += len(lab)
            elif lab:
                labels[r["episode_id"]] = lab
    res = compute(cfg, rows, labels)
    meta = {
        "model_ids": model_ids,
        # dataset scenes with no judge named are undecided: the shipped twin judge does not speak for them
        "judge_quality": None if getattr(cfg, "scenes", None) and not cfg.judge else judge_quality(cfg.judge),
        "ran": ran,
        "wall_s": wall_s,
        "rows": len(rows),
        "human_labels": sum(len(v) for v in labels.values()),
        "labelled_episodes": len(labels),
        "twin_labels_ignored": twin_labels,
    }
    results = {"config": cfg.to_dict(), **meta, **res}
    (out / "results.json").write_text(json.dumps(results, indent=2, default=float))
    md = _markdown(cfg, res, meta)
    (out / "report.md").write_text(md)
    plots = _plots(cfg, res)
    for name, data in plots.items():
        (out / name).write_bytes(data)
    (out / "report.html").write_text(_html(md, plots, cfg))
    return results

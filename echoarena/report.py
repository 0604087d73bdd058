"""The leaderboard's report: success rates, how faithfully each world model ranks the policies, and the evidence.

From the episode rows alone (``OUT/episodes.jsonl``) — so the report is rebuilt, never edited — this writes
``results.json`` (every number), ``report.md`` and ``report.html`` (tables, the arena-vs-ground-truth scatter with
the identity line, per-policy success with Wilson intervals). Human labels in the store override the frame judge;
episodes the judge was unsure about and nobody labelled are left out of the world model's rates and counted.
"""

from __future__ import annotations

import base64
import html
import io
import json
from collections import defaultdict
from pathlib import Path

import numpy as np

from echoarena.metrics import bradley_terry, paired_wins, rank_agreement, wilson

__all__ = ["write_report", "effective_outcome"]


def effective_outcome(row: dict, labels: list[dict] | None = None) -> tuple[bool | None, str]:
    """(success or None if undecided, who decided): the latest human label, else the judge / the twin."""
    if labels:
        lab = max(labels, key=lambda x: x.get("created", 0))
        return bool(lab["success"]), "human"
    if row["env"] == "twin":
        return bool(row["success"]), "simulator"
    if row.get("unsure"):
        return None, "unsure"
    return (None if row["success"] is None else bool(row["success"])), "judge"


def _rate(outcomes: list[bool]) -> dict:
    r, lo, hi = wilson(sum(outcomes), len(outcomes))
    return {"rate": None if not outcomes else r, "lo": lo, "hi": hi, "n": len(outcomes), "successes": sum(outcomes)}


def fmt(x, nd=2) -> str:
    return "—" if x is None or (isinstance(x, float) and np.isnan(x)) else f"{x:.{nd}f}"


def _judge_quality(judge_dir: str | None) -> dict | None:
    from echoarena.judge import default_judge_path

    d = Path(judge_dir) if judge_dir else default_judge_path()
    for name in ("judge_eval.json", "judge.json"):
        f = d / name
        if f.is_file():
            data = json.loads(f.read_text())
            return {
                "file": str(f),
                "overall": data.get("overall") or data.get("metrics", {}).get("val_raw"),
                "per_task": data.get("per_task"),
                "generated": data.get("generated") or {},  # world model folder → agreement on its replays
            }
    return None


def compute(cfg, rows: list[dict], labels: dict[str, list[dict]]) -> dict:
    envs = ["twin"] + [w.id for w in cfg.world_models]
    outcome: dict[str, dict[str, dict[tuple, bool]]] = {e: defaultdict(dict) for e in envs}
    undecided: dict[str, int] = defaultdict(int)
    decided_by: dict[str, dict[str, int]] = {e: defaultdict(int) for e in envs}
    failures: dict[str, dict[str, int]] = {e: defaultdict(int) for e in envs}
    for r in rows:
        if r["env"] not in outcome or r["policy"] not in cfg.policies or r["task"] not in cfg.tasks:
            continue
        s, who = effective_outcome(r, labels.get(r.get("episode_id", ""), []))
        decided_by[r["env"]][who] += 1
        if r.get("failure"):
            failures[r["env"]][r["failure"].split(":")[0]] += 1
        if s is None:
            undecided[r["env"]] += 1
            continue
        outcome[r["env"]][r["policy"]][(r["task"], r["seed"])] = s

    rates: dict = {}
    for e in envs:
        rates[e] = {}
        for p in cfg.policies:
            per_task = {t: _rate([v for (tt, _), v in outcome[e][p].items() if tt == t]) for t in cfg.tasks}
            rates[e][p] = {"all": _rate(list(outcome[e][p].values())), "tasks": per_task}

    comparisons = {}
    twin_pol = [p for p in cfg.policies if outcome["twin"][p]]
    for e in envs[1:]:
        pols = [p for p in twin_pol if outcome[e][p]]
        comp: dict = {
            "policies": len(pols),
            "twin_trials": sum(len(outcome["twin"][p]) for p in pols),
            "arena_trials": sum(len(outcome[e][p]) for p in pols),
            "undecided": undecided[e],
            "decided_by": dict(decided_by[e]),
            "policy_failures": dict(failures[e]),
        }
        if len(pols) >= 3:
            ra = rank_agreement(
                [np.array(list(outcome["twin"][p].values()), float) for p in pols],
                [np.array(list(outcome[e][p].values()), float) for p in pols],
                n_boot=cfg.bootstrap,
            )
            comp |= {
                "pearson": ra.pearson,
                "spearman": ra.spearman,
                "kendall": ra.kendall,
                "mmrv": ra.mmrv,
                "intervals": ra.intervals,
            }
            real = np.array([np.mean(list(outcome["twin"][p].values())) for p in pols])
            proxy = np.array([np.mean(list(outcome[e][p].values())) for p in pols])
            comp["bias"] = float((proxy - real).mean())
            comp["mean_abs_error"] = float(np.abs(proxy - real).mean())
            # episode by episode, on the scenes both ran: does the arena's verdict match the twin's?
            pairs = [
                (outcome["twin"][p][k], v) for p in pols for k, v in outcome[e][p].items() if k in outcome["twin"][p]
            ]
            comp["paired_episode_agreement"] = float(np.mean([a == b for a, b in pairs])) if pairs else None
            comp["paired_episodes"] = len(pairs)
            per_task = {}
            for t in cfg.tasks:
                r_t = [rates["twin"][p]["tasks"][t]["rate"] for p in pols]
                s_t = [rates[e][p]["tasks"][t]["rate"] for p in pols]
                ok = [(a, b) for a, b in zip(r_t, s_t, strict=True) if a is not None and b is not None]
                if len(ok) >= 3:
                    from echoarena.metrics import mmrv, pearson

                    a, b = np.array(ok).T
                    per_task[t] = {"pearson": pearson(a, b), "mmrv": mmrv(a, b), "bias": float((b - a).mean())}
            comp["per_task"] = per_task
        comparisons[e] = comp

    ab = {}
    for e in envs:
        pols = [p for p in cfg.policies if outcome[e][p]]
        if len(pols) >= 2:
            names, wins = paired_wins({p: {k: float(v) for k, v in outcome[e][p].items()} for p in pols})
            strengths = bradley_terry(wins)
            ab[e] = {"strength": dict(zip(names, map(float, strengths), strict=True)), "decided_pairs": int(wins.sum())}
    return {"rates": rates, "comparisons": comparisons, "bradley_terry": ab}


def _plots(cfg, res: dict) -> dict[str, bytes]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out = {}
    wms = [w.id for w in cfg.world_models]
    fig, axes = plt.subplots(1, max(len(wms), 1), figsize=(4.2 * max(len(wms), 1), 4.2), squeeze=False)
    for ax, e in zip(axes[0], wms, strict=False):
        xs, ys, names = [], [], []
        for p in cfg.policies:
            a, b = res["rates"]["twin"][p]["all"], res["rates"][e][p]["all"]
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
        ax.set_xlabel("twin success rate (ground truth)")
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

    envs = ["twin", *wms]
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
    "| world model | policies | trials (twin / arena) | Pearson | Spearman | Kendall | MMRV | bias | "
    "episode agreement | undecided |",
    "|---|---|---|---|---|---|---|---|---|---|",
]


def rank_rows(comparisons: dict, wms: list[str], missing: str = "—") -> list[str]:
    """One table row per world model: the rank metrics with their bootstrap intervals (report and EVALUATION.md)."""
    out = []
    for e in wms:
        c = comparisons.get(e, {})
        iv = c.get("intervals", {})

        def cell(k, nd=2, c=c, iv=iv):
            if c.get(k) is None:
                return missing
            lo, hi = iv.get(k, (None, None))
            return f"{fmt(c[k], nd)} [{fmt(lo, nd)}, {fmt(hi, nd)}]"

        out.append(
            f"| {e} | {c.get('policies', 0)} | {c.get('twin_trials', 0)} / {c.get('arena_trials', 0)} | "
            f"{cell('pearson')} | {cell('spearman')} | {cell('kendall')} | {cell('mmrv', 3)} | "
            f"{fmt(c.get('bias'), 3)} | {fmt(c.get('paired_episode_agreement'))} | {c.get('undecided', 0)} |"
        )
    return out


def _markdown(cfg, res: dict, meta: dict) -> str:
    wms = [w.id for w in cfg.world_models]
    L = [
        f"# Leaderboard `{cfg.name}`",
        "",
        f"{len(cfg.policies)} policies × {len(cfg.tasks)} tasks; ground truth: {cfg.twin_episodes} twin episodes per "
        f"policy and task; arena: {cfg.episodes} per policy and task in each world model, from the same scene seeds "
        f"({cfg.seed}…). Sampler {cfg.sampler}, {cfg.steps} step(s) per round.",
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
        "Intervals: 95% bootstrap over trials within each policy. MMRV as in SimplerEnv (lower is better); bias "
        "= mean(arena − twin) success rate; episode agreement = share of paired episodes (same scene seed) where the "
        "arena's verdict equals the twin's; undecided = episodes the judge was unsure about and no person labelled.",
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
        "| policy | " + " | ".join(["twin", *wms]) + " |",
        "|---" * (len(wms) + 2) + "|",
    ]
    for p in cfg.policies:
        cells = []
        for e in ["twin", *wms]:
            v = res["rates"][e][p]["all"]
            cells.append(f"{fmt(v['rate'])} [{fmt(v['lo'])}, {fmt(v['hi'])}] (n={v['n']})")
        L.append(f"| {p} | " + " | ".join(cells) + " |")
    L += ["", "### Per task", ""]
    for t in cfg.tasks:
        L += [f"**{t}**", "", "| policy | " + " | ".join(["twin", *wms]) + " |", "|---" * (len(wms) + 2) + "|"]
        for p in cfg.policies:
            L.append(
                f"| {p} | "
                + " | ".join(
                    f"{fmt(res['rates'][e][p]['tasks'][t]['rate'])} (n={res['rates'][e][p]['tasks'][t]['n']})"
                    for e in ["twin", *wms]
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
        "| policy | " + " | ".join(["twin", *wms]) + " |",
        "|---" * (len(wms) + 2) + "|",
    ]
    for p in cfg.policies:
        L.append(
            f"| {p} | "
            + " | ".join(fmt(res["bradley_terry"].get(e, {}).get("strength", {}).get(p)) for e in ["twin", *wms])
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
    """A self-contained page: the markdown tables as HTML, plots inline."""
    body, in_table = [], False
    for line in md_text.splitlines():
        if line.startswith("|"):
            cells = [c.strip() for c in line.strip("|").split("|")]
            if set("".join(cells)) <= set("-"):
                continue
            if not in_table:
                body.append("<table>")
                in_table = True
                body.append("<tr>" + "".join(f"<th>{html.escape(c)}</th>" for c in cells) + "</tr>")
            else:
                body.append("<tr>" + "".join(f"<td>{html.escape(c)}</td>" for c in cells) + "</tr>")
            continue
        if in_table:
            body.append("</table>")
            in_table = False
        if line.startswith("#"):
            level = len(line) - len(line.lstrip("#"))
            body.append(f"<h{level}>{html.escape(line.lstrip('#').strip())}</h{level}>")
            if level == 2 and "ranks" in line:
                body.append(_img(plots["scatter.png"], "arena vs ground truth"))
            if level == 2 and line.startswith("## Success"):
                body.append(_img(plots["success.png"], "success rates"))
        elif line.strip():
            body.append(f"<p>{html.escape(line)}</p>")
    if in_table:
        body.append("</table>")
    style = (
        "body{font-family:system-ui,sans-serif;max-width:1100px;margin:2em auto;padding:0 1em}"
        "table{border-collapse:collapse;margin:1em 0;font-size:0.9em}td,th{border:1px solid #ccc;padding:3px 8px}"
        "th{background:#f3f3f3}img{max-width:100%}"
    )
    return (
        f"<!doctype html><html><head><meta charset='utf-8'><title>EchoArena leaderboard {html.escape(cfg.name)}"
        f"</title><style>{style}</style></head><body>{''.join(body)}</body></html>"
    )


def _img(png: bytes, alt: str) -> str:
    return f"<img alt='{alt}' src='data:image/png;base64,{base64.b64encode(png).decode()}'>"


def write_report(
    out: Path, cfg, rows: list[dict], model_ids: dict, index=None, wall_s: float = 0.0, ran: int = 0
) -> dict:
    labels = {}
    if index is not None:
        for r in rows:
            if r.get("episode_id") and r["env"] != "twin":
                lab = index.labels(r["episode_id"])
                if lab:
                    labels[r["episode_id"]] = lab
    res = compute(cfg, rows, labels)
    meta = {
        "model_ids": model_ids,
        "judge_quality": _judge_quality(cfg.judge),
        "ran": ran,
        "wall_s": wall_s,
        "rows": len(rows),
        "human_labels": sum(len(v) for v in labels.values()),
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

"""Twin success rate of every reference policy on every twin task, with Wilson intervals, and episode timings.

    python -m echoarena leaderboard --config echoarena/configs/leaderboard-reference-twin.toml --out runs/headline
    python -m benchmarks.reference_policies --run runs/headline --write BENCHMARKS.md --cards

The episodes are the headline leaderboard's twin ground truth (the same scene seeds for every policy), so they are
run once: this command only tabulates a leaderboard output folder. Where the folder also holds world-model episodes,
their time per episode is tabulated beside the twin's. ``--cards`` also writes each shipped learned policy's rates
into its model card (``echoarena/models/policies/NAME/README.md``), so a checkpoint carries its own metrics.
"""

from __future__ import annotations

import re
import statistics
from collections import defaultdict
from pathlib import Path

from benchmarks.common import add_write, parser, write_section
from echoarena.leaderboard import load_rows
from echoarena.metrics import wilson
from policies import registry


def main() -> None:
    ap = parser(__doc__)
    ap.add_argument("--run", type=Path, default=Path("runs/headline"), help="a leaderboard output folder")
    add_write(ap)
    ap.add_argument("--cards", action="store_true", help="write the rates into the shipped learned policies' cards")
    ap.add_argument(
        "--section",
        default="reference-policies",
        help="the section of --write to replace (another name: another table, e.g. learned-policy-screen)",
    )
    ap.add_argument("--title", default="Reference policies in the twin", help="the table's heading")
    args = ap.parse_args()
    rows = load_rows(args.run)
    command = f"python -m benchmarks.reference_policies --run {args.run}" + (
        f" --write {args.write}" if args.write else ""
    )
    if args.section != "reference-policies":
        command += f" --section {args.section} --title '{args.title}'"
    twin = [r for r in rows if r["env"] == "twin"]
    if not twin:
        raise SystemExit(f"{args.run}: no twin episodes (run the leaderboard command in this module's docstring)")
    ran = {r["policy"] for r in twin}  # checkpoint folders (by path) too, their budgets in numeric order
    folders = sorted(
        ran - set(registry.REFERENCE), key=lambda p: [int(x) if x.isdigit() else x for x in re.split(r"(\d+)", p)]
    )
    pols = [p for p in registry.names() if p in ran] + folders
    tasks = sorted({r["task"] for r in twin})
    cell = defaultdict(list)
    for r in twin:
        cell[(r["policy"], r["task"])].append(bool(r["success"]))
    n_min = min(len(cell[(p, t)]) for p in pols for t in tasks)
    n_max = max(len(v) for v in cell.values())
    seeds = sorted({r["seed"] for r in twin})
    lines = [
        f"## {args.title}",
        "",
        f"{n_min}{'' if n_min == n_max else f'–{n_max}'} episodes per policy and task run so far "
        f"(scene seeds {seeds[0]}…{seeds[-1]}, the same for every policy); success rate with its 95% Wilson "
        f"interval. Episodes from `{args.run}`.",
        "",
        "| policy | skill | " + " | ".join(tasks) + " | all tasks |",
        "|---" * (len(tasks) + 3) + "|",
    ]
    for p in pols:
        cells, s_all, n_all = [], 0, 0
        for t in tasks:
            v = cell[(p, t)]
            s_all, n_all = s_all + sum(v), n_all + len(v)
            rate, lo, hi = wilson(sum(v), len(v))
            cells.append(f"{rate:.2f} [{lo:.2f}, {hi:.2f}]" if v else "— (not run yet)")
        rate, lo, hi = wilson(s_all, n_all)
        skill = registry.get(p).skill if p in registry.REFERENCE or Path(p, "policy.json").is_file() else "(gone)"
        lines.append(f"| {p} | {skill} | " + " | ".join(cells) + f" | **{rate:.2f}** [{lo:.2f}, {hi:.2f}] |")
        if args.cards and (registry.LEARNED_DIR / p / "policy.json").is_file():
            table = [f"| {t} | {c} |" for t, c in zip(tasks, cells, strict=True)]
            write_section(
                registry.LEARNED_DIR / p / "README.md",
                "twin-success",
                "\n".join(
                    [
                        "## Twin success rates",
                        "",
                        f"{n_all} twin episodes ({len(cell[(p, tasks[0])])} per task, scene seeds {seeds[0]}…), "
                        f"from `{args.run}`; 95% Wilson intervals.",
                        "",
                        "| task | success [95% CI] |",
                        "|---|---|",
                        *table,
                        f"| all tasks | **{rate:.2f}** [{lo:.2f}, {hi:.2f}] |",
                    ]
                ),
                command + " --cards",
            )
    lines += [
        "",
        "Time per episode (one worker process), and the policy's own share of it:",
        "",
        "| environment | episodes | median wall s | median policy s |",
        "|---|---|---|---|",
    ]
    for env in sorted({r["env"] for r in rows}, key=lambda e: (e != "twin", e)):
        eps = [r for r in rows if r["env"] == env and r.get("wall_s")]
        if eps:
            lines.append(
                f"| {env} | {len(eps)} | {statistics.median(r['wall_s'] for r in eps):.2f} | "
                f"{statistics.median(r['policy_s'] for r in eps):.2f} |"
            )
    lines += [
        "",
        "World-model episodes are batched (up to 16 stepped together); their wall time is the batch's time "
        "divided by its episodes.",
    ]
    body = "\n".join(lines)
    print(body)
    if args.write:
        write_section(args.write, args.section, body, command + (" --cards" if args.cards else ""))


if __name__ == "__main__":
    main()

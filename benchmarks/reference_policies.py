"""Twin success rate of every reference policy on every twin task, with Wilson intervals, and episode timings.

    python -m benchmarks.reference_policies --episodes 50 --write BENCHMARKS.md

Episodes are appended to ``--results`` (JSON lines) as they finish, so an interrupted run resumes where it stopped.
Scene seeds are ``--seed + k`` for episode k, the same for every policy (paired comparisons).
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import os
import time
from pathlib import Path

from benchmarks.report import write_section
from echoarena.metrics import wilson
from echoarena.twin.tasks import TASKS
from policies import registry


def _run(job: tuple[str, str, int]) -> dict:
    os.environ.setdefault("MUJOCO_GL", "egl")
    from echoarena.arena import EpisodeSpec, TwinEnvironment, run_episodes

    policy, task, seed = job
    t0 = time.perf_counter()
    rec = run_episodes(TwinEnvironment(), [EpisodeSpec(task, seed, policy)], lambda s: registry.make(s.policy, s.seed))
    r = rec[0]
    return {
        "policy": policy,
        "task": task,
        "seed": seed,
        "success": bool(r.outcome["success"]),
        "partial_credit": r.outcome["partial_credit"],
        "failure": r.failure,
        "wall_s": round(time.perf_counter() - t0, 3),
        "policy_s": round(r.timings["policy_s"], 3),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--episodes", type=int, default=50)
    ap.add_argument("--seed", type=int, default=100_000)
    ap.add_argument("--workers", type=int, default=os.cpu_count() or 1)
    ap.add_argument("--policies", default="all")
    ap.add_argument("--tasks", default="all")
    ap.add_argument("--results", type=Path, default=Path("runs/reference_policies.jsonl"))
    ap.add_argument("--write", type=Path)
    args = ap.parse_args()
    pols = registry.names() if args.policies == "all" else args.policies.split(",")
    tasks = list(TASKS) if args.tasks == "all" else args.tasks.split(",")
    args.results.parent.mkdir(parents=True, exist_ok=True)
    done = {}
    if args.results.is_file():
        for line in args.results.read_text().splitlines():
            d = json.loads(line)
            done[(d["policy"], d["task"], d["seed"])] = d
    jobs = [
        (p, t, args.seed + k)
        for p in pols
        for t in tasks
        for k in range(args.episodes)
        if (p, t, args.seed + k) not in done
    ]
    print(f"{len(jobs)} episodes to run ({len(done)} already in {args.results})", flush=True)
    with mp.get_context("spawn").Pool(args.workers) as pool, args.results.open("a") as f:
        for i, d in enumerate(pool.imap_unordered(_run, jobs, chunksize=1)):
            done[(d["policy"], d["task"], d["seed"])] = d
            f.write(json.dumps(d) + "\n")
            f.flush()
            if (i + 1) % 20 == 0:
                print(f"{i + 1}/{len(jobs)}", flush=True)
    lines = [
        "## Reference policies in the twin",
        "",
        f"{args.episodes} episodes per policy and task (scene seeds {args.seed}…{args.seed + args.episodes - 1}, "
        "the same for every policy); success rate with its 95% Wilson interval.",
        "",
        "| policy | " + " | ".join(tasks) + " | all tasks |",
        "|---" * (len(tasks) + 2) + "|",
    ]
    walls = []
    for p in pols:
        cells, s_all, n_all = [], 0, 0
        for t in tasks:
            eps = [done[(p, t, args.seed + k)] for k in range(args.episodes) if (p, t, args.seed + k) in done]
            s, n = sum(e["success"] for e in eps), len(eps)
            s_all, n_all = s_all + s, n_all + n
            walls += [e["wall_s"] for e in eps]
            rate, lo, hi = wilson(s, n)
            cells.append(f"{rate:.2f} [{lo:.2f}, {hi:.2f}]")
        rate, lo, hi = wilson(s_all, n_all)
        lines.append(f"| {p} | " + " | ".join(cells) + f" | **{rate:.2f}** [{lo:.2f}, {hi:.2f}] |")
    walls.sort()
    if walls:
        lines += [
            "",
            f"Twin episode wall time (one process, rendering both views): median {walls[len(walls) // 2]:.2f} s "
            f"over {len(walls)} episodes.",
        ]
    body = "\n".join(lines)
    print(body)
    if args.write:
        write_section(
            args.write,
            "reference-policies",
            body,
            f"python -m benchmarks.reference_policies --episodes {args.episodes} --write {args.write}",
        )


if __name__ == "__main__":
    main()

"""The full default leaderboard's wall time on this machine: every reference policy, every twin task, 12 episodes
each in the twin (ground truth) and in the default world model, judged, reported.

    python -m benchmarks.leaderboard --write BENCHMARKS.md [--config FILE] [--out DIR] [--pause PID ...]

It runs ``echoarena leaderboard`` exactly as a user would (``--config``, default
``echoarena/configs/leaderboard-default.toml``) into a fresh folder, and reports the wall time with its split:
the episodes' own time per environment (summed over workers, so it exceeds the wall time by up to the worker count)
and the report. A rerun into the same ``--out`` would only resume, so the folder must not exist.
"""

from __future__ import annotations

import json
import os
import shlex
import subprocess
import sys
import time
from collections import defaultdict
from pathlib import Path

from benchmarks.common import add_pause, add_write, parser, paused, write_section

DEFAULT = "echoarena/configs/leaderboard-default.toml"


def command(config: str, out: Path, write: Path) -> str:
    """The command line that reproduces the section: the config and the folder its text cites (``--pause`` only
    keeps other jobs off the CPU while measuring, so it is left out)."""
    return shlex.join(
        ["python", "-m", "benchmarks.leaderboard", "--config", str(config), "--out", str(out), "--write", str(write)]
    )


def main() -> None:
    ap = parser(__doc__)
    ap.add_argument("--config", default=DEFAULT)
    ap.add_argument("--out", type=Path, default=Path("runs/bench-leaderboard"))
    add_pause(ap)
    add_write(ap)
    args = ap.parse_args()
    if args.out.exists():
        sys.exit(f"--out {args.out} exists: a leaderboard there would resume, not run; pass a new folder")
    cmd = [sys.executable, "-m", "echoarena", "leaderboard", "--config", args.config, "--out", str(args.out), "--quiet"]
    env = dict(os.environ, MUJOCO_GL=os.environ.get("MUJOCO_GL", "egl"))
    with paused(args.pause):
        t0 = time.perf_counter()
        proc = subprocess.run(cmd, env=env, capture_output=True, text=True)
        wall = time.perf_counter() - t0
    if proc.returncode:
        sys.exit(f"leaderboard failed (rc {proc.returncode}):\n{proc.stderr[-3000:]}")
    cfg = json.loads((args.out / "config.json").read_text())
    rows = [json.loads(line) for line in (args.out / "episodes.jsonl").read_text().splitlines()]
    per_env: dict[str, dict] = defaultdict(lambda: {"episodes": 0, "steps": 0, "wall": 0.0, "policy": 0.0, "env": 0.0})
    for r in rows:
        d = per_env[r["env"]]
        d["episodes"] += 1
        d["steps"] += r["steps"]
        d["wall"] += r["wall_s"]
        d["policy"] += r["policy_s"]
        d["env"] += r["env_s"]
    res = json.loads((args.out / "results.json").read_text())
    lines = [
        "## The full default leaderboard",
        "",
        f"`echoarena leaderboard --config {args.config}`: {len(cfg['policies'])} policies × {len(cfg['tasks'])} "
        f"tasks × {cfg['episodes']} episodes in each of {len(cfg['world_models'])} world model(s) and "
        f"{cfg['twin_episodes']} in the twin; backend `{cfg['backend']}` with {cfg['workers']} workers, world-model "
        f"batch {cfg['batch']}, {cfg['steps']} {cfg['sampler']} step(s), `frame_every = {cfg.get('frame_every', 1)}`, "
        f"world models in {cfg.get('precision', 'fp32')}.",
        "",
        f"**Wall time: {wall / 60:.1f} min** for {len(rows)} episodes (target ≤ 30 min).",
        "",
        "| environment | episodes | actions | episode time, summed (min) | of which policy | of which simulator |",
        "|---|---|---|---|---|---|",
    ]
    for name, d in sorted(per_env.items()):
        lines.append(
            f"| {name} | {d['episodes']} | {d['steps']} | {d['wall'] / 60:.1f} | {d['policy'] / 60:.1f} | "
            f"{d['env'] / 60:.1f} |"
        )
    agreement = [
        f"{wm}: Pearson {c['pearson']:.2f}, MMRV {c['mmrv']:.3f}"
        for wm, c in res.get("comparisons", {}).items()
        if c.get("pearson") is not None
    ]
    lines += [
        "",
        "Episode time is per episode, summed over the workers that ran them in parallel; the rest of the wall time is "
        "start-up (spawning workers, loading models), the judge and the report. The ranking it produced is in "
        f"`{args.out}/report.md`" + (f" ({'; '.join(agreement)})." if agreement else "."),
    ]
    body = "\n".join(lines)
    print(body)
    if args.write:
        write_section(args.write, "leaderboard", body, command(args.config, args.out, args.write))


if __name__ == "__main__":
    main()

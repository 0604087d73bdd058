"""``make demo``: the main job in miniature, on the embedded default, through the service, in a few minutes.

1. Start the service (``echoarena serve``) with the shipped twin world model, in its own process on loopback, with
   a fresh API key.
2. Run a small leaderboard through it in closed loop: three reference policies of different skill on one twin task,
   a few episodes each — in the world model over HTTP (judged from the generated frames by the headline's judge,
   ``DEMO_JUDGE``) and in the twin (ground truth), from the same scene seeds. The task and policies are ones the
   shipped arena orders as the twin does in the headline run (its per-task rates, in EVALUATION-results.json: on
   ``pick_place_red`` the scripted expert above the ACT checkpoint act-6000 by more than half, act-6000 above the
   Diffusion Policy checkpoint dpt-8000 by more than a quarter, in both); with a few episodes the demo's own rates
   can still cross, and it prints where.
3. Print the table and name what it wrote: the report (markdown and HTML), the results, one MCAP file per episode
   (open them in Foxglove, or ``echoarena inspect``), and the server's own episode store.
"""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import time
from pathlib import Path

__all__ = ["run_demo", "ranking_notes", "DEMO_JUDGE", "DEMO_POLICIES", "DEMO_TASK"]

DEMO_POLICIES = ["servo-expert", "act-6000", "dpt-8000"]
DEMO_TASK = "pick_place_red"
# The headline's judge (echoarena/configs/leaderboard-headline.toml): the demo's claim above is that run's.
DEMO_JUDGE = Path(__file__).resolve().parent / "models" / "twin-judge-ens"


def ranking_notes(twin: dict[str, float | None], arena: dict[str, float | None]) -> list[str]:
    """Where the arena's order of the policies differs from the twin's, pair by pair, in words: a demo of a few
    episodes must say so rather than leave a reader to spot it in the table. A pair the twin ties, or that either side
    could not rate (every arena episode undecided), is no disagreement and is named as unrated where it is."""
    names = list(twin)
    unrated = [p for p in names if twin[p] is None or arena.get(p) is None]
    swapped = []
    for i, p in enumerate(names):
        for q in names[i + 1 :]:
            if p in unrated or q in unrated or twin[p] == twin[q]:
                continue
            hi, lo = (p, q) if twin[p] > twin[q] else (q, p)
            if arena[hi] < arena[lo]:
                swapped.append(
                    f"  {lo} above {hi} (twin {twin[lo]:.2f} < {twin[hi]:.2f}; arena {arena[lo]:.2f} > {arena[hi]:.2f})"
                )
            elif arena[hi] == arena[lo]:
                swapped.append(
                    f"  {hi} and {lo} tied (twin {twin[hi]:.2f} > {twin[lo]:.2f}; arena both {arena[hi]:.2f})"
                )
    lines = []
    if swapped:
        lines.append("where the arena's order differs from the twin's:")
        lines += swapped
    elif len(names) - len(unrated) >= 2:
        lines.append("the arena orders the rated policies as the twin does")
    if unrated:
        lines.append(f"no rate on one side for {', '.join(unrated)} (no episodes, or all undecided by the judge)")
    return lines


def run_demo(out: Path, episodes: int = 4, task: str = DEMO_TASK, seed: int = 0) -> dict:
    from api.local_service import free_port, start_service
    from echoarena.leaderboard import LeaderboardConfig, WorldModelEntry, run_leaderboard

    out = Path(out)
    if out.exists() and any(out.iterdir()) and not (out / "leaderboard" / "config.json").is_file():
        raise ValueError(f"{out} exists and was not written by the demo; choose another --out")
    if out.exists():
        shutil.rmtree(out)  # the demo's own output from an earlier run; nothing else is touched
    out.mkdir(parents=True)
    port = free_port()
    url = f"http://127.0.0.1:{port}"
    t0 = time.perf_counter()
    print(f"EchoArena demo: starting the service with the shipped twin world model on {url} …", flush=True)
    proc = start_service(out / "store", port, "demo", out / "api-key")
    try:
        os.environ["ECHOARENA_API_KEY"] = (out / "api-key").read_text().strip()
        cfg = LeaderboardConfig(
            name="demo",
            policies=DEMO_POLICIES,
            tasks=[task],
            episodes=episodes,
            twin_episodes=episodes,
            seed=seed,
            world_models=[WorldModelEntry("joint", url=url)],
            judge=str(DEMO_JUDGE),
            backend="inline",
            bootstrap=500,
        )
        print(
            f"running {len(DEMO_POLICIES)} policies × {episodes} episodes on {task!r} in the world model (over "
            "HTTP, judged from frames) and in the twin (ground truth) …",
            flush=True,
        )
        res = run_leaderboard(cfg, out / "leaderboard", progress=True)
    finally:
        proc.send_signal(signal.SIGINT)  # a clean shutdown closes the server's sessions and their MCAP files
        try:
            proc.wait(timeout=60)
        except subprocess.TimeoutExpired:
            proc.kill()
    lb = out / "leaderboard"
    print()
    print("| policy | twin (ground truth) | world model (judged) |")
    print("|---|---|---|")
    for p in DEMO_POLICIES:
        a, b = res["rates"]["twin"][p]["all"], res["rates"]["joint"][p]["all"]

        def cell(v):
            return "—" if v["rate"] is None else f"{v['rate']:.2f} ({v['successes']}/{v['n']})"

        print(f"| {p} | {cell(a)} | {cell(b)} |")
    c = res["comparisons"]["joint"]
    if "pearson" in c:

        def num(x, nd=2):
            return "undefined (one side's rates are all equal)" if x != x else f"{x:.{nd}f}"

        print(
            f"\narena vs twin: Pearson {num(c['pearson'])}, Spearman {num(c['spearman'])}, MMRV "
            f"{num(c['mmrv'], 3)}; {c['undecided']} episode(s) the judge left undecided"
        )
    for line in ranking_notes(
        {p: res["rates"]["twin"][p]["all"]["rate"] for p in DEMO_POLICIES},
        {p: res["rates"]["joint"][p]["all"]["rate"] for p in DEMO_POLICIES},
    ):
        print(line)
    mcaps = sorted((lb / "mcap").glob("*.mcap"))
    print(f"\nwrote {out.resolve()}/ in {time.perf_counter() - t0:.0f} s:")
    print(f"  report:   {lb / 'report.md'}  and  {lb / 'report.html'}")
    print(f"  results:  {lb / 'results.json'}  (every episode: {lb / 'episodes.jsonl'})")
    print(
        f"  episodes: {len(mcaps)} MCAP files in {lb / 'mcap'}/ — open in Foxglove, or "
        f"`echoarena inspect {mcaps[0] if mcaps else 'FILE.mcap'}`"
    )
    print(f"  service:  {out / 'store'}/ (the server's own MCAP per session and its SQLite index)")
    print(
        f"  browse and annotate: echoarena serve --store {out / 'store'} --leaderboard {lb}, then open "
        "/leaderboards/demo (key: `echoarena keys create NAME --store …`)"
    )
    return res

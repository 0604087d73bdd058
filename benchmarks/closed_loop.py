"""A closed-loop episode, its time split into parts: policy, simulator (twin physics + render, or DiT and VAE),
MCAP logging, HTTP + encoding — every frame rendered, and only the frames someone reads (``frame_every``).

    python -m benchmarks.closed_loop --write BENCHMARKS.md [--pause PID ...]

One episode at a time (batch 1, so each part is that episode's own), ``--episodes`` episodes of each setup,
interleaved (one of each setup per repeat), the median per part. Setups: the twin in process, the world model in
process (the shipped default model, 1 DDIM step), and the world model behind the service (its own process on
loopback, msgpack; the server writes the MCAP log, and reports its world-model and log time per request, so the
client's wall time minus the server's is HTTP + encoding). In-process setups log with the same ``EpisodeRecorder``
the leaderboard uses. Both processes run with ``OMP_WAIT_POLICY=PASSIVE`` (see benchmarks/service.py).
"""

from __future__ import annotations

import os
import statistics
import tempfile
import time
from pathlib import Path

from benchmarks.common import add_pause, add_write, parser, paused, served, write_section

PARTS = ("policy", "physics + render", "DiT", "VAE decode", "MCAP", "HTTP + encoding", "reset + other")


class _Timed:
    """An observer that runs another one and sums the time it takes."""

    def __init__(self, inner):
        self.inner, self.s = inner, 0.0

    def on_chunk(self, index, record, chunk) -> None:
        t0 = time.perf_counter()
        self.inner.on_chunk(index, record, chunk)
        self.s += time.perf_counter() - t0


def _episode(env, spec, every: int, recorder, registry, run_episodes) -> dict:
    """Run one episode; return its wall time and parts."""
    timed = _Timed(recorder)
    mcap = [0.0]

    before = dict(getattr(env, "timings", {}))
    t0 = time.perf_counter()
    recs = run_episodes(
        env,
        [spec],
        lambda s: registry.make(s.policy, s.seed),
        observers=[timed] if recorder else [],
        frame_every=every,
    )
    mcap[0] = timed.s
    if recorder:
        t1 = time.perf_counter()
        recorder.finish(recs)
        mcap[0] += time.perf_counter() - t1
    wall = time.perf_counter() - t0
    rec = recs[0]
    assert rec.failure is None, rec.failure
    after = getattr(env, "timings", {})
    d = {k: after[k] - before.get(k, 0.0) for k in after}
    parts = {"policy": rec.timings["policy_s"], "MCAP": mcap[0]}
    if env.name == "twin":
        parts["physics + render"] = rec.timings["env_s"]
    elif "client_s" in d:  # over HTTP: the server's parts, and what the wire and encoding add
        parts |= {"DiT": d.get("dit_s", 0.0), "VAE decode": d.get("vae_s", 0.0), "MCAP": d.get("log_s", 0.0)}
        parts["HTTP + encoding"] = d["client_s"] - d.get("round_s", 0.0) - d.get("log_s", 0.0)
    else:
        parts |= {"DiT": d["dit_s"], "VAE decode": d["vae_s"]}
    parts["reset + other"] = wall - sum(parts.values())  # scene set-up, first frame and encode, FK
    return {"wall": wall, "steps": rec.steps, **parts}


def main() -> None:
    ap = parser(__doc__)
    ap.add_argument("--episodes", type=int, default=5, help="episodes per setup (median)")
    ap.add_argument("--task", default="push_blue_target")
    ap.add_argument("--policy", default="servo-expert")
    ap.add_argument("--frame-every", type=int, default=3, help="the sparse setting compared with every frame")
    add_pause(ap)
    add_write(ap)
    args = ap.parse_args()
    os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
    os.environ.setdefault("MUJOCO_GL", "egl")
    from echoarena.arena import EpisodeSpec, TwinEnvironment, WorldModelEnvironment, run_episodes
    from echoarena.episode_recorder import EpisodeRecorder
    from echoarena.remote import HTTPEnvironment
    from echoarena.wm.world_model import WorldModel
    from echoarena_client import ArenaClient
    from policies import registry

    tmp = Path(tempfile.mkdtemp(prefix="echoarena-closed-loop-"))
    every = args.frame_every
    with paused(args.pause):
        wm = WorldModel.from_pretrained()
        with served(tmp / "store", tmp / "key") as (url, key):
            client = ArenaClient(url, key)
            setups = {
                "twin": (TwinEnvironment(), 1, True),
                f"twin, frame_every {every}": (TwinEnvironment(), every, True),
                "world model": (WorldModelEnvironment(wm), 1, True),
                f"world model, frame_every {every}": (WorldModelEnvironment(wm), every, True),
                "world model over HTTP": (HTTPEnvironment(client), 1, False),
                f"world model over HTTP, frame_every {every}": (HTTPEnvironment(client), every, False),
            }
            runs: dict[str, list[dict]] = {k: [] for k in setups}
            for r in range(args.episodes + 1):  # the first repeat warms every setup up and is not counted
                spec = EpisodeSpec(args.task, 500 + r, args.policy)
                for name, (env, ev, log) in setups.items():
                    rec = EpisodeRecorder(tmp / "mcap" / name.replace(" ", "_"), env.embodiment) if log else None
                    out = _episode(env, spec, ev, rec, registry, run_episodes)
                    if r:
                        runs[name].append(out)
    steps = runs["twin"][0]["steps"]
    lines = [
        "## A closed-loop episode, split",
        "",
        f"`{args.policy}` on `{args.task}` ({steps} actions = {steps // 15} rounds of 15, 2 views 96×96), one "
        f"episode at a time, median of {args.episodes} episodes per setup (interleaved; a warm-up repeat not "
        "counted). Seconds per episode; `frame_every` renders / decodes only every k-th frame plus the frames the "
        "policy and the judge read (the results are identical: `tests/test_frame_every.py`). Over HTTP the server "
        "logs every frame to MCAP and so decodes them all; `frame_every` then only trims what is sent.",
        "",
        "| setup | episode s | " + " | ".join(PARTS) + " |",
        "|---|---|" + "---|" * len(PARTS),
    ]
    for name, rows in runs.items():
        med = {k: statistics.median(r.get(k, 0.0) for r in rows) for k in ("wall", *PARTS)}
        cells = [f"{med[k]:.2f}" if any(k in r for r in rows) else "–" for k in PARTS]
        lines.append(f"| {name} | **{med['wall']:.2f}** | " + " | ".join(cells) + " |")
    base = {k: statistics.median(r["wall"] for r in runs[k]) for k in runs}
    lines += [
        "",
        f"Speed-up from `frame_every {every}`: twin {base['twin'] / base[f'twin, frame_every {every}']:.2f}×, "
        f"world model in process {base['world model'] / base[f'world model, frame_every {every}']:.2f}×; "
        f"the service adds {base['world model over HTTP'] / base['world model'] - 1:+.0%} to an in-process "
        "episode (its MCAP log included in both).",
    ]
    body = "\n".join(lines)
    print(body)
    if args.write:
        write_section(args.write, "closed-loop", body, "python -m benchmarks.closed_loop --write " + str(args.write))


if __name__ == "__main__":
    main()

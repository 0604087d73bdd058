"""The service's cost, measured side by side in one run: what HTTP and encoding add to a round, the batching gain with
1, 4 and 16 concurrent sessions, and MCAP write throughput.

    python -m benchmarks.service --write BENCHMARKS.md

The server is a separate process (``echoarena serve``), as in deployment; clients run here. A round is one joint
chunk of 15 actions → 15 frames of each view. "In process" calls ``WorldModel.step`` directly, and "+ MCAP" adds
the episode log's ``write_round`` with its per-round fsync (which the server always does), so the HTTP overhead is
what the service adds on top of the same work. ``--pause PID`` stops other processes (SIGSTOP) while measuring and
resumes them after, so a background job does not skew the ratios.
"""

from __future__ import annotations

import concurrent.futures as cf
import os
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np

from benchmarks.common import add_pause, add_write, parser, paused, served, write_section


def _chunk(k: int) -> np.ndarray:
    from echoarena.arena import START_JOINTS

    rng = np.random.default_rng(k)
    target = START_JOINTS.copy()
    target[:7] += rng.uniform(-0.15, 0.15, 7)
    return START_JOINTS[None] + np.linspace(0, 1, 15)[:, None] * (target - START_JOINTS)[None]


def main() -> None:
    ap = parser(__doc__)
    ap.add_argument("--repeats", type=int, default=15, help="rounds per latency measurement (median)")
    ap.add_argument("--rounds", type=int, default=3, help="rounds per session in the concurrency runs")
    ap.add_argument("--concurrency", default="1,4,16")
    ap.add_argument("--settle", type=float, default=0.0, help="idle seconds before each timed round")
    add_pause(ap)
    add_write(ap)
    args = ap.parse_args()
    # Both processes (this one and the server it starts) park idle OpenMP threads instead of spinning: with two
    # processes taking turns on 2 cores, a spinning pool steals a core from the other one and the comparison would
    # measure that instead of HTTP. Set before torch is imported; the server inherits it.
    os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
    from echoarena.arena import START_JOINTS
    from echoarena.kinematics import Kinematics
    from echoarena.wm.world_model import WorldModel
    from echoarena_client import ArenaClient
    from storage import LogHeader, open_episode_log

    with paused(args.pause):
        wm = WorldModel.from_pretrained()
        tmp = Path(tempfile.mkdtemp(prefix="echoarena-bench-"))
        with served(tmp / "store", tmp / "store" / "key", "--max-wait-ms", "20.0") as (url, key):
            rows, conc, mcap, bound = _measure(
                args, wm, url, key, tmp, ArenaClient, (LogHeader, open_episode_log), Kinematics, START_JOINTS
            )

    base = rows["in process + MCAP"]
    lines = [
        "## Service",
        "",
        f"Default twin model, 1 DDIM step per round (the service default), rounds of 15 actions → 15 frames × "
        f"{len(wm.cameras)} views of {wm.image_size[0]}×{wm.image_size[1]}; server in its own process on loopback. "
        f"Median of {args.repeats} rounds of each kind, interleaved (one of each per repeat) in this run. The last "
        "two rows are what the server itself reported for its msgpack rounds: the rest of an HTTP round is transport, "
        "encoding and queueing.",
        "",
        "| round | median s | vs in process + MCAP |",
        "|---|---|---|",
    ]
    overhead = rows.pop("overhead")
    for k, v in rows.items():
        lines.append(f"| {k} | {v:.3f} | {v / base - 1:+.1%} |")
    lines += [
        "",
        f"**HTTP + encoding overhead, msgpack: {overhead:+.1%}** per round: the client's wall time over the "
        "server's own work for that round (world model + MCAP log), median over rounds; it pairs numbers from the "
        "same request. Both processes run with `OMP_WAIT_POLICY=" + os.environ["OMP_WAIT_POLICY"] + "`: with the "
        "default spinning policy the idle process's OpenMP pool steals a core from the working one, and in-process "
        "vs HTTP rows would measure that, not the transport.",
    ]
    lines += [
        "",
        f"Concurrent sessions ({args.rounds} rounds each, every client its own connection, server batching with a "
        "20 ms bounded wait):",
        "",
        "| sessions | wall s | frames/s (all views) | vs 1 session |",
        "|---|---|---|---|",
    ]
    one = conc[min(conc)]["fps"]
    for n, d in conc.items():
        lines.append(f"| {n} | {d['wall']:.1f} | {d['fps']:.1f} | {d['fps'] / one:.2f}× |")
    b1, bn = bound[1], bound[max(bound)]
    lines += [
        "",
        "What bounds it, measured in the same run: one in-process `WorldModel.step` of a whole batch, per episode "
        "and round (median of 3):",
        "",
        "| batch | s per episode-round | DiT | VAE decode |",
        "|---|---|---|---|",
        *(f"| {n} | {d['total']:.3f} | {d['dit']:.3f} | {d['vae']:.3f} |" for n, d in bound.items()),
        "",
        f"Batching {max(bound)} episodes into one forward makes an episode-round {b1['total'] / bn['total']:.2f}× "
        "cheaper, so that is the most any number of sessions can gain over one here: a batch-1 forward already "
        "keeps both cores busy (the DiT column costs about as much per episode at either batch), and VAE decoding "
        "is per frame whatever the batch. The ≥ 4× target needs hardware where batch 1 leaves the device idle — a GPU, "
        "where a batch-16 round costs about what a batch-1 round does — or more cores than 2.",
    ]
    lines += [
        "",
        "MCAP episode log, one round per write (frames encoded, flushed and fsynced):",
        "",
        "| image format | rounds/s | view-frames/s | MB/s written |",
        "|---|---|---|---|",
    ]
    for fmt, d in mcap.items():
        lines.append(f"| {fmt} | {d['rounds_s']:.1f} | {d['frames_s']:.0f} | {d['mb_s']:.1f} |")
    body = "\n".join(lines)
    print(body)
    if args.write:
        write_section(args.write, "service", body, "python -m benchmarks.service --write " + str(args.write))


ROWS = ("in process", "in process + MCAP", "HTTP, msgpack", "HTTP, JSON + PNG")


def _measure(args, wm, url, key, tmp, ArenaClient, logs, Kinematics, START_JOINTS):
    from echoarena.twin.env import TwinConfig, TwinEnv

    with TwinEnv("pick_place_red", TwinConfig(image_size=tuple(wm.image_size), cameras=tuple(wm.cameras))) as env:
        first = env.reset(0).images
    LogHeader, open_episode_log = logs
    kin = Kinematics.for_embodiment(wm.embodiment)
    links = kin.link_names

    def header(image_format: str = "jpeg"):
        return LogHeader(
            {"policy": "bench"}, list(wm.cameras), wm.embodiment.action_names, links, image_format=image_format
        )

    # Interleaved: one round of each kind per repeat, so the machine's drift hits all of them alike.
    st = wm.start([first], [START_JOINTS], [0])
    st_log = wm.start([first], [START_JOINTS], [0])
    log = open_episode_log(tmp / "inproc.mcap", header(), first)
    http = {enc: ArenaClient(url, key, encoding=enc) for enc in ("msgpack", "json")}
    sess = {enc: c.create_session(task="pick_place_red", seed=0)["session"] for enc, c in http.items()}
    times: dict[str, list[float]] = {k: [] for k in ROWS}
    server: dict[str, list[float]] = {"round": [], "log": [], "overhead": []}
    for k in range(args.repeats + 1):
        c = _chunk(k)

        def in_process(c=c):
            wm.step(st, [c], steps=1, sampler="ddim")

        def in_process_logged(c=c):
            r = wm.step(st_log, [c], steps=1, sampler="ddim")[0]
            frames = {cam: r.frames[:, v] for v, cam in enumerate(wm.cameras)}
            log.write_round(frames, c, r.ee_poses, kin.link_poses(c, check=False))

        replies: list[dict] = []
        kinds = (
            in_process,
            in_process_logged,
            lambda c=c, out=replies: out.append(http["msgpack"].step(sess["msgpack"], c)),
            lambda c=c: http["json"].step(sess["json"], c),
        )
        for name, fn in zip(ROWS, kinds, strict=True):
            if args.settle:
                time.sleep(args.settle)
            t0 = time.perf_counter()
            fn()
            if k:  # the first round of each kind warms up
                times[name].append(time.perf_counter() - t0)
        if k:
            t = replies[0]["timings"]
            server["round"].append(t["round_s"])
            server["log"].append(t["log_s"])
            # what HTTP + encoding added to this very round: the client's wall time over the server's own work
            server["overhead"].append(times["HTTP, msgpack"][-1] / (t["round_s"] + t["log_s"]) - 1)
    log.close()
    for enc, c in http.items():
        c.close_session(sess[enc])
    rows = {k: statistics.median(v) for k, v in times.items()}
    rows["server side of an HTTP msgpack round: world model"] = statistics.median(server["round"])
    rows["server side of an HTTP msgpack round: MCAP log"] = statistics.median(server["log"])
    rows["overhead"] = statistics.median(server["overhead"])

    conc = {}
    for n in (int(x) for x in args.concurrency.split(",")):
        clients = [ArenaClient(url, key) for _ in range(n)]
        sess = [c.create_session(task="pick_place_red", seed=k) for k, c in enumerate(clients)]

        def run(k, clients=clients, sess=sess):
            for j in range(args.rounds):
                clients[k].step(sess[k]["session"], _chunk(k * 100 + j))

        t0 = time.perf_counter()
        with cf.ThreadPoolExecutor(n) as pool:
            list(pool.map(run, range(n)))
        wall = time.perf_counter() - t0
        for c, s in zip(clients, sess, strict=True):
            c.close_session(s["session"])
        conc[n] = {"wall": wall, "fps": n * args.rounds * 15 * len(wm.cameras) / wall}

    bound = {}
    for n in (1, max(conc)):
        states = wm.start([first] * n, [START_JOINTS] * n, list(range(n)))
        chunks = [_chunk(7 + k) for k in range(n)]
        wm.step(states, chunks, steps=1, sampler="ddim")  # warm-up
        reps = []
        for _ in range(3):
            t0 = time.perf_counter()
            r = wm.step(states, chunks, steps=1, sampler="ddim")
            reps.append((time.perf_counter() - t0, r[0].timings["dit_s"], r[0].timings["vae_s"]))
        tot, dit, vae = (statistics.median(x[i] for x in reps) / n for i in range(3))
        bound[n] = {"total": tot, "dit": dit, "vae": vae}

    mcap = {}
    st = wm.start([first], [START_JOINTS], [0])
    r = wm.step(st, [_chunk(0)], steps=1, sampler="ddim")[0]
    frames = {cam: r.frames[:, v] for v, cam in enumerate(wm.cameras)}
    poses = kin.link_poses(_chunk(0), check=False)
    for fmt in ("jpeg", "png"):
        path = tmp / f"w-{fmt}.mcap"
        n = 20
        with open_episode_log(path, header(fmt)) as log:
            t0 = time.perf_counter()
            for _ in range(n):
                log.write_round(frames, _chunk(0), r.ee_poses, poses)
            dt = time.perf_counter() - t0
        mcap[fmt] = {
            "rounds_s": n / dt,
            "frames_s": n * 15 * len(wm.cameras) / dt,
            "mb_s": path.stat().st_size / dt / 1e6,
        }
    return rows, conc, mcap, bound


if __name__ == "__main__":
    main()

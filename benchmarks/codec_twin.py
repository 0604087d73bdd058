"""How much of the arena's error is its codec's alone: the twin's own episodes seen through the world model's codec.

    python -m benchmarks.codec_twin --rows benchmarks/results/headline-carry/episodes.jsonl \
        --json benchmarks/results/codec-twin.json --write BENCHMARKS.md

An arena's frames are the codec's decodings of predicted latents. Even a perfect dynamics model — one whose latents
were exactly the codec's encoding of what the twin renders — would show a policy only what the codec can carry. So
each twin episode here runs as it does in the twin (MuJoCo steps the scene, its outcome is the ground truth), except
that every frame after the first that the policy is shown is the codec's round trip of the twin's render (encoded to
its latent mean, decoded), with the arena's detail carry (``echoarena.wm.detail_carry``: the first observation's own
detail kept where the decoding still matches its round trip) — the frames the arena would show with perfect dynamics;
the first frame is the real render, as in the arena. Scene and policy seeds are the headline's (100000…), so each
episode is paired with the same scene in the headline's rows: the twin as rendered, and the ``joint`` arena.

Reported per policy: success in the twin (from ``--rows``), through the codec (run here) and in the arena (from
``--rows``), over the same scenes; and how many episodes the codec alone turns from success to failure or back. A
policy whose rate falls through the codec is bounded by the codec whatever the dynamics learn; one whose rate holds
there but not in the arena is bounded by the dynamics.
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

SEED = 100000  # the headline's scene seeds


class CodecTwinEnvironment:
    """The twin, its frames after the first passed through a codec's round trip (and the arena's detail carry)."""

    def __init__(self, codec_path: str | None, image_size: tuple[int, int], detail_carry: float):
        from echoarena.arena import TwinEnvironment
        from echoarena.twin.env import TwinConfig
        from echoarena.wm.vae.codec import FrameCodec

        self.twin = TwinEnvironment(TwinConfig(image_size=image_size))
        self.name, self.embodiment, self.cameras = "twin-codec", self.twin.embodiment, self.twin.cameras
        self.codec = FrameCodec.from_pretrained(codec_path) if codec_path else None  # None: the twin as it is
        self.detail_carry = detail_carry
        self._first: list[dict[str, tuple[np.ndarray, np.ndarray]]] = []

    def _round_trip(self, frames: np.ndarray) -> np.ndarray:
        return self.codec.decode(self.codec.encode(frames)) if len(frames) else frames

    def reset(self, specs) -> list[dict[str, np.ndarray]]:
        first = self.twin.reset(specs)
        # per episode and view: the real first frame and its round trip, what the detail carry compares against
        if self.codec is not None:
            self._first = [{c: (f[c], self._round_trip(f[c][None])[0]) for c in self.cameras} for f in first]
        return first

    def step(self, indices, chunks, render=None) -> list[dict[str, np.ndarray]]:
        from echoarena.wm.detail_carry import carry_detail

        out = self.twin.step(indices, chunks, render)
        if self.codec is None:
            return out
        for i, frames in zip(indices, out, strict=True):
            for c in self.cameras:
                real, decoded = self._first[i][c]
                seen = self._round_trip(frames[c])
                frames[c] = carry_detail(seen[:, None], real[None], decoded[None], self.detail_carry)[:, 0]
        return out

    def outcome(self, index: int):
        return self.twin.outcome(index)

    def start_joints(self, index: int) -> np.ndarray:
        return self.twin.start_joints(index)

    def close(self) -> None:
        self.twin.close()


def run_cell(
    policy: str, task: str, episodes: int, codec: str | None, size: tuple[int, int], carry: float
) -> list[dict]:
    """One policy's episodes on one task through the codec: one row per scene seed."""
    import torch

    from echoarena.arena import EpisodeSpec, run_episodes
    from policies import registry

    torch.set_num_threads(1)
    env = CodecTwinEnvironment(codec, size, carry)
    specs = [EpisodeSpec(task, SEED + k, policy) for k in range(episodes)]
    recs = run_episodes(env, specs, lambda s: registry.make(s.policy, s.seed, env.embodiment))
    rows = []
    for r in recs:
        if r.failure:
            raise RuntimeError(f"{policy} {task} seed {r.spec.seed}: {r.failure}")
        rows.append({"policy": policy, "task": task, "seed": r.spec.seed, "success": bool(r.outcome["success"])})
    return rows


def _paired(rows_file: Path, env: str) -> dict[tuple[str, str, int], bool | None]:
    """(policy, task, seed) → the headline's verdict in ``env`` (None: its judge left it undecided)."""
    out = {}
    for line in rows_file.read_text().splitlines():
        r = json.loads(line)
        if r["env"] == env and not r.get("failure"):
            out[(r["policy"], r["task"], r["seed"])] = None if r.get("unsure") else bool(r["success"])
    return out


def summarise(rows: list[dict], twin: dict, arena: dict) -> list[dict]:
    """Per policy: rates over the scenes the codec run covered (arena: its decided ones), and the codec's flips."""
    by = defaultdict(list)
    for r in rows:
        by[r["policy"]].append(r)
    out = []
    for policy, rs in by.items():
        keys = [(r["policy"], r["task"], r["seed"]) for r in rs]
        if any(k not in twin for k in keys):
            missing = next(k for k in keys if k not in twin)
            raise SystemExit(f"--rows has no twin episode for {missing}: give the headline's rows file")
        codec = [r["success"] for r in rs]
        truth = [twin[k] for k in keys]
        decided = [arena[k] for k in keys if arena.get(k) is not None]
        out.append(
            {
                "policy": policy,
                "episodes": len(rs),
                "twin": float(np.mean(truth)),
                "codec": float(np.mean(codec)),
                "arena": float(np.mean(decided)) if decided else None,
                "arena_decided": len(decided),
                "lost": int(sum(t and not c for t, c in zip(truth, codec, strict=True))),
                "gained": int(sum(c and not t for t, c in zip(truth, codec, strict=True))),
            }
        )
    return out


def table(summary: list[dict], episodes: int, tasks: list[str], arena_env: str, carry: float, codec: str | None) -> str:
    seen = (
        "with the frames as rendered (the pairing check: the twin's own episodes again, so lost and gained must be 0)"
        if codec is None
        else f"with every frame after the first that the policy sees replaced by `{codec}`'s round trip (latent mean, "
        f"decoded, detail carry {carry:g}): what an arena with perfect dynamics would show"
    )
    lines = [
        "## The arena's codec alone: the twin's episodes seen through it",
        "",
        f"Twin episodes ({episodes} per task: {', '.join(tasks)}; the headline's scene seeds 100000…) {seen}. The twin "
        f"and `{arena_env}` columns are the headline's episodes on the same scenes (the arena's: those its judge "
        "decided). Lost / gained: episodes the codec alone turned from the twin's success into failure / from failure "
        "into success.",
        "",
        f"| policy | twin | through the codec | {arena_env} arena (decided) | lost | gained |",
        "|---|---|---|---|---|---|",
    ]
    for s in summary:
        arena = "—" if s["arena"] is None else f"{s['arena']:.2f} ({s['arena_decided']})"
        lines.append(f"| {s['policy']} | {s['twin']:.2f} | {s['codec']:.2f} | {arena} | {s['lost']} | {s['gained']} |")
    return "\n".join(lines)


def build_parser():
    from echoarena.twin.tasks import TASKS
    from echoarena.wm.detail_carry import DEFAULT_DETAIL_CARRY

    ap = parser(__doc__)
    ap.add_argument("--rows", type=Path, required=True, help="the headline's episodes.jsonl (twin and arena rows)")
    ap.add_argument("--arena", default="joint", help="the arena whose rows are compared (default joint)")
    ap.add_argument(
        "--model", default=None, help="the world model whose codec and frame size are used (default: shipped)"
    )
    ap.add_argument("--episodes", type=int, default=12, help="scenes per policy and task (default 12, the headline's)")
    ap.add_argument("--tasks", nargs="*", default=list(TASKS))
    ap.add_argument("--policies", nargs="*", default=None, help="default: every policy with rows in --rows")
    ap.add_argument("--detail-carry", type=float, default=DEFAULT_DETAIL_CARRY)
    ap.add_argument(
        "--plain",
        action="store_true",
        help="the check of the pairing: the twin without the codec, which must repeat --rows' twin episodes (0 lost, "
        "0 gained)",
    )
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--json", type=Path, help="also write the rows and the summary here")
    add_write(ap)
    return ap


def main() -> None:
    from echoarena.wm.world_model import default_model_path
    from policies import registry

    ap = build_parser()
    args = ap.parse_args()
    if not args.rows.is_file():
        raise SystemExit(f"--rows {args.rows}: no such file (the headline's: benchmarks/results/headline-carry)")
    model = Path(args.model) if args.model else default_model_path()
    meta = json.loads((model / "echoarena.json").read_text())
    size = tuple(meta["image_size"])
    codec = None if args.plain else str(model / "vae")
    twin, arena = _paired(args.rows, "twin"), _paired(args.rows, args.arena)
    pols = args.policies or sorted({k[0] for k in twin}, key=registry.names().index)
    cells = [(p, t) for p in pols for t in args.tasks]
    rows: list[dict] = []
    with ProcessPoolExecutor(args.workers) as pool:
        futures = [pool.submit(run_cell, p, t, args.episodes, codec, size, args.detail_carry) for p, t in cells]
        for (p, t), f in zip(cells, futures, strict=True):
            rows += f.result()
            print(f"{p} {t}: {sum(r['success'] for r in rows[-args.episodes :])}/{args.episodes}", flush=True)
    summary = summarise(rows, twin, arena)
    shown_codec = f"{args.model or 'echoarena/models/twin-joint'}/vae"
    command = command_of("benchmarks.codec_twin", ap, args)
    shown = None if args.plain else shown_codec
    body = table(summary, args.episodes, args.tasks, args.arena, args.detail_carry, shown)
    from echoarena.provenance import weights_id

    # the weights whose codec this measured, so a report on a run with other weights can say so (EVALUATION.md)
    record = {"arena": args.arena, "codec": shown, "weights": {"world_model": weights_id(model)}}
    record |= {"summary": summary, "rows": rows}
    publish(args, "codec-twin", body, command, record)


if __name__ == "__main__":
    main()

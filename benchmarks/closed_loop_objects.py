"""Do a world model's task objects survive closed loop? The same episodes in the twin and in each model, read for
the objects.

    python -m benchmarks.closed_loop_objects --model old=echoarena/models/twin-joint \
        --model new=echoarena/models/twin-joint-pretrain --episodes 2 \
        --json benchmarks/results/closed-loop-objects.json --write BENCHMARKS.md

Open-loop fidelity (``echoarena fidelity``) replays recorded actions; in the arena the policy acts on the model's own
frames, so an object lost is lost for good. Every policy of ``--policies`` runs ``--episodes`` episodes of each twin
task (scene seeds 100000…, the headline's) in the twin (ground truth, at each model's image size) and in each
``--model`` (ID=FOLDER), which starts from the twin's first frame of the same scene. Reported per environment: the
share of episodes whose task objects are gone from the last side-view frame (under a quarter of their first-frame
pixels: EVALUATION.md's measure, with the reference policies' colour masks), and the median ratio. No judge is
needed (and none is used): this measures the frames, not the verdicts. The default pool is the servos that re-look
every chunk (``benchmarks.frame_dependence``: their commands follow the frames) and one that plans from its first
frame alone.
"""

from __future__ import annotations

import json
import os
import time
from pathlib import Path

import numpy as np

from benchmarks.common import add_write, parser, write_section

os.environ.setdefault("MUJOCO_GL", "egl")

POLICIES = ["servo-expert", "servo-slow", "servo-shaky", "servo-lost"]
LOST_BELOW = 0.25  # EVALUATION.md's "gone": under a quarter of the first frame's object pixels


FOREIGN_ABSENT_BELOW = 4  # a colour with fewer pixels than this in the first side-view frame is not in the scene
TRACE_POINTS = 11  # where along an episode its object pixels are sampled for the per-episode trace


def side_traces(records) -> list[dict]:
    """Per episode: policy, task, seed, its last/first ratio (None where the first frame has too few object pixels
    to count) and the ratio at ``TRACE_POINTS`` evenly spaced frames — where along the episode the objects go — and
    ``foreign``: the last frame's pixels, over the same first count, of the object colours that its first frame does
    not show (a cube whose colour the model changed: blue → green is an object "lost" that is still there, with
    another identity). The first frame decides, not the task's list, because one colour mask can take in another
    object (the orange target reads partly as the yellow cube's)."""
    from echoarena.evaluation_document import MIN_OBJECT_PIXELS  # EVALUATION.md's rule for which episodes count
    from echoarena.twin.tasks import get_task
    from echoarena.wm.metrics_image import OBJECTS, object_pixels

    out = []
    for r in records:
        frames = [f for f in r.frames["side"] if f is not None]
        at = np.unique(np.linspace(0, len(frames) - 1, TRACE_POINTS).round().astype(int))
        objects = get_task(r.spec.task).objects
        px = object_pixels(np.stack([frames[i] for i in at]), objects)
        absent = [n for n in OBJECTS if object_pixels(frames[0], [n]) < FOREIGN_ABSENT_BELOW]
        by_colour = {n: int(object_pixels(frames[-1], [n])) for n in absent}
        foreign = sum(by_colour.values())
        first = int(px[0])
        counted = first >= MIN_OBJECT_PIXELS
        out.append(
            {
                "policy": r.spec.policy,
                "task": r.spec.task,
                "seed": r.spec.seed,
                "frames": len(frames),
                "first_pixels": first,
                "ratio": float(px[-1] / first) if counted else None,
                "trace": [round(float(v / first), 3) for v in px] if counted else None,
                "foreign": round(foreign / first, 3) if counted else None,
                "foreign_colour": max(by_colour, key=by_colour.get) if foreign else None,  # the most of them
            }
        )
    return out


def measure(env, specs, policies_seeded) -> dict:
    from echoarena.arena import run_episodes

    t0 = time.perf_counter()
    recs = run_episodes(env, specs, policies_seeded)
    bad = [r for r in recs if r.failure]
    if bad:
        raise SystemExit(f"{env.name}: {bad[0].spec.policy} on {bad[0].spec.task} failed: {bad[0].failure}")
    detail = side_traces(recs)
    ratios = np.array([d["ratio"] for d in detail if d["ratio"] is not None])
    success = [bool(r.outcome["success"]) for r in recs if r.outcome is not None]
    by_task = {}
    for t in sorted({d["task"] for d in detail}):
        rt = np.array([d["ratio"] for d in detail if d["task"] == t and d["ratio"] is not None])
        by_task[t] = float((rt < LOST_BELOW).mean()) if len(rt) else None
    lost = [d for d in detail if d["ratio"] is not None and d["ratio"] < LOST_BELOW]
    return {
        "episodes": len(recs),
        "objects_counted": int(len(ratios)),
        "objects_lost": float((ratios < LOST_BELOW).mean()) if len(ratios) else None,
        "objects_ratio_median": float(np.median(ratios)) if len(ratios) else None,
        "success": float(np.mean(success)) if success else None,
        "minutes": round((time.perf_counter() - t0) / 60, 1),
        "objects_lost_by_task": by_task,
        "objects_lost_episodes": len(lost),
        # of the episodes whose objects are gone, those where other object colours took their place
        "lost_repainted": sum(d["foreign"] >= LOST_BELOW for d in lost),
        "episodes_detail": detail,
    }


def _brief(row: dict) -> dict:
    """A row without its per-episode detail (for the progress printout)."""
    return {k: v for k, v in row.items() if k != "episodes_detail"}


def table(rows: list[dict], policies: list[str], episodes: int, tasks: list[str]) -> str:
    L = [
        "## Do the objects survive closed loop?",
        "",
        f"{', '.join(policies)} × {len(tasks)} tasks × {episodes} episodes (scene seeds 100000…) in the twin and in "
        "each world model, which starts from the twin's first frame of the same scene (at the model's image size; "
        "the twin's row is at that size too). Objects gone: the share of episodes whose task objects keep under a "
        "quarter of their first-frame pixels in the last side-view frame (EVALUATION.md's measure). No judge.",
        "",
        "Repainted: of those, the episodes where object colours that the first frame does not show cover at least "
        "a quarter as many pixels (a cube the model gave another colour). Per task: the share gone.",
        "",
        "| environment | model | image size | objects gone | of them repainted | median last / first | "
        + " | ".join(tasks)
        + " | twin success | minutes |",
        "|---|---|---|---|---|---|" + "---|" * len(tasks) + "---|---|",
    ]
    for r in rows:
        pct = "–" if r["objects_lost"] is None else f"{100 * r['objects_lost']:.0f}% of {r['objects_counted']}"
        gone = r["objects_lost_episodes"]
        rep = f"{r['lost_repainted']} of {gone}" if gone else "–"
        med = "–" if r["objects_ratio_median"] is None else f"{r['objects_ratio_median']:.2f}"
        by = r["objects_lost_by_task"]
        per = " | ".join("–" if by.get(t) is None else f"{100 * by[t]:.0f}%" for t in tasks)
        succ = "–" if r["success"] is None else f"{r['success']:.2f}"
        L.append(
            f"| {r['env']} | {r['model']} | {r['size']} | {pct} | {rep} | {med} | {per} | {succ} | {r['minutes']} |"
        )
    return "\n".join(L)


def main() -> None:
    from echoarena.arena import EpisodeSpec, TwinEnvironment, WorldModelEnvironment
    from echoarena.twin.env import TwinConfig
    from echoarena.twin.tasks import TASKS
    from echoarena.wm.model_files import model_folder
    from policies import registry

    ap = parser(__doc__)
    ap.add_argument(
        "--model",
        action="append",
        required=True,
        help="ID=FOLDER or ID=FOLDER@STEPS: a world model to run, at STEPS DDIM steps a round (default 1; repeatable)",
    )
    ap.add_argument("--policies", nargs="+", default=POLICIES, help=f"reference policies (default {POLICIES})")
    ap.add_argument("--episodes", type=int, default=2, help="episodes per policy and task in each environment")
    ap.add_argument("--json", type=Path, help="also write the rows here")
    add_write(ap)
    args = ap.parse_args()
    models: dict[str, tuple[str, int]] = {}
    for m in args.model:
        mid, sep, spec = m.partition("=")
        folder, at, steps = spec.rpartition("@") if "@" in spec else (spec, "", "1")
        if not sep or not mid or not folder:
            raise SystemExit(f"--model {m!r}: give ID=FOLDER, e.g. new=echoarena/models/twin-joint-pretrain")
        if not steps.isdigit() or not 1 <= int(steps) <= 50:
            raise SystemExit(
                f"--model {m!r}: give the sampler steps after @ as a whole number 1–50, e.g. {mid}=FOLDER@2"
            )
        if not (model_folder(folder) / "echoarena.json").is_file():
            raise SystemExit(f"--model {m!r}: no world model in {folder} (expected echoarena.json)")
        models[mid] = (folder, int(steps))
    tasks = sorted(TASKS)
    specs = [EpisodeSpec(t, 100000 + k, p) for p in args.policies for t in tasks for k in range(args.episodes)]

    def make(s):
        return registry.make(s.policy, s.seed)

    rows, twins_done = [], {}
    for mid, (folder, steps) in models.items():
        env = WorldModelEnvironment.from_pretrained(folder, steps=steps)
        size = tuple(env.image_size)
        if size not in twins_done:  # the ground truth at this model's size, once per size
            twin = TwinEnvironment(TwinConfig(image_size=size, cameras=tuple(env.cameras)))
            twins_done[size] = measure(twin, specs, make)
            rows.append({"env": "twin", "model": "MuJoCo (ground truth)", "size": f"{size[0]}²", **twins_done[size]})
            print(json.dumps(_brief(rows[-1])), flush=True)
        label = f"`{folder}`" + (f", {steps} DDIM steps" if steps != 1 else "")
        rows.append({"env": mid, "model": label, "size": f"{size[0]}²", **measure(env, specs, make)})
        print(json.dumps(_brief(rows[-1])), flush=True)
    command = "python -m benchmarks.closed_loop_objects " + " ".join(f"--model {m}" for m in args.model)
    if list(args.policies) != POLICIES:
        command += " --policies " + " ".join(args.policies)
    command += f" --episodes {args.episodes}"
    if args.json:
        command += f" --json {args.json}"
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps({"command": command, "rows": rows}, indent=1))
    body = table(rows, list(args.policies), args.episodes, tasks)
    print(body)
    if args.write:
        write_section(args.write, "closed-loop-objects", body, command + (f" --write {args.write}"))


if __name__ == "__main__":
    main()

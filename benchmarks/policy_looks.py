"""Does a policy look? Where its gripper closes against where the object is, over scenes that differ in layout.

    python -m benchmarks.policy_looks --task pick_place_red --episodes 12 --write BENCHMARKS.md

A policy that reads the pixels sends the gripper to the object, wherever the scene put it; one that has learned only
the average motion sends it to the same spot every time. For each reference policy: ``--episodes`` twin episodes of
the task (scene seeds 100000…, the headline's), the first source object's position from the simulator at the start,
and the end effector of the policy's commands (forward kinematics). The *reach point* is the end effector where the
gripper is first commanded to close (below half open; the lowest point of the episode's first half if it never
closes). Reported per policy: the median horizontal distance from reach point to object, and the spread of the reach
points over the scenes (root-mean-square distance from their mean) beside the objects' own spread, and how far the
reach points follow the objects (Pearson r of reach point and object position, the mean over x and y). A policy
that does not look has r near 0 and a distance near the spreads', whatever its own spread.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from benchmarks.common import add_write, parser, write_section

os.environ.setdefault("MUJOCO_GL", "egl")


def _spread(xy: np.ndarray) -> float:
    return float(np.sqrt(((xy - xy.mean(0)) ** 2).sum(1).mean()))


def reach_point(ee: np.ndarray, grip: np.ndarray) -> np.ndarray:
    """ee [T, 3] end-effector positions, grip [T] gripper commands (1 open, 0 closed) → the reach point's xy."""
    closing = np.flatnonzero(grip < 0.5)
    t = int(closing[0]) if closing.size else int(np.argmin(ee[: max(1, len(ee) // 2), 2]))
    return ee[t, :2]


def measure(policy: str, task: str, episodes: int, seed: int = 100000) -> dict:
    from echoarena.arena import EpisodeSpec, TwinEnvironment, run_episodes
    from echoarena.twin.env import TwinEnv
    from echoarena.twin.tasks import get_task
    from policies import registry

    t = get_task(task)
    specs = [EpisodeSpec(task, seed + k, policy) for k in range(episodes)]
    with TwinEnv(t) as env:
        objects = []
        for s in specs:
            env.reset(s.seed)
            objects.append(env.object_pose(t.sources[0])[0][:2])
    if (Path(policy) / "policy.json").is_file():  # a checkpoint folder from `echoarena train-policy`
        from policies.learned import LearnedPolicy

        def make(s):
            return LearnedPolicy(policy, seed=s.seed)
    else:

        def make(s):
            return registry.make(s.policy, s.seed)

    recs = run_episodes(TwinEnvironment(), specs, make, frame_every=3)
    reach = []
    for r in recs:
        if r.failure:
            raise SystemExit(f"{policy}: episode seed {r.spec.seed} failed: {r.failure}")
        ee = np.array([p[0][:3, 3] for p in r.ee_poses])
        reach.append(reach_point(ee, np.array([c[-1] for c in r.commands])))
    reach, objects = np.array(reach), np.array(objects)
    follows = [float(np.corrcoef(reach[:, i], objects[:, i])[0, 1]) for i in range(2)]
    return {
        "follows": float(np.mean(follows)),
        "distance_cm": 100 * float(np.median(np.linalg.norm(reach - objects, axis=1))),
        "reach_spread_cm": 100 * _spread(reach),
        "object_spread_cm": 100 * _spread(objects),
        "success": sum(bool(r.outcome and r.outcome.get("success")) for r in recs),
        "episodes": episodes,
    }


def main() -> None:
    from policies import registry

    ap = parser(__doc__)
    ap.add_argument("--task", default="pick_place_red", help="a twin task (default pick_place_red)")
    ap.add_argument("--episodes", type=int, default=12, help="scenes per policy (default 12)")
    ap.add_argument(
        "--policies", nargs="+", help="reference policy names or train-policy checkpoint folders (default: all names)"
    )
    add_write(ap, "write the table into this file's policy-looks section")
    args = ap.parse_args()
    pols = args.policies or registry.names()
    unknown = [p for p in pols if p not in registry.names() and not (Path(p) / "policy.json").is_file()]
    if unknown:
        ap.error(f"--policies {unknown}: neither a reference policy (`echoarena policies`) nor a checkpoint folder")
    from echoarena.twin.tasks import get_task

    try:
        get_task(args.task)
    except (KeyError, ValueError) as e:
        ap.error(f"--task: {e.args[0]}")
    if args.episodes < 2:
        ap.error("--episodes: give at least 2 scenes (a spread needs two)")
    lines = [
        "## Does a policy look?",
        "",
        f"`{args.task}`, {args.episodes} scenes per policy (seeds 100000…); reach point = the end effector where the "
        "gripper is first commanded to close. Distance: median, reach point to the object's starting position; "
        "spread: RMS distance of the reach points (or objects) from their mean; follows: Pearson r of reach point and "
        "object position (mean of x and y).",
        "",
        "| policy | distance to object (cm) | follows (r) | reach spread (cm) | object spread (cm) | success |",
        "|---|---|---|---|---|---|",
    ]
    for p in pols:
        m = measure(p, args.task, args.episodes)
        lines.append(
            f"| {p} | {m['distance_cm']:.1f} | {m['follows']:.2f} | {m['reach_spread_cm']:.1f} | "
            f"{m['object_spread_cm']:.1f} | {m['success']}/{m['episodes']} |"
        )
        print(lines[-1], flush=True)
    folders = [p for p in pols if (Path(p) / "policy.json").is_file()]
    if folders:
        import json

        lines += ["", "Checkpoint folders, as their cards say they were made:", ""]
        lines += [f"- `{p}`: `{json.loads((Path(p) / 'policy.json').read_text())['command']}`" for p in folders]
    if args.write:
        cmd = f"python -m benchmarks.policy_looks --task {args.task} --episodes {args.episodes}"
        if args.policies:
            cmd += " --policies " + " ".join(args.policies)
        write_section(args.write, "policy-looks", "\n".join(lines), cmd + f" --write {args.write}")


if __name__ == "__main__":
    main()

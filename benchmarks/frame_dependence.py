"""How much do a policy's commands depend on the frames it is shown after the first?

    python -m benchmarks.frame_dependence --episodes 4 --json benchmarks/results/frame-dependence.json \
        --write BENCHMARKS.md

An arena can only rank policies by what its frames make them do. A policy that plans its whole episode from the
first observation (a real render in both the twin and the arena) sends nearly the same commands whatever the world
model shows next, so the arena then matters only through the judge; one that looks again every chunk depends on the
world model's frames all the way. For each reference policy and twin task, ``--episodes`` twin episodes (scene seeds
100000…, the headline's) run twice with the same policy seed: as they are, and *first-look only* — every later
observation replaced by the episode's first one (the policy's proprioception unchanged). Reported per policy: its
twin success rate both ways, and how far the commanded end effector of the two runs lies apart (FK of the commands;
the mean over an episode's steps, then the median over episodes, in cm), with the share of steps more than 1 cm
apart. A policy whose commands do not move when its later frames are frozen ignores them.
"""

from __future__ import annotations

import dataclasses
import json
import os
import statistics
from pathlib import Path

import numpy as np

from benchmarks.common import add_write, command_of, parser, publish
from policies.base import Policy, PolicyObservation

os.environ.setdefault("MUJOCO_GL", "egl")


class FirstLook:
    """A policy shown only its episode's first observation, call after call (its state still follows its commands)."""

    def __init__(self, policy: Policy):
        self.policy, self.spec = policy, policy.spec
        self._first: dict[str, np.ndarray] | None = None

    def reset(self, instruction: str) -> None:
        self._first = None
        self.policy.reset(instruction)

    def infer(self, obs: PolicyObservation) -> np.ndarray:
        if self._first is None:
            self._first = {v: f.copy() for v, f in obs.frames.items()}
        return self.policy.infer(dataclasses.replace(obs, frames={v: f.copy() for v, f in self._first.items()}))

    def close(self) -> None:
        getattr(self.policy, "close", lambda: None)()


def _ee(rec) -> np.ndarray:
    """[T, 3] commanded end-effector positions of an episode (the first arm's)."""
    return np.array([p[0][:3, 3] for p in rec.ee_poses])


def measure(policy: str, tasks: list[str], episodes: int, seed: int = 100000) -> dict:
    """Both runs of ``policy`` on every task; what the module docstring reports, plus per-task success."""
    from echoarena.arena import EpisodeSpec, TwinEnvironment, run_episodes
    from policies import registry

    specs = [EpisodeSpec(t, seed + k, policy) for t in tasks for k in range(episodes)]
    as_is = run_episodes(TwinEnvironment(), specs, lambda s: registry.make(s.policy, s.seed), frame_every=1)
    first = run_episodes(TwinEnvironment(), specs, lambda s: FirstLook(registry.make(s.policy, s.seed)), frame_every=1)
    gaps, far = [], []
    for a, b in zip(as_is, first, strict=True):
        for r in (a, b):
            if r.failure:
                raise SystemExit(f"{policy}: {r.spec.task} seed {r.spec.seed} failed: {r.failure}")
        d = np.linalg.norm(_ee(a) - _ee(b), axis=1)
        gaps.append(float(d.mean()))
        far.append(float((d > 0.01).mean()))

    def rate(recs) -> float:
        return float(np.mean([bool(r.outcome and r.outcome.get("success")) for r in recs]))

    return {
        "policy": policy,
        "episodes": len(specs),
        "success": rate(as_is),
        "success_first_look": rate(first),
        "gap_cm": 100 * statistics.median(gaps),
        "steps_apart": float(np.mean(far)),
        "per_task": {
            t: {
                "success": rate([r for r in as_is if r.spec.task == t]),
                "success_first_look": rate([r for r in first if r.spec.task == t]),
            }
            for t in tasks
        },
    }


def table(rows: list[dict], episodes: int, tasks: list[str], command: str) -> str:
    lines = [
        "## How much a policy's commands depend on the frames after the first",
        "",
        f"Twin episodes, {episodes} per task ({', '.join(tasks)}; scene seeds 100000…), each run as it is and with "
        "every observation after the first replaced by the first (the same policy seed). Gap: the distance between "
        "the two runs' commanded end effectors, the mean over an episode's steps, median over episodes; steps "
        "apart: the share of steps more than 1 cm apart. A policy with no gap plans from its first look alone, so "
        "an arena's later frames reach it only through the judge.",
        "",
        "| policy | success | success, first look only | gap (cm) | steps > 1 cm apart |",
        "|---|---|---|---|---|",
    ]
    for r in rows:
        lines.append(
            f"| {r['policy']} | {r['success']:.2f} | {r['success_first_look']:.2f} | {r['gap_cm']:.1f} | "
            f"{r['steps_apart']:.0%} |"
        )
    return "\n".join(lines)


def build_parser():
    from echoarena.twin.tasks import TASKS

    ap = parser(__doc__)
    ap.add_argument("--episodes", type=int, default=4, help="twin episodes per task and policy (default 4)")
    ap.add_argument("--tasks", nargs="*", default=list(TASKS), help="twin tasks (default: all four)")
    ap.add_argument(
        "--policies",
        nargs="*",
        default=None,
        help="reference policies (default: the scripted servos and the shipped learned checkpoints)",
    )
    ap.add_argument("--json", type=Path, help="also write the rows here (what EVALUATION.md's section reads)")
    add_write(ap)
    return ap


def main() -> None:
    from echoarena.twin.tasks import TASKS
    from policies import registry

    ap = build_parser()
    args = ap.parse_args()
    if args.episodes < 1:
        raise SystemExit(f"--episodes {args.episodes}: give at least 1")
    unknown = [t for t in args.tasks if t not in TASKS]
    if unknown:
        raise SystemExit(f"--tasks: unknown {unknown}; choose from {', '.join(TASKS)}")
    pols = args.policies or registry.names()  # the scripted servos and the shipped learned checkpoints
    rows = []
    for p in pols:
        rows.append(measure(p, args.tasks, args.episodes))
        print(json.dumps(rows[-1]), flush=True)
    command = command_of("benchmarks.frame_dependence", ap, args, always=("--episodes",))
    body = table(rows, args.episodes, args.tasks, command)
    publish(args, "frame-dependence", body, command, {"episodes": args.episodes, "rows": rows})


if __name__ == "__main__":
    main()

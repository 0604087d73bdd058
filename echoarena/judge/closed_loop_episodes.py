"""Labelled arena episodes for the judge: policies acting on a world model's frames, closed loop, with MuJoCo's
outcome of the very same actions as the label.

Why: measured on the headline's scenes (EVALUATION.md, "The arena's closed loop, judged by MuJoCo and by the
judge"), what the learned checkpoints really do on the arena's frames follows the twin's ranking (Pearson 0.91),
while the judge's verdicts on those frames do not (−0.15): the judge learnt from the twin's frames and from scripted
episodes replayed open loop, never from a closed loop in which a policy reacts to generated frames — where the
world model shows a grasp that the actions did not make. ``LockstepEnvironment`` gives exactly the missing examples:
each episode runs in the twin and in the world model on the same actions, the policy sees only the world model's
frames, and the twin says what the actions did.

Each episode is written as a LeRobot v3 episode of the generated frames (every step), the commanded joints as
actions and state, and the twin's four latched stages in its metadata (``twin_task``, ``stages``, ``success``), the
form ``echoarena train-judge --data`` reads. Use policies and seeds the ranking that the judge will serve does not
use, so the judge is not trained on the episodes it is scored on.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np

__all__ = ["closed_loop_origin", "labelled_closed_loop", "write_closed_loop_episodes"]


def _episodes_done(out: Path) -> set[tuple[str, str, int]]:
    """(policy, task, seed) of the episodes ``out`` holds already (a resumed run adds only the others)."""
    from echoarena.data.lerobot_v3 import LeRobotV3Dataset

    if not (out / "meta" / "info.json").is_file():
        return set()
    ds = LeRobotV3Dataset(out)
    return {
        (e.extra.get("policy"), e.extra.get("twin_task"), int(e.extra.get("seed", -1)))
        for e in map(ds.episode, range(len(ds)))
    }


def write_closed_loop_episodes(
    out: str | Path,
    policies: list[str],
    tasks: list[str],
    episodes: int,
    seed: int,
    world_model: str | None = None,
    precision: str = "fp32",
    detail_carry: float | None = None,
    progress: bool = True,
    command: str = "",
) -> dict:
    """Run ``episodes`` closed-loop arena episodes per policy and task (scene seeds ``seed``, ``seed + 1``, …) in
    lockstep with the twin and append them to the dataset ``out``; returns what was written."""
    os.environ.setdefault("MUJOCO_GL", "egl")
    from echoarena.arena import EpisodeSpec, LockstepEnvironment, TwinEnvironment, WorldModelEnvironment, run_episodes
    from echoarena.data.lerobot_v3 import DatasetWriter, EpisodeData
    from echoarena.provenance import shown_path, weights_id
    from echoarena.twin.env import TwinConfig
    from echoarena.twin.tasks import TASKS
    from echoarena.wm.detail_carry import DEFAULT_DETAIL_CARRY
    from policies import registry

    unknown = [t for t in tasks if t not in TASKS]
    if unknown:
        raise ValueError(f"--task: unknown {unknown}; choose from {', '.join(TASKS)}")
    if episodes < 1:
        raise ValueError(f"--episodes {episodes}: give at least 1")
    for p in policies:
        registry.get(p)  # an unknown name fails here, with the registry's list
    out = Path(out)
    carry = DEFAULT_DETAIL_CARRY if detail_carry is None else detail_carry
    wm = WorldModelEnvironment.from_pretrained(world_model, precision=precision, detail_carry=carry)
    twin_cfg = TwinConfig(image_size=wm.image_size, cameras=tuple(wm.cameras))
    emb = wm.embodiment
    writer = DatasetWriter(
        out,
        fps=int(twin_cfg.control_hz),
        robot_type=emb.name,
        cameras=tuple(wm.cameras),
        image_size=tuple(wm.image_size),
        state_names=emb.action_names,
        action_names=emb.action_names,
    )
    done = _episodes_done(out)
    written = 0
    for policy in policies:
        for task in tasks:
            specs = [
                EpisodeSpec(task, seed + k, policy) for k in range(episodes) if (policy, task, seed + k) not in done
            ]
            if not specs:
                continue
            env = LockstepEnvironment(TwinEnvironment(twin_cfg), wm, tuple(wm.cameras))
            recs = run_episodes(env, specs, lambda s: registry.make(s.policy, s.seed, emb))
            for r in recs:
                if r.failure or not r.steps:
                    continue  # a policy that broke its contract made no episode to learn from
                commands = np.stack(r.commands).astype(np.float32)
                start = env.start_joints(0)[None].astype(np.float32)
                outcome = r.outcome
                writer.add_episode(
                    EpisodeData(
                        images={c: np.stack(r.frames[c]) for c in r.cameras},
                        state=np.concatenate([start, commands]),  # the joints last commanded, as the policy saw
                        action=np.concatenate([commands, commands[-1:]]),
                        task=r.instruction,
                        extra={
                            "twin_task": task,
                            "seed": r.spec.seed,
                            "policy": policy,
                            "source": "arena closed loop, twin in lockstep",
                            "world_model": shown_path(wm.wm.path),
                            "success": bool(outcome["success"]),
                            "partial_credit": float(outcome["partial_credit"]),
                            "grasped": bool(outcome["stages"]["grasp"]),
                            "stages": json.dumps(outcome["stages"]),
                        },
                    )
                )
                written += 1
            if progress:
                print(
                    f"{policy} {task}: {sum(bool(r.outcome['success']) for r in recs)}/{len(recs)} succeeded",
                    flush=True,
                )
    _record_origin(
        out,
        {
            "command": command,
            "policies": list(policies),
            "tasks": list(tasks),
            "episodes": episodes,
            "seed": seed,
            "world_model": shown_path(wm.wm.path),
            "world_model_id": weights_id(wm.wm.path),  # its weights, which a report on a run can match
            "precision": precision,
        },
    )
    return {"out": str(out), "written": written, "skipped": len(done)}


def labelled_closed_loop(root: str | Path):
    """Each stored episode of a judge-episodes dataset as (what a judge reads: (frames, task, commands), its facts:
    policy, task, seed, MuJoCo's success), one at a time, so a large dataset never sits in memory whole."""
    from echoarena.data.lerobot_v3 import LeRobotV3Dataset

    root = Path(root)
    if not (root / "meta" / "info.json").is_file():
        raise ValueError(f"{root}: no LeRobot dataset there (write one with `echoarena judge-episodes --out {root}`)")
    ds = LeRobotV3Dataset(root)
    for i in range(len(ds)):
        e = ds.episode(i)
        if "policy" not in e.extra or "twin_task" not in e.extra or "success" not in e.extra:
            raise ValueError(f"{root}: episode {i} is not a judge-episodes one (no policy/twin_task/success)")
        task = e.extra["twin_task"]
        facts = {
            "policy": e.extra["policy"],
            "task": task,
            "seed": int(e.extra["seed"]),
            "success": bool(e.extra["success"]),
        }
        yield (e.images, task, np.asarray(e.action)[: e.length - 1]), facts


ORIGIN_FILE = "echoarena_closed_loop.json"  # under meta/: the calls that wrote the dataset, for a judge's card


def _record_origin(out: Path, call: dict) -> None:
    """Add this call to the dataset's record of how it was made (once per distinct call), so a judge trained on it
    can say in its card which policies, seeds and world model its closed-loop episodes came from."""
    from echoarena.provenance import git_commit

    path = out / "meta" / ORIGIN_FILE
    calls = json.loads(path.read_text()) if path.is_file() else []
    key = {k: v for k, v in call.items() if k != "command"}
    if not any({k: v for k, v in c.items() if k not in ("command", "commit")} == key for c in calls):
        calls.append({**call, "commit": git_commit()})
        path.write_text(json.dumps(calls, indent=1))


def closed_loop_origin(root: str | Path) -> str | None:
    """How a judge-episodes dataset was made, in a card's words (None: not one, or made before this was recorded)."""
    path = Path(root) / "meta" / ORIGIN_FILE
    if not path.is_file():
        return None
    calls = json.loads(path.read_text())
    said = "; ".join(
        f"`echoarena judge-episodes --policies {' '.join(c['policies'])} --episodes {c['episodes']} "
        f"--seed {c['seed']}`" + ("" if c["world_model"].endswith("twin-joint") else f" on `{c['world_model']}`")
        for c in calls
    )
    return (
        f"`{Path(root).as_posix()}` ({said}; closed loop on the world model's frames, labelled by MuJoCo in lockstep)"
    )

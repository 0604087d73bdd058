"""``make demo`` at this stage: one twin episode per task with the scripted expert, written where a person can look.

What it writes into the output folder: ``dataset/`` (LeRobot v3.0, one episode per task), ``<task>.png`` (a contact
sheet of both views every 15 steps — one world-model round), and ``summary.json`` (outcome per task, timings).
Later issues grow this into the full arena: service, closed loop, leaderboard.
"""

from __future__ import annotations

import json
import shutil
import time
from pathlib import Path

import numpy as np
from PIL import Image

from echoarena import robots
from echoarena.data.lerobot_v3 import DatasetWriter, LeRobotV3Dataset
from echoarena.twin.env import TwinConfig, TwinEnv
from echoarena.twin.experts import ScriptedExpert, Skill
from echoarena.twin.record import record_episode
from echoarena.twin.tasks import TASKS

__all__ = ["run_demo"]


def run_demo(out: Path, image_size: tuple[int, int] = (96, 96), seed: int = 0) -> dict:
    out = Path(out)
    if (out / "dataset").exists():
        if not (out / "summary.json").exists():
            raise ValueError(f"{out / 'dataset'} exists and was not written by the demo; choose another --out")
        shutil.rmtree(out / "dataset")  # the demo's own output from an earlier run; nothing else is touched
    out.mkdir(parents=True, exist_ok=True)
    emb = robots.get("panda")
    cfg = TwinConfig(image_size=image_size)
    writer = DatasetWriter(
        out / "dataset",
        fps=int(cfg.control_hz),
        robot_type="panda",
        cameras=cfg.cameras,
        image_size=image_size,
        state_names=emb.action_names,
        action_names=emb.action_names,
    )
    summary: dict = {"output": str(out.resolve()), "tasks": {}}
    print(
        f"EchoArena demo: one scripted-expert episode per twin task ({len(TASKS)} tasks), "
        f"{image_size[0]}x{image_size[1]} views"
    )
    for name, task in TASKS.items():
        t0 = time.perf_counter()
        with TwinEnv(task, cfg) as env:
            episode, outcome = record_episode(env, ScriptedExpert(env, Skill(), seed=seed), seed)
        seconds = time.perf_counter() - t0
        episode.extra = {
            "twin_task": name,
            "seed": seed,
            "success": outcome.success,
            "partial_credit": outcome.partial_credit,
            "grasped": outcome.stages["grasp"],
        }
        writer.add_episode(episode)
        images = episode.images
        sheet = np.concatenate(
            [np.concatenate([images[c][t] for c in cfg.cameras], axis=1) for t in range(0, episode.length, 15)], axis=0
        )
        Image.fromarray(sheet).save(out / f"{name}.png")
        summary["tasks"][name] = {
            "instruction": task.instruction,
            **outcome.to_dict(),
            "steps": task.episode_steps,
            "seconds": round(seconds, 2),
            "contact_sheet": f"{name}.png",
        }
        print(
            f"  {name:22s} success={outcome.success!s:5s} partial={outcome.partial_credit:.2f} "
            f'({task.episode_steps} steps, {seconds:.1f} s)  "{task.instruction}"'
        )
    ds = LeRobotV3Dataset(out / "dataset")
    summary["dataset"] = {"path": str((out / "dataset").resolve()), "episodes": len(ds), "frames": ds.num_frames}
    (out / "summary.json").write_text(json.dumps(summary, indent=1))
    print(
        f"wrote {out.resolve()}/: dataset/ (LeRobot v3.0, {len(ds)} episodes, {ds.num_frames} frames), "
        f"one contact sheet per task (*.png), summary.json"
    )
    return summary

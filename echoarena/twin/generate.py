"""Dataset generation from the twin: balanced success/failure episodes per task, or task-agnostic play.

Attempts are numbered; attempt ``k`` of task ``T`` uses layout seed ``seed + k`` and its expert's knobs are a pure
function of ``(seed, T, k)``. Workers run attempts in parallel, the parent process accepts them *in attempt order*
(while its class quota — success or failure, judged from simulator state — is open) and commits each accepted
episode to the dataset at once. So the dataset does not depend on the number of workers, every committed episode
is complete on disk, and an interrupted run resumes from the state saved beside the data.
"""

from __future__ import annotations

import json
import multiprocessing as mp
import os
import sys
import time
from collections import deque
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from echoarena.data.lerobot_v3 import DatasetWriter
from echoarena.twin.experts import SPEEDS
from echoarena.twin.tasks import TASKS, get_task

__all__ = ["GenerateConfig", "generate", "run_attempt", "AGNOSTIC"]

AGNOSTIC = "task_agnostic"  # the name under which task-agnostic play is recorded
AGNOSTIC_INSTRUCTION = "move around the table (task-agnostic play)"
STATE_FILE = "meta/echoarena_generation.json"


@dataclass(frozen=True)
class GenerateConfig:
    tasks: tuple[str, ...]
    episodes: int  # per task
    out: Path
    success_ratio: float | None = 0.5  # None: keep whatever the experts produce
    seed: int = 0
    workers: int = 0  # 0: one per CPU core
    image_size: tuple[int, int] = (128, 128)
    task_agnostic: bool = False
    max_attempts_factor: int = 6
    recolour: bool = False  # cubes in colours drawn per episode (TwinConfig.recolour): world-model pre-training data
    success_speeds: tuple[float, float] = SPEEDS  # the range an episode's nominal speed is drawn from (experts.SPEEDS)
    # Where a task's attempts run out short of its quota (slow experts that never stack both cubes), keep what was
    # accepted and go on instead of failing; the summary says what is missing. Not in the plan's key: it changes
    # what happens after the last attempt, not which attempts are drawn or accepted.
    keep_short: bool = False

    def __post_init__(self) -> None:
        if self.episodes < 1:
            raise ValueError(f"--episodes must be at least 1, got {self.episodes}")
        if self.success_ratio is not None and not 0.0 <= self.success_ratio <= 1.0:
            raise ValueError(f"--success-ratio must be in [0, 1], got {self.success_ratio}")
        lo, hi = self.success_speeds
        if not 0.1 <= lo <= hi <= 3.0:
            raise ValueError(f"--success-speeds {lo:g},{hi:g}: give LO,HI with 0.1 <= LO <= HI <= 3 (1 is nominal)")
        if not self.task_agnostic:
            for t in self.tasks:
                get_task(t)

    def key(self, task: str) -> dict:
        """What must match for a resumed run to continue the same plan."""
        return (
            {
                "task": task,
                "episodes": self.episodes,
                "success_ratio": self.success_ratio,
                "seed": self.seed,
                "image_size": list(self.image_size),
                "task_agnostic": self.task_agnostic,
            }
            | ({"recolour": True} if self.recolour else {})
            | (  # (a plan from before an option resumes as it was)
                {"success_speeds": list(self.success_speeds)} if tuple(self.success_speeds) != SPEEDS else {}
            )
        )


def _intends_success(k: int, ratio: float) -> bool:
    """Spread intended successes evenly through the attempts at the requested ratio (deterministic in k)."""
    return int((k + 1) * ratio) > int(k * ratio)


@dataclass(frozen=True)
class _Attempt:
    task: str
    k: int
    seed: int
    intend_success: bool
    image_size: tuple[int, int]
    agnostic: bool
    recolour: bool = False
    speeds: tuple[float, float] = SPEEDS


_ENVS: dict = {}


def run_attempt(a: _Attempt) -> dict:
    """Run one episode in this process (envs are cached per task and image size). Returns arrays + metadata."""
    from echoarena.twin.env import TwinConfig, TwinEnv
    from echoarena.twin.expert_episode import record_episode
    from echoarena.twin.experts import RandomMotionExpert, ScriptedExpert, sample_skill

    scene_task = a.task
    if a.agnostic:  # play happens in the scenes of the real tasks, drawn per attempt
        names = sorted(TASKS)
        scene_task = names[a.k % len(names)]
    key = (scene_task, a.image_size, a.recolour)
    if key not in _ENVS:
        _ENVS[key] = TwinEnv(scene_task, TwinConfig(image_size=a.image_size, recolour=a.recolour))
    env = _ENVS[key]
    t0 = time.perf_counter()
    env.reset(a.seed)  # the layout must exist before the expert plans (RandomMotionExpert reads object poses)
    rng = np.random.default_rng([a.seed, a.k, 7])
    if a.agnostic:
        noise = float(rng.uniform(0, 0.01))
        expert = RandomMotionExpert(env, seed=int(rng.integers(2**31)), noise=noise)
        skill, mode, instruction = {"noise": noise}, "random_motion", AGNOSTIC_INSTRUCTION
    else:
        sk, mode = sample_skill(rng, fail=not a.intend_success, speeds=a.speeds)
        expert = ScriptedExpert(env, sk, seed=int(rng.integers(2**31)))
        skill, instruction = sk.to_dict(), env.task.instruction
    episode, outcome = record_episode(env, expert, a.seed, instruction)
    episode.extra = {
        "twin_task": a.task,
        "seed": a.seed,
        "attempt": a.k,
        "scene_task": scene_task,
        "success": bool(outcome.success) and not a.agnostic,
        "partial_credit": 0.0 if a.agnostic else float(outcome.partial_credit),
        "grasped": bool(outcome.stages["grasp"]),
        "stages": json.dumps(outcome.stages),
        "skill": json.dumps(skill),
        "failure_mode": mode,
        "layout": json.dumps(env.layout),
    }
    return {
        "k": a.k,
        "episode": episode,
        "seconds": time.perf_counter() - t0,
        "view_frames": episode.length * len(env.config.cameras),
        "pid": os.getpid(),
    }


def _load_state(root: Path) -> dict:
    p = root / STATE_FILE
    if not p.exists():
        return {}
    try:
        return json.loads(p.read_text())
    except json.JSONDecodeError as e:
        raise ValueError(f"{p} is corrupt ({e}); delete it to restart the generation plan") from e


def _save_state(root: Path, state: dict) -> None:
    p = root / STATE_FILE
    p.parent.mkdir(parents=True, exist_ok=True)
    tmp = p.with_suffix(".tmp")
    tmp.write_text(json.dumps(state, indent=1))
    os.replace(tmp, p)


def generate(cfg: GenerateConfig, *, progress: bool = True) -> dict:
    """Generate (or resume) the dataset described by ``cfg``; returns a summary with throughput numbers."""
    from echoarena import robots
    from echoarena.twin.env import TwinConfig

    emb = robots.get("panda")
    twin_cfg = TwinConfig(image_size=cfg.image_size)
    writer = DatasetWriter(
        cfg.out,
        fps=int(twin_cfg.control_hz),
        robot_type="panda",
        cameras=twin_cfg.cameras,
        image_size=cfg.image_size,
        state_names=emb.action_names,
        action_names=emb.action_names,
    )
    state = _load_state(cfg.out)
    tasks = [AGNOSTIC] if cfg.task_agnostic else list(cfg.tasks)
    workers = cfg.workers or os.cpu_count() or 1
    summary: dict = {"out": str(cfg.out), "workers": workers, "tasks": {}}
    ctx = mp.get_context("spawn")  # a fresh interpreter per worker: no inherited EGL contexts
    pool = ctx.Pool(workers) if workers > 1 else None
    t_wall = time.perf_counter()
    busy: dict[int, float] = {}
    view_frames = 0
    try:
        for task in tasks:
            st = state.get(task)
            if st is not None and st["key"] != cfg.key(task):
                raise ValueError(
                    f"{cfg.out} already holds a {task!r} generation with settings {st['key']}, not {cfg.key(task)}; "
                    "use a new --out folder or the same settings to resume"
                )
            st = st or {"key": cfg.key(task), "next_attempt": 0}
            # What is committed is read from the dataset itself, not from the state file, which a crash can leave
            # one episode behind: no attempt is ever committed twice.
            mine = [r for r in writer.episodes if r.get("twin_task") == task]
            st["accepted"] = {
                "success": sum(bool(r["success"]) for r in mine),
                "failure": sum(not r["success"] for r in mine),
                "all": len(mine),
            }
            st["next_attempt"] = max([st["next_attempt"]] + [int(r["attempt"]) + 1 for r in mine])
            quota = _quota(cfg)
            max_attempts = cfg.max_attempts_factor * cfg.episodes
            bar = _progress(total=cfg.episodes, initial=st["accepted"]["all"], desc=task, enabled=progress)
            pending: deque = deque()
            k = st["next_attempt"]
            window = 2 * workers
            while not _full(st["accepted"], quota):
                while len(pending) < window and k < max_attempts:
                    att = _Attempt(
                        task,
                        k,
                        cfg.seed + k,
                        _intends_success(k, 0.5 if cfg.success_ratio is None else cfg.success_ratio),
                        tuple(cfg.image_size),
                        cfg.task_agnostic,
                        cfg.recolour,
                        tuple(cfg.success_speeds),
                    )
                    pending.append(pool.apply_async(run_attempt, (att,)) if pool else _Ready(run_attempt(att)))
                    k += 1
                if not pending:
                    break
                r = pending.popleft().get()
                busy[r["pid"]] = busy.get(r["pid"], 0.0) + r["seconds"]
                view_frames += r["view_frames"]
                cls = "success" if r["episode"].extra["success"] else "failure"
                if cfg.task_agnostic or cfg.success_ratio is None or st["accepted"][cls] < quota[cls]:
                    writer.add_episode(r["episode"])
                    st["accepted"][cls] += 1
                    st["accepted"]["all"] += 1
                    bar.update(1)
                st["next_attempt"] = r["k"] + 1
                state[task] = st
                _save_state(cfg.out, state)
            bar.close()
            short = not _full(st["accepted"], quota)
            if short and not cfg.keep_short:
                raise RuntimeError(
                    f"task {task!r}: after {max_attempts} attempts only {st['accepted']} episodes were accepted "
                    f"(wanted {quota}); the experts rarely produce this outcome — change --success-ratio (or "
                    "--success-speeds), or pass --keep-short to keep what was accepted"
                )
            summary["tasks"][task] = dict(st["accepted"], attempts=st["next_attempt"])
            if short:
                summary["tasks"][task]["short_of"] = {k: max(0, v - st["accepted"][k]) for k, v in quota.items()}
                print(
                    f"warning: task {task!r}: after {max_attempts} attempts only {st['accepted']} episodes were "
                    f"accepted (wanted {quota}); kept (--keep-short)",
                    file=sys.stderr,
                )
    finally:
        if pool:
            pool.close()
            pool.join()
    wall = time.perf_counter() - t_wall
    summary.update(
        episodes_in_dataset=writer.num_episodes,
        wall_seconds=round(wall, 2),
        view_frames_rendered=view_frames,
        view_frames_per_second_total=round(view_frames / wall, 1) if wall > 0 and view_frames else None,
        view_frames_per_second_per_process=round(view_frames / sum(busy.values()), 1) if busy else None,
    )
    return summary


def _quota(cfg: GenerateConfig) -> dict:
    if cfg.task_agnostic or cfg.success_ratio is None:
        return {"all": cfg.episodes}
    s = int(round(cfg.episodes * cfg.success_ratio))
    return {"success": s, "failure": cfg.episodes - s, "all": cfg.episodes}


def _full(accepted: dict, quota: dict) -> bool:
    return all(accepted[k] >= v for k, v in quota.items())


class _Ready:
    def __init__(self, value):
        self.value = value

    def get(self):
        return self.value


def _progress(total: int, initial: int, desc: str, enabled: bool):
    from tqdm import tqdm

    return tqdm(total=total, initial=initial, desc=desc, unit="ep", disable=not enabled, dynamic_ncols=True)

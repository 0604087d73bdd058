"""``echoarena leaderboard --config FILE``: policies × tasks × world models × seeds, judged, ranked, compared.

The job a lab runs every night. Ground truth comes from the twin (``twin_episodes`` per policy and task, simulator
judge) or from measured rates in a file (``ground_truth``: a lab's real-robot evaluations); each world model runs
``episodes`` per policy and task (12, as in EchoArena's) from the *same* initial scenes (seeds ``seed + k``), so every
world-model episode has a twin twin and A/B pairs share their scene. World-model episodes are judged from their frames
by the frame judge (``echoarena/judge/``), which may abstain; a human label
in the store overrides it.

With ``scenes`` (a dataset of held-out episodes: a lab's own robot and scenes, no twin), the world-model episodes
start from those episodes instead (``echoarena.scenes``: first frames, first state, the task text as the instruction
and the task, ``episode_steps`` long), one per policy and scene; there is no twin ground truth (``ground_truth``
can give measured rates) and no twin judge: only the ``judge`` the config names decides them, else they are
recorded as undecided. ``camera_map`` gives a dataset camera or a policy's view name the model's view.

Work is cut into units — one twin episode, or a batch of world-model episodes of one task stepped together through
one DiT forward per round — and run on a local process pool (the default), Ray, or in this process. Every finished
episode is appended to ``OUT/episodes.jsonl`` and indexed in ``OUT/index.sqlite`` at once, so an interrupted run
resumes without repeating an episode. Each episode's MCAP file is in ``OUT/mcap``. The report (``results.json``,
``report.md``, ``report.html``) is rebuilt from those rows at the end (``echoarena/leaderboard_report.py``).
"""

from __future__ import annotations

import hashlib
import json
import multiprocessing as mp
import os
import shutil
import time
import tomllib
from collections.abc import Callable, Iterator
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path

from echoarena.twin.tasks import TASKS
from echoarena.wm.detail_carry import DEFAULT_DETAIL_CARRY, check_detail_carry

__all__ = ["WorldModelEntry", "LeaderboardConfig", "run_leaderboard", "load_rows", "plan"]


@dataclass
class WorldModelEntry:
    """A world model to rank policies in: a local folder (``path``; None = the shipped model) or a service URL."""

    id: str
    path: str | None = None
    url: str | None = None
    api_key_env: str = "ECHOARENA_API_KEY"  # where the key for ``url`` is read from

    def __post_init__(self) -> None:
        if not self.id or any(c in self.id for c in "/\\: "):
            raise ValueError(f"world_models.id {self.id!r}: use a short name without / \\ : or spaces")
        if self.path and self.url:
            raise ValueError(f"world_models[{self.id}]: give a path or a url, not both")


@dataclass
class LeaderboardConfig:
    name: str = "default"
    policies: list[str] | str = "all"  # reference policy names, or "all"
    tasks: list[str] | str = "all"
    episodes: int = 12  # per (policy, task) in each world model
    twin_episodes: int = 50  # ground truth per (policy, task); 0 runs no ground truth
    seed: int = 200_000
    world_models: list[WorldModelEntry] = field(default_factory=lambda: [WorldModelEntry("joint")])
    judge: str | None = None  # frame judge folder (None = the shipped one)
    steps: int = 1
    sampler: str = "ddim"
    batch: int = 16  # world-model episodes stepped together
    backend: str = "process"  # process | ray | inline
    workers: int = max(1, (os.cpu_count() or 2))
    bootstrap: int = 2000
    mcap: bool = True
    # Render (twin) / decode (world model) only every k-th frame plus those the policies and the judge read: the
    # results are identical to 1 (see arena.run_episodes), the MCAP logs' images are at control rate / k.
    frame_every: int = 3
    compile: bool = False  # torch.compile the DiT in each worker (compiles once, then faster forwards: BENCHMARKS.md)
    # "bf16": the world models' DiT and codec in bfloat16 under CPU autocast (about 2x on a CPU with AMX; frames within
    # bfloat16's rounding of float32's, echoarena.wm.precision): a setting, as a run's rows must share it. "auto":
    # bf16 on a CPU with AMX, fp32 elsewhere, resolved when the config is read.
    precision: str = "fp32"
    # Decoded frames keep the first observation's detail where they have not changed from it (0: off; the threshold,
    # echoarena.wm.detail_carry): a setting, as a run's rows must share it
    detail_carry: float = DEFAULT_DETAIL_CARRY
    # What a reprojecting model's wrist warp samples each round (WorldModel.with_reproject_from): "round", its
    # conditioning latent as in training, or "first", the episode's real first observation: a setting, as a run's rows
    # must share it
    reproject_from: str = "round"
    # Measured success per policy and task (a CSV or JSON file, ``echoarena.ground_truth``) as the ground truth in
    # place of the twin: a lab's real-robot evaluations. Then twin_episodes must be 0.
    ground_truth: str | None = None
    # A dataset whose (held-out) episodes are the world-model episodes' scenes, in place of the twin's: a lab's own
    # robot and scenes. ``scene_episodes``: how many (the first N) or which episode indices; None: the first
    # ``episodes``. Each policy runs every scene once per world model, ``episode_steps`` long; the scenes' task texts
    # are the tasks.
    scenes: str | None = None
    scene_episodes: int | list[int] | None = None
    episode_steps: int | None = None
    # {name: model view}: a dataset camera or a policy's view name (openpi's base_0_rgb, LeRobot's
    # observation.images.front) that stands for one of the world model's views.
    camera_map: dict[str, str] = field(default_factory=dict)

    def __post_init__(self) -> None:
        from policies import registry

        if self.policies == "all":
            self.policies = registry.names()
        scene_tasks = self._scene_tasks() if self.scenes else None
        if self.tasks == "all":
            self.tasks = sorted(set(scene_tasks.values())) if scene_tasks is not None else list(TASKS)
        if isinstance(self.policies, str) or isinstance(self.tasks, str):
            raise ValueError('policies and tasks are lists of names, or "all"')
        for p in self.policies:
            try:
                registry.get(p)
            except ValueError as e:
                raise ValueError(f"policies: {e}") from None
        for t in self.tasks:
            if scene_tasks is not None and t not in scene_tasks.values():
                have = sorted(set(scene_tasks.values()))
                raise ValueError(f"tasks: {t!r} is no scene's task; the scenes of {self.scenes} have {have}")
            if scene_tasks is None and t not in TASKS:
                raise ValueError(f"tasks: {t!r} is unknown; the twin tasks are {sorted(TASKS)}")
        from echoarena.scenes import parse_camera_map

        self.camera_map = parse_camera_map(self.camera_map)
        if len(set(self.policies)) < 2:
            raise ValueError("policies: a leaderboard needs at least two distinct policies")
        self.world_models = [w if isinstance(w, WorldModelEntry) else WorldModelEntry(**w) for w in self.world_models]
        ids = [w.id for w in self.world_models]
        if len(set(ids)) != len(ids) or "twin" in ids:
            raise ValueError(f"world_models: ids must be unique and not 'twin', got {ids}")
        for name in ("episodes", "twin_episodes", "batch", "steps", "frame_every"):
            if getattr(self, name) < (0 if name in ("episodes", "twin_episodes") else 1):
                raise ValueError(f"{name} must be {'≥ 0' if 'episodes' in name else '≥ 1'}, got {getattr(self, name)}")
        if self.backend not in ("process", "ray", "inline"):
            raise ValueError(f"backend {self.backend!r}: choose process, ray or inline")
        if self.workers < 1:
            raise ValueError(f"workers must be ≥ 1, got {self.workers}")
        if self.ground_truth is not None:
            from echoarena.ground_truth import load_ground_truth

            if self.twin_episodes:
                raise ValueError(
                    f"twin_episodes: the ground truth comes from {self.ground_truth}; set twin_episodes = 0 (the twin "
                    "is not run beside measured rates)"
                )
            load_ground_truth(self.ground_truth, list(self.policies), list(self.tasks))  # refused now, not at the end
        if self.scenes:
            if self.twin_episodes:
                raise ValueError(
                    f"twin_episodes: the scenes come from {self.scenes}, which the twin cannot play; set "
                    "twin_episodes = 0 (ground_truth can give measured rates)"
                )
            if self.episode_steps is None or self.episode_steps < 1:
                raise ValueError("episode_steps: give how many control steps a scene's episode runs (≥ 1)")
            remote = [w.id for w in self.world_models if w.url]
            if remote:
                raise ValueError(f"world_models {remote}: episodes from dataset scenes need a local world model (path)")
        elif self.scene_episodes is not None or self.episode_steps is not None:
            raise ValueError(
                "scene_episodes, episode_steps: only with scenes = DATASET (a twin task's length is fixed)"
            )
        from echoarena.wm.precision import resolve_precision

        remote = [w.id for w in self.world_models if w.url]
        # "auto": bf16 where the CPU has AMX, else fp32 (served models compute as their service was started: fp32
        # here); the config then holds what it resolved to, which the run's stored settings record and compare
        auto = self.precision == "auto"
        self.precision = "fp32" if auto and remote else resolve_precision(self.precision)
        self.detail_carry = check_detail_carry(self.detail_carry)
        from echoarena.wm.world_model import REPROJECT_FROM

        if self.reproject_from not in REPROJECT_FROM:
            raise ValueError(f"reproject_from {self.reproject_from!r}: choose one of {', '.join(REPROJECT_FROM)}")
        if self.precision != "fp32" and remote:
            raise ValueError(
                f"precision: {self.precision!r} applies to local world models; {remote} run in a service, which "
                'computes as it was started (echoarena serve); leave precision = "fp32" or use local paths'
            )

    def _scene_tasks(self) -> dict[int, str]:
        """{scene episode index: its task text} of the chosen scenes, from the dataset's metadata."""
        from echoarena.data.lerobot_v3 import LeRobotV3Dataset
        from echoarena.scenes import parse_scene_episodes

        ds = LeRobotV3Dataset(self.scenes)
        chosen = parse_scene_episodes(self.scene_episodes, self.episodes)
        index = list(range(chosen)) if isinstance(chosen, int) else chosen
        bad = [e for e in index if not 0 <= e < len(ds)]
        if bad or not index:
            raise ValueError(f"scene_episodes: {chosen} — {self.scenes} has episodes 0 to {len(ds) - 1}")
        return {e: str((ds.episodes[e].get("tasks") or [""])[0]) for e in index}

    def scene_plan(self) -> dict[str, list[int]]:
        """{task: its scene episode indices} for this config's tasks (empty without scenes)."""
        if not self.scenes:
            return {}
        out: dict[str, list[int]] = {t: [] for t in self.tasks}
        for e, t in self._scene_tasks().items():
            if t in out:
                out[t].append(e)
        return out

    @classmethod
    def from_file(cls, path: str | Path) -> LeaderboardConfig:
        """A TOML (or JSON) file with these fields; unknown fields are refused by name."""
        path = Path(path)
        if not path.is_file():
            raise FileNotFoundError(f"--config {path}: no such file")
        text = path.read_text()
        try:
            raw = json.loads(text) if path.suffix == ".json" else tomllib.loads(text)
        except (json.JSONDecodeError, tomllib.TOMLDecodeError) as e:
            raise ValueError(
                f"--config {path}: not valid {'JSON' if path.suffix == '.json' else 'TOML'}: {e}"
            ) from None
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(raw) - known)
        if unknown:
            raise ValueError(f"--config {path}: unknown field(s) {unknown}; the fields are {sorted(known)}")
        wm_known = {f.name for f in fields(WorldModelEntry)}
        for w in raw.get("world_models", []):
            bad = sorted(set(w) - wm_known)
            if bad:
                raise ValueError(
                    f"--config {path}: world_models entry has unknown field(s) {bad}; use {sorted(wm_known)}"
                )
        for key in ("ground_truth", "scenes"):  # relative to the config file
            if isinstance(raw.get(key), str) and not Path(raw[key]).is_absolute():
                raw[key] = str(path.parent / raw[key])
        return cls(**raw)

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_stored(cls, d: dict) -> LeaderboardConfig:
        """The config a run folder stored (``config.json``, ``results.json``'s ``config``); a run from before a
        setting existed ran without it (frames decoded as they are), not with today's default."""
        return cls(**{"detail_carry": 0.0, **d})


# -- planning ------------------------------------------------------------------------------------------------------
def _key(row: dict) -> tuple:
    return (row["env"], row["policy"], row["task"], int(row["seed"]))


def plan(cfg: LeaderboardConfig, done: set[tuple]) -> list[dict]:
    """The units still to run: each a dict the worker understands (plain data, so any backend can ship it)."""
    if cfg.scenes:
        return _plan_scenes(cfg, done)
    units = []
    for task in cfg.tasks:
        for policy in cfg.policies:
            for k in range(cfg.twin_episodes):
                if ("twin", policy, task, cfg.seed + k) not in done:
                    units.append({"env": "twin", "specs": [(policy, task, cfg.seed + k)]})
        for wm in cfg.world_models:
            todo = [
                (p, task, cfg.seed + k)
                for k in range(cfg.episodes)
                for p in cfg.policies
                if (wm.id, p, task, cfg.seed + k) not in done
            ]
            for b in range(0, len(todo), cfg.batch):
                units.append({"env": wm.id, "wm": asdict(wm), "specs": todo[b : b + cfg.batch]})
    return units


def _plan_scenes(cfg: LeaderboardConfig, done: set[tuple]) -> list[dict]:
    """World-model units over the dataset scenes: each policy once per scene, its noise seeded by ``seed`` + the
    scene's episode index (so the row key names the scene); specs are (policy, task, seed, scene)."""
    units = []
    for task, scenes in cfg.scene_plan().items():
        for wm in cfg.world_models:
            todo = [
                (p, task, cfg.seed + e, e)
                for e in scenes
                for p in cfg.policies
                if (wm.id, p, task, cfg.seed + e) not in done
            ]
            for b in range(0, len(todo), cfg.batch):
                units.append({"env": wm.id, "wm": asdict(wm), "specs": todo[b : b + cfg.batch]})
    return units


# -- the worker ----------------------------------------------------------------------------------------------------
_CACHE: dict[str, object] = {}


def _world_env(
    entry: dict,
    steps: int,
    sampler: str,
    compile_dit: bool = False,
    scenes: dict | None = None,
    precision: str = "fp32",
    detail_carry: float = DEFAULT_DETAIL_CARRY,
    reproject_from: str = "round",
):
    """The world model of ``entry`` as an environment, loaded once per worker; ``scenes`` ({root, episodes,
    camera_map}) gives it a dataset's scenes."""
    from echoarena.arena import WorldModelEnvironment
    from echoarena.scenes import SceneSet

    def scene_set(wm) -> SceneSet:
        return SceneSet(scenes["root"], scenes["episodes"], wm.cameras, wm.image_size, wm.embodiment, scenes["map"])

    # per process: the same id may come back with other weights or another precision in a later leaderboard
    key = (
        f"wm:{entry['id']}:{entry.get('path') or entry.get('url')}:{precision}:{detail_carry}:{reproject_from}:"
        f"{compile_dit}"
    )
    if key not in _CACHE:
        if entry.get("url"):
            from echoarena.remote import HTTPEnvironment
            from echoarena_client import ArenaClient

            api_key = os.environ.get(entry.get("api_key_env") or "ECHOARENA_API_KEY")
            if not api_key:
                raise ValueError(f"world model {entry['id']}: set ${entry.get('api_key_env')} to the service's API key")
            env = HTTPEnvironment(ArenaClient(entry["url"], api_key))
            if env.detail_carry != detail_carry:  # the service decodes as it was started: the run must say so
                raise ValueError(
                    f"world model {entry['id']}: {entry['url']} decodes with detail carry {env.detail_carry:g} (its "
                    f"`serve --detail-carry`), this leaderboard's detail_carry is {detail_carry:g}: set detail_carry "
                    f"= {env.detail_carry:g}, or serve the model with --detail-carry {detail_carry:g}"
                )
            if env.reproject_from != reproject_from:  # the service's model warps as it was started
                raise ValueError(
                    f"world model {entry['id']}: {entry['url']} warps from {env.reproject_from!r} (its `serve "
                    f"--reproject-from`), this leaderboard's reproject_from is {reproject_from!r}: set reproject_from "
                    f"= {env.reproject_from!r}, or serve the model with --reproject-from {reproject_from}"
                )
            _CACHE[key] = env
        else:
            _CACHE[key] = WorldModelEnvironment.from_pretrained(
                entry.get("path"),
                steps,
                sampler,
                compile_dit,
                scenes=scene_set if scenes else None,
                precision=precision,
                detail_carry=detail_carry,
            )
            if reproject_from != "round":
                _CACHE[key].wm.with_reproject_from(reproject_from)
    return _CACHE[key]


def _judge(path: str | None):
    """The frame judge in ``path`` (None: the shipped one), loaded once per process, path and version: one process
    may run leaderboards with different (or retrained) judges one after another."""
    from echoarena.judge import default_judge_path
    from echoarena.judge.ensemble import ENSEMBLE_FILE, JudgeEnsemble, load_judge
    from echoarena.judge.geometric import GEOMETRIC_FILE

    folder = Path(path or default_judge_path()).resolve()
    files = [folder / "config.json", folder / ENSEMBLE_FILE, folder / GEOMETRIC_FILE]
    if files[1].is_file():  # an ensemble: a retrained member is a new judge too
        files += [m / "config.json" for m in JudgeEnsemble.member_paths(folder)]
    key = f"judge:{folder}:" + ":".join(str(f.stat().st_mtime_ns if f.is_file() else 0) for f in files)
    if key not in _CACHE:
        _CACHE[key] = load_judge(path or default_judge_path())
    return _CACHE[key]


def _check_judge_tasks(cfg: LeaderboardConfig, tasks: set[str]) -> None:
    """Refuse, before any episode runs, world-model episodes of a task the judge was not trained on: it would
    fail mid-run (or, worse, guess from an untrained task embedding)."""
    known = list(_judge(cfg.judge).tasks)
    unknown = sorted(set(tasks) - set(known))
    if unknown:
        raise ValueError(
            f"tasks {unknown}: the judge {cfg.judge or 'shipped with EchoArena'} was trained on {known}; train one "
            "on episodes of these tasks (`echoarena train-judge`) and set judge = PATH"
        )


def _check_judge_views(cfg: LeaderboardConfig, envs: set[str]) -> None:
    """Refuse, before any episode runs, a local world model whose views the judge cannot read (other cameras or
    another image size: a judge trained on another framing), rather than fail when its first batch is judged."""
    judge = _judge(cfg.judge)
    size = tuple(judge.image_size)
    for wm in cfg.world_models:
        if wm.id not in envs or wm.url:
            continue  # a service's views are checked when its frames arrive
        from echoarena.wm.model_files import model_folder

        folder = model_folder(wm.path)  # None: the shipped model
        meta_path = folder / "echoarena.json"
        if not meta_path.is_file():
            continue  # no model there: the world-model loader refuses it by name
        meta = json.loads(meta_path.read_text())
        theirs = tuple(int(x) for x in meta["image_size"])
        missing = [c for c in judge.cameras if c not in meta["cameras"]]
        if theirs != size or missing:
            raise ValueError(
                f"world_models[{wm.id}]: {folder} renders {meta['cameras']} at {theirs[0]}x{theirs[1]}; the judge "
                f"{cfg.judge or 'shipped with EchoArena'} reads {judge.cameras} at {size[0]}x{size[1]}; train a "
                "judge on this model's framing (`echoarena train-judge --world-model …`) and set judge = PATH"
            )


def run_unit(unit: dict, ctx: dict) -> list[dict]:
    """Run one unit's episodes; write their MCAP files; return one result row per episode."""
    os.environ.setdefault("MUJOCO_GL", "egl")
    from echoarena.arena import EpisodeSpec, TwinEnvironment, run_episodes
    from echoarena.episode_recorder import EpisodeRecorder
    from echoarena.twin.tasks import get_task
    from echoarena.wm.metrics_image import first_last_object_pixels
    from policies import registry

    t0 = time.perf_counter()
    scenes = ctx.get("scenes")
    if scenes:  # (policy, task, seed, scene): a dataset scene's episode, as long as the config says
        specs = [EpisodeSpec(t, seed, p, scene=e, length=ctx["episode_steps"]) for p, t, seed, e in unit["specs"]]
    else:
        specs = [EpisodeSpec(task, seed, policy) for policy, task, seed in unit["specs"]]
    twin = unit["env"] == "twin"
    if twin:
        from echoarena.twin.env import TwinConfig

        size = ctx.get("twin_image_size")
        env = TwinEnvironment(TwinConfig(image_size=tuple(size)) if size else None)
    else:
        env = _world_env(
            unit["wm"],
            ctx["steps"],
            ctx["sampler"],
            ctx.get("compile", False),
            scenes,
            ctx.get("precision", "fp32"),
            ctx.get("detail_carry", DEFAULT_DETAIL_CARRY),
            ctx.get("reproject_from", "round"),
        )
    recorder = (
        EpisodeRecorder(
            Path(ctx["out"]) / "mcap",
            env.embodiment,
            configs={"leaderboard": ctx["config"]},
            extra_meta={"leaderboard": ctx["name"], "world_model": unit["env"]},
            env_name="twin" if twin else f"wm:{unit['env']}",  # by the config's id: one file per world model
        )
        if ctx["mcap"]
        else None
    )
    # A dataset scene has no twin behind it: only a judge the config names decides it (never the twin's by default)
    judge = None if twin or (scenes and not ctx["judge"]) else _judge(ctx["judge"])
    recs = run_episodes(
        env,
        specs,
        lambda s: registry.make(s.policy, s.seed, env.embodiment),
        observers=[recorder] if recorder else [],
        frame_every=ctx.get("frame_every", 1),
        keep_steps=None if judge is None else judge.steps_read,
        camera_map=ctx.get("camera_map") or {},
    )
    verdicts: list[dict | None] = [None] * len(recs)
    if judge is not None:
        live = [i for i, r in enumerate(recs) if r.steps]
        for i, v in zip(
            live, judge.judge([(recs[i].frames, recs[i].spec.task, recs[i].commands) for i in live]), strict=True
        ):
            verdicts[i] = v
    paths = recorder.finish(recs, verdicts) if recorder else [None] * len(recs)

    def visible(rec) -> dict[str, list[int]]:
        if rec.spec.scene is not None:  # the twin's object colours mean nothing in another scene
            return {}
        views = {c: (f[0], f[-1]) for c, f in rec.frames.items() if f[0] is not None and f[-1] is not None}
        return first_last_object_pixels(views, get_task(rec.spec.task).objects) if rec.steps else {}

    wall = (time.perf_counter() - t0) / max(len(recs), 1)
    rows = []
    for rec, verdict, path in zip(recs, verdicts, paths, strict=True):
        if twin:
            success, partial, unsure = bool(rec.outcome["success"]), rec.outcome["partial_credit"], False
        elif rec.failure and not rec.steps:
            success, partial, unsure = False, 0.0, False  # the policy failed before acting: a failure, not a judgement
        elif verdict is None:  # a dataset scene and no judge named: undecided, counted both ways in the report
            success, partial, unsure = None, None, True
        else:
            success, partial, unsure = verdict["success"], verdict["partial_credit"], verdict["unsure"]
        if rec.failure and success:
            success = False  # an episode cut short by a policy error is not a success, whatever the frames say
        rows.append(
            rec.summary()
            | {
                "env": unit["env"],  # the config's world-model id
                "success": success,
                "partial_credit": partial,
                "unsure": unsure,
                "judge": verdict,
                "truth": rec.outcome if twin else None,
                "object_pixels": visible(rec),
                "mcap": None if path is None else str(Path(path).relative_to(ctx["out"])),
                "wall_s": round(wall, 3),
            }
        )
    return rows


def _inline(units: list[dict], ctx: dict) -> Iterator[list[dict]]:
    for u in units:
        yield run_unit(u, ctx)


def _pool_worker(args: tuple[dict, dict]) -> list[dict]:
    return run_unit(*args)


def _process_pool(units: list[dict], ctx: dict, workers: int) -> Iterator[list[dict]]:
    # Each worker loads each world model once and keeps it; torch gets 1 thread per worker so workers don't fight.
    with mp.get_context("spawn").Pool(workers, initializer=_init_worker, initargs=(os.getpid(),)) as pool:
        yield from pool.imap_unordered(_pool_worker, [(u, ctx) for u in units], chunksize=1)


def _init_worker(parent_pid: int) -> None:
    """A worker dies with the job that started it: Linux sends it SIGKILL when its parent goes (however the parent
    dies, kill -9 included), so an orphan never goes on writing episode files a rerun will write again."""
    import torch

    torch.set_num_threads(1)
    die_with_parent(parent_pid)


def die_with_parent(parent_pid: int) -> None:
    """``prctl(PR_SET_PDEATHSIG, SIGKILL)`` on Linux (elsewhere nothing); exits at once if the parent is gone."""
    import signal
    import sys

    if sys.platform.startswith("linux"):
        import ctypes

        libc = ctypes.CDLL(None, use_errno=True)
        PR_SET_PDEATHSIG = 1
        libc.prctl(PR_SET_PDEATHSIG, int(signal.SIGKILL), 0, 0, 0)
    if os.getppid() != parent_pid:  # the parent died before the signal was armed
        os._exit(1)


def _ray(units: list[dict], ctx: dict, workers: int) -> Iterator[list[dict]]:
    try:
        import ray
    except ImportError:
        raise RuntimeError("backend 'ray' needs Ray: pip install 'echoarena[ray]' (or ray)") from None
    started = not ray.is_initialized()
    if started:
        ray.init(
            address=os.environ.get("RAY_ADDRESS"),
            num_cpus=None if os.environ.get("RAY_ADDRESS") else workers,
            include_dashboard=False,
            log_to_driver=False,
        )
    remote = ray.remote(num_cpus=1)(_pool_worker)
    try:
        pending = [remote.remote((u, ctx)) for u in units]
        while pending:
            ready, pending = ray.wait(pending, num_returns=1)
            yield ray.get(ready[0])
    finally:
        if started:
            ray.shutdown()


# -- the job -------------------------------------------------------------------------------------------------------
def load_rows(out: str | Path) -> list[dict]:
    path = Path(out) / "episodes.jsonl"
    if not path.is_file():
        return []
    rows = {}
    text = path.read_text()
    lines = text.splitlines()
    if lines and not text.endswith("\n"):
        lines = lines[:-1]  # a row cut off mid-line (the job killed while writing) is not a finished episode
    for line in lines:
        if line.strip():
            r = json.loads(line)
            rows[_key(r)] = r  # the last line of an episode wins (a relabel appends)
    return list(rows.values())


def _outcome(row: dict) -> tuple:
    """What an episode ended with: success, length and the rubric's partial credit (rounded: a row read back from JSON
    and one computed again may differ in the last bit)."""
    credit = row.get("partial_credit")
    return bool(row["success"]), row["steps"], None if credit is None else round(float(credit), 6)


def rerecorded_rows(
    rows: list[dict], run: Path, sources: list[Path], shown: Callable[[str], str] = str
) -> tuple[list[dict], str]:
    """Rows whose MCAP file is not here (a run carried to another machine as its rows: its twin episodes) take the
    file of the same episode in a run that recorded it again — same env, policy, task and seed — where that
    episode's outcome (success, steps, partial credit) is the row's. The twin is deterministic from its seed on one
    machine, but not bit for bit across CPUs (MuJoCo's contacts and the learned policies' float arithmetic): on
    another machine a few contact-heavy episodes end otherwise, and such a file is another episode, so it is not
    used. Returns the rows (copies, where a file was taken: its path relative to ``run``) and the sentence saying how
    many were (``shown`` writes a source's path in it)."""
    if not sources:
        return rows, ""
    found: dict[tuple, tuple[Path, dict]] = {}
    for s in sources:
        for r in load_rows(s):
            if r.get("mcap") and (s / r["mcap"]).is_file():
                found.setdefault(_key(r), (s, r))
    out, taken, differ = [], 0, 0
    for r in rows:
        hit = found.get(_key(r)) if not (r.get("mcap") and (run / r["mcap"]).is_file()) else None
        if hit is None:
            out.append(r)
            continue
        s, again = hit
        if _outcome(again) != _outcome(r):
            differ += 1
            out.append(r)
            continue
        out.append(dict(r, mcap=os.path.relpath(s / again["mcap"], run)))
        taken += 1
    if not taken and not differ:
        return rows, ""
    names = ", ".join(f"`{shown(str(s))}`" for s in sources)
    return out, (
        f"{taken} episode(s) whose MCAP files this run does not hold here are read from the same episodes recorded "
        f"again in {names} (same scene seed, the same outcome and length)"
        + (f"; {differ} recorded again with another outcome are not used" if differ else "")
        + "."
    )


def _drop_torn_row(path: Path) -> None:
    """Cut off a last row the job was killed while writing, so the next row starts on its own line and that episode
    runs again (``load_rows`` already ignores it); every whole row stays as it was."""
    if not path.is_file() or path.stat().st_size == 0:
        return
    data = path.read_bytes()
    if data.endswith(b"\n"):
        return
    keep = data.rfind(b"\n") + 1
    with path.open("r+b") as f:
        f.truncate(keep)
    print(f"{path}: dropped a cut-off last row ({len(data) - keep} bytes); that episode runs again", flush=True)


# Files in a model folder that report on the model rather than define it: rewritten by later commands (a card's
# metrics, a fidelity or judge-agreement report), so they must not change the model's id.
REPORT_FILES = frozenset({"README.md", "fidelity.json", "fidelity.png", "fidelity-frames.jpg", "judge_eval.json"})


def model_digest(folder: Path) -> str:
    """A content hash of everything that defines a model folder's behaviour: the weights and the configs beside them
    (a policy's normalisation statistics, a scheduler, a world model's interface), each under its relative path."""
    h = hashlib.sha256()
    for f in sorted(p for p in folder.rglob("*") if p.is_file() and p.name not in REPORT_FILES):
        h.update(f.relative_to(folder).as_posix().encode() + b"\0")
        h.update(f.read_bytes())
    return h.hexdigest()[:16]


def _model_ids(cfg: LeaderboardConfig) -> dict[str, str]:
    """A content hash of every model, so a report names exactly which weights produced it."""
    from echoarena.judge import default_judge_path
    from echoarena.judge.ensemble import judge_digest
    from echoarena.provenance import shown_path
    from echoarena.wm.world_model import model_folder

    ids = {}
    for w in cfg.world_models:
        if w.url:
            ids[w.id] = w.url
        else:
            p = model_folder(w.path)
            ids[w.id] = f"{shown_path(p)} sha256:{model_digest(p)}" if p.is_dir() else str(p)
    if cfg.scenes and not cfg.judge:
        ids["judge"] = "none: dataset scenes with no judge named are undecided"
    else:
        j = Path(cfg.judge) if cfg.judge else default_judge_path()
        ids["judge"] = f"{shown_path(j)} sha256:{judge_digest(j)}" if j.is_dir() else str(j)
    from policies import registry

    for name in cfg.policies:
        folder = registry.get(name).folder
        if folder is not None:
            ids[f"policy {name}"] = f"{shown_path(folder)} sha256:{model_digest(folder)}"
    return ids


def twin_image_size(cfg: LeaderboardConfig) -> list[int] | None:
    """The image size the ground-truth twin renders at: that of the run's world models, where the local ones agree
    (so a policy sees the same resolution in the twin and in each arena), else the twin's default."""
    from echoarena.wm.world_model import model_folder

    sizes = set()
    for w in cfg.world_models:
        meta = model_folder(w.path) / "echoarena.json" if not w.url else None
        if meta is not None and meta.is_file():
            sizes.add(tuple(json.loads(meta.read_text())["image_size"]))
    return list(sizes.pop()) if len(sizes) == 1 else None


def _check_same_models(out: Path, ids: dict[str, str], arena_rows: bool = True) -> dict[str, str]:
    """A finished episode is never run again, so its row must still mean what it says: refuse to resume when a
    world model, the judge or a learned policy now has other weights under the same name (a retrained checkpoint
    copied over the old one), and record the ids of whatever is new. The judge reads world-model episodes only: a
    folder of twin rows alone (``arena_rows`` false) takes a retrained judge."""
    path = out / "model_ids.json"
    old = json.loads(path.read_text()) if path.is_file() else {}
    changed = sorted(k for k in ids if k in old and _sha(old[k]) != _sha(ids[k]) and (arena_rows or k != "judge"))
    if changed:
        lines = "; ".join(f"{k}: {old[k]} → {ids[k]}" for k in changed)
        raise ValueError(
            f"{out} holds episodes made with other weights ({lines}); use a new --out, or give the new weights a "
            "new name (a world model id, a policy folder name) so both can be ranked"
        )
    merged = {**old, **ids}
    path.write_text(json.dumps(merged, indent=1))
    return merged


SUPERSEDED = "superseded"  # OUT/superseded/STAMP/: rows set aside by --rerun-changed, with their MCAP files and ids


def _stale(row: dict, changed: list[str]) -> bool:
    """Whether a row was made by one of the ``changed`` model ids: a world model's id names its arena's rows, a
    policy's (``policy NAME``) that policy's rows in every env, the judge's every arena row (it judged them)."""
    for k in changed:
        if k == "judge" and row["env"] != "twin":
            return True
        if k.startswith("policy ") and row["policy"] == k[len("policy ") :]:
            return True
        if row["env"] == k:
            return True
    return False


def set_aside_changed(out: Path, ids: dict[str, str]) -> list[str]:
    """The rows made by models whose weights changed since they ran (a retrained world model copied over the old
    one), moved out of the run so that they run again — and the rest kept, which is the point: the headline's
    ground truth and its other arenas need not run again when one arena's model is replaced. Nothing is deleted: the
    rows (every line of them, relabels included), their MCAP files and the old ids go to
    ``OUT/superseded/STAMP/``, then ``episodes.jsonl`` is rewritten without them (a temporary file renamed over it,
    so a kill leaves either file whole). Returns the changed ids' names."""
    path = out / "model_ids.json"
    old = json.loads(path.read_text()) if path.is_file() else {}
    changed = sorted(k for k in ids if k in old and _sha(old[k]) != _sha(ids[k]))
    if not changed:
        return []
    rows_path = out / "episodes.jsonl"
    _drop_torn_row(rows_path)
    lines = rows_path.read_text().splitlines(keepends=True) if rows_path.is_file() else []
    stale = {i for i, ln in enumerate(lines) if ln.strip() and _stale(json.loads(ln), changed)}
    gone = [lines[i] for i in sorted(stale)]
    stamp = time.strftime("%Y%m%dT%H%M%S")
    dest = out / SUPERSEDED / stamp
    dest.mkdir(parents=True, exist_ok=False)
    (dest / "model_ids.json").write_text(json.dumps({k: old[k] for k in changed}, indent=1))
    (dest / "episodes.jsonl").write_text("".join(gone))
    from storage import EpisodeIndex

    index = EpisodeIndex(out / "index.sqlite") if (out / "index.sqlite").is_file() else None
    for r in {_key(r): r for r in map(json.loads, gone)}.values():
        moved = None
        if r.get("mcap") and (out / r["mcap"]).is_file():
            moved = dest / r["mcap"]
            moved.parent.mkdir(parents=True, exist_ok=True)
            shutil.move(out / r["mcap"], moved)
        if index is not None and r.get("episode_id"):
            ep = index.get(r["episode_id"])
            if ep is not None:  # the store keeps the episode, at its file's new place, marked as set aside (a
                # carried row's id is another machine's store's)
                extra = dict(ep.get("extra") or {}, superseded=stamp)
                index.update_episode(r["episode_id"], path=moved, extra=extra)
    tmp = rows_path.with_suffix(".jsonl.tmp")
    tmp.write_text("".join(ln for i, ln in enumerate(lines) if i not in stale))
    os.replace(tmp, rows_path)
    path.write_text(json.dumps({k: v for k, v in old.items() if k not in changed}, indent=1))
    return changed


def _sha(model_id: str) -> str:
    """The content hash of a model id (``PATH sha256:HASH``); the whole id where there is none (a URL)."""
    return model_id.rsplit(" sha256:", 1)[-1]


def _check_same_setting(old: dict, new: dict, out: Path, arena_rows: bool = True) -> None:
    """Resuming must not mix episodes of two settings. World models may be added (the twin rows stay valid) and
    policies, tasks or episode counts may change; anything that changes what an existing row means may not.

    The sampler, its steps, the judge, the precision and the detail carry shape world-model episodes only: a folder
    holding twin rows alone (``arena_rows`` false: the headline's ground truth run first on its own) may go on under
    any of them."""
    keys = ("seed", "scenes", "episode_steps", "camera_map")
    if arena_rows:
        keys += ("steps", "sampler", "judge", "precision", "detail_carry", "reproject_from")
    # a run from before a setting existed ran as that setting's "off": fp32, frames decoded as they are
    defaults = {"precision": "fp32", "detail_carry": 0.0, "reproject_from": "round"}

    def value(d: dict, k: str):
        return d.get(k, defaults.get(k)) or None

    changed = sorted(k for k in keys if value(old, k) != value(new, k))
    old_wm = {w["id"]: w for w in old.get("world_models", [])}
    new_wm = {w["id"]: w for w in new.get("world_models", [])}
    changed += [f"world_models[{k}]" for k in old_wm if k in new_wm and old_wm[k] != new_wm[k]]
    if changed:
        raise ValueError(
            f"{out} holds a leaderboard run with other {changed}; use a new --out "
            f"(finished episodes of another setting would be mixed in), with --twin-from {out} to keep its twin "
            "episodes"
        )


def _index_row(index, r: dict, out: Path, name: str) -> None:
    """Register a result row's episode in the run's episode store (and give the row its id)."""
    r["episode_id"] = index.add_episode(
        owner="leaderboard",
        policy=r["policy"],
        task=r["task"],
        seed=r["seed"],
        env=r["env"],
        model=r["env"],
        path=str(out / r["mcap"]) if r["mcap"] else None,
        status="failed" if r["failure"] else "finished",
        extra={"leaderboard": name},
    )
    index.update_episode(
        r["episode_id"],
        steps=r["steps"],
        success=None if r["success"] is None else int(r["success"]),
        partial_credit=r["partial_credit"],
        failure=r["failure"],
        judge=r["judge"] or r["truth"],
    )


# what the twin's episodes depend on: a run that agrees on these has the same ground truth
TWIN_SETTINGS = ("seed", "twin_episodes", "scenes", "episode_steps", "camera_map", "ground_truth", "frame_every")


def seed_twin_rows(cfg: LeaderboardConfig, out: Path, source: Path) -> int:
    """Give a new run folder another run's twin episodes (their rows, MCAP files and the learned policies' ids): the
    twin's episodes depend on no world-model setting, so an arena setting can be measured against the same ground
    truth without running it again. Only into a folder with no rows yet, from a run with the same twin settings
    (``TWIN_SETTINGS`` and the twin's image size); returns how many episodes were taken. A source whose MCAP files are
    gone (``make headline``'s carried rows on a new machine) gives its rows without them."""
    from storage import EpisodeIndex

    if load_rows(out):
        raise ValueError(f"--twin-from: {out} already holds episodes; give a new --out")
    src_cfg = source / "config.json"
    if not src_cfg.is_file():
        raise ValueError(f"--twin-from {source}: not a leaderboard run folder (no config.json)")
    theirs = LeaderboardConfig.from_stored(json.loads(src_cfg.read_text()))
    differ = [k for k in TWIN_SETTINGS if getattr(theirs, k) != getattr(cfg, k)]
    if twin_image_size(theirs) != twin_image_size(cfg):
        differ.append("twin image size")
    if differ:
        raise ValueError(f"--twin-from {source}: its twin episodes were made with other {differ}; run them anew")
    rows = [
        r for r in load_rows(source) if r["env"] == "twin" and r["policy"] in cfg.policies and r["task"] in cfg.tasks
    ]
    ids = json.loads((source / "model_ids.json").read_text()) if (source / "model_ids.json").is_file() else {}
    (out / "mcap").mkdir(parents=True, exist_ok=True)
    for r in rows:
        if r.get("mcap") and (source / r["mcap"]).is_file():
            shutil.copy2(source / r["mcap"], out / r["mcap"])
        elif r.get("mcap"):  # a carried run (rows without their MCAP files): the row must not point at nothing
            r["mcap"] = None
    kept = {k: v for k, v in ids.items() if k.startswith("policy ") and k[len("policy ") :] in cfg.policies}
    (out / "model_ids.json").write_text(json.dumps(kept, indent=1))
    index = EpisodeIndex(out / "index.sqlite")
    with (out / "episodes.jsonl").open("a") as f:
        for r in rows:
            r = {k: v for k, v in r.items() if k != "episode_id"}
            _index_row(index, r, out, cfg.name)
            f.write(json.dumps(r) + "\n")
    return len(rows)


def run_leaderboard(
    cfg: LeaderboardConfig,
    out: str | Path,
    progress: bool = True,
    on_rows: Callable[[list[dict]], None] | None = None,
    max_minutes: float | None = None,
    twin_from: str | Path | None = None,
    rerun_changed: bool = False,
) -> dict:
    """Run what is missing, then write the report; returns the results (also in ``OUT/results.json``).

    With ``max_minutes``, no new unit of work starts after that long (units in flight are dropped and run again on
    resume): then no report is written, and the result is ``{"stopped": True, "ran": …, "missing": …}`` — a run too
    long for one sitting (the headline: hours) goes on where it stopped with the same command. ``twin_from``: a run
    folder whose twin episodes a new ``out`` starts with (``seed_twin_rows``). ``rerun_changed``: the rows made by
    models whose weights changed since are set aside (``set_aside_changed``) and run again, instead of refusing."""
    from storage.reconcile import StoreLock

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    # One job per run folder: a second `leaderboard --out` on a folder in use would race the first on its files.
    lock = StoreLock(out, "leaderboard run folder")
    try:
        if twin_from is not None and not (out / "config.json").is_file():
            seed_twin_rows(cfg, out, Path(twin_from))
        return _run_locked(cfg, out, progress, on_rows, max_minutes, rerun_changed)
    finally:
        lock.release()


def _run_locked(
    cfg: LeaderboardConfig, out: Path, progress: bool, on_rows, max_minutes: float | None, rerun_changed: bool = False
) -> dict:
    from echoarena.leaderboard_report import write_report
    from storage import EpisodeIndex

    cfg_path = out / "config.json"
    rows = load_rows(out)
    arena_rows = any(r["env"] != "twin" for r in rows)
    if cfg_path.is_file():  # another setting refuses, before --rerun-changed moves anything
        _check_same_setting(json.loads(cfg_path.read_text()), cfg.to_dict(), out, arena_rows)
    current = _model_ids(cfg)
    if rerun_changed and (changed := set_aside_changed(out, current)):
        rows_left = load_rows(out)
        arena_rows = any(r["env"] != "twin" for r in rows_left)
        if progress:
            print(
                f"{out}: {len(rows) - len(rows_left)} episode(s) made by other weights of {', '.join(changed)} set "
                f"aside in {out / SUPERSEDED}/; they run again",
                flush=True,
            )
    ids = _check_same_models(out, current, arena_rows)
    cfg_path.write_text(json.dumps(cfg.to_dict(), indent=2))
    _drop_torn_row(out / "episodes.jsonl")
    done = {_key(r) for r in load_rows(out)}
    units = plan(cfg, done)
    ctx = {
        "out": str(out),
        "name": cfg.name,
        "config": cfg.to_dict(),
        "steps": cfg.steps,
        "sampler": cfg.sampler,
        "judge": cfg.judge,
        "mcap": cfg.mcap,
        "frame_every": cfg.frame_every,
        "compile": cfg.compile,
        "precision": cfg.precision,
        "detail_carry": cfg.detail_carry,
        "reproject_from": cfg.reproject_from,
        "twin_image_size": twin_image_size(cfg),
        "camera_map": dict(cfg.camera_map),
        "episode_steps": cfg.episode_steps,
        "scenes": None
        if not cfg.scenes
        else {
            "root": cfg.scenes,
            "episodes": sorted(e for es in cfg.scene_plan().values() for e in es),
            "map": dict(cfg.camera_map),
        },
    }
    index = EpisodeIndex(out / "index.sqlite")
    total = sum(len(u["specs"]) for u in units)
    if units and cfg.judge is None and not cfg.scenes:
        from echoarena.judge import default_judge_path

        if any(u["env"] != "twin" for u in units) and not (default_judge_path() / "config.json").is_file():
            raise FileNotFoundError(
                f"no frame judge at {default_judge_path()}: train one (`make twin-judge`) or set judge = PATH"
            )
    if any(u["env"] != "twin" for u in units) and not (cfg.scenes and not cfg.judge):  # (then: undecided)
        _check_judge_tasks(cfg, {spec[1] for u in units if u["env"] != "twin" for spec in u["specs"]})
        _check_judge_views(cfg, {u["env"] for u in units if u["env"] != "twin"})
    runner = {
        "inline": lambda: _inline(units, ctx),
        "process": lambda: _process_pool(units, ctx, cfg.workers),
        "ray": lambda: _ray(units, ctx, cfg.workers),
    }[cfg.backend if units else "inline"]
    from tqdm import tqdm

    t0 = time.perf_counter()
    ran = 0
    with (
        tqdm(total=total, disable=not progress, desc=f"leaderboard {cfg.name}", unit="ep") as bar,
        (out / "episodes.jsonl").open("a") as f,
    ):
        work = runner()
        for rows in work:
            for r in rows:
                _index_row(index, r, out, cfg.name)
                f.write(json.dumps(r) + "\n")
            f.flush()
            ran += len(rows)
            bar.update(len(rows))
            if on_rows:
                on_rows(rows)
            if max_minutes is not None and time.perf_counter() - t0 > max_minutes * 60 and ran < total:
                work.close()  # the pool's workers are stopped; what they were running is run again on resume
                return {"stopped": True, "ran": ran, "missing": total - ran, "minutes": max_minutes}
    results = write_report(out, cfg, load_rows(out), ids, index=index, wall_s=time.perf_counter() - t0, ran=total)
    return results

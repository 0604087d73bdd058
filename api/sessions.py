"""Closed-loop sessions: each one a world-model episode with its MCAP log and its row in the episode index.

``SessionManager`` owns the open sessions — who may hold how many, which are live enough to be batch peers, which
expired — and knows nothing of HTTP: it raises ``SessionError``s and the routes decide what a client is told.
"""

from __future__ import annotations

import asyncio
import secrets
import time
from dataclasses import dataclass, field
from functools import partial
from pathlib import Path
from typing import Any

import anyio.to_thread
import numpy as np

from api.config import ServiceConfig
from api.engine import Engine, round_timings
from echoarena.chunks import ActionChunk
from storage import EpisodeLog, LogHeader, open_episode_log

__all__ = [
    "Session",
    "SessionManager",
    "SessionError",
    "UnknownSession",
    "SessionExpired",
    "SessionBusy",
    "TooManySessions",
    "StepOutcome",
]


class SessionError(Exception):
    """Why a session cannot do what was asked."""


class UnknownSession(SessionError):
    """No such session for this owner (another owner's sessions are unknown to it too)."""


class SessionExpired(SessionError):
    """The session was closed after idling past the time to live."""


class SessionBusy(SessionError):
    """A step of the session is still running."""


class TooManySessions(SessionError):
    """The owner already holds the most open sessions allowed."""


@dataclass
class Session:
    id: str
    owner: str
    model_id: str
    state: Any
    episode_id: str
    log: Any
    instruction: str
    steps_per_round: int
    image_format: str  # of the frames in replies
    policy: str
    task: str | None
    seed: int
    steps: int = 0
    rounds: int = 0
    last_used: float = field(default_factory=time.monotonic)
    lock: asyncio.Lock = field(default_factory=asyncio.Lock)


@dataclass
class StepOutcome:
    result: Any  # the world model's RoundResult
    frames: dict[str, np.ndarray]  # camera → uint8 [T, H, W, 3], every executed action's frame
    round_s: float  # the world-model round, batch wait included
    log_s: float  # writing it to the episode log


class SessionManager:
    """The open sessions of one service; ``index`` is its ``EpisodeIndex``, episodes go under ``config.store``."""

    def __init__(self, engine: Engine, index, config: ServiceConfig):
        self.engine, self.index, self.config = engine, index, config
        self.store = Path(config.store)
        self.sessions: dict[str, Session] = {}
        self.expired: dict[str, float] = {}  # session id → when it expired
        self.closed = 0  # episodes finished, failed or expired
        engine.session_peers = self.live

    def __len__(self) -> int:
        return len(self.sessions)

    def live(self, model_id: str, window: float) -> int:
        """Open sessions of the model that are stepping or stepped within ``window`` seconds."""
        # list() copies the dict in one step under the GIL: safe against the event loop adding sessions meanwhile
        now = time.monotonic()
        return sum(
            1
            for s in list(self.sessions.values())
            if s.model_id == model_id and (s.lock.locked() or now - s.last_used < window)
        )

    def check_room(self, owner: str) -> None:
        """Raise ``TooManySessions`` if ``owner`` holds the most open sessions allowed."""
        if sum(s.owner == owner for s in self.sessions.values()) >= self.config.max_sessions_per_key:
            raise TooManySessions(self.config.max_sessions_per_key)

    async def open(
        self,
        owner: str,
        model_id: str,
        state,
        first: dict[str, np.ndarray],
        joints: np.ndarray,
        *,
        policy: str,
        task: str | None,
        seed: int,
        instruction: str,
        steps_per_round: int,
        image_format: str,
    ) -> Session:
        """Index the episode, open its MCAP log with the first observation, and register the session."""
        wm = self.engine.models[model_id]
        meta = {
            "policy": policy,
            "task": task,
            "seed": seed,
            "model": model_id,
            "action_interface": wm.interface_name,
            "env": f"wm:{model_id}",
            "instruction": instruction,
            "owner": owner,
        }
        ep_id = await anyio.to_thread.run_sync(
            lambda: self.index.add_episode(
                owner=owner,
                policy=policy,
                task=task,
                seed=seed,
                env=f"wm:{model_id}",
                model=model_id,
                action_interface=wm.interface_name,
                path="",
                status="running",
            )
        )
        path = self.store / "episodes" / f"{ep_id}.mcap"
        elog = await anyio.to_thread.run_sync(self._open_log, path, meta, wm, first)
        await anyio.to_thread.run_sync(lambda: self.index.update_episode(ep_id, path=str(path)))
        sid = "s_" + secrets.token_urlsafe(12)
        self.sessions[sid] = Session(
            sid, owner, model_id, state, ep_id, elog, instruction, steps_per_round, image_format, policy, task, seed
        )
        return self.sessions[sid]

    def get(self, session_id: str, owner: str) -> Session:
        """The owner's open session; ``SessionExpired`` if it idled out, ``UnknownSession`` otherwise."""
        s = self.sessions.get(session_id)
        if s is None or s.owner != owner:
            if session_id in self.expired and s is None:
                raise SessionExpired(session_id)
            raise UnknownSession(session_id)
        return s

    async def step(self, s: Session, chunk: ActionChunk) -> StepOutcome:
        """Execute a checked joint chunk and log it; ``SessionBusy`` if the session's previous step still runs."""
        if s.lock.locked():
            raise SessionBusy(s.id)
        wm = self.engine.models[s.model_id]
        async with s.lock:
            t0 = time.perf_counter()
            res = await self.engine.round(s.model_id, s.state, chunk, s.steps_per_round)
            frames = {c: res.frames[:, v] for v, c in enumerate(wm.cameras)}
            t1 = time.perf_counter()
            links = self.engine.link_poses(wm, chunk)
            trusted = isinstance(chunk, ActionChunk)
            actions = chunk.actions if trusted else chunk
            await anyio.to_thread.run_sync(
                partial(s.log.write_round, frames, actions, res.ee_poses, links, round_timings(res), trusted=trusted)
            )
            s.steps += len(chunk)
            s.rounds = s.state.rounds
            s.last_used = time.monotonic()
            t2 = time.perf_counter()
        return StepOutcome(res, frames, t1 - t0, t2 - t1)

    async def finish(self, s: Session, label: str | None, status: str, failure: str | None = None) -> None:
        """End the episode: close its log and record the outcome in the index (after any running step)."""
        self.sessions.pop(s.id, None)
        async with s.lock:
            await anyio.to_thread.run_sync(s.log.close, None)
            await anyio.to_thread.run_sync(
                lambda: self.index.update_episode(
                    s.episode_id,
                    status=status,
                    steps=s.steps,
                    rounds=s.rounds,
                    label=label,
                    failure=failure,
                    finished=time.time(),
                )
            )
        self.closed += 1

    async def expire_idle(self) -> None:
        """Close every session idle past the time to live (its episode fails as expired); later calls on it: 410."""
        ttl = self.config.session_ttl_s
        now = time.monotonic()
        for s in [s for s in self.sessions.values() if now - s.last_used > ttl and not s.lock.locked()]:
            self.expired[s.id] = now
            await self.finish(s, None, "failed", f"session expired after {ttl:g} s idle")

    async def close_all(self, failure: str) -> None:
        """Fail every open session's episode with ``failure`` (the service is going away)."""
        for s in list(self.sessions.values()):
            await self.finish(s, None, "failed", failure)

    def _open_log(self, path: Path, meta: dict, wm, first: dict[str, np.ndarray]) -> EpisodeLog:
        from echoarena.kinematics import Kinematics

        header = LogHeader(
            meta,
            cameras=list(wm.cameras),
            joint_names=wm.embodiment.action_names,
            link_names=Kinematics.for_embodiment(wm.embodiment).link_names,
            configs={"world_model": wm.meta, "service": self.config.settings()},
            image_format=self.config.image_format,
            fps=10.0,
        )
        return open_episode_log(path, header, first)

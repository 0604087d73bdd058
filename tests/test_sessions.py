"""``SessionManager`` on its own, without HTTP or a world model: ownership, the per-key cap, busy steps, batch
peers, expiry and shutdown, against a stand-in engine, index and episode log."""

from __future__ import annotations

import asyncio
import time
from types import SimpleNamespace

import numpy as np
import pytest

from api.config import ServiceConfig
from api.sessions import SessionBusy, SessionExpired, SessionManager, TooManySessions, UnknownSession


class FakeEngine:
    def __init__(self):
        self.models = {"m": SimpleNamespace(interface_name="joint", cameras=["side"])}
        self.session_peers = None
        self.gate: asyncio.Event | None = None

    def link_poses(self, wm, chunk):
        return {}

    async def round(self, model_id, state, chunk, steps):
        if self.gate is not None:
            await self.gate.wait()
        state.rounds += 1
        t = len(chunk)
        return SimpleNamespace(
            frames=np.zeros((t, 1, 2, 2, 3), np.uint8), ee_poses=np.zeros((t, 1, 4, 4)), timings={"episodes": 1}
        )


class FakeIndex:
    def __init__(self):
        self.rows: dict[str, dict] = {}

    def add_episode(self, **row):
        ep = f"e{len(self.rows)}"
        self.rows[ep] = row
        return ep

    def update_episode(self, ep, **fields):
        self.rows[ep].update(fields)


class FakeLog:
    def __init__(self):
        self.rounds, self.closed = [], False

    def write_round(self, frames, chunk, ee_poses, links, timings, trusted=False):
        self.rounds.append(len(chunk))

    def close(self, _):
        self.closed = True


def _manager(tmp_path, **cfg):
    engine, index = FakeEngine(), FakeIndex()
    mgr = SessionManager(engine, index, ServiceConfig(store=str(tmp_path), **cfg))
    mgr._open_log = lambda path, meta, wm, first: FakeLog()
    return mgr, engine, index


async def _open(mgr, owner="alice"):
    state = SimpleNamespace(rounds=0)
    return await mgr.open(
        owner,
        "m",
        state,
        {"side": np.zeros((2, 2, 3), np.uint8)},
        np.zeros(8),
        policy="p",
        task="pick_place_red",
        seed=0,
        instruction="",
        steps_per_round=1,
        image_format="png",
    )


def test_sessions_belong_to_their_owner_and_are_capped_per_key(tmp_path):
    async def run():
        mgr, engine, index = _manager(tmp_path, max_sessions_per_key=2)
        a = await _open(mgr)
        await _open(mgr)
        with pytest.raises(TooManySessions):
            mgr.check_room("alice")
        mgr.check_room("bob")
        assert mgr.get(a.id, "alice") is a
        with pytest.raises(UnknownSession):
            mgr.get(a.id, "bob")
        assert index.rows[a.episode_id]["status"] == "running" and index.rows[a.episode_id]["path"].endswith(".mcap")
        assert engine.session_peers == mgr.live and mgr.live("m", 60.0) == 2 and mgr.live("other", 60.0) == 0

        out = await mgr.step(a, np.zeros((15, 8)))
        assert (a.steps, a.rounds, a.log.rounds) == (15, 1, [15]) and out.frames["side"].shape == (15, 2, 2, 3)
        await mgr.finish(a, "fine", "finished")
        assert a.log.closed and index.rows[a.episode_id]["status"] == "finished" and mgr.closed == 1
        with pytest.raises(UnknownSession):  # closed, not expired
            mgr.get(a.id, "alice")

    asyncio.run(run())


def test_a_second_step_while_one_runs_is_refused(tmp_path):
    async def run():
        mgr, engine, _ = _manager(tmp_path)
        s = await _open(mgr)
        engine.gate = asyncio.Event()
        first = asyncio.create_task(mgr.step(s, np.zeros((15, 8))))
        await asyncio.sleep(0)
        with pytest.raises(SessionBusy):
            await mgr.step(s, np.zeros((15, 8)))
        assert mgr.live("m", 0.0) == 1  # stepping counts as a peer however long ago it started
        engine.gate.set()
        await first
        assert s.steps == 15

    asyncio.run(run())


def test_idle_sessions_expire_and_shutdown_fails_the_rest(tmp_path):
    async def run():
        mgr, _, index = _manager(tmp_path, session_ttl_s=0.05)
        idle, fresh = await _open(mgr), await _open(mgr)
        idle.last_used = time.monotonic() - 1.0
        await mgr.expire_idle()
        with pytest.raises(SessionExpired):
            mgr.get(idle.id, "alice")
        assert "expired after 0.05 s idle" in index.rows[idle.episode_id]["failure"]
        assert len(mgr) == 1 and mgr.get(fresh.id, "alice") is fresh
        await mgr.close_all("the server shut down during the episode")
        assert len(mgr) == 0 and index.rows[fresh.episode_id]["status"] == "failed" and mgr.closed == 2

    asyncio.run(run())

"""``HTTPEnvironment``: the closed loop's ``Environment`` over HTTP, in a world model another process serves.

It runs the episodes of ``echoarena.arena.run_episodes`` through ``echoarena_client.ArenaClient``: one session per
episode, and each round's chunks sent concurrently so the server batches them into one forward.
"""

from __future__ import annotations

import concurrent.futures as cf
import threading
import time

import numpy as np

from echoarena import robots
from echoarena.chunks import ActionChunk
from echoarena.twin.env import START_JOINTS
from echoarena.wm.detail_carry import check_detail_carry
from echoarena_client import ArenaClient, ArenaError

__all__ = ["HTTPEnvironment"]


class HTTPEnvironment:
    """``Environment`` whose frames come from a remote EchoArena service (one session per episode)."""

    def __init__(self, client: ArenaClient, model: str | None = None, workers: int = 16):
        self.client = client
        info = next((m for m in client.models() if (m["id"] == model if model else m["default"])), None)
        if info is None:
            raise ValueError(f"model {model!r} is not served at {client.url}")
        self.model = info["id"]
        self.name = f"wm:{info['action_interface']}:{client.url}/{self.model}"
        try:
            self.embodiment = robots.get(info["embodiment"])
        except KeyError:
            raise ValueError(
                f"model {self.model!r} at {client.url} drives the robot {info['embodiment']!r}, which this client does "
                "not know: episodes over HTTP run on the built-in robots (the twin's scenes); give the world model "
                "as a local path to run its episodes (dataset scenes, your own robot)"
            ) from None
        self.cameras = list(info["cameras"])
        # how the service decodes (a service from before the setting: 0), checked like any number from the wire
        self.detail_carry = check_detail_carry(info.get("detail_carry", 0.0), f"{client.url} /v1/models detail_carry")
        self.reproject_from = info.get("reproject_from", "round")  # a service from before the setting: round
        if self.reproject_from not in ("round", "first"):
            raise ValueError(f"{client.url} /v1/models reproject_from {self.reproject_from!r}: expected round or first")
        self.episode_ids: list[str | None] = []
        # Sums over this environment's step requests: the client's wall time and the server's own report (world
        # model dit_s / vae_s, round_s, MCAP log_s), so a benchmark can split a round into its parts.
        self.timings: dict[str, float] = {"requests": 0.0, "client_s": 0.0}
        self._lock = threading.Lock()
        self._sessions: list[str] = []
        self._specs: list = []
        self._pool = cf.ThreadPoolExecutor(max_workers=workers)

    def reset(self, specs) -> list[dict[str, np.ndarray]]:
        self.close()
        if any(getattr(s, "scene", None) is not None for s in specs):
            raise ValueError(
                f"{self.client.url}: episodes from dataset scenes run in a local world model for now; "
                "give the world model a path"
            )
        self._specs = list(specs)
        replies = list(
            self._pool.map(
                lambda s: self.client.create_session(task=s.task, seed=s.seed, policy=s.policy, model=self.model),
                self._specs,
            )
        )
        self._sessions = [r["session"] for r in replies]
        self.episode_ids = [r["episode"] for r in replies]
        self._joints = [np.asarray(r.get("joints", START_JOINTS), dtype=np.float64) for r in replies]
        return [r["frames"] for r in replies]

    def start_joints(self, index: int) -> np.ndarray:
        """The joints the service started the episode's session at."""
        return self._joints[index].copy()

    def step(
        self, indices: list[int], chunks: list[ActionChunk], render: list[np.ndarray] | None = None
    ) -> list[dict[str, np.ndarray]]:
        """``render`` masks are honoured by asking only for the chunk's tail from its first wanted frame (the
        service decodes every frame for its own episode log anyway) and dropping the rest here."""

        def one(i: int, chunk: ActionChunk, mask: np.ndarray | None) -> dict[str, np.ndarray]:
            chunk = chunk.actions  # the service validates what arrives, as for any client
            t0 = time.perf_counter()
            if mask is None:
                reply = self.client.step(self._sessions[i], chunk)
                self._account(reply["timings"], time.perf_counter() - t0)
                return reply["frames"]
            want = np.flatnonzero(mask)
            tail = len(chunk) - int(want[0]) if len(want) else 0
            reply = self.client.step(self._sessions[i], chunk, decode_last=tail or None)
            self._account(reply["timings"], time.perf_counter() - t0)
            frames = reply["frames"]
            first = len(chunk) - tail
            return {c: np.asarray(f)[want - first] if tail else np.asarray(f)[:0] for c, f in frames.items()}

        masks = render if render is not None else [None] * len(chunks)
        futs = [self._pool.submit(one, i, c, m) for i, c, m in zip(indices, chunks, masks, strict=True)]
        return [f.result() for f in futs]

    def _account(self, server: dict, client_s: float) -> None:
        with self._lock:
            self.timings["requests"] += 1
            self.timings["client_s"] += client_s
            for k, v in server.items():
                if k.endswith("_s"):
                    self.timings[k] = self.timings.get(k, 0.0) + float(v)

    def outcome(self, index: int) -> dict | None:
        return None

    def close(self) -> None:
        """Close every open session (its episode is finished and indexed on the server)."""
        sessions, self._sessions = self._sessions, []
        for f in [self._pool.submit(self.client.close_session, s) for s in sessions]:
            try:
                f.result()
            except ArenaError:
                pass  # already closed or expired: the server has recorded it either way

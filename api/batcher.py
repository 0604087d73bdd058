"""Batching of concurrent sessions' rounds into one world-model forward.

A CPU (or GPU) does far more frames per second at batch 16 than at batch 1, but every policy client sends its chunk
on its own. ``RoundBatcher`` is the meeting point: requests queue up, a single worker thread takes the first one,
waits at most ``max_wait_s`` for others (up to ``max_batch``), and runs them through one ``WorldModel.step``. The
wait is bounded, and skipped once every session that could join (``peers()``: the open sessions that are stepping
or stepped lately) is in the batch, so a lone client pays nothing for the chance of company.
"""

from __future__ import annotations

import concurrent.futures as cf
import queue
import threading
import time
from collections import Counter
from dataclasses import dataclass, field

import numpy as np

__all__ = ["RoundBatcher"]


@dataclass
class _Job:
    state: object
    chunk: np.ndarray
    steps: int
    sampler: str
    decode_last: int | None
    future: cf.Future = field(default_factory=cf.Future)
    queued: float = field(default_factory=time.perf_counter)

    @property
    def key(self) -> tuple:  # jobs in one forward must share these
        return (self.steps, self.sampler, self.decode_last)


class RoundBatcher:
    """One worker thread that owns the world model; ``submit`` returns a future of the episode's ``RoundResult``."""

    def __init__(self, world_model, max_batch: int = 16, max_wait_s: float = 0.02, peers=None):
        if max_batch < 1:
            raise ValueError(f"max_batch must be at least 1, got {max_batch}")
        self.wm = world_model
        self.max_batch, self.max_wait_s = max_batch, max_wait_s
        self.peers = peers or (lambda: max_batch)  # how many requests could possibly share a batch
        self._q: queue.Queue[_Job | None] = queue.Queue()
        self._closed = False
        self.batch_sizes: Counter[int] = Counter()
        self.busy_s = 0.0
        self.queue_wait_s = 0.0
        self.last_round_s = 0.0  # how long the latest forward took (the service's idea of "a round's time")
        self._thread = threading.Thread(target=self._run, name="round-batcher", daemon=True)
        self._thread.start()

    def submit(self, state, chunk: np.ndarray, steps: int, sampler: str, decode_last: int | None = None) -> cf.Future:
        if self._closed:
            raise RuntimeError("the batcher is closed")
        job = _Job(state, chunk, steps, sampler, decode_last)
        self._q.put(job)
        return job.future

    def _gather(self, first: _Job) -> tuple[list[_Job], list[_Job]]:
        """``first`` plus whatever arrives within the wait; jobs with another key go back for the next batch."""
        batch, other = [first], []
        deadline = time.perf_counter() + self.max_wait_s
        while len(batch) < min(self.max_batch, max(1, self.peers())):
            left = deadline - time.perf_counter()
            if left <= 0:
                break
            try:
                job = self._q.get(timeout=left)
            except queue.Empty:
                break
            if job is None:
                self._q.put(None)
                break
            (batch if job.key == first.key else other).append(job)
        return batch, other

    def _run(self) -> None:
        pending: list[_Job] = []
        while True:
            first = pending.pop(0) if pending else self._q.get()
            if first is None:
                break
            batch, other = self._gather(first)
            pending.extend(other)
            t0 = time.perf_counter()
            self.queue_wait_s += sum(t0 - j.queued for j in batch)
            try:
                results = self.wm.step(
                    [j.state for j in batch],
                    [j.chunk for j in batch],
                    steps=first.steps,
                    sampler=first.sampler,
                    decode_last=first.decode_last,
                )
            except Exception as e:  # surfaces as each request's error; the worker lives on
                for j in batch:
                    j.future.set_exception(e)
                continue
            finally:
                self.last_round_s = time.perf_counter() - t0
                self.busy_s += self.last_round_s
            self.batch_sizes[len(batch)] += 1
            for j, r in zip(batch, results, strict=True):
                j.future.set_result(r)
        for j in pending:
            j.future.set_exception(RuntimeError("the batcher closed"))

    def close(self) -> None:
        if not self._closed:
            self._closed = True
            self._q.put(None)
            self._thread.join(timeout=60)

"""Bring the episode index back in line with the files after a crash.

A service killed mid-episode leaves index rows that say ``running`` with the counts of the moment they were made,
beside MCAP files that hold every round finished before the kill (each round is fsynced). ``reconcile`` turns each
such row into what its file says: the whole rounds are rebuilt into a finished file at the row's path (the cut
original is kept beside it as ``<name>.cut``: nothing written is lost), and the row becomes ``recovered`` with its
true step and round counts, or ``failed`` with the reason when nothing could be salvaged.

It must only run while no process writes those files: the service calls it at start-up, under the store's lock.
"""

from __future__ import annotations

import fcntl
import os
from pathlib import Path
from typing import Any

from storage.index import EpisodeIndex
from storage.recover import EpisodeReadError, read_episode, recover

__all__ = ["reconcile", "record_recovery", "StoreLock", "StoreInUseError"]


class StoreInUseError(RuntimeError):
    """Another live process holds the store (or run folder)."""


class StoreLock:
    """An exclusive ``flock`` on ``folder/.lock`` for as long as this object lives: one writer per store. The kernel
    drops it when the process dies, however it dies, so a crashed writer never leaves a stale lock."""

    def __init__(self, folder: str | Path, what: str = "store"):
        self.path = Path(folder) / ".lock"
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(self._fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = Path(self.path).read_text().strip() or "another process"
            os.close(self._fd)
            raise StoreInUseError(
                f"{folder}: this {what} is in use by {holder}; stop it first, or choose another folder"
            ) from None
        os.ftruncate(self._fd, 0)
        os.write(self._fd, f"pid {os.getpid()}".encode())

    def release(self) -> None:
        if self._fd is not None:
            fcntl.flock(self._fd, fcntl.LOCK_UN)
            os.close(self._fd)
            self._fd = None

    def __enter__(self) -> StoreLock:
        return self

    def __exit__(self, *exc) -> None:
        self.release()


def record_recovery(index: EpisodeIndex, episode_id: str, path: Path, rounds: int, steps: int) -> None:
    """Mark an episode recovered, at ``path``, with its true counts."""
    index.update_episode(
        episode_id,
        status="recovered",
        path=str(path),
        steps=steps,
        rounds=rounds,
        failure=f"cut short (the writer stopped); {rounds} whole rounds, {steps} steps recovered",
    )


def _cut_name(path: Path) -> Path:
    cut = path.with_name(path.name + ".cut")
    k = 1
    while cut.exists():
        cut = path.with_name(f"{path.name}.cut{k}")
        k += 1
    return cut


def reconcile(index: EpisodeIndex) -> list[dict[str, Any]]:
    """Every ``running`` episode of the index, made true to its file; returns what was done to each."""
    done = []
    for row in index.list(status="running"):
        path = Path(row["path"]) if row.get("path") else None
        if path is None or not path.is_file():
            index.update_episode(row["id"], status="failed", failure="cut short, and its log file is missing")
            done.append({"id": row["id"], "status": "failed", "reason": "no log file"})
            continue
        try:
            content = read_episode(path)
        except (EpisodeReadError, OSError, ValueError) as e:
            index.update_episode(row["id"], status="failed", failure=f"cut short; its log cannot be read: {e}")
            done.append({"id": row["id"], "status": "failed", "reason": str(e)})
            continue
        if content.complete:  # closed cleanly, only the index write was lost
            index.update_episode(row["id"], status="finished", steps=len(content.commands), rounds=content.rounds)
            done.append({"id": row["id"], "status": "finished", "rounds": content.rounds})
            continue
        if content.rounds == 0:
            failure = "cut short before its first round"
            index.update_episode(row["id"], status="failed", steps=0, rounds=0, failure=failure)
            done.append({"id": row["id"], "status": "failed", "reason": "no finished round"})
            continue
        cut = _cut_name(path)
        path.rename(cut)
        try:
            kept = recover(cut, path)
        except Exception as e:  # leave the original where it was, and say why
            path.unlink(missing_ok=True)
            cut.rename(path)
            index.update_episode(row["id"], status="failed", failure=f"cut short; recovery failed: {e}")
            done.append({"id": row["id"], "status": "failed", "reason": str(e)})
            continue
        record_recovery(index, row["id"], path, kept.rounds, len(kept.commands))
        done.append({"id": row["id"], "status": "recovered", "rounds": kept.rounds, "steps": len(kept.commands)})
    return done

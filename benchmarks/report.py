"""Write a benchmark's section into BENCHMARKS.md between its markers, so reported numbers come from the command."""

from __future__ import annotations

import platform
import subprocess
from datetime import UTC, datetime
from pathlib import Path


def machine() -> str:
    cpu = "unknown CPU"
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    import os

    return (
        f"{cpu}, {os.cpu_count()} cores, {platform.system()} {platform.release()}, Python {platform.python_version()}"
    )


def commit() -> str:
    try:
        return subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True).stdout.strip()
    except OSError:
        return "unknown"


def write_section(path: Path, name: str, body: str, command: str) -> None:
    begin, end = f"<!-- {name}:begin -->", f"<!-- {name}:end -->"
    stamp = datetime.now(UTC).strftime("%Y-%m-%d %H:%M UTC")
    block = (
        f"{begin}\nCommand: `{command}`  \nMachine: {machine()}  \nDate: {stamp}, commit {commit()}\n\n"
        f"{body.strip()}\n{end}"
    )
    text = path.read_text() if path.exists() else "# Benchmarks\n"
    if begin in text and end in text:
        pre, rest = text.split(begin, 1)
        _, post = rest.split(end, 1)
        text = pre + block + post
    else:
        text = text.rstrip() + "\n\n" + block + "\n"
    path.write_text(text)


def with_descendants(pids: list[int]) -> list[int]:
    """The processes and all their children (a pool's workers must stop too)."""
    out, todo = [], list(pids)
    while todo:
        p = todo.pop()
        out.append(p)
        for task in Path(f"/proc/{p}/task").glob("*/children"):
            todo += [int(c) for c in task.read_text().split()]
    return out


class paused:
    """``with paused(pids):`` SIGSTOPs other jobs (and their children) while measuring, SIGCONTs them after, so a
    background training run does not skew numbers measured side by side."""

    def __init__(self, pids: list[int]):
        self.pids = with_descendants(pids)

    def __enter__(self):
        import os
        import signal

        for p in self.pids:
            os.kill(p, signal.SIGSTOP)
        return self

    def __exit__(self, *exc):
        import os
        import signal

        for p in self.pids:
            try:
                os.kill(p, signal.SIGCONT)
            except ProcessLookupError:
                pass

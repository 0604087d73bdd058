"""What the benchmarks share: their command line's common flags, timing, a service in its own process, keeping
other jobs off the CPU while measuring, and writing a section into BENCHMARKS.md between its markers, so reported
numbers come from the command that measured them."""

from __future__ import annotations

import argparse
import json
import os
import platform
import signal
import statistics
import subprocess
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from datetime import UTC, datetime
from pathlib import Path


def parser(doc: str | None) -> argparse.ArgumentParser:
    """A benchmark's argument parser, whose ``--help`` is its module docstring as written."""
    return argparse.ArgumentParser(description=doc, formatter_class=argparse.RawDescriptionHelpFormatter)


def add_pause(ap: argparse.ArgumentParser) -> None:
    """``--pause PID ...``: processes stopped while measuring (see ``paused``)."""
    ap.add_argument("--pause", type=int, nargs="*", default=[], help="PIDs to SIGSTOP while measuring")


def add_write(ap: argparse.ArgumentParser, help: str | None = None) -> None:
    """``--write FILE``: the markdown file whose section the result replaces (see ``write_section``)."""
    ap.add_argument("--write", type=Path, help=help)


def command_of(module: str, ap: argparse.ArgumentParser, args: argparse.Namespace, always: tuple[str, ...] = ()) -> str:
    """The command line that reproduces ``args``: ``python -m module`` and every option whose value is not its default
    (and those named in ``always``), in the parser's order, so a record's command is derived, not retyped."""
    parts = [f"python -m {module}"]
    for action in ap._actions:
        if not action.option_strings or action.dest == "help":
            continue
        value = getattr(args, action.dest)
        flag = max(action.option_strings, key=len)
        if value == action.default and flag not in always:
            continue
        if isinstance(action, argparse._StoreTrueAction):
            parts.append(flag)
        elif isinstance(value, list | tuple):
            parts.append(" ".join([flag, *map(str, value)]))
        elif value is not None:
            parts.append(f"{flag} {value}")
    return " ".join(parts)


def publish(args: argparse.Namespace, section: str, body: str, command: str, record: dict) -> None:
    """A result's three outlets: ``record`` (with its command first) as JSON at ``--json``, the table printed, and
    the table as ``section`` of ``--write``'s file, stamped with the command."""
    if getattr(args, "json", None):
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps({"command": command, **record}, indent=1))
    print(body)
    if getattr(args, "write", None):
        write_section(args.write, section, body, command)


def median_time(fn: Callable[[], object], repeats: int) -> float:
    """The median wall time of ``repeats`` calls of ``fn``, after one untimed warm-up call."""
    fn()
    times = []
    for _ in range(repeats):
        s = time.perf_counter()
        fn()
        times.append(time.perf_counter() - s)
    return statistics.median(times)


@contextmanager
def served(store: Path, key_file: Path, *extra: str) -> Iterator[tuple[str, str]]:
    """``echoarena serve`` in its own process on a free loopback port, as deployed (``extra``: more of its flags);
    yields its URL and API key, and stops it with SIGINT, as a user would, after."""
    from api.local_service import free_port, start_service

    port = free_port()
    proc = start_service(store, port, "bench", key_file, *extra, timeout_s=120)
    try:
        yield f"http://127.0.0.1:{port}", key_file.read_text().strip()
    finally:
        proc.send_signal(signal.SIGINT)
        proc.wait(timeout=60)


def machine() -> str:
    """The CPU, core count, OS and Python a section was measured on."""
    cpu = "unknown CPU"
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return (
        f"{cpu}, {os.cpu_count()} cores, {platform.system()} {platform.release()}, Python {platform.python_version()}"
    )


def commit() -> str:
    """The commit measured, so a section can be traced to its code."""
    try:
        return subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True).stdout.strip()
    except OSError:
        return "unknown"


def write_section(path: Path, name: str, body: str, command: str) -> None:
    """Replace (or append) the section ``name`` of ``path`` with ``body``, stamped with the command, machine, date
    and commit that produced it."""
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
        for p in self.pids:
            os.kill(p, signal.SIGSTOP)
        return self

    def __exit__(self, *exc):
        for p in self.pids:
            try:
                os.kill(p, signal.SIGCONT)
            except ProcessLookupError:
                pass

"""Start ``echoarena serve`` as a child process on loopback and wait until it answers — for the demo, benchmarks and
tests, which all need a real server in its own process (as in deployment)."""

from __future__ import annotations

import socket
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

__all__ = ["free_port", "start_service"]


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def start_service(
    store: Path, port: int, key_name: str, key_file: Path, *extra: str, timeout_s: float = 120.0
) -> subprocess.Popen:
    """The server process, once ``/healthz`` answers; a key for ``key_name`` is written to ``key_file``."""
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "echoarena",
            "serve",
            "--port",
            str(port),
            "--store",
            str(store),
            "--create-key",
            key_name,
            "--key-file",
            str(key_file),
            "--quiet",
            *extra,
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        try:
            urllib.request.urlopen(f"http://127.0.0.1:{port}/healthz", timeout=2).read()
            return proc
        except OSError:
            if proc.poll() is not None:
                raise RuntimeError(f"the service exited at start:\n{proc.stdout.read()}") from None
            time.sleep(0.1)
    proc.kill()
    raise RuntimeError(f"the service did not answer /healthz within {timeout_s:g} s")

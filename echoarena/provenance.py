"""Where a result came from: the commit of the code that made it and the machine it ran on, for model cards and
training records (every shipped checkpoint says both)."""

from __future__ import annotations

import os
import platform
import subprocess
from pathlib import Path

__all__ = ["git_commit", "machine", "shown_path", "weights_id"]

_ROOT = Path(__file__).resolve().parents[1]


def shown_path(path: str | Path) -> str:
    """``path`` as a record names it: relative to the checkout when inside it (``echoarena/models/twin-joint``), so a
    committed report or results file names the repository's files, not the folder one machine or worktree had it in;
    other paths as they are."""
    try:
        return Path(path).resolve().relative_to(_ROOT).as_posix()
    except (ValueError, OSError):
        return str(path)


def git_commit() -> str:
    """HEAD of the checkout this code runs from, ``-dirty`` when tracked files differ from it, ``unknown`` outside
    a git checkout (an installed wheel)."""
    try:
        out = subprocess.run(["git", "-C", str(_ROOT), "rev-parse", "HEAD"], capture_output=True, text=True, timeout=5)
        dirty = subprocess.run(
            ["git", "-C", str(_ROOT), "status", "--porcelain", "--untracked-files=no"],
            capture_output=True,
            text=True,
            timeout=5,
        ).stdout.strip()
        return out.stdout.strip() + ("-dirty" if dirty else "") if out.returncode == 0 else "unknown"
    except (OSError, subprocess.SubprocessError):
        return "unknown"


def machine() -> str:
    """CPU architecture, core count, torch version and its thread count: what a wall time was measured on."""
    import torch

    return f"{platform.machine()} {os.cpu_count()} cores, torch {torch.__version__} ({torch.get_num_threads()} threads)"


def weights_id(folder: str | Path) -> str:
    """``PATH sha256:HASH`` of a model folder, as a leaderboard run's ``model_ids.json`` names its weights (a judge
    ensemble's hash covers its members too), so a benchmark's record can be matched to the run whose figures it
    explains — and a report can say when it was measured on other weights."""
    from echoarena.judge.ensemble import judge_digest  # a plain folder's hash where it is no ensemble

    return f"{shown_path(folder)} sha256:{judge_digest(folder)}"

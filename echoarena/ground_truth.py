"""Measured success rates as a leaderboard's ground truth: a lab's real-robot evaluations of its own policies in
place of the twin, so the report ranks the arena against what the robot did (the experiment of the EchoArena and
WorldEval papers).

The file gives, for every policy and task of the leaderboard, how many trials succeeded out of how many: a CSV with
the header ``policy,task,successes,trials``, or JSON ``{policy: {task: {"successes": k, "trials": n}}}``. Each trial
becomes one ground-truth outcome, so intervals, the noise floor and the rank metrics use the real trial counts.
"""

from __future__ import annotations

import csv
import json
from dataclasses import dataclass
from pathlib import Path

__all__ = ["REAL_ENV", "MeasuredRate", "load_ground_truth", "truth_rows"]

REAL_ENV = "real"  # the env name measured ground truth takes in the report (beside the world models' ids)


@dataclass(frozen=True)
class MeasuredRate:
    """Successes out of trials of one policy on one task."""

    successes: int
    trials: int


def _count(value, where: str, name: str) -> int:
    try:
        f = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"ground_truth {where}: {name} {value!r} is not a number") from None
    if f != int(f) or f < 0:
        raise ValueError(f"ground_truth {where}: {name} {value!r} must be a whole number ≥ 0")
    return int(f)


def load_ground_truth(path: str | Path, policies: list[str], tasks: list[str]) -> dict[str, dict[str, MeasuredRate]]:
    """The measured rates of ``policies`` × ``tasks`` from ``path``, refused by row and field where one is missing,
    malformed, or names a policy or task the leaderboard does not have."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"ground_truth {path}: no such file (a CSV policy,task,successes,trials or JSON)")
    entries: list[tuple[str, str, object, object, str]] = []
    if path.suffix.lower() == ".json":
        try:
            raw = json.loads(path.read_text())
        except json.JSONDecodeError as e:
            raise ValueError(f"ground_truth {path}: not valid JSON ({e})") from None
        if not isinstance(raw, dict):
            raise ValueError(f"ground_truth {path}: expected {{policy: {{task: {{successes, trials}}}}}}")
        for p, per_task in raw.items():
            if not isinstance(per_task, dict):
                raise ValueError(f"ground_truth {path}: {p!r} must map tasks to {{successes, trials}}")
            for t, v in per_task.items():
                if not isinstance(v, dict):
                    raise ValueError(f"ground_truth {path}: {p!r}/{t!r} must be {{successes, trials}}")
                entries.append((p, t, v.get("successes"), v.get("trials"), f"{p}/{t}"))
    else:
        with path.open(newline="") as f:
            rows = list(csv.DictReader(f))
        need = {"policy", "task", "successes", "trials"}
        if not rows or not need <= set(rows[0]):
            raise ValueError(f"ground_truth {path}: needs a header row policy,task,successes,trials")
        for i, r in enumerate(rows, start=2):
            entries.append((r["policy"], r["task"], r["successes"], r["trials"], f"line {i}"))
    out: dict[str, dict[str, MeasuredRate]] = {}
    for p, t, k, n, where in entries:
        if p not in policies:
            raise ValueError(f"ground_truth {path} {where}: policy {p!r} is not in the leaderboard's policies")
        if t not in tasks:
            raise ValueError(f"ground_truth {path} {where}: task {t!r} is not in the leaderboard's tasks {tasks}")
        k, n = _count(k, where, "successes"), _count(n, where, "trials")
        if n < 1 or k > n:
            raise ValueError(
                f"ground_truth {path} {where}: {k} successes of {n} trials; need 0 ≤ successes ≤ trials ≥ 1"
            )
        if t in out.get(p, {}):
            raise ValueError(f"ground_truth {path} {where}: {p!r} on {t!r} is given twice")
        out.setdefault(p, {})[t] = MeasuredRate(k, n)
    missing = [f"{p}/{t}" for p in policies for t in tasks if t not in out.get(p, {})]
    if missing:
        raise ValueError(
            f"ground_truth {path}: no measured rate for {', '.join(missing[:6])}{' …' if len(missing) > 6 else ''}"
        )
    return out


def truth_rows(truth: dict[str, dict[str, MeasuredRate]]) -> list[dict]:
    """One row per measured trial, shaped as the leaderboard's episode rows (env ``real``; seeds −1, −2, … so no trial
    pairs with an arena episode's scene)."""
    rows = []
    for p, per_task in truth.items():
        for t, m in per_task.items():
            for k in range(m.trials):
                rows.append({"env": REAL_ENV, "policy": p, "task": t, "seed": -(k + 1), "success": k < m.successes})
    return rows

"""Several frame judges read as one: their stage probabilities averaged with weights chosen on labelled closed-loop
episodes, and one abstention threshold calibrated on the same episodes.

Why: on the headline's own scenes (BENCHMARKS.md, "The judge on the arena's own closed loop") the shipped judge
reads the scripted servos' closed loop right and the learned checkpoints' wrong, while the judge trained on
closed-loop episodes does the opposite and abstains on most. Neither is the better judge everywhere; a mixture
can be, but only if the mixing weight is chosen on episodes the comparison never scores — here closed-loop arena
episodes of off-pool policies, labelled by MuJoCo in lockstep (``echoarena judge-episodes``) — by a proper scoring
rule (the Brier score of p(success) against MuJoCo's outcome), not read off the evaluation.

A folder holds ``ensemble.json`` (the members as paths relative to it, their weights, the threshold, what the
calibration measured and the command that chose them) and a README card; ``load_judge`` opens either kind of judge
folder, and an ensemble answers everything a ``FrameJudge`` does where the leaderboard asks.
"""

from __future__ import annotations

import hashlib
import itertools
import json
import os
from pathlib import Path

import numpy as np

from echoarena.judge.inference import FrameJudge
from echoarena.judge.training import calibrate_threshold

__all__ = [
    "ENSEMBLE_FILE",
    "JudgeEnsemble",
    "calibrate_ensemble",
    "write_ensemble_card",
    "judge_digest",
    "is_judge_folder",
    "load_judge",
    "simplex_weights",
]

ENSEMBLE_FILE = "ensemble.json"


def is_judge_folder(path: str | Path) -> bool:
    """Whether ``path`` holds a judge ``load_judge`` reads: a trained one, an ensemble or a geometric one."""
    from echoarena.judge.geometric import GEOMETRIC_FILE

    return any((Path(path) / f).is_file() for f in ("config.json", ENSEMBLE_FILE, GEOMETRIC_FILE))


def load_judge(path: str | Path) -> FrameJudge | JudgeEnsemble:
    """The judge in ``path``: a trained ``JudgeNet`` folder (config.json) or an ensemble of them (ensemble.json)."""
    from echoarena.judge.geometric import GEOMETRIC_FILE, GeometricJudge

    path = Path(path)
    if (path / ENSEMBLE_FILE).is_file():
        return JudgeEnsemble.from_pretrained(path)
    if (path / GEOMETRIC_FILE).is_file():
        return GeometricJudge.from_pretrained(path)
    return FrameJudge.from_pretrained(path)


def judge_digest(path: str | Path) -> str:
    """A content hash of what decides a judge's verdicts: its folder's files, and for an ensemble its members' too
    (they live outside its folder), so a retrained member changes the ensemble's id."""
    from echoarena.leaderboard import model_digest

    path = Path(path)
    if not (path / ENSEMBLE_FILE).is_file():
        return model_digest(path)
    h = hashlib.sha256(model_digest(path).encode())
    for m in JudgeEnsemble.member_paths(path):
        h.update(b"\0" + model_digest(m).encode())
    return h.hexdigest()[:16]


class JudgeEnsemble:
    """Verdicts from the weighted mean of member judges' stage probabilities, abstaining inside its own band."""

    def __init__(self, members: list[FrameJudge], weights: list[float], threshold: float, path: str = ""):
        if not members:
            raise ValueError("an ensemble needs at least one member judge")
        if len(weights) != len(members):
            raise ValueError(f"weights: {len(weights)} for {len(members)} member judges; give one per member")
        w = np.asarray(weights, dtype=np.float64)
        if not np.all(np.isfinite(w)) or (w < 0).any() or w.sum() <= 0:
            raise ValueError(f"weights {weights}: must be finite, ≥ 0 and not all 0")
        if not 0.5 <= threshold < 1:
            raise ValueError(f"threshold {threshold}: must be in [0.5, 1) (a confidence max(p, 1 − p))")
        first = members[0]
        for m in members[1:]:
            for what in ("tasks", "stages"):
                if list(getattr(m, what)) != list(getattr(first, what)):
                    raise ValueError(
                        f"member judges disagree on their {what}: {first.path} has {getattr(first, what)}, "
                        f"{m.path} has {getattr(m, what)}; an ensemble's members must share the rubric and tasks"
                    )
            if tuple(m.image_size) != tuple(first.image_size):
                raise ValueError(f"member judges read {first.image_size} and {m.image_size} frames; give one size")
        self.members = members
        self.weights = (w / w.sum()).tolist()
        self._threshold = float(threshold)
        self.path = path
        self.tasks = list(first.tasks)
        self.stages = list(first.stages)
        self.cameras = list(dict.fromkeys(c for m in members for c in m.cameras))

    @staticmethod
    def member_paths(folder: str | Path) -> list[Path]:
        folder = Path(folder)
        spec = json.loads((folder / ENSEMBLE_FILE).read_text())
        return [(folder / m).resolve() for m in spec["members"]]

    @classmethod
    def from_pretrained(cls, path: str | Path) -> JudgeEnsemble:
        path = Path(path)
        try:
            spec = json.loads((path / ENSEMBLE_FILE).read_text())
            members, weights, threshold = spec["members"], spec["weights"], spec["threshold"]
        except (OSError, ValueError, KeyError, TypeError) as err:
            raise ValueError(
                f"--judge {path}: {ENSEMBLE_FILE} is not an ensemble ({err}); write one with `echoarena judge-ensemble`"
            ) from None
        judges = []
        for m in members:
            folder = (path / m).resolve()
            if not (folder / "config.json").is_file():
                raise FileNotFoundError(f"--judge {path}: member {m} ({folder}) has no judge (config.json)")
            judges.append(FrameJudge.from_pretrained(folder))
        return cls(judges, weights, threshold, str(path))

    def save_pretrained(self, folder: str | Path, calibration: dict | None = None, command: str = "") -> Path:
        """Write ``ensemble.json`` with the members relative to ``folder`` (so the folder moves with them)."""
        from echoarena.provenance import git_commit

        folder = Path(folder)
        folder.mkdir(parents=True, exist_ok=True)
        spec = {
            "members": [os.path.relpath(Path(m.path).resolve(), folder.resolve()) for m in self.members],
            "weights": [round(w, 6) for w in self.weights],
            "threshold": self._threshold,
            "calibration": calibration or {},
            "command": command,
            "commit": git_commit(),
        }
        (folder / ENSEMBLE_FILE).write_text(json.dumps(spec, indent=2) + "\n")
        self.path = str(folder)
        return folder / ENSEMBLE_FILE

    @property
    def threshold(self) -> float:
        return self._threshold

    @property
    def image_size(self) -> tuple[int, int]:
        return tuple(self.members[0].image_size)

    @property
    def reads_commands(self) -> bool:
        return any(m.reads_commands for m in self.members)

    def steps_read(self, spec, episode_steps: int) -> list[int]:
        """Every frame any member reads (the closed loop renders them all)."""
        return sorted({i for m in self.members for i in m.steps_read(spec, episode_steps)})

    @property
    def weighted_members(self) -> list[tuple[float, FrameJudge]]:
        """(weight, member) for each member that counts: one of weight 0 adds nothing, so it is never run."""
        return [(w, m) for w, m in zip(self.weights, self.members, strict=True) if w > 0]

    def stage_probabilities(self, episodes: list[tuple], batch: int = 32) -> np.ndarray:
        """[episodes, stages]: the members' weighted mean."""
        return sum(w * m.stage_probabilities(episodes, batch) for w, m in self.weighted_members)

    def judge(self, episodes: list[tuple], batch: int = 32) -> list[dict]:
        """One verdict per episode, as ``FrameJudge.judge`` gives (the same keys), from the mixed probabilities."""
        if not episodes:
            return []
        return [self.verdict(p) for p in self.stage_probabilities(episodes, batch)]

    def verdict(self, p: np.ndarray) -> dict:
        return FrameJudge.verdict(self, p)  # the same rule, with this ensemble's stages and threshold


def simplex_weights(members: int, step: float) -> list[tuple[float, ...]]:
    """Every weight vector on the simplex whose entries are multiples of ``step`` (members in order)."""
    if members < 1:
        raise ValueError("members: at least one")
    if not 0 < step <= 1:
        raise ValueError(f"--grid-step {step}: must be in (0, 1] and divide 1 (0.05, 0.1, 0.25, …)")
    n = round(1 / step)
    if n < 1 or abs(n * step - 1) > 1e-9:
        raise ValueError(f"--grid-step {step}: must divide 1 (0.05, 0.1, 0.25, …)")
    return [tuple(k / n for k in ks) for ks in itertools.product(range(n + 1), repeat=members) if sum(ks) == n]


def _scores(p: np.ndarray, y: np.ndarray) -> dict:
    eps = 1e-6
    q = np.clip(p, eps, 1 - eps)
    return {
        "brier": float(np.mean((p - y) ** 2)),
        "log_loss": float(-np.mean(y * np.log(q) + (1 - y) * np.log(1 - q))),
        "accuracy_forced": float(np.mean((p >= 0.5) == (y >= 0.5))),
    }


def calibrate_ensemble(
    members: list[FrameJudge],
    episodes: list[tuple],
    truth: list[bool],
    grid_step: float = 0.05,
    target_accuracy: float = 0.95,
    min_coverage: float = 0.0,
) -> tuple[JudgeEnsemble, dict]:
    """The ensemble of ``members`` whose mixed p(success) has the lowest Brier score on the labelled ``episodes``
    (ties: the earlier weight vector, members in order), and its threshold from the same episodes (``target_accuracy``,
    capped by ``min_coverage``: ``calibrate_threshold``); returns it with what the calibration measured (every weight
    vector's scores, each member's alone)."""
    if len(episodes) != len(truth) or not episodes:
        raise ValueError(f"calibration: {len(episodes)} episodes and {len(truth)} labels; need matching, non-empty")
    y = np.asarray(truth, dtype=np.float64)
    probs = [m.stage_probabilities(episodes) for m in members]
    k = list(members[0].stages).index("complete")
    p_success = np.stack([p[:, k] for p in probs], axis=1)  # [episodes, members]
    grid = []
    for w in simplex_weights(len(members), grid_step):
        grid.append({"weights": list(w), **_scores(p_success @ np.asarray(w), y)})
    best = min(grid, key=lambda g: g["brier"])
    p_mix = p_success @ np.asarray(best["weights"])
    threshold = calibrate_threshold(p_mix, y, target_accuracy, min_coverage)
    for_accuracy = calibrate_threshold(p_mix, y, target_accuracy)
    confident = np.maximum(p_mix, 1 - p_mix) >= threshold
    report = {
        "episodes": len(episodes),
        "successes": int(y.sum()),
        "criterion": "brier",
        "grid_step": grid_step,
        "target_accuracy": target_accuracy,
        "min_coverage": min_coverage,
        "threshold_for_accuracy": for_accuracy,
        "chosen": best,
        "threshold": threshold,
        "coverage": float(confident.mean()),
        "accuracy_confident": float(((p_mix >= 0.5) == (y >= 0.5))[confident].mean()) if confident.any() else None,
        "members": {m.path: _scores(p_success[:, i], y) for i, m in enumerate(members)},
        "grid": grid,
    }
    return JudgeEnsemble(members, best["weights"], threshold), report


def write_ensemble_card(folder: str | Path) -> Path:
    """The ensemble's model card, from its ensemble.json: members and weights, the calibration episodes and what
    each weight vector scored on them (in-sample: the episodes that chose it; its test is elsewhere)."""
    from echoarena.judge.closed_loop_episodes import closed_loop_origin

    folder = Path(folder)
    spec = json.loads((folder / ENSEMBLE_FILE).read_text())
    cal = spec["calibration"]
    names = [Path(m).name for m in spec["members"]]

    def f(x):
        return "—" if x is None else f"{x:.3f}"

    lines = [
        "# Judge ensemble",
        "",
        "Reads an episode with each member judge and averages their stage probabilities, "
        + ", ".join(f"`{n}` × {w:.2f}" for n, w in zip(names, spec["weights"], strict=True))
        + f"; confident only when max(p, 1 − p) ≥ {spec['threshold']:.2f} for p = the mixed p(success), `unsure` "
        "otherwise. Load it with `echoarena.judge.ensemble.load_judge(THIS_FOLDER)`, or name this folder as a "
        "leaderboard's `judge`.",
        "",
        "## How it was made",
        "",
        f"- Command: `{spec['command']}`",
        "- Members: " + ", ".join(f"`{m}`" for m in spec["members"]) + " (paths relative to this folder)",
        "- Calibration episodes: "
        + "; ".join(closed_loop_origin(d) or f"`{d}`" for d in cal.get("data", []))
        + f" ({cal['episodes']} episodes, {cal['successes']} successes by MuJoCo)",
        f"- Weights: the grid of step {cal['grid_step']} on the simplex, lowest Brier score of p(success) against "
        f"MuJoCo's outcome; threshold: the lowest whose confident verdicts reach {cal['target_accuracy']:.0%} "
        "accuracy on the same episodes"
        + (
            f" ({cal['threshold_for_accuracy']:.2f}), capped at the highest that leaves at least "
            f"{cal['min_coverage']:.0%} of them confident ({spec['threshold']:.2f}): a leaderboard reads its rates "
            "from the episodes its judge decides"
            if cal.get("min_coverage")
            else ""
        ),
        f"- Commit {spec['commit']}",
        "",
        "## On the calibration episodes (in-sample: these chose the weights)",
        "",
        "| judge | Brier | log loss | accuracy if forced |",
        "|---|---|---|---|",
    ]
    for m, s in cal["members"].items():
        lines.append(f"| `{Path(m).name}` alone | {f(s['brier'])} | {f(s['log_loss'])} | {f(s['accuracy_forced'])} |")
    c = cal["chosen"]
    overlap = []
    for m in spec["members"]:
        made = folder / m / "judge.json"
        cfg = json.loads(made.read_text()).get("config", {}) if made.is_file() else {}
        for key, what in (
            ("data", "was trained on them (its scores here are in-sample)"),
            ("val_data", "calibrated its own threshold on them (not its p(success), which these scores read)"),
        ):
            both = sorted({Path(d).as_posix() for d in cfg.get(key) or []} & {Path(d).as_posix() for d in cal["data"]})
            if both:
                overlap.append(f"`{Path(m).name}` {what}: {', '.join(f'`{d}`' for d in both)}")
    held_out = []
    if (folder / "judge_eval.json").is_file():  # `echoarena judge-eval --judge THIS_FOLDER --card` wrote it
        from echoarena.judge.card import dataset_origin, evaluation_section

        old_card = (folder / "README.md").read_text() if (folder / "README.md").is_file() else ""
        evaluation = json.loads((folder / "judge_eval.json").read_text())
        held_out = [*evaluation_section(folder, evaluation, True, lambda d: dataset_origin(d, old_card)), ""]
    lines += [
        f"| this ensemble | {f(c['brier'])} | {f(c['log_loss'])} | {f(c['accuracy_forced'])} |",
        "",
        f"Confident share {f(cal['coverage'])}, accuracy when confident {f(cal['accuracy_confident'])}.",
        "",
        *([f"Of the members, {'; '.join(overlap)}.", ""] if overlap else []),
        "Its test is on episodes nothing here was chosen on: `python -m benchmarks.judge_closed_loop --judges "
        'THIS_FOLDER --data …` on closed-loop episodes of other policies and scenes (BENCHMARKS.md, "The judge on the '
        "arena's own closed loop\").",
        "",
        *held_out,
        "Every weight vector tried:",
        "",
        "| " + " | ".join(f"w `{n}`" for n in names) + " | Brier | log loss | accuracy if forced |",
        "|" + "---|" * (len(names) + 3),
    ]
    for g in cal["grid"]:
        lines.append(
            "| "
            + " | ".join(f"{w:.2f}" for w in g["weights"])
            + f" | {f(g['brier'])} | {f(g['log_loss'])} | {f(g['accuracy_forced'])} |"
        )
    path = folder / "README.md"
    path.write_text("\n".join(lines) + "\n")
    return path

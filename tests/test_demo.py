"""``make demo`` in miniature: the service in its own process, a small leaderboard through it in closed loop, the
table, the report and the MCAP files — with the shipped world model and the shipped frame judge."""

from __future__ import annotations

import subprocess
import sys

import pytest

from echoarena.leaderboard import load_rows
from storage import EpisodeIndex
from storage.episode_inspect import verify

pytestmark = pytest.mark.slow


def test_demo_runs_the_main_job_in_miniature(tmp_path):
    out = tmp_path / "demo"
    r = subprocess.run(
        [sys.executable, "-m", "echoarena", "demo", "--out", str(out), "--episodes", "1"],
        capture_output=True,
        text=True,
        timeout=1200,
    )
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    for line in ("| servo-expert |", "| act-6000 |", "report:", "MCAP files", "pick_place_red"):
        assert line in r.stdout, r.stdout
    lb = out / "leaderboard"
    assert (lb / "report.html").is_file() and (lb / "results.json").is_file()
    rows = load_rows(lb)
    assert sorted(r_["env"] for r_ in rows) == ["joint"] * 3 + ["twin"] * 3
    for row in rows:
        assert verify(lb / row["mcap"]) == []
    # the server logged its own side of every world-model episode, and closed them cleanly
    served = EpisodeIndex(out / "store" / "index.sqlite").list(owner="demo")
    steps = {r_["steps"] for r_ in rows if r_["env"] == "joint"}  # the task's episode length, as the arena ran it
    assert len(served) == 3 and all(e["status"] == "finished" and {e["steps"]} == steps for e in served)
    assert all(verify(e["path"]) == [] for e in served)


def test_demo_refuses_a_folder_it_did_not_write(tmp_path):
    (tmp_path / "precious.txt").write_text("keep me")
    r = subprocess.run(
        [sys.executable, "-m", "echoarena", "demo", "--out", str(tmp_path)], capture_output=True, text=True, timeout=120
    )
    assert r.returncode == 2 and "choose another --out" in r.stderr
    assert (tmp_path / "precious.txt").read_text() == "keep me"


def test_ranking_notes_name_every_pair_the_arena_orders_otherwise():
    from echoarena.demo import ranking_notes

    twin = {"a": 0.9, "b": 0.5, "c": 0.1}
    assert ranking_notes(twin, {"a": 0.8, "b": 0.4, "c": 0.0}) == [
        "the arena orders the rated policies as the twin does"
    ]
    notes = ranking_notes(twin, {"a": 0.3, "b": 0.4, "c": 0.3})
    assert notes[0].startswith("where the arena's order differs")
    assert "b above a (twin 0.50 < 0.90; arena 0.40 > 0.30)" in notes[1]
    assert "a and c tied" in notes[2] and len(notes) == 3  # b over c agrees
    # a twin tie is no disagreement; an arena side with no decided episode is said, not guessed
    notes = ranking_notes({"a": 0.5, "b": 0.5, "c": 0.1}, {"a": 0.2, "b": 0.6, "c": None})
    assert notes == [
        "the arena orders the rated policies as the twin does",
        "no rate on one side for c (no episodes, or all undecided by the judge)",
    ]


def test_the_demo_judges_as_the_headline_does_and_its_claim_holds_there():
    """The demo's docstring claims the headline's per-task order of its policies; it must use that run's judge, and
    the committed results must bear the claim out."""
    import json
    import tomllib
    from pathlib import Path

    from echoarena.demo import DEMO_JUDGE, DEMO_POLICIES, DEMO_TASK

    root = Path(__file__).resolve().parents[1]
    headline = tomllib.loads((root / "echoarena" / "configs" / "leaderboard-headline.toml").read_text())
    assert (root / headline["judge"]).resolve() == DEMO_JUDGE and (DEMO_JUDGE / "ensemble.json").is_file()
    rates = json.loads((root / "EVALUATION-results.json").read_text())["rates"]
    for env in ("twin", "joint"):
        r = [rates[env][p]["tasks"][DEMO_TASK]["rate"] for p in DEMO_POLICIES]
        assert r[0] - r[1] > 0.5 and r[1] - r[2] > 0.25, (env, r)

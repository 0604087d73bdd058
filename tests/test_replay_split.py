"""``benchmarks.replay_split``: a logged episode's joint commands, replayed chunk by chunk, are that episode again.

The benchmark's premise is that replaying a twin episode's recorded commands reproduces what the twin did, so the
twin's outcome is the right answer for the replay's frames. Checked on the real twin from a real MCAP log: the chunk
sizes read back from its round markers, the commands, and the outcome must all be the original episode's.
"""

from __future__ import annotations

import numpy as np
import pytest

from benchmarks.replay_split import ReplayPolicy, _chunks, agreement, summarise
from echoarena.arena import EpisodeSpec, TwinEnvironment, run_episodes
from echoarena.episode_recorder import EpisodeRecorder
from policies import registry
from storage import read_episode


@pytest.mark.slow
def test_a_logged_twin_episode_replayed_from_its_mcap_is_the_same_episode(tmp_path):
    specs = [EpisodeSpec("push_blue_target", 11 + k, p) for k, p in enumerate(["servo-expert", "servo-shaky"])]
    env = TwinEnvironment()
    rec = EpisodeRecorder(tmp_path / "mcap", env.embodiment)
    first = run_episodes(env, specs, lambda s: registry.make(s.policy, s.seed), frame_every=3, observers=[rec])
    paths = rec.finish(first)
    logs = {}
    for spec, r, path in zip(specs, first, paths, strict=True):
        c = read_episode(path)
        assert _chunks(c.round_markers, len(c.commands)) == r.chunks
        np.testing.assert_array_equal(c.commands, np.stack(r.commands))
        logs[spec] = (c.commands, r.chunks)
    env = TwinEnvironment()
    emb = env.embodiment.name
    again = run_episodes(env, specs, lambda s: ReplayPolicy(*logs[s], emb, ("side", "wrist"), (96, 96)), frame_every=3)
    for a, b in zip(first, again, strict=True):
        assert b.failure is None and b.chunks == a.chunks
        np.testing.assert_array_equal(np.stack(b.commands), np.stack(a.commands))
        assert b.outcome == a.outcome


def test_round_markers_that_do_not_cover_the_episode_are_refused():
    assert _chunks([{"steps": 15}, {"steps": 30}], 30) == [15, 15]
    with pytest.raises(ValueError, match="do not cover"):
        _chunks([{"steps": 15}, {"steps": 30}], 45)
    with pytest.raises(ValueError, match="do not cover"):
        _chunks([{"steps": 15}, {"steps": 15}, {"steps": 30}], 30)
    with pytest.raises(ValueError, match="chunks sum"):
        ReplayPolicy(np.zeros((10, 8)), [5, 4], "panda", ("side",), (96, 96))


def test_summary_rates_count_decided_episodes_and_agreement_compares_each_column_with_the_twin():
    """Per policy, a column's rate is over its decided episodes; the replay agrees where its verdict is the twin's
    outcome; Pearson/MMRV rank each column's rates against the twin's (a perfect column: 1 and 0)."""

    def row(p, seed, twin, replay, judge):
        return {
            "policy": p,
            "task": "t",
            "seed": seed,
            "twin": twin,
            "judge_on_twin": judge,
            "replay": replay,
            "replay_p": 0.5,
            "twin_kept": True,
            "replay_kept": None,
        }

    rows, closed = [], {}
    for p, n_success in [("a", 0), ("b", 1), ("c", 3), ("d", 4)]:
        for s in range(4):
            success = s < n_success
            rows.append(row(p, s, success, None if s == 3 else success, success))
            closed[(p, "t", s)] = {"success": not success if p == "a" else success, "kept": s % 2 == 0}
    summary = summarise(rows, closed)
    by = {s["policy"]: s for s in summary}
    assert by["c"]["twin"] == 0.75 and by["c"]["replay"] == 1.0 and by["c"]["replay_decided"] == 3
    assert by["a"]["closed_loop"] == 1.0 and by["a"]["closed_loop_kept"] == 0.5 and by["a"]["replay_kept"] is None
    assert all(s["replay_agrees"] == 1.0 for s in summary)
    agree = agreement(summary, learned={"b", "c", "d"})
    assert agree["all:judge_on_twin"]["pearson"] == pytest.approx(1.0) and agree["all:judge_on_twin"]["mmrv"] == 0
    assert agree["all:closed_loop"]["mmrv"] > 0  # policy a: never succeeds, always does in the closed loop
    assert agree["learned:replay"]["policies"] == 3


def test_a_run_carried_without_its_mcap_files_is_refused_with_the_fix(tmp_path, monkeypatch, capsys):
    """A headline carried to another machine holds its rows, not their MCAP logs: the replay cannot read the commands,
    so it stops before loading any model and says how to get them (``--mcap-from`` a re-recording)."""
    import json
    import sys

    from benchmarks import replay_split

    run = tmp_path / "headline"
    run.mkdir()
    (run / "config.json").write_text(
        json.dumps({"seed": 100000, "policies": ["p"], "world_models": [{"id": "joint", "path": "echoarena/models/x"}]})
    )
    row = {"env": "twin", "policy": "p", "task": "pick_place_red", "seed": 100000, "success": True, "steps": 30}
    (run / "episodes.jsonl").write_text(json.dumps(row | {"mcap": None}) + "\n")
    again = tmp_path / "again"
    (again / "mcap").mkdir(parents=True)
    (again / "mcap" / "e.mcap").write_bytes(b"x")
    (again / "episodes.jsonl").write_text(json.dumps(row | {"success": False, "mcap": "mcap/e.mcap"}) + "\n")
    for extra in ([], ["--mcap-from", str(again)]):  # the re-recording's episode had another outcome: not used
        monkeypatch.setattr(sys, "argv", ["replay_split", "--run", str(run), *extra])
        with pytest.raises(SystemExit) as e:
            replay_split.main()
        assert "1 twin episodes have no MCAP log" in str(e.value) and "--mcap-from" in str(e.value)
    assert "recorded again with another outcome are not used" in capsys.readouterr().out


def test_a_scene_whose_rerecording_ended_otherwise_is_left_out_and_named(tmp_path, capsys):
    """On another machine the twin is not bit for bit the same: a re-recorded episode that ended otherwise holds other
    commands than the carried row's outcome came from. With a re-recording given, that scene is left out (and named
    in the record); the others are replayed from their re-recorded files."""
    import json

    from benchmarks.replay_split import with_mcap

    run, again = tmp_path / "headline", tmp_path / "again"
    (again / "mcap").mkdir(parents=True)
    run.mkdir()
    rows, recorded = [], []
    for seed, credit_again in ((100000, 0.5), (100001, 0.75)):  # the second ended with other partial credit
        row = {"env": "twin", "policy": "p", "task": "push_blue_target", "seed": seed, "success": False, "steps": 60}
        rows.append(row | {"mcap": None, "partial_credit": 0.5})
        (again / "mcap" / f"{seed}.mcap").write_bytes(b"x")
        recorded.append(row | {"mcap": f"mcap/{seed}.mcap", "partial_credit": credit_again})
    (again / "episodes.jsonl").write_text("".join(json.dumps(r) + "\n" for r in recorded))
    kept, left_out = with_mcap(rows, run, [again])
    assert [r["seed"] for r in kept] == [100000] and (run / kept[0]["mcap"]).is_file()
    assert left_out == [{"policy": "p", "task": "push_blue_target", "seed": 100001}]
    assert "1 of 2 scenes left out" in capsys.readouterr().out

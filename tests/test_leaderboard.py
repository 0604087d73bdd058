"""The leaderboard job end to end on a tiny config: twin ground truth, the shipped world model, a frame judge trained
here, the report, resuming, config errors, the process-pool backend, and the annotation page in a real headless
Chromium overriding the judge."""

from __future__ import annotations

import json
import os
import shutil
import socket
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from echoarena.judge import FrameJudge, JudgeTrainConfig, evaluate_judge, train_judge
from echoarena.leaderboard import (
    LeaderboardConfig,
    WorldModelEntry,
    _key,
    load_rows,
    run_leaderboard,
    seed_twin_rows,
)
from echoarena.twin.generate import GenerateConfig, generate
from storage import EpisodeIndex
from storage.episode_inspect import verify

pytestmark = pytest.mark.slow
POLICIES = ["servo-expert", "servo-lost", "servo-biased"]
SHIPPED = Path(__file__).resolve().parents[1] / "echoarena" / "models" / "twin-joint"
# the shipped world model's frames (the judge trained here must read them)
SIZE = tuple(json.loads((SHIPPED / "echoarena.json").read_text())["image_size"])


@pytest.fixture(scope="module")
def judge_dir(tmp_path_factory):
    root = tmp_path_factory.mktemp("judge")
    data = root / "data"
    # at the shipped world models' image size: the judge is also trained on their replays of these episodes
    gen = GenerateConfig(tasks=("push_blue_target",), episodes=6, out=data, workers=1, seed=4242, image_size=SIZE)
    generate(gen, progress=False)
    out = root / "judge"
    r = train_judge(
        JudgeTrainConfig(data=[str(data)], val_data=[str(data)], out=str(out), steps=30, batch_size=8), progress=False
    )
    assert r["train_episodes"] == 6 and 0.5 <= r["metrics"]["threshold"] <= 0.99
    return out


def test_judge_calibration_picks_the_lowest_threshold_that_reaches_the_target():
    from echoarena.judge import calibrate_threshold

    y = np.array([1, 1, 1, 0, 0, 0, 1, 0], float)
    p = np.array([0.95, 0.9, 0.8, 0.1, 0.05, 0.2, 0.375, 0.575])  # the last two are wrong, and unsure-ish
    assert calibrate_threshold(p, y, 0.95) == 0.63  # both errors (confidence 0.625, 0.575) fall below it
    assert calibrate_threshold(p, y, 0.75) == 0.5  # 6 of 8 right is enough: confident everywhere
    assert calibrate_threshold(np.array([0.9, 0.1]), np.array([0.0, 1.0]), 0.95) == 0.99  # never right: most cautious


def test_judge_verdicts_and_evaluation(judge_dir, tmp_path):
    judge = FrameJudge.from_pretrained(judge_dir)
    ev = evaluate_judge(judge, [str(judge_dir.parent / "data")])
    o = ev["overall"]
    assert o["episodes"] == 6 and 0 <= o["confident"] <= 6 and o["coverage"] == pytest.approx(o["confident"] / 6)
    assert o["true_positive"] + o["true_negative"] + o["false_positive"] + o["false_negative"] == o["confident"]
    assert set(ev["per_task"]) == {"push_blue_target"}
    with pytest.raises(ValueError, match="task"):
        judge.judge([({"side": [], "wrist": []}, "fly")])
    with pytest.raises(FileNotFoundError, match="no judge"):
        FrameJudge.from_pretrained(tmp_path)


def test_judge_learns_from_and_is_scored_on_world_model_replays(judge_dir, tmp_path):
    """Open-loop replays of twin episodes through the shipped world model — the frames an arena shows the judge,
    labelled with the twin's outcome — for training, calibration and the judge's agreement on generated frames."""
    from echoarena.judge import frame_positions, load_episodes, replay_through, write_card
    from echoarena.wm.metrics_image import psnr
    from echoarena.wm.world_model import default_model_path

    data, wm = str(judge_dir.parent / "data"), str(default_model_path())
    eps = load_episodes([data], ("side", "wrist"))[:2]
    replay_through(eps, wm, k=6)
    first = [e.pop("generated") for e in eps]
    replay_through(eps, wm, k=6)
    # kept between trainings: a cached replay is read, not regenerated (a planted one comes back as planted); a
    # torn file is generated again, as it would have been
    cache = tmp_path / "replays"
    replay_through(eps, wm, k=6, cache=cache)
    files = sorted(cache.glob("*.npy"))
    assert len(files) == 2 and all(np.array_equal(e["generated"], g) for e, g in zip(eps, first, strict=True))
    planted = np.zeros_like(first[0])
    for f in files:
        if np.array_equal(np.load(f), first[0]):
            np.save(f, planted)
        else:
            f.write_bytes(b"torn")
    replay_through(eps, wm, k=6, cache=cache)
    assert np.array_equal(eps[0]["generated"], planted)
    # generated alone rather than in a batch of two: the same replay up to float rounding (measured: max 1 level)
    assert np.abs(eps[1]["generated"].astype(int) - first[1]).max() <= 2
    replay_through(eps, wm, k=6)  # uncached again, for the checks below
    model_db, repeat_db, flat_db = [], [], []
    for e, gen in zip(eps, first, strict=True):
        real = e["frames"][frame_positions(len(e["frames"]), 6)]
        assert gen.shape == real.shape and gen.dtype == np.uint8
        assert np.array_equal(gen, e["generated"])  # deterministic for the seed
        repeat = np.repeat(e["frames"][:1], len(real), 0)  # the baseline: the first frame, unchanged
        assert float(np.abs(gen.astype(int) - repeat).mean()) > 5.0  # drew something, not a copy (measured 28)
        model_db.append(float(np.mean(psnr(gen, real))))
        repeat_db.append(float(np.mean(psnr(repeat, real))))
        flat_db.append(float(np.mean(psnr(np.full_like(real, int(real.mean())), real))))  # one colour: no scene
    # Baselines measured here, on these episodes: the shipped model must predict them better than "nothing moves"
    # (repeating the first frame) and than a flat frame of the scene's mean colour, so frames of another scene or
    # out of step with the actions fail (measured at 3f874ea: 16.7 vs 14.7 and 12.6 dB).
    assert np.mean(model_db) >= np.mean(repeat_db) + 1.0, (model_db, repeat_db)
    assert np.mean(model_db) >= np.mean(flat_db) + 1.5, (model_db, flat_db)

    out = tmp_path / "judge-wm"
    r = train_judge(
        JudgeTrainConfig(data=[data], val_data=[data], out=str(out), steps=10, batch_size=8, world_models=[wm]),
        progress=False,
    )
    assert r["metrics"]["val_generated"]["episodes"] == 6 and r["config"]["world_models"] == [wm]
    ev = evaluate_judge(FrameJudge.from_pretrained(out), [data], world_models=[wm])
    g = ev["generated"][wm]
    assert g["overall"]["episodes"] == 6 and set(g["per_task"]) == {"push_blue_target"}
    card = write_card(out, ev, r["command"]).read_text()
    assert f"replayed open loop through the world model `{wm}`" in card and "generated by the world model" in card
    assert f" --world-model {wm} --card`" in card  # the command that reproduces the table, as argparse reads it
    # re-scored where the training data is gone (a fresh checkout): the card still says how that data was made
    flag = "" if SIZE == GenerateConfig.image_size else f" --image-size {SIZE[0]}x{SIZE[1]}"  # said when not default
    made = (
        f"`{data}` (`echoarena twin generate --task push_blue_target --episodes 6 --seed 4242{flag}`, 1 tasks, "
        "success ratio 0.5)"
    )
    assert made in card
    meta = judge_dir.parent / "data" / "meta" / "echoarena_generation.json"
    meta.rename(meta.with_suffix(".away"))
    try:
        assert made in write_card(out, ev, r["command"]).read_text()
    finally:
        meta.with_suffix(".away").rename(meta)
    with pytest.raises(FileNotFoundError, match="--world-model"):
        evaluate_judge(FrameJudge.from_pretrained(out), [data], world_models=[str(tmp_path)])
    with pytest.raises(ValueError, match="--replay-data"):
        train_judge(
            JudgeTrainConfig(data=[data], val_data=[data], out=str(out), world_models=[wm], replay_data=["elsewhere"]),
            progress=False,
        )


def _cfg(judge_dir, **kw) -> LeaderboardConfig:
    base = dict(
        name="tiny",
        policies=POLICIES,
        tasks=["push_blue_target"],
        episodes=2,
        twin_episodes=2,
        seed=300,
        judge=str(judge_dir),
        backend="inline",
        bootstrap=50,
        batch=8,
    )
    return LeaderboardConfig(**(base | kw))


def test_leaderboard_runs_reports_and_resumes(judge_dir, tmp_path):
    out = tmp_path / "lb"
    # a run too long for one sitting stops after max_minutes, with no report, and goes on where it stopped
    part = run_leaderboard(_cfg(judge_dir), out, progress=False, max_minutes=0)
    assert part["stopped"] and part["ran"] >= 1 and part["ran"] + part["missing"] == 12
    assert not (out / "results.json").exists() and len(load_rows(out)) == part["ran"]
    # ... and a last row cut off mid-line (the job killed while writing it) is not an episode: it is dropped
    with (out / "episodes.jsonl").open("a") as f:
        f.write(json.dumps(load_rows(out)[0])[:40])
    assert len(load_rows(out)) == part["ran"]
    res = run_leaderboard(_cfg(judge_dir), out, progress=False)
    assert res["ran"] == 12 - part["ran"]
    rows = load_rows(out)
    assert len(rows) == 12 and {r["env"] for r in rows} == {"twin", "joint"}
    assert all(line.startswith("{") for line in (out / "episodes.jsonl").read_text().splitlines())
    twin = [r for r in rows if r["env"] == "twin"]
    assert all(r["truth"] is not None and r["success"] in (True, False) for r in twin)
    arena = [r for r in rows if r["env"] == "joint"]
    assert all(r["judge"]["judge"] == "frames" and r["steps"] == 60 for r in arena)
    for r in rows:  # every episode has its MCAP file, intact, with the verdict in its metadata
        assert verify(out / r["mcap"]) == []
        # the blue cube and the target are in the side view's first frame, counted for the evaluation's evidence
        assert set(r["object_pixels"]) == {"side", "wrist"} and r["object_pixels"]["side"][0] > 8
    c = res["comparisons"]["joint"]
    assert c["arena_trials"] + c["undecided"] == 6 and c["twin_trials"] == 2 * c["policies"]
    # every Pearson/MMRV in results.json, recomputed from episodes.jsonl alone (not the project's metrics code)
    from test_report import assert_report_matches_episodes

    assert_report_matches_episodes(out)
    for f in ("results.json", "report.md", "report.html", "scatter.png", "success.png", "config.json"):
        assert (out / f).is_file(), f
    md = (out / "report.md").read_text()
    assert "Pearson" in md and "servo-expert" in md and "Bradley" in md
    index = EpisodeIndex(out / "index.sqlite")
    assert len(index.list(owner="leaderboard")) == 12
    # resuming runs nothing again; a changed seed is refused instead of mixing two settings
    before = (out / "episodes.jsonl").read_text()
    res2 = run_leaderboard(_cfg(judge_dir), out, progress=False)
    assert (out / "episodes.jsonl").read_text() == before and res2["ran"] == 0
    with pytest.raises(ValueError, match="seed"):
        run_leaderboard(_cfg(judge_dir, seed=301), out, progress=False)
    # ... and so is other weights under a name whose episodes are already there (a judge retrained in place)
    ids_path = out / "model_ids.json"
    ids = json.loads(ids_path.read_text())
    assert set(ids) >= {"joint", "judge"} and ids == res["model_ids"]
    # the repository's models by their place in it (a committed results file names no machine's folders); others
    # by their own path
    assert ids["joint"].startswith("echoarena/models/twin-joint sha256:")
    assert ids["judge"].startswith(f"{judge_dir} sha256:")
    ids_path.write_text(json.dumps(dict(ids, judge=ids["judge"].rsplit(":", 1)[0] + ":0123456789abcdef")))
    with pytest.raises(ValueError, match=r"other weights \(judge: .*sha256:0123456789abcdef → .*; use a new --out"):
        run_leaderboard(_cfg(judge_dir), out, progress=False)
    assert (out / "episodes.jsonl").read_text() == before
    # ... unless asked to run again what those weights made (the judge's: every arena episode), keeping the rest
    res3 = run_leaderboard(_cfg(judge_dir), out, progress=False, rerun_changed=True)
    assert res3["ran"] == 6 and json.loads(ids_path.read_text()) == ids
    (aside,) = (out / "superseded").iterdir()
    assert json.loads((aside / "model_ids.json").read_text())["judge"].endswith(":0123456789abcdef")
    old_rows = [json.loads(ln) for ln in (aside / "episodes.jsonl").read_text().splitlines()]
    assert sorted(_key(r) for r in old_rows) == sorted(_key(r) for r in load_rows(out) if r["env"] == "joint")
    assert all(verify(aside / r["mcap"]) == [] for r in old_rows)  # their MCAP files moved beside them, intact
    assert [r for r in load_rows(out) if r["env"] == "twin"] == twin  # the ground truth did not run again
    assert len(index.list(owner="leaderboard")) == 18  # the store keeps the set-aside episodes, marked
    assert sum(bool((e["extra"] or {}).get("superseded")) for e in index.list(owner="leaderboard")) == 6
    # the evaluation report is written from the run's files alone
    from echoarena.evaluation_document import write_evaluation

    ev = write_evaluation(out, tmp_path / "EVALUATION.md")
    assert (tmp_path / "EVALUATION.md").read_text() == ev
    # ... with the run's results.json beside it, from which a reader recomputes the rank figures without the run
    carried = json.loads((tmp_path / "EVALUATION-results.json").read_text())
    assert carried == json.loads((out / "results.json").read_text()) and "`EVALUATION-results.json`" in ev
    j = carried["comparisons"]["joint"]
    n = j["arena_trials"] + j["undecided"]
    met = "met" if j["undecided"] <= 0.1 * n else "missed"
    assert f"- Judge-undecided episodes ≤ 10%: {met} ({j['undecided']} of {n}," in ev
    pols = [p for p in POLICIES if carried["rates"]["joint"][p]["all"]["rate"] is not None]
    twin_r, arena_r = ([carried["rates"][e][p]["all"]["rate"] for p in pols] for e in ("twin", "joint"))
    # (two episodes a policy: the arena may rate all three alike, and then Pearson is undefined in both)
    with np.errstate(invalid="ignore", divide="ignore"):
        expected = float(np.corrcoef(twin_r, arena_r)[0, 1])
    shown = carried["comparisons"]["joint"]["pearson"]
    if np.isfinite(expected):
        assert shown == pytest.approx(expected)
    else:
        assert shown is None or not np.isfinite(shown)
    # the expected rate (the judge's mean p(success), no episode left out) rates every policy the judge saw
    pm = carried["comparisons"]["joint"]["p_mean"]
    assert pm["policies"] >= carried["comparisons"]["joint"]["policies"] and "With no episode left out" in ev
    assert f"| joint | {pm['policies']} | expected (all episodes) | {pm['pearson']:.2f} [" in ev
    assert "judge's expected rate (mean p(success), no episode left out): " in ev
    assert f"(Pearson {pm['pearson']:.2f}, MMRV {pm['mmrv']:.3f} on {pm['policies']} policies" in ev
    # the same scene in the twin and the arena, frame by frame, drawn from the MCAP files and named in the text
    from PIL import Image

    with Image.open(tmp_path / "EVALUATION-frames.jpg") as strip:
        assert strip.size == (9 * SIZE[1], 2 * SIZE[0])  # first frame + 8, one row per env (twin, joint)
    assert "![the same scenes in the twin and in each arena](EVALUATION-frames.jpg)" in ev
    best = min(POLICIES, key=lambda p: (-np.mean([r["success"] for r in twin if r["policy"] == p]), p))
    assert f"push_blue_target (`{best}`, seed 300)" in ev
    # a row carried over from another machine has no MCAP file here: the strip takes a scene whose files all are
    gone = out / next(r for r in twin if r["policy"] == best and r["seed"] == 300)["mcap"]
    kept = gone.read_bytes()
    gone.unlink()
    ev_carried = write_evaluation(out, tmp_path / "EVALUATION-carried.md")
    assert f"(`{best}`, seed 300)" not in ev_carried and "push_blue_target (`" in ev_carried
    gone.write_bytes(kept)
    # the whole run carried to another machine as its rows alone: the MCAP evidence kept beside the document stands
    # in for the files, said so, for the same rows only

    sharp = ev.split("stay sharp?")[1].split("###")[0]
    bare = tmp_path / "carried-run"
    shutil.copytree(out, bare, ignore=shutil.ignore_patterns("mcap", "*.sqlite*"))
    evidence = json.loads((tmp_path / "EVALUATION-mcap.json").read_text())
    assert evidence["episodes_read"] == sum(1 for r in load_rows(out) if r["policy"] in POLICIES and r.get("mcap"))
    ev_bare = write_evaluation(bare, tmp_path / "EVALUATION.md")
    sharp_bare = ev_bare.split("stay sharp?")[1].split("###")[0]
    assert sharp_bare.split("The run's MCAP files are not on this machine")[0].strip() == sharp.strip()
    assert f"are those read from {evidence['episodes_read']} of them" in ev_bare
    assert "![the same scenes in the twin and in each arena](EVALUATION-frames.jpg)" in ev_bare
    lines = (bare / "episodes.jsonl").read_text().splitlines()
    (bare / "episodes.jsonl").write_text("\n".join(lines[:-1]) + "\n")  # other rows: the kept evidence is not theirs
    ev_other = write_evaluation(bare, tmp_path / "EVALUATION.md")
    assert "stay sharp?" not in ev_other and "EVALUATION-frames.jpg" not in ev_other
    assert json.loads((tmp_path / "EVALUATION-mcap.json").read_text()) == evidence  # nothing already written is lost
    rank = ev.split("## Rank agreement with the twin")[1].split("##")[0]
    assert f"| joint | {c['policies']} | {c['twin_trials']} / {c['arena_trials']} |" in rank
    section = ev.split("stay in the picture?")[1].split("###")[0]
    vis = [ln.split(" | ") for ln in section.splitlines() if ln.startswith("| ")][1:]
    assert [v[0] for v in vis] == ["| twin", "| joint"]
    assert all(v[3] == "6" for v in vis)  # side view: every episode starts with its objects in sight
    # fine detail over the first observation's, from the MCAP files (and the arena's codec): the twin stays sharp,
    # the arena's frames hold no more than its codec's round trip does
    sharp = ev.split("stay sharp?")[1].split("###")[0]
    det = {v[0]: v for v in (ln.split(" | ") for ln in sharp.splitlines() if ln.startswith("| ")) if v[0] != "| env"}
    assert set(det) == {"| twin", "| joint"} and all(v[5].rstrip(" |") == "6" for v in det.values())
    assert det["| twin"][1] == "—" and float(det["| twin"][3]) > 0.8
    codec, last = float(det["| joint"][1]), float(det["| joint"][3])
    assert 0 < codec < 0.8 and last < 0.8
    # "what bounds it" restates the evidence's own numbers for each arena that has rank-agreement numbers
    bounds = ev.split("## What bounds it")[1].split("## Evidence")[0]
    if c.get("pearson") is not None:
        assert f"last side-view frame of {100 * float(vis[1][2]):.0f}% of its closed-loop episodes" in bounds
        assert f"it left {c['undecided']} of {c['arena_trials'] + c['undecided']} episodes undecided" in bounds
        j = det["| joint"]
        assert f"(last frame {j[3]}, first step {j[2]}, the codec's round trip {j[1]} of the first" in bounds
    else:
        assert "`joint` (Pearson" not in bounds
    # the committed benchmark records explain the shipped models, not this tiny one: said, and not read as its bounds
    assert "**Not matched to this run's models.**" in ev and "Not read here: `benchmarks/results/" in bounds
    # the judge's agreement on world-model replays, scored after the run (as `make headline` does) on the same
    # weights, is read from its folder; under other weights the run's own record stands
    from echoarena.wm.world_model import default_model_path

    assert "has not been scored on world-model frames yet" in ev
    o = {"episodes": 7, "coverage": 0.5, "accuracy_confident": 0.75, "accuracy_all_forced": 0.6}
    scored = {"overall": dict(o, false_positive=1, false_negative=2), "generated": {}}
    scored["generated"][str(default_model_path())] = {"overall": scored["overall"]}
    (judge_dir / "judge_eval.json").write_text(json.dumps(scored))
    results = (out / "results.json").read_text()
    try:
        assert "| joint | 7 | 0.50 | 0.75 | 0.60 | 1 | 2 |" in write_evaluation(out, tmp_path / "EVALUATION3.md")
        other = json.loads(results)
        other["model_ids"]["judge"] = other["model_ids"]["judge"].rsplit(":", 1)[0] + ":0123456789abcdef"
        (out / "results.json").write_text(json.dumps(other))
        assert "| joint | 7 |" not in write_evaluation(out, tmp_path / "EVALUATION3.md")
    finally:
        (judge_dir / "judge_eval.json").unlink()
        (out / "results.json").write_text(results)
    # rows written before the leaderboard stored the counts are counted on their MCAP files' frames
    old = [json.loads(x) for x in (out / "episodes.jsonl").read_text().splitlines()]
    stripped = [{k: v for k, v in r.items() if k != "object_pixels"} for r in old]
    (out / "episodes.jsonl").write_text("".join(json.dumps(r) + "\n" for r in stripped))
    again = write_evaluation(out, tmp_path / "EVALUATION2.md").split("stay in the picture?")[1].split("###")[0]
    assert "(12 episodes counted on their MCAP files' JPEG frames.)" in again
    vis2 = [ln.split(" | ") for ln in again.splitlines() if ln.startswith("| ")][1:]
    assert [v[3] for v in vis2] == ["6", "6"] and abs(float(vis2[0][1]) - float(vis[0][1])) < 0.15


def test_two_world_models_of_one_interface_keep_their_own_episode_files(judge_dir, tmp_path):
    """Checkpoints of one interface side by side (the A/B a lab runs): each world model's episodes are written to
    files named by its id, not by the interface they share, so neither overwrites the other's."""
    from echoarena.wm.world_model import default_model_path
    from storage.recover import read_episode

    out = tmp_path / "ab"
    wms = [WorldModelEntry("joint"), WorldModelEntry("joint-copy", path=str(default_model_path()))]
    run_leaderboard(
        _cfg(judge_dir, policies=POLICIES[:2], episodes=1, twin_episodes=1, world_models=wms), out, progress=False
    )
    rows = [r for r in load_rows(out) if r["env"] != "twin"]
    assert sorted(r["env"] for r in rows) == ["joint", "joint", "joint-copy", "joint-copy"]
    assert len({r["mcap"] for r in rows}) == 4 and not list((out / "mcap").glob("*.interrupted"))
    for r in rows:
        assert r["mcap"].endswith(f"__wm-{r['env']}.mcap") and verify(out / r["mcap"]) == []
        assert read_episode(out / r["mcap"]).meta["world_model"] == r["env"]


def test_config_errors_name_the_field(tmp_path, judge_dir):
    bad = tmp_path / "bad.toml"
    bad.write_text('name = "x"\npolicy = ["servo-expert"]\n')
    with pytest.raises(ValueError, match="unknown field.*policy"):
        LeaderboardConfig.from_file(bad)
    bad.write_text('policies = ["servo-expert", "servo-nope"]\n')
    with pytest.raises(ValueError, match="servo-nope"):
        LeaderboardConfig.from_file(bad)
    bad.write_text('backend = "slurm"\n')
    with pytest.raises(ValueError, match="backend"):
        LeaderboardConfig.from_file(bad)
    bad.write_text("[[world_models]]\nid = 'a'\nweights = 'x'\n")
    with pytest.raises(ValueError, match="weights"):
        LeaderboardConfig.from_file(bad)
    bad.write_text("episodes = [")
    with pytest.raises(ValueError, match="TOML"):
        LeaderboardConfig.from_file(bad)
    with pytest.raises(ValueError, match="twin"):
        LeaderboardConfig(world_models=[WorldModelEntry("twin")])
    bad.write_text('precision = "fp16"\n')
    with pytest.raises(ValueError, match=r"precision: 'fp16' is not one of"):
        LeaderboardConfig.from_file(bad)
    with pytest.raises(ValueError, match="precision: 'bf16' applies to local world models"):
        LeaderboardConfig(precision="bf16", world_models=[WorldModelEntry("far", url="http://127.0.0.1:1")])
    # "auto" is read as what this CPU runs fast (bf16 where it has AMX), fp32 for a served model
    import torch

    assert LeaderboardConfig(precision="auto").precision == ("bf16" if torch.cpu._is_amx_tile_supported() else "fp32")
    far = [WorldModelEntry("far", url="http://127.0.0.1:1")]
    assert LeaderboardConfig(precision="auto", world_models=far).precision == "fp32"
    # rows of one precision are not mixed with another's; a run from before the setting counts as fp32
    from echoarena.leaderboard import _check_same_setting

    _check_same_setting({"seed": 1}, {"seed": 1, "precision": "fp32"}, tmp_path)
    with pytest.raises(ValueError, match=r"other \['precision'\].* with --twin-from .* to keep its twin episodes"):
        _check_same_setting({"seed": 1}, {"seed": 1, "precision": "bf16"}, tmp_path)
    # ... unless the folder holds twin rows only (the headline's ground truth run on its own first): the arena-only
    # settings never touched them, while a setting the twin rows depend on is still refused
    arena_only = {"seed": 1, "precision": "bf16", "steps": 4, "sampler": "ddpm", "judge": "j"}
    _check_same_setting({"seed": 1, "steps": 1}, arena_only, tmp_path, arena_rows=False)
    with pytest.raises(ValueError, match=r"other \['seed'\]"):
        _check_same_setting({"seed": 1}, {**arena_only, "seed": 2}, tmp_path, arena_rows=False)
    with pytest.raises(ValueError, match=r"other \['judge', 'precision', 'sampler', 'steps'\]"):
        _check_same_setting({"seed": 1, "steps": 1}, arena_only, tmp_path, arena_rows=True)
    # the detail carry likewise: a run from before it decoded its frames as they were, and is not continued with it
    with pytest.raises(ValueError, match=r"other \['detail_carry'\]"):
        _check_same_setting({"seed": 1}, {"seed": 1, "detail_carry": 0.2}, tmp_path)
    _check_same_setting({"seed": 1}, {"seed": 1, "detail_carry": 0.0}, tmp_path)
    assert LeaderboardConfig.from_stored({"seed": 1}).detail_carry == 0.0
    # a folder of twin rows alone takes a retrained judge (it judged none of them), never a policy's new weights
    from echoarena.leaderboard import _check_same_models

    (tmp_path / "gt").mkdir()
    (tmp_path / "gt" / "model_ids.json").write_text(json.dumps({"judge": "j sha256:aa", "policy p": "p sha256:bb"}))
    merged = _check_same_models(tmp_path / "gt", {"judge": "j sha256:cc", "policy p": "p sha256:bb"}, arena_rows=False)
    assert merged["judge"] == "j sha256:cc"
    with pytest.raises(ValueError, match=r"other weights \(policy p: p sha256:bb → p sha256:dd\)"):
        _check_same_models(tmp_path / "gt", {"policy p": "p sha256:dd"}, arena_rows=False)
    assert LeaderboardConfig().detail_carry == 0.2
    bad.write_text("detail_carry = 3\n")
    with pytest.raises(ValueError, match=r"detail_carry: expected a number in \[0, 1\]"):
        LeaderboardConfig.from_file(bad)
    # A world model of another framing than the judge's (the shipped 128² export, a judge that reads 96² frames, as
    # the first twin's did) is refused before any episode runs, naming both sizes and the fix — not when its first
    # batch is judged.
    reframed = SHIPPED
    other = shutil.copytree(judge_dir, tmp_path / "judge-96")
    conf = json.loads((other / "config.json").read_text())
    (other / "config.json").write_text(json.dumps(dict(conf, image_size=[96, 96])))
    cfg = LeaderboardConfig(
        policies=POLICIES[:2],
        tasks=["push_blue_target"],
        episodes=1,
        twin_episodes=1,
        world_models=[WorldModelEntry("new", path=str(reframed))],
        judge=str(other),
        backend="inline",
    )
    with pytest.raises(ValueError, match=r"world_models\[new\]: .* at 128x128; the judge .* at 96x96; train a judge"):
        run_leaderboard(cfg, tmp_path / "lb", progress=False)
    assert not (tmp_path / "lb" / "episodes.jsonl").is_file() or not load_rows(tmp_path / "lb")


def test_process_pool_backend(judge_dir, tmp_path):
    cfg = _cfg(judge_dir, backend="process", workers=2, episodes=0, world_models=[], policies=POLICIES[:2])
    run_leaderboard(cfg, tmp_path / "pool", progress=False)
    rows = load_rows(tmp_path / "pool")
    assert len(rows) == 4 and all(r["env"] == "twin" for r in rows)


def _chromium() -> str | None:
    return shutil.which("chromium") or shutil.which("chromium-browser")


def test_annotation_page_in_headless_chromium_overrides_the_judge(judge_dir, tmp_path):
    if not _chromium() and not os.environ.get("ECHOARENA_REQUIRE_BROWSER"):
        pytest.skip("no Chromium on this machine (CI installs Debian's chromium and sets ECHOARENA_REQUIRE_BROWSER)")
    import uvicorn
    from playwright.sync_api import sync_playwright

    from api.service import ServiceConfig, create_app
    from echoarena.wm.world_model import WorldModel

    out = tmp_path / "lb"
    run_leaderboard(_cfg(judge_dir, policies=POLICIES[:2], episodes=1, twin_episodes=1), out, progress=False)
    store = tmp_path / "store"
    index = EpisodeIndex(store / "index.sqlite")
    key = index.create_key("annotator-1")
    app = create_app(
        {"joint": WorldModel.from_pretrained()},
        ServiceConfig(store=str(store)),
        index=index,
        leaderboards={"tiny": out},
    )
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    server = uvicorn.Server(uvicorn.Config(app, host="127.0.0.1", port=port, log_level="error"))
    th = threading.Thread(target=server.run, daemon=True)
    th.start()
    while not server.started:
        time.sleep(0.05)
    try:
        with sync_playwright() as p:
            browser = p.chromium.launch(
                executable_path=_chromium(),
                args=[
                    "--no-sandbox",
                    "--disable-gpu",
                    "--disable-quic",
                    "--no-first-run",
                    "--disable-background-networking",
                    "--disable-component-update",
                    "--disable-sync",
                ],
            )
            page = browser.new_page()
            page.goto(f"http://127.0.0.1:{port}/leaderboards/tiny/annotate")
            page.fill("#key", key)
            page.click("#load")
            page.wait_for_selector(".ep")
            listed = page.locator(".ep").all_inner_texts()
            # blind: world-model episodes only (the run has 2 twin + 2 arena), by number and task, no policy or seed
            assert len(listed) == 2 and all(t.startswith("episode ") and "push_blue_target" in t for t in listed)
            assert not any(p in t for t in listed for p in [*POLICIES, "joint", "twin", "seed"])
            first = page.locator(".ep").first
            first.click()
            title = page.inner_text("#title")
            assert title.startswith("Episode 1: push_blue_target") and "servo" not in page.inner_text("#main")
            page.wait_for_function("document.getElementById('img-side').naturalWidth > 0")
            assert page.eval_on_selector("#img-side", "i => i.naturalWidth") == SIZE[1]
            page.fill("#scrub", "0")
            page.dispatch_event("#scrub", "input")
            page.wait_for_function("document.getElementById('frameno').textContent.startsWith('0 /')")
            page.select_option("#rubric", "binary")
            page.check("input[name=stage][value='1']")
            page.click("#save")
            page.wait_for_function("document.getElementById('status').textContent.startsWith('saved')")
            # the report page served by the service shows the leaderboard
            page.goto(f"http://127.0.0.1:{port}/leaderboards/tiny")
            assert "Leaderboard" in page.content()
            browser.close()
    finally:
        server.should_exit = True
        th.join(timeout=30)
    results = json.loads((out / "results.json").read_text())
    assert results["human_labels"] == 1
    assert results["comparisons"]["joint"]["decided_by"].get("human") == 1
    labels = [lab for r in load_rows(out) for lab in EpisodeIndex(out / "index.sqlite").labels(r["episode_id"])]
    assert len(labels) == 1 and labels[0]["annotator"] == "annotator-1" and labels[0]["success"] in (1, True)


def test_ray_backend_on_a_local_cluster(judge_dir, tmp_path):
    pytest.importorskip("ray", reason="Ray is the optional 'ray' extra (make test installs it)")
    out = tmp_path / "ray"
    cfg = _cfg(judge_dir, backend="ray", workers=2, episodes=1, twin_episodes=1, policies=POLICIES[:2])
    run_leaderboard(cfg, out, progress=False)
    rows = load_rows(out)
    assert sorted((r["env"], r["policy"]) for r in rows) == sorted(
        [("twin", p) for p in POLICIES[:2]] + [("joint", p) for p in POLICIES[:2]]
    )
    assert all(verify(out / r["mcap"]) == [] for r in rows)


def test_model_digest_covers_what_defines_a_model_not_its_reports(tmp_path):
    """A policy's normalisation statistics change what it does, so they change its id; a card rewritten with new
    metrics (``--cards``) or a fresh fidelity report does not."""

    from echoarena.leaderboard import model_digest
    from policies import registry

    src = registry.REFERENCE["act-6000"].folder
    folder = tmp_path / "act"
    shutil.copytree(src, folder)
    before = model_digest(folder)
    assert before == model_digest(src)
    (folder / "README.md").write_text("rates rewritten\n")
    (folder / "fidelity.json").write_text("{}")
    assert model_digest(folder) == before
    meta = json.loads((folder / "policy.json").read_text())
    meta["action_std"][0] *= 2
    (folder / "policy.json").write_text(json.dumps(meta))
    assert model_digest(folder) != before


def _alive(pid: int) -> bool:
    """Any thread of the process still running (a leader that exited shows Z while its other threads run on)."""
    try:
        states = [t.read_text().rsplit(")", 1)[1].split()[0] for t in Path(f"/proc/{pid}/task").glob("*/stat")]
    except OSError:
        return False
    return any(st not in ("Z", "X") for st in states)


def test_a_pool_worker_dies_with_its_killed_parent(tmp_path):
    """What the leaderboard's pool workers arm at start (``die_with_parent``): kill -9 of the job takes them along,
    so no orphan goes on writing episode files that a rerun writes again."""
    import signal
    import subprocess
    import sys

    pidfile = tmp_path / "worker.pid"
    parent = (
        "import multiprocessing as mp, os, time\n"
        "def work(ppid, path):\n"
        "    from echoarena.leaderboard import die_with_parent\n"
        "    die_with_parent(ppid)\n"
        "    open(path, 'w').write(str(os.getpid()))\n"
        "    time.sleep(120)\n"
        "if __name__ == '__main__':\n"
        f"    p = mp.get_context('spawn').Process(target=work, args=(os.getpid(), {str(pidfile)!r}))\n"
        "    p.start()\n"
        "    time.sleep(120)\n"
    )
    script = tmp_path / "parent.py"
    script.write_text(parent)
    proc = subprocess.Popen([sys.executable, str(script)], cwd=Path(__file__).resolve().parents[1])
    try:
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline and not (pidfile.is_file() and pidfile.read_text()):
            time.sleep(0.1)
        worker = int(pidfile.read_text())
        assert _alive(worker)
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=30)
    deadline = time.monotonic() + 10
    while time.monotonic() < deadline and _alive(worker):
        time.sleep(0.1)
    assert not _alive(worker), "the worker outlived its killed parent"


def test_a_run_folder_in_use_is_refused_with_a_message(judge_dir, tmp_path):
    import subprocess
    import sys

    from storage.reconcile import StoreLock

    cfg = tmp_path / "lb.toml"
    cfg.write_text('policies = ["servo-expert", "servo-slow"]\ntasks = ["push_blue_target"]\nworld_models = []\n')
    out = tmp_path / "run"
    cmd = [sys.executable, "-m", "echoarena", "leaderboard", "--config", str(cfg), "--out", str(out), "--quiet"]
    with StoreLock(out, "leaderboard run folder"):  # as a live job holds it
        busy = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    assert busy.returncode != 0 and "in use by pid" in busy.stderr and "choose another folder" in busy.stderr, (
        busy.stderr[-2000:]
    )
    assert not (out / "config.json").exists()  # refused before it touched anything
    StoreLock(out).release()  # and free again once the holder let go


def test_a_new_arena_setting_runs_against_another_runs_twin_episodes(judge_dir, tmp_path):
    """--twin-from: a new run folder starts with another run's twin rows and MCAP files (their ground truth depends
    on no world-model setting), so only the arena's episodes run — here with the wrist warp from the first
    observation, which the run records and a resume under the other setting refuses; a run whose twin settings
    differ is refused by name."""
    src = tmp_path / "round"
    run_leaderboard(_cfg(judge_dir, policies=POLICIES[:2], episodes=1, twin_episodes=2), src, progress=False)
    cfg = _cfg(judge_dir, policies=POLICIES[:2], episodes=1, twin_episodes=2, reproject_from="first")
    out = tmp_path / "first"
    res = run_leaderboard(cfg, out, progress=False, twin_from=src)
    assert res["ran"] == 2  # the arena's episodes alone: the twin's four came from src
    twin = lambda d: sorted(  # noqa: E731
        (r["policy"], r["seed"], r["success"]) for r in load_rows(d) if r["env"] == "twin"
    )
    assert twin(out) == twin(src) and len(twin(out)) == 4
    assert all(verify(out / r["mcap"]) == [] for r in load_rows(out))
    assert json.loads((out / "config.json").read_text())["reproject_from"] == "first"
    assert "reproject_from = first" in (out / "report.md").read_text()
    with pytest.raises(ValueError, match="reproject_from"):
        run_leaderboard(_cfg(judge_dir, policies=POLICIES[:2], episodes=1, twin_episodes=2), out, progress=False)
    with pytest.raises(ValueError, match=r"other \['seed'\]"):
        run_leaderboard(_cfg(judge_dir, seed=301, policies=POLICIES[:2]), tmp_path / "x", progress=False, twin_from=src)
    with pytest.raises(ValueError, match="reproject_from 'last'"):
        _cfg(judge_dir, reproject_from="last")
    # a carried run (make headline's rows without their MCAP files, on a new machine): its rows come without them
    shutil.rmtree(src / "mcap")
    carried = tmp_path / "carried"
    assert seed_twin_rows(cfg, carried, src) == 4
    rows = load_rows(carried)
    assert twin(carried) == twin(src) and all(r["mcap"] is None for r in rows)


REPO = Path(__file__).resolve().parents[1]


# learned-policy-screen.toml ranks `make twin-policies`' run folders (runs/policy-*), which no checkout ships
SHIPPED_CONFIGS = [
    p for p in sorted((REPO / "echoarena" / "configs").glob("*.toml")) if p.name != "learned-policy-screen.toml"
]


@pytest.mark.parametrize("path", SHIPPED_CONFIGS, ids=lambda p: p.name)
def test_shipped_configs_parse_and_name_models_that_are_shipped(path, monkeypatch):
    """Every config the Makefile and README run on shipped models (`make headline`, `headline-next`, the demo's) must
    load as it is, and the world models and judge it names by path must be in the package: a typo or a renamed model
    otherwise shows only hours into a run."""
    monkeypatch.chdir(REPO)  # the configs' model paths are relative to the repository root, as `make` runs them
    cfg = LeaderboardConfig.from_file(path)
    assert cfg.policies and cfg.tasks
    for w in cfg.world_models:
        if w.path:
            assert (REPO / w.path / "echoarena.json").is_file(), f"{path.name}: world model {w.id} at {w.path}"
    if cfg.judge:
        assert (REPO / cfg.judge).is_dir(), f"{path.name}: judge {cfg.judge}"


def test_object_visibility_by_task_and_where_the_lost_episodes_are():
    """The evaluation's objects section splits the lost episodes by task, and "What bounds it" names the task that
    holds most of them (the headline-next run: 74 of 105 in the push scenes) — a pooled share hides that."""
    from echoarena.evaluation_document import _object_visibility, _what_bounds_it

    per = {
        ("twin", "side", "push"): [1.0, 0.9, 0.1, 1.2],  # 1 of 4 lost
        ("twin", "side", "pick"): [1.0, 1.1, 0.8, 0.9],
        ("joint", "side", "push"): [0.0, 0.1, 0.2, 0.9],  # 3 of 4
        ("joint", "side", "pick"): [0.05, 1.0, 1.0, 1.0],  # 1 of 4
    }
    section = "\n".join(_object_visibility(per, 0, ["twin", "joint"]))
    pooled = [ln.split(" | ") for ln in section.split("####")[0].splitlines() if ln.startswith("| ")][1:]
    assert [(v[0], v[2], v[3].rstrip(" |")) for v in pooled] == [("| twin", "0.12", "8"), ("| joint", "0.50", "8")]
    by_task = section.split("#### By task")[1]
    assert "| env | view | pick | push |" in by_task
    assert "| twin | side | 0 of 4 | 1 of 4 |" in by_task and "| joint | side | 1 of 4 | 3 of 4 |" in by_task
    c = {"pearson": 0.5, "mmrv": 0.1, "arena_trials": 8, "undecided": 0, "paired_episode_agreement": 0.7}
    bounds = "\n".join(_what_bounds_it({"joint": c}, ["joint"], per, {}, {}))
    assert (
        "frame of 50% of its closed-loop episodes (the twin, same scenes: 12%), 3 of those 4 among the 4 of `push`"
        in bounds
    )
    # no task holds more than half of them (3 and 3): nothing named
    even = {**per, ("joint", "side", "pick"): [0.0, 0.1, 0.2, 1.0]}
    assert "among the" not in "\n".join(_what_bounds_it({"joint": c}, ["joint"], even, {}, {}))


def test_a_benchmark_record_is_matched_to_the_run_by_the_weights_it_names(tmp_path):
    """Evidence that explains a run's shortfall must be of that run's models: a record whose world model (as the arena
    it names) and judge are the run's is read; other weights, or none recorded, are named instead."""
    from echoarena.evaluation_document import _other_weights

    res = {"model_ids": {"joint": "m/twin-joint sha256:aaaa", "ee_pose": "m/p sha256:bbbb", "judge": "j sha256:cccc"}}
    rec = tmp_path / "bench.json"
    assert _other_weights(tmp_path / "absent.json", res) is None  # not measured: its own section says so
    rec.write_text(json.dumps({"command": "x", "rows": []}))
    assert "names no weights" in _other_weights(rec, res)
    # the same hashes under another folder name (another machine's checkout) are the same weights
    rec.write_text(
        json.dumps({"weights": {"world_model": "/elsewhere/twin-joint sha256:aaaa", "judge": "j sha256:cccc"}})
    )
    assert _other_weights(rec, res) is None
    rec.write_text(json.dumps({"arena": "ee_pose", "weights": {"world_model": "m/twin-joint sha256:aaaa"}}))
    why = _other_weights(rec, res)
    assert "world_model `m/twin-joint sha256:aaaa`, this run's `m/p sha256:bbbb`" in why
    rec.write_text(json.dumps({"arena": "ee_delta", "weights": {"world_model": "m/d sha256:dddd"}}))
    assert "which this run does not have" in _other_weights(rec, res)
    rec.write_text(json.dumps({"weights": {"world_model": "m/twin-joint sha256:aaaa", "judge": "j sha256:eeee"}}))
    assert (
        _other_weights(rec, res)
        == "it was measured on other weights: judge `j sha256:eeee`, this run's `j sha256:cccc`"
    )
    # a section that reads only what MuJoCo decided is matched on the world model alone
    assert _other_weights(rec, res, read=("world_model",)) is None


def test_a_carried_runs_twin_episodes_take_their_frames_from_a_rerecording_with_the_same_outcome(tmp_path):
    """A headline carried to another machine keeps its rows, not their MCAP files; the frames sections read the same
    episodes recorded again (same seed) — only where the outcome is the carried row's, so no other episode stands in."""
    from echoarena.leaderboard import rerecorded_rows

    def run(name: str, rows: list[dict]) -> Path:
        d = tmp_path / name
        (d / "mcap").mkdir(parents=True)
        for r in rows:
            if r["mcap"]:
                (d / r["mcap"]).write_bytes(b"x")
        (d / "episodes.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
        return d

    def row(seed: int, success: bool, mcap: str | None) -> dict:
        return {"env": "twin", "policy": "p", "task": "t", "seed": seed, "success": success, "steps": 30, "mcap": mcap}

    main = run("main", [row(1, True, None), row(2, False, None), row(3, True, "mcap/own.mcap"), row(4, True, None)])
    again = run("again", [row(1, True, "mcap/a1.mcap"), row(2, True, "mcap/a2.mcap"), row(3, True, "mcap/a3.mcap")])
    rows, said = rerecorded_rows(load_rows(main), main, [again])
    by = {r["seed"]: r["mcap"] for r in rows}
    assert by == {1: "../again/mcap/a1.mcap", 2: None, 3: "mcap/own.mcap", 4: None}
    assert (main / by[1]).is_file()
    assert said.startswith("1 episode(s) whose MCAP files") and "1 recorded again with another outcome" in said
    assert rerecorded_rows(load_rows(main), main, []) == (load_rows(main), "")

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

import numpy as np
import pytest

from echoarena.judge import FrameJudge, JudgeTrainConfig, evaluate_judge, train_judge
from echoarena.leaderboard import LeaderboardConfig, WorldModelEntry, load_rows, run_leaderboard
from echoarena.twin.generate import GenerateConfig, generate
from storage import EpisodeIndex
from storage.inspect import verify

pytestmark = pytest.mark.slow
POLICIES = ["servo-expert", "servo-lost", "servo-biased"]


@pytest.fixture(scope="module")
def judge_dir(tmp_path_factory):
    root = tmp_path_factory.mktemp("judge")
    data = root / "data"
    generate(GenerateConfig(tasks=("push_blue_target",), episodes=6, out=data, workers=1, seed=4242), progress=False)
    out = root / "judge"
    r = train_judge(
        JudgeTrainConfig(data=[str(data)], val_data=[str(data)], out=str(out), steps=30, batch_size=8), progress=False
    )
    assert r["train_episodes"] == 6 and 0.5 <= r["metrics"]["threshold"] <= 0.99
    return out


def test_judge_calibration_picks_the_lowest_threshold_that_reaches_the_target():
    from echoarena.judge import _calibrate

    y = np.array([1, 1, 1, 0, 0, 0, 1, 0], float)
    p = np.array([0.95, 0.9, 0.8, 0.1, 0.05, 0.2, 0.375, 0.575])  # the last two are wrong, and unsure-ish
    assert _calibrate(p, y, 0.95) == 0.63  # both errors (confidence 0.625, 0.575) fall below it
    assert _calibrate(p, y, 0.75) == 0.5  # 6 of 8 right is enough: confident everywhere
    assert _calibrate(np.array([0.9, 0.1]), np.array([0.0, 1.0]), 0.95) == 0.99  # never right: most cautious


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
    res = run_leaderboard(_cfg(judge_dir), out, progress=False)
    rows = load_rows(out)
    assert len(rows) == 12 and {r["env"] for r in rows} == {"twin", "joint"}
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
    # the evaluation report is written from the run's files alone
    from echoarena.evaluation import write_evaluation

    ev = write_evaluation(out, tmp_path / "EVALUATION.md")
    assert (tmp_path / "EVALUATION.md").read_text() == ev
    rank = ev.split("## Rank agreement with the twin")[1].split("##")[0]
    assert f"| joint | {c['policies']} | {c['twin_trials']} / {c['arena_trials']} |" in rank
    section = ev.split("stay in the picture?")[1].split("###")[0]
    vis = [ln.split(" | ") for ln in section.splitlines() if ln.startswith("| ")][1:]
    assert [v[0] for v in vis] == ["| twin", "| joint"]
    assert all(v[3] == "6" for v in vis)  # side view: every episode starts with its objects in sight
    # rows written before the leaderboard stored the counts are counted on their MCAP files' frames
    old = [json.loads(x) for x in (out / "episodes.jsonl").read_text().splitlines()]
    stripped = [{k: v for k, v in r.items() if k != "object_pixels"} for r in old]
    (out / "episodes.jsonl").write_text("".join(json.dumps(r) + "\n" for r in stripped))
    again = write_evaluation(out, tmp_path / "EVALUATION2.md").split("stay in the picture?")[1].split("###")[0]
    assert "(12 episodes counted on their MCAP files' JPEG frames.)" in again
    vis2 = [ln.split(" | ") for ln in again.splitlines() if ln.startswith("| ")][1:]
    assert [v[3] for v in vis2] == ["6", "6"] and abs(float(vis2[0][1]) - float(vis[0][1])) < 0.15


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
            first = page.locator(".ep").first
            assert first.inner_text().startswith("joint")  # world-model episodes come first
            first.click()
            page.wait_for_function("document.getElementById('img-side').naturalWidth > 0")
            assert page.eval_on_selector("#img-side", "i => i.naturalWidth") == 96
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

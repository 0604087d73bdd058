"""The annotation service on a real uvicorn server over a hand-made leaderboard folder: the episode list is blind (no
policy, world model, seed or judge verdict; twin episodes not listed; an order that does not group a policy's
episodes), twin episodes refuse labels with a 4xx naming the field, and an arena label reaches the report."""

from __future__ import annotations

import json
import socket
import threading
import time
import urllib.error
import urllib.request

import pytest

from api.routes.pages import blind_order
from echoarena.leaderboard import LeaderboardConfig
from storage import EpisodeIndex

pytestmark = pytest.mark.slow
POLICIES = ["servo-expert", "servo-steady", "servo-biased"]
TASKS = ["pick_place_red", "push_blue_target"]


def _serve(app):
    import uvicorn

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    server = uvicorn.Server(uvicorn.Config(app, host="127.0.0.1", port=port, log_level="error"))
    th = threading.Thread(target=server.run, daemon=True)
    th.start()
    while not server.started:
        time.sleep(0.05)
    return server, th, f"http://127.0.0.1:{port}"


def _call(url: str, key: str, body: dict | None = None) -> tuple[int, dict | list]:
    req = urllib.request.Request(
        url,
        data=None if body is None else json.dumps(body).encode(),
        headers={"Authorization": f"Bearer {key}", "Content-Type": "application/json"},
        method="GET" if body is None else "POST",
    )
    try:
        with urllib.request.urlopen(req) as r:
            return r.status, json.loads(r.read())
    except urllib.error.HTTPError as e:
        return e.code, json.loads(e.read())


@pytest.fixture
def board(tmp_path):
    """A leaderboard folder as the job leaves it: config, rows, their index entries (no run needed for the list)."""
    out = tmp_path / "lb"
    out.mkdir()
    cfg = LeaderboardConfig(policies=POLICIES, tasks=TASKS, episodes=4, twin_episodes=4, bootstrap=100)
    index = EpisodeIndex(out / "index.sqlite")
    rows = []
    for p in POLICIES:
        for t in TASKS:
            for seed in range(4):
                for env in ("twin", "joint"):
                    ok = (POLICIES.index(p) + seed) % 3 != 0
                    r = {
                        "env": env,
                        "policy": p,
                        "task": t,
                        "seed": seed,
                        "steps": 60,
                        "success": None if (env == "joint" and seed == 0) else ok,
                        "unsure": env == "joint" and seed == 0,
                        "judge": {"judge": "frames", "p_success": 0.5} if env == "joint" else None,
                        "mcap": f"mcap/{p}__{t}__{seed}__{env}.mcap",
                    }
                    r["episode_id"] = index.add_episode(
                        owner="leaderboard", policy=p, task=t, seed=seed, env=env, status="finished"
                    )
                    rows.append(r)
    (out / "config.json").write_text(json.dumps(cfg.to_dict()))
    (out / "episodes.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
    return out, rows, index


def test_blind_order_is_deterministic_and_does_not_group_policies():
    eps = [{"id": f"{i:032x}", "policy": f"p{i // 8}", "_needs_label": i % 5 == 0} for i in range(40)]
    a, b = blind_order("x", eps), blind_order("x", list(reversed(eps)))
    assert [e["id"] for e in a] == [e["id"] for e in b]  # the same on every load, whatever order the rows came in
    assert all(e["_needs_label"] for e in a[:8]) and not any(e["_needs_label"] for e in a[8:])
    # runs of one policy in the shuffled rest: the run's order would give 5 runs of 8 (minus the pulled-out ones)
    rest = [e["policy"] for e in a[8:]]
    runs = 1 + sum(x != y for x, y in zip(rest, rest[1:], strict=False))
    assert runs >= 15, rest


def test_annotation_routes_are_blind_and_twin_episodes_refuse_labels(board):
    from api.service import ServiceConfig, create_app
    from echoarena.wm.world_model import WorldModel

    out, rows, lb_index = board
    store = out.parent / "store"
    index = EpisodeIndex(store / "index.sqlite")
    key = index.create_key("annotator-1")
    app = create_app(
        {"joint": WorldModel.from_pretrained()},
        ServiceConfig(store=str(store)),
        index=index,
        leaderboards={"tiny": out},
    )
    server, th, url = _serve(app)
    try:
        status, eps = _call(f"{url}/v1/leaderboards/tiny/episodes", key)
        assert status == 200
        arena = {r["episode_id"]: r for r in rows if r["env"] == "joint"}
        assert sorted(e["id"] for e in eps) == sorted(arena)  # world-model episodes only
        for e in eps:
            assert set(e) == {"id", "task", "steps", "rubric", "instruction", "labels"}, e
        text = json.dumps(eps)
        for hidden in [*POLICIES, "joint", "seed", "p_success", "judge"]:
            assert hidden not in text, hidden
        # those the judge left undecided first, then the rest; neither grouped by policy
        need = [arena[e["id"]]["unsure"] for e in eps]
        assert need == sorted(need, reverse=True)
        rest = [arena[e["id"]]["policy"] for e in eps if not arena[e["id"]]["unsure"]]
        assert 1 + sum(x != y for x, y in zip(rest, rest[1:], strict=False)) > len(POLICIES) + 2, rest

        twin = next(r for r in rows if r["env"] == "twin")
        label = {"rubric": "binary", "stage": 1}
        status, body = _call(f"{url}/v1/leaderboards/tiny/episodes/{twin['episode_id']}/labels", key, label)
        assert status == 422 and body["error"]["field"] == "path.episode", body
        assert "twin (ground-truth) episode" in body["error"]["reason"]
        assert lb_index.labels(twin["episode_id"]) == []
        status, body = _call(f"{url}/v1/leaderboards/tiny/episodes/{twin['episode_id']}/frames/side/0", key)
        assert status == 404  # the page never shows ground truth

        first = eps[0]["id"]
        status, body = _call(f"{url}/v1/leaderboards/tiny/episodes/{first}/labels", key, label)
        assert status == 200 and body["success"] is True, body
        results = json.loads((out / "results.json").read_text())
        assert results["human_labels"] == 1 and results["comparisons"]["joint"]["decided_by"]["human"] == 1
        assert "Human labels used: 1" in (out / "report.md").read_text()
        _, again = _call(f"{url}/v1/leaderboards/tiny/episodes", key)
        assert next(e for e in again if e["id"] == first)["labels"] == 1
    finally:
        server.should_exit = True
        th.join(timeout=30)

"""The service on a real uvicorn server on loopback, driving the shipped twin world model, with real MCAP files and
a real SQLite index: sessions, stateless rollouts, both encodings, auth isolation, malformed input, concurrency,
expiry, and a server killed mid-episode."""

from __future__ import annotations

import base64
import concurrent.futures as cf
import json
import os
import random
import signal
import socket
import subprocess
import sys
import threading
import time
import urllib.error
import urllib.request
from pathlib import Path

import numpy as np
import pytest

from api.service import ServiceConfig, create_app
from echoarena.arena import START_JOINTS, EpisodeSpec, run_episodes
from echoarena.remote import HTTPEnvironment
from echoarena.wm.world_model import WorldModel
from echoarena_client import ArenaClient, ArenaError
from storage import EpisodeIndex, read_episode

pytestmark = pytest.mark.slow


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class _Server:
    def __init__(self, app):
        import uvicorn

        self.port = _free_port()
        self.url = f"http://127.0.0.1:{self.port}"
        self.server = uvicorn.Server(uvicorn.Config(app, host="127.0.0.1", port=self.port, log_level="error"))
        self.thread = threading.Thread(target=self.server.run, daemon=True)
        self.thread.start()
        for _ in range(200):
            if self.server.started:
                return
            time.sleep(0.05)
        raise RuntimeError("server did not start")

    def stop(self):
        self.server.should_exit = True
        self.thread.join(timeout=30)


@pytest.fixture(scope="module")
def wm():
    return WorldModel.from_pretrained()


@pytest.fixture(scope="module")
def service(wm, tmp_path_factory):
    store = tmp_path_factory.mktemp("store")
    index = EpisodeIndex(store / "index.sqlite")
    cfg = ServiceConfig(store=str(store), max_body_bytes=4 * 2**20, session_ttl_s=600, max_wait_s=0.05)
    app = create_app({"twin-joint": wm}, cfg, index=index)
    srv = _Server(app)
    srv.keys = {"alice": index.create_key("alice"), "bob": index.create_key("bob")}
    srv.app, srv.index, srv.store = app, index, store
    yield srv
    srv.stop()


def _chunk(n: int, seed: int = 0) -> np.ndarray:
    """A plausible joint chunk: a small smooth move away from home, gripper closing at the end."""
    rng = np.random.default_rng(seed)
    target = START_JOINTS.copy()
    target[:7] += rng.uniform(-0.15, 0.15, 7)
    a = START_JOINTS[None] + np.linspace(0, 1, n)[:, None] * (target - START_JOINTS)[None]
    a[n // 2 :, 7] = 0.2
    return a


def test_health_needs_no_key_and_everything_else_does(service):
    with urllib.request.urlopen(service.url + "/healthz") as r:
        assert json.loads(r.read())["ok"] is True
    anon = ArenaClient(service.url, "ea_not_a_key", encoding="json")
    for call in (anon.models, lambda: anon.episodes(), lambda: anon.request("GET", "/metrics")):
        with pytest.raises(ArenaError) as e:
            call()
        assert e.value.status == 401 and e.value.field == "headers.authorization"
    # the index holds hashes only
    import sqlite3

    dump = "\n".join(sqlite3.connect(service.store / "index.sqlite").iterdump())
    assert service.keys["alice"] not in dump


def test_session_round_trip_mcap_and_in_process_equality(service, wm, tmp_path):
    c = ArenaClient(service.url, service.keys["alice"])
    s = c.create_session(task="pick_place_red", seed=7, policy="unit")
    assert s["cameras"] == wm.cameras and s["frames"]["wrist"].shape == (*wm.image_size, 3)
    a1, a2 = _chunk(15, 1), _chunk(20, 2)
    r1 = c.step(s["session"], a1)
    assert r1["frames"]["side"].shape == (15, *wm.image_size, 3) and r1["steps"] == 15 and r1["rounds"] == 1
    r2 = c.step(s["session"], a2, decode_last=3)
    assert r2["frames"]["side"].shape == (3, *wm.image_size, 3) and r2["steps"] == 35 and r2["rounds"] == 3
    assert np.asarray(r2["ee_poses"]).shape == (20, 1, 4, 4)
    closed = c.close_session(s["session"], label="looks right")
    ep = c.episode(closed["episode"])
    assert ep["status"] == "finished" and ep["steps"] == 35 and ep["label"] == "looks right"

    # in process, same scene, same seed, same chunks → the same frames (batch and transport change nothing)
    from echoarena.twin.env import TwinConfig, TwinEnv

    with TwinEnv("pick_place_red", TwinConfig(image_size=tuple(wm.image_size), cameras=tuple(wm.cameras))) as env:
        first = env.reset(7).images
    np.testing.assert_array_equal(first["side"], s["frames"]["side"])
    st = wm.start([first], [START_JOINTS], [7])
    local = wm.step(st, [a1], steps=1, sampler="ddim")[0].frames
    assert np.abs(local[:, 0].astype(int) - r1["frames"]["side"].astype(int)).max() <= 2

    # the episode's MCAP: downloaded over HTTP, every step and round in it
    path = tmp_path / "ep.mcap"
    c.download_mcap(closed["episode"], path)
    content = read_episode(path)
    # one durable log round per executed chunk (the 20-action chunk took two world-model rounds)
    assert content.complete and len(content.commands) == 35 and content.rounds == 2
    np.testing.assert_allclose(content.commands[:15], a1, atol=1e-6)
    assert content.meta["policy"] == "unit" and content.meta["action_interface"] == "joint"


def test_json_and_msgpack_agree_and_rollout_is_deterministic(service, wm):
    from echoarena.twin.env import TwinConfig, TwinEnv

    with TwinEnv("stack_green_yellow", TwinConfig(image_size=tuple(wm.image_size), cameras=tuple(wm.cameras))) as env:
        first = env.reset(3).images
    a = _chunk(15, 5)
    out = []
    for enc in ("json", "msgpack", "msgpack"):
        r = ArenaClient(service.url, service.keys["bob"], encoding=enc).rollout(first, a, seed=11)
        out.append(r["frames"]["wrist"])
        assert r["rounds"] == 1 and len(r["ee_poses"]) == 15
    np.testing.assert_array_equal(out[1], out[2])
    assert np.abs(out[0].astype(int) - out[1].astype(int)).max() <= 2
    other = ArenaClient(service.url, service.keys["bob"]).rollout(first, a, seed=12)["frames"]["wrist"]
    assert not np.array_equal(other, out[1])


def test_a_key_sees_only_its_own_sessions_and_episodes(service):
    alice = ArenaClient(service.url, service.keys["alice"])
    bob = ArenaClient(service.url, service.keys["bob"])
    s = alice.create_session(task="push_blue_target", seed=1)
    for call in (lambda: bob.step(s["session"], _chunk(15)), lambda: bob.close_session(s["session"])):
        with pytest.raises(ArenaError) as e:
            call()
        assert e.value.status == 404
    ep = alice.close_session(s["session"])["episode"]
    with pytest.raises(ArenaError) as e:
        bob.episode(ep)
    assert e.value.status == 404
    with pytest.raises(ArenaError) as e:
        bob.download_mcap(ep, "/dev/null")
    assert e.value.status == 404
    assert ep in {x["id"] for x in alice.episodes()} and ep not in {x["id"] for x in bob.episodes()}


def _raw(url: str, path: str, body: bytes, key: str | None, ctype: str = "application/json") -> tuple[int, dict]:
    req = urllib.request.Request(url + path, data=body, method="POST")
    req.add_header("Content-Type", ctype)
    if key:
        req.add_header("Authorization", f"Bearer {key}")
    try:
        with urllib.request.urlopen(req) as r:
            return r.status, json.loads(r.read())
    except urllib.error.HTTPError as e:
        return e.code, json.loads(e.read() or b"{}")


def test_malformed_requests_are_4xx_naming_the_field(service):
    key = service.keys["alice"]
    c = ArenaClient(service.url, key, encoding="json")
    sid = c.create_session(task="pick_place_red", seed=0)["session"]
    png = base64.b64encode(open(Path(__file__), "rb").read()[:100]).decode()
    good_img = c.create_session(task="pick_place_red", seed=0)
    c.close_session(good_img["session"])
    from api.schemas import encode_image

    img = encode_image(good_img["frames"]["side"])
    ok = _chunk(15).tolist()
    cases = [
        ("/v1/sessions/{sid}/step", {"actions": [[0.0] * 7] * 15}, 422, "body.actions"),  # wrong action size
        ("/v1/sessions/{sid}/step", {"actions": [[float("nan")] * 8] * 15}, 422, "body.actions"),
        ("/v1/sessions/{sid}/step", {"actions": [[9.0] * 8] * 15}, 422, "body.actions"),  # out of limits
        ("/v1/sessions/{sid}/step", {"actions": [ok[0]] * 61}, 422, "body.actions"),  # oversized chunk
        ("/v1/sessions/{sid}/step", {"actions": []}, 422, "body.actions"),
        ("/v1/sessions/{sid}/step", {"actions": "fast"}, 422, "body.actions"),
        ("/v1/sessions/{sid}/step", {"actions": [[0.1, 0.2], [0.3]]}, 422, "body.actions", "different lengths"),
        ("/v1/sessions/{sid}/step", {"actions": [[None] * 8] * 15}, 422, "body.actions", "[0][0] is null"),
        ("/v1/sessions/{sid}/step", {"actions": ok, "colour": 1}, 422, "body.colour"),
        ("/v1/sessions/{sid}/step", {}, 422, "body.actions"),
        ("/v1/sessions/s_nope/step", {"actions": ok}, 404, "path.session"),
        ("/v1/sessions", {"task": "fly_to_moon"}, 422, "body.task"),
        ("/v1/sessions", {"task": "pick_place_red", "model": "gpt"}, 404, "body.model"),
        ("/v1/sessions", {"task": "pick_place_red", "seed": -1}, 422, "body.seed"),
        ("/v1/sessions", {}, 422, "body.task"),
        ("/v1/rollout", {"frames": {"side": {"data": png}, "wrist": img}, "actions": ok}, 422, "body.frames.side"),
        ("/v1/rollout", {"frames": {"side": {"data": "%%%"}, "wrist": img}, "actions": ok}, 422, "body.frames.side"),
        ("/v1/rollout", {"frames": {"side": img}, "actions": ok}, 422, "body.frames"),  # a camera missing
        ("/v1/rollout", {"frames": {"side": img, "wrist": img}, "actions": ok, "steps": 0}, 422, "body.steps"),
        ("/v1/rollout", {"frames": {"side": img, "wrist": img}, "actions": ok, "joints": [1.0]}, 422, "body.joints"),
    ]
    for path, body, status, field, *says in cases:
        code, reply = _raw(service.url, path.format(sid=sid), json.dumps(body).encode(), key)
        assert code == status, (path, body if len(str(body)) < 200 else field, reply)
        assert reply["error"]["field"].startswith(field), (field, reply)
        assert reply["error"]["reason"] and all(w in reply["error"]["reason"] for w in says), reply
    # transport-level mistakes
    assert _raw(service.url, f"/v1/sessions/{sid}/step", b"{not json", key)[0] == 400
    assert _raw(service.url, f"/v1/sessions/{sid}/step", b"\xc1\xc1", key, "application/msgpack")[0] == 400
    assert _raw(service.url, f"/v1/sessions/{sid}/step", b"a=1", key, "text/plain")[0] == 415
    assert _raw(service.url, f"/v1/sessions/{sid}/step", b"[1, 2]", key)[0] == 422
    # an oversized body is refused on its declared length, before the server reads it
    import http.client

    conn = http.client.HTTPConnection("127.0.0.1", int(service.url.rsplit(":", 1)[1]), timeout=30)
    conn.putrequest("POST", "/v1/rollout")
    for h, v in (
        ("Content-Type", "application/json"),
        ("Content-Length", str(5 * 2**20)),
        ("Authorization", f"Bearer {key}"),
    ):
        conn.putheader(h, v)
    conn.endheaders()
    resp = conn.getresponse()
    assert resp.status == 413 and json.loads(resp.read())["error"]["field"] == "body"
    conn.close()
    # the session survived all of that
    assert c.step(sid, _chunk(15))["steps"] == 15
    c.close_session(sid)

    # fuzz: random mutations of valid bodies never produce a 5xx
    rng = random.Random(0)
    junk = [None, True, -1, 2**70, 1e308, "x", "", [], {}, [[]], [None], {"format": "gif", "data": png}, [1e9] * 8]
    valid = {
        "/v1/sessions": {"task": "pick_place_red", "seed": 0, "policy": "p"},
        "/v1/rollout": {"frames": {"side": img, "wrist": img}, "actions": ok[:2], "seed": 0},
    }
    statuses = []
    for _ in range(60):
        path = rng.choice(list(valid))
        body = json.loads(json.dumps(valid[path]))
        for _ in range(rng.randint(1, 3)):
            k = rng.choice([*body, "frames", "actions", "joints", "steps", "extra"])
            if rng.random() < 0.2:
                body.pop(k, None)
            else:
                body[k] = rng.choice(junk)
        code, reply = _raw(service.url, path, json.dumps(body).encode(), key)
        statuses.append(code)
        assert code < 500, (body, reply)
        if code >= 400:
            assert reply["error"]["reason"]
        elif path == "/v1/sessions":
            c.close_session(reply["session"])
    assert sum(s >= 400 for s in statuses) > 30


def test_sixteen_concurrent_sessions_are_batched_and_every_episode_is_intact(service, wm):
    n_clients, n_steps = 16, 2
    clients = [ArenaClient(service.url, service.keys["alice"]) for _ in range(n_clients)]
    before = sum(k * v for k, v in service.app.state.batchers["twin-joint"].batch_sizes.items() if k > 1)

    def episode(k: int) -> str:
        c = clients[k]
        s = c.create_session(task="pick_place_red", seed=100 + k, policy=f"conc-{k}")
        for j in range(n_steps):
            r = c.step(s["session"], _chunk(15, k * 10 + j))
            assert r["frames"]["side"].shape == (15, *wm.image_size, 3)
        return c.close_session(s["session"])["episode"]

    t0 = time.perf_counter()
    with cf.ThreadPoolExecutor(n_clients) as pool:
        eps = list(pool.map(episode, range(n_clients)))
    assert time.perf_counter() - t0 < 600
    from storage.episode_inspect import verify

    for k, ep in enumerate(eps):
        row = service.index.get(ep)
        content = read_episode(row["path"])
        assert content.complete and len(content.commands) == 15 * n_steps and content.meta["policy"] == f"conc-{k}"
        assert verify(row["path"]) == []
    batched = sum(k * v for k, v in service.app.state.batchers["twin-joint"].batch_sizes.items() if k > 1)
    assert batched > before, "no round was batched with another session's"
    text = clients[0].request("GET", "/metrics")
    assert "echoarena_rounds_total" in text and 'route="/v1/sessions/{session}/step",status="200"' in text


def test_http_environment_runs_the_closed_loop(service):
    from policies import registry

    env = HTTPEnvironment(ArenaClient(service.url, service.keys["bob"]))
    specs = [EpisodeSpec("push_blue_target", 5, "servo-expert"), EpisodeSpec("push_blue_target", 6, "servo-slow")]
    recs = run_episodes(env, specs, lambda s: registry.make(s.policy, s.seed))
    for rec, ep in zip(recs, env.episode_ids, strict=True):
        assert rec.failure is None and rec.steps == 60 and len(rec.frames["side"]) == 61
        row = service.index.get(ep, owner="bob")
        assert row["status"] == "finished" and row["steps"] == 60 and row["policy"] == rec.spec.policy


def test_openapi_documents_every_body(service):
    with urllib.request.urlopen(service.url + "/openapi.json") as r:
        spec = json.loads(r.read())
    for name in ("RolloutRequest", "SessionCreate", "StepRequest", "SessionInfo", "StepResponse", "ErrorBody"):
        assert name in spec["components"]["schemas"], name
    step = spec["paths"]["/v1/sessions/{session}/step"]["post"]
    assert set(step["requestBody"]["content"]) == {"application/json", "application/msgpack"}
    with urllib.request.urlopen(service.url + "/docs") as r:
        assert b"swagger" in r.read().lower()
    # what the schema promises: keys, the error replies, the chunk's shape, task xor frames
    assert set(spec["components"]["securitySchemes"]) == {"ApiKeyHeader", "Bearer"} and spec["security"]
    assert spec["paths"]["/healthz"]["get"]["security"] == []
    assert "security" not in step  # the global requirement: a key
    assert {"400", "401", "404", "410", "413", "415", "422", "429"} <= set(step["responses"])
    actions = spec["components"]["schemas"]["StepRequest"]["properties"]["actions"]
    assert actions["minItems"] == 1 and actions["items"]["minItems"] == 1
    assert spec["components"]["schemas"]["SessionCreate"]["oneOf"] == [{"required": ["task"]}, {"required": ["frames"]}]
    # a wrong method names the allowed ones; a page answers a missing board as a page
    req = urllib.request.Request(service.url + "/v1/rollout", method="GET", headers={"X-API-Key": service.keys["bob"]})
    with pytest.raises(urllib.error.HTTPError) as e:
        urllib.request.urlopen(req)
    assert e.value.code == 405 and "POST" in e.value.headers["Allow"]
    with pytest.raises(urllib.error.HTTPError) as e:
        urllib.request.urlopen(service.url + "/leaderboards/nope")
    assert e.value.code == 404 and e.value.headers["Content-Type"].startswith("text/html")
    assert b"unknown leaderboard" in e.value.read()


def test_idle_sessions_expire(wm, tmp_path):
    index = EpisodeIndex(tmp_path / "index.sqlite")
    app = create_app({"m": wm}, ServiceConfig(store=str(tmp_path), session_ttl_s=0.4), index=index)
    srv = _Server(app)
    try:
        c = ArenaClient(srv.url, index.create_key("k"))
        s = c.create_session(task="pick_place_red")
        time.sleep(1.5)
        with pytest.raises(ArenaError) as e:
            c.step(s["session"], _chunk(15))
        assert e.value.status == 410
        row = index.get(s["episode"])
        assert row["status"] == "failed" and "expired" in row["failure"]
        assert read_episode(row["path"]).complete
    finally:
        srv.stop()


def test_a_server_killed_mid_episode_leaves_every_finished_round(tmp_path, monkeypatch):
    from api.local_service import start_service

    port = _free_port()
    keyfile = tmp_path / "key"
    env = {**os.environ, "MUJOCO_GL": "egl"}
    store = tmp_path / "store"
    proc = start_service(store, port, "t", keyfile)
    try:
        url = f"http://127.0.0.1:{port}"
        c = ArenaClient(url, keyfile.read_text().strip())
        # a leaderboard that asks the service for another decoding than it serves is refused, naming both and the fix
        from echoarena.leaderboard import _world_env

        monkeypatch.setenv("ECHOARENA_T_KEY", keyfile.read_text().strip())
        far = {"id": "far", "url": url, "api_key_env": "ECHOARENA_T_KEY"}
        with pytest.raises(ValueError, match=r"far: .* decodes with detail carry 0.2 .* detail_carry is 0: set"):
            _world_env(far, 1, "ddim", detail_carry=0.0)
        with pytest.raises(ValueError, match=r"far: .* warps from 'round' .* reproject_from is 'first': set"):
            _world_env(far, 1, "ddim", reproject_from="first")
        s = c.create_session(task="pick_place_red", seed=2)
        c.step(s["session"], _chunk(15, 1))
        c.step(s["session"], _chunk(15, 2))
        s2 = c.create_session(task="pick_place_red", seed=3)  # cut before its first round
        # one service per store: a second one on the same store is refused while the first lives
        second = subprocess.run(
            [sys.executable, "-m", "echoarena", "serve", "--store", str(store), "--port", str(_free_port())],
            env=env,
            capture_output=True,
            text=True,
            timeout=120,
        )
        assert second.returncode != 0 and "in use" in second.stderr, second.stderr[-2000:]
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=30)
    path = store / "episodes" / f"{s['episode']}.mcap"
    from storage import recover

    content = recover(path, tmp_path / "recovered.mcap")
    assert content.rounds == 2 and len(content.commands) == 30
    out = subprocess.run(
        [sys.executable, "-m", "echoarena", "inspect", str(tmp_path / "recovered.mcap"), "--verify"],
        env=env,
        capture_output=True,
        text=True,
    )
    assert out.returncode == 0, out.stdout + out.stderr

    # the restarted service reconciles its index with the files: true counts, downloadable, the cut file kept
    index = EpisodeIndex(store / "index.sqlite")
    assert index.get(s["episode"])["status"] == "running"  # what the killed server left
    port = _free_port()
    proc = start_service(store, port, "t2", tmp_path / "key2")
    try:
        row = index.get(s["episode"])
        assert (row["status"], row["steps"], row["rounds"]) == ("recovered", 30, 2), row
        assert index.get(s2["episode"])["status"] == "failed"
        c = ArenaClient(f"http://127.0.0.1:{port}", keyfile.read_text().strip())
        c.download_mcap(s["episode"], tmp_path / "down.mcap")
        got = read_episode(tmp_path / "down.mcap")
        assert got.complete and len(got.commands) == 30
        assert (store / "episodes" / f"{s['episode']}.mcap.cut").is_file()
    finally:
        proc.kill()
        proc.wait(timeout=30)


def test_inspect_recover_updates_the_index_of_a_store_it_belongs_to(tmp_path):
    """A cut file of a store, recovered by hand while no service runs: the index follows."""
    from api.local_service import start_service

    port = _free_port()
    store = tmp_path / "store"
    proc = start_service(store, port, "t", tmp_path / "key")
    try:
        c = ArenaClient(f"http://127.0.0.1:{port}", (tmp_path / "key").read_text().strip())
        s = c.create_session(task="push_blue_target", seed=4)
        c.step(s["session"], _chunk(15, 3))
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=30)
    cut = store / "episodes" / f"{s['episode']}.mcap"
    out = subprocess.run(
        [sys.executable, "-m", "echoarena", "inspect", str(cut), "--recover", str(tmp_path / "fixed.mcap")],
        env={**os.environ, "MUJOCO_GL": "egl"},
        capture_output=True,
        text=True,
    )
    assert out.returncode == 0 and "now recovered" in out.stdout, out.stdout + out.stderr
    row = EpisodeIndex(store / "index.sqlite").get(s["episode"])
    assert row["status"] == "recovered" and row["steps"] == 15 and row["rounds"] == 1
    assert Path(row["path"]) == (tmp_path / "fixed.mcap").resolve()


def test_an_abandoned_session_does_not_hold_back_other_sessions_rounds(wm, tmp_path):
    """The batcher waits for open sessions to join a round; one that stopped stepping (its client walked away
    without closing) stops counting once it has been idle for the peer window."""
    index = EpisodeIndex(tmp_path / "index.sqlite")
    cfg = ServiceConfig(store=str(tmp_path), max_wait_s=3.0, peer_idle_s=0.5, session_ttl_s=600)
    app = create_app({"m": wm}, cfg, index=index)
    srv = _Server(app)
    try:
        c = ArenaClient(srv.url, index.create_key("k"))
        gone = c.create_session(task="pick_place_red", seed=1)  # never steps
        live = c.create_session(task="pick_place_red", seed=2)
        batcher = app.state.batchers["m"]
        c.step(live["session"], _chunk(15))  # one round, to know a round's time
        time.sleep(3 * batcher.last_round_s + 0.5)  # the peer window: three rounds' time, at least 0.5 s
        waited0 = batcher.queue_wait_s
        c.step(live["session"], _chunk(15, 1))
        c.step(live["session"], _chunk(15, 2))
        assert batcher.queue_wait_s - waited0 < 1.0, "the live session's rounds waited for the abandoned one"
        c.close_session(live["session"])
        c.close_session(gone["session"])
    finally:
        srv.stop()


def test_schema_fuzz_finds_no_5xx_and_replies_conform(service):
    """Property-based requests generated from /openapi.json (schemathesis, bounded): no 5xx, and every reply
    matches what the schema documents for its status."""
    import schemathesis
    from hypothesis import HealthCheck, given, settings

    ch = schemathesis.checks
    schema = schemathesis.openapi.from_url(service.url + "/openapi.json")
    headers = {"X-API-Key": service.keys["alice"]}
    checked = 0

    def fuzz(op) -> None:
        @settings(max_examples=12, deadline=None, database=None, suppress_health_check=list(HealthCheck))
        @given(case=op.as_strategy())
        def run(case):
            resp = case.call(headers=headers, timeout=120)
            assert resp.status_code < 500, (op.method, op.path, resp.status_code, resp.text[:500])
            checks = [ch.not_a_server_error, ch.status_code_conformance, ch.response_schema_conformance]
            case.validate_response(resp, checks=checks)
            if resp.status_code >= 400:
                assert resp.json()["error"]["reason"], resp.text[:500]

        run()

    for result in schema.get_all_operations():
        op = result.ok()
        if op.path.endswith("/mcap") or op.path == "/metrics" or op.path.startswith("/leaderboards"):
            continue  # binary, plain-text and HTML replies; their errors are covered above
        fuzz(op)
        checked += 1
    assert checked >= 8

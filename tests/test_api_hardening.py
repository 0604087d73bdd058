"""Hostile input against a real server process on loopback: nothing a client sends can crash it, make it answer 5xx
or make it decode more than it must. The server runs in its own process, so a crash fails a test instead of taking
the test session down with it."""

from __future__ import annotations

import http.client
import io
import json
import resource
import time

import msgpack
import numpy as np
import pytest

from api.local_service import free_port, start_service
from echoarena.arena import START_JOINTS
from echoarena_client import ArenaClient
from echoarena_client.msgpack_numpy import WireFormatError, packb, unpackb

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("hardening")
    port = free_port()
    proc = start_service(tmp / "store", port, "mallory", tmp / "key")
    srv = type("Srv", (), {})()
    srv.proc, srv.port, srv.key = proc, port, (tmp / "key").read_text().strip()
    srv.url = f"http://127.0.0.1:{port}"
    yield srv
    proc.kill()
    proc.wait(timeout=30)


def _post(srv, path: str, body: bytes, ctype: str = "application/json", chunked: bool = False):
    conn = http.client.HTTPConnection("127.0.0.1", srv.port, timeout=120)
    headers = {"Content-Type": ctype, "Authorization": f"Bearer {srv.key}"}
    if chunked:
        conn.putrequest("POST", path)
        for k, v in {**headers, "Transfer-Encoding": "chunked"}.items():
            conn.putheader(k, v)
        conn.endheaders()
        try:
            for i in range(0, len(body), 2**20):
                part = body[i : i + 2**20]
                conn.send(f"{len(part):x}\r\n".encode() + part + b"\r\n")
            conn.send(b"0\r\n\r\n")
        except (BrokenPipeError, ConnectionResetError):
            pass  # the server answered early and closed; the reply is still there to read
    else:
        conn.request("POST", path, body=body, headers=headers)
    resp = conn.getresponse()
    status, payload = resp.status, resp.read()
    conn.close()
    return status, json.loads(payload) if payload.startswith(b"{") else payload


def _alive_and_stepping(srv, sid: str) -> None:
    assert srv.proc.poll() is None, "the server process died"
    chunk = np.repeat(START_JOINTS[None], 15, 0)
    assert ArenaClient(srv.url, srv.key).step(sid, chunk)["steps"] > 0


def _array_map(dtype: str, data: bytes, shape) -> dict:
    return {b"__ndarray__": True, b"data": data, b"dtype": dtype, b"shape": shape}


def test_msgpack_arrays_of_unsafe_dtypes_are_400_naming_the_field_and_the_server_lives(server):
    c = ArenaClient(server.url, server.key)
    bystander = c.create_session(task="pick_place_red", seed=1)["session"]
    victim = c.create_session(task="pick_place_red", seed=2)["session"]
    cases = [
        (_array_map("|O", b"A" * 64, [1, 8]), "dtype"),  # object pointers from client bytes: was a segfault
        (_array_map("<U1", b"a" * 32, [1, 8]), "dtype"),  # was a 500 (SystemError in PyUnicode_New)
        (_array_map("|V8", b"a" * 8, [1, 1]), "dtype"),
        (_array_map("<f8", b"a" * 63, [1, 8]), "bytes"),  # data does not match the shape
        (_array_map("<f8", b"a" * 64, [-1, 8]), "shape"),
        (_array_map("<f8", b"a" * 64, [1, 2**62, 2**62]), "needs"),
    ]
    for arr, word in cases:
        body = msgpack.packb({"actions": arr})
        status, reply = _post(server, f"/v1/sessions/{victim}/step", body, "application/msgpack")
        assert status == 400, (arr[b"dtype"], status, reply)
        assert reply["error"]["field"] == "body.actions" and word in reply["error"]["reason"], reply
    deep = msgpack.packb({"actions": eval("[" * 60 + "1" + "]" * 60)})  # noqa: S307 — a literal, built here
    status, reply = _post(server, f"/v1/sessions/{victim}/step", deep, "application/msgpack")
    assert status == 400 and "nested" in reply["error"]["reason"], reply
    _alive_and_stepping(server, bystander)
    _alive_and_stepping(server, victim)


def test_a_chunked_body_over_the_limit_is_413_not_500(server):
    sid = ArenaClient(server.url, server.key).create_session(task="pick_place_red", seed=3)["session"]
    body = json.dumps({"actions": [[0.0] * 8] * 15, "pad": "x" * (40 * 2**20)}).encode()  # 40 MB, no length
    status, reply = _post(server, f"/v1/sessions/{sid}/step", body, chunked=True)
    assert status == 413 and reply["error"]["field"] == "body", (status, reply)
    _alive_and_stepping(server, sid)


def _png(h: int, w: int) -> bytes:
    from PIL import Image

    buf = io.BytesIO()
    Image.new("RGB", (w, h)).save(buf, format="PNG", optimize=True)
    return buf.getvalue()


def _server_rss_mb(srv) -> float:
    with open(f"/proc/{srv.proc.pid}/status") as f:
        return next(int(line.split()[1]) for line in f if line.startswith("VmHWM")) / 1024


def test_images_are_refused_from_their_header_before_they_are_decoded(server):
    import base64

    c = ArenaClient(server.url, server.key)
    model = c.models()[0]
    h, w = model["image_size"]
    bomb = _png(8000, 8000)  # tens of KB on the wire, 192 MB decoded
    assert len(bomb) < 400_000
    b64 = base64.b64encode(bomb).decode()
    good = base64.b64encode(_png(h, w)).decode()
    peak0 = _server_rss_mb(server)
    took = []
    for _ in range(5):
        t0 = time.perf_counter()
        status, reply = _post(
            server,
            "/v1/sessions",
            json.dumps({"frames": {"side": {"data": b64}, "wrist": {"data": good}}}).encode(),
        )
        took.append(time.perf_counter() - t0)
        assert status == 422 and reply["error"]["field"].startswith("body.frames.side"), reply
        assert "8000×8000" in reply["error"]["reason"] and f"{h}×{w}" in reply["error"]["reason"], reply
    # decoding one such picture takes 1–2 s and 192 MB here; reading its header takes milliseconds
    assert sorted(took)[2] < 0.4, f"a refusal took {sorted(took)[2]:.2f} s (median): the picture was decoded"
    assert _server_rss_mb(server) - peak0 < 100, "an 8000×8000 picture was decoded"
    # the same size in a msgpack array is refused on its shape alone
    arr = np.zeros((h + 1, w, 3), np.uint8)
    status, reply = _post(
        server,
        "/v1/sessions",
        packb({"frames": {"side": arr, "wrist": np.zeros((h, w, 3), np.uint8)}}),
        "application/msgpack",
    )
    assert status == 422 and reply["error"]["field"].startswith("body.frames.side"), reply
    assert server.proc.poll() is None


def test_decoder_refuses_what_it_cannot_build_safely_and_round_trips_what_it_can():
    """The same decoder serves the openpi client/server, the HTTP policy and the Python client."""
    a = np.arange(24, dtype=np.float32).reshape(2, 3, 4)
    out = unpackb(packb({"a": a, "n": [np.int64(3), np.bool_(True)], "s": "text"}))
    np.testing.assert_array_equal(out["a"], a)
    assert out["n"] == [3, True] and out["s"] == "text" and not out["a"].flags.writeable
    for bad, path in [
        ({"obs": {"img": _array_map("|O", b"A" * 8, [1])}}, ("obs", "img")),
        ({"x": [_array_map("<U4", b"abcd", [1])]}, ("x", "0")),
        ({"x": {b"__npgeneric__": True, b"data": b"zz", b"dtype": "<f4"}}, ("x",)),
        ({"x": {b"__npgeneric__": True, b"data": 1, b"dtype": "|O"}}, ("x",)),
    ]:
        with pytest.raises(WireFormatError) as e:
            unpackb(msgpack.packb(bad))
        assert e.value.path == path, (bad, e.value)
    for raw in (b"\xc1", b"\x92\x01", b"\x91" * 5000 + b"\x01", msgpack.packb(1) + b"\x00"):
        with pytest.raises(WireFormatError) as e:
            unpackb(raw)
        assert str(e.value)
    with pytest.raises(ValueError, match="only bool, integer and float"):
        packb({"x": np.array(["a"])})


def test_a_malicious_openpi_server_ends_its_episode_not_the_job():
    """An openpi server that answers with an object-dtype array: the client refuses it as a policy error."""
    import threading

    from websockets.sync.server import serve

    from policies.base import PolicyError, PolicyObservation, PolicySpec
    from policies.openpi import OpenPIPolicy

    def handler(ws):
        ws.send(msgpack.packb({}))
        ws.recv()
        ws.send(msgpack.packb({"actions": _array_map("|O", b"A" * 64, [1, 8])}))

    port = free_port()
    with serve(handler, "127.0.0.1", port) as server:
        threading.Thread(target=server.serve_forever, daemon=True).start()
        pol = OpenPIPolicy(f"ws://127.0.0.1:{port}", PolicySpec(family="remote", horizon=15, frames=1))
        pol.reset("put the red cube on the plate")
        obs = PolicyObservation(
            {"side": np.zeros((1, 96, 96, 3), np.uint8), "wrist": np.zeros((1, 96, 96, 3), np.uint8)},
            START_JOINTS.copy(),
            "put the red cube on the plate",
            0,
            {"side": True, "wrist": True},
        )
        with pytest.raises(PolicyError, match="not valid msgpack-numpy"):
            pol.infer(obs)
        pol.close()
        server.shutdown()
    assert resource.getrusage(resource.RUSAGE_SELF).ru_maxrss > 0  # still here

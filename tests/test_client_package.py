"""``echoarena_client`` works in a process where torch cannot be imported, and pulls in none of the project's other
packages: a policy's environment needs only numpy, msgpack, pydantic and Pillow to drive the service."""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

SCRIPT = textwrap.dedent(
    """
    import sys

    sys.modules["torch"] = None  # any `import torch` now raises ImportError

    import json
    import threading
    from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer

    import numpy as np

    import echoarena_client
    from echoarena_client import ArenaClient, ArenaError, decode_image, encode_image, packb, unpackb

    frames = np.arange(2 * 4 * 4 * 3, dtype=np.uint8).reshape(2, 4, 4, 3)

    class Stub(BaseHTTPRequestHandler):
        def log_message(self, *args):
            pass

        def _send(self, status, ctype, data):
            self.send_response(status)
            self.send_header("Content-Type", ctype)
            self.send_header("Content-Length", str(len(data)))
            self.end_headers()
            self.wfile.write(data)

        def do_GET(self):
            if self.path == "/healthz":
                return self._send(200, "application/json", json.dumps({"ok": True}).encode())
            body = {"error": {"field": "headers.authorization", "reason": "unknown or revoked API key"}}
            self._send(401, "application/json", json.dumps(body).encode())

        def do_POST(self):
            sent = unpackb(self.rfile.read(int(self.headers["Content-Length"])))
            assert self.headers["Authorization"] == "Bearer k" and sent["actions"].shape == (15, 8)
            self._send(200, "application/msgpack", packb({"steps": 15, "frames": {"side": frames}}))

    server = ThreadingHTTPServer(("127.0.0.1", 0), Stub)
    threading.Thread(target=server.serve_forever, daemon=True).start()
    client = ArenaClient(f"http://127.0.0.1:{server.server_address[1]}", "k")
    assert client.health() == {"ok": True}
    reply = client.step("s_x", np.zeros((15, 8)))
    assert reply["steps"] == 15 and np.array_equal(reply["frames"]["side"], frames)
    try:
        client.models()
        raise AssertionError("a 401 did not raise")
    except ArenaError as e:
        assert e.status == 401 and e.field == "headers.authorization", e
    img = frames[0]
    assert np.array_equal(decode_image(encode_image(img)), img)
    server.shutdown()

    assert sys.modules["torch"] is None, "torch was replaced in sys.modules"
    project = sorted(m for m in sys.modules if m.split(".")[0] in ("api", "echoarena", "policies", "storage"))
    assert not project, f"echoarena_client imported {project}"
    print("ok", echoarena_client.__file__)
    """
)


def test_client_package_needs_no_torch_and_no_other_project_package():
    out = subprocess.run(
        [sys.executable, "-c", SCRIPT],
        cwd=ROOT,
        env={**os.environ, "PYTHONPATH": str(ROOT)},
        capture_output=True,
        text=True,
    )
    assert out.returncode == 0, out.stdout + out.stderr
    assert out.stdout.startswith("ok ") and str(ROOT / "echoarena_client") in out.stdout

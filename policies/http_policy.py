"""A plain HTTP policy transport: for policies behind a web service that does not speak openpi's websocket.

``POST {url}/reset`` with JSON ``{"instruction": str, "episode_seed": int}`` → ``{"session": str}``;
``POST {url}/infer?session=S`` with a msgpack-numpy body (the ``echoarena`` observation layout of
``policies/openpi.py``) → msgpack-numpy ``{"actions": [H, D]}``. Errors are non-2xx responses whose body says why.
``HTTPPolicyServer`` serves any local policy that way (stdlib ``ThreadingHTTPServer``; one policy per session).
"""

from __future__ import annotations

import json
import threading
import urllib.error
import urllib.parse
import urllib.request
import uuid
from collections.abc import Callable
from http import HTTPStatus
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer

import numpy as np

from echoarena_client.msgpack_numpy import WireFormatError, packb, unpackb
from policies.base import Policy, PolicyError, PolicyObservation, PolicySpec
from policies.wire import obs_from_wire, obs_to_wire

__all__ = ["HTTPPolicy", "HTTPPolicyServer"]

MAX_BODY = 64 * 2**20


class HTTPPolicy:
    def __init__(self, url: str, spec: PolicySpec, seed: int = 0, timeout_s: float = 60.0):
        self.url, self.spec, self.seed, self.timeout = url.rstrip("/"), spec, seed, timeout_s
        self.session: str | None = None

    def _post(self, path: str, body: bytes, ctype: str) -> bytes:
        req = urllib.request.Request(self.url + path, data=body, headers={"Content-Type": ctype}, method="POST")
        try:
            with urllib.request.urlopen(req, timeout=self.timeout) as r:
                return r.read()
        except urllib.error.HTTPError as e:
            raise PolicyError(f"policy server answered {e.code}: {e.read().decode(errors='replace')[:300]}") from None
        except (urllib.error.URLError, TimeoutError, OSError) as e:
            raise PolicyError(f"cannot reach the policy server at {self.url}: {e}") from None

    def reset(self, instruction: str) -> None:
        body = json.dumps({"instruction": instruction, "episode_seed": self.seed}).encode()
        self.session = json.loads(self._post("/reset", body, "application/json"))["session"]

    def infer(self, obs: PolicyObservation) -> np.ndarray:
        if self.session is None:
            raise PolicyError("infer() before reset()")
        reply = self._post(
            f"/infer?session={self.session}", packb(obs_to_wire(obs, "echoarena", self.seed)), "application/msgpack"
        )
        try:
            out = unpackb(reply)
        except WireFormatError as e:
            raise PolicyError(f"the policy server's reply is not valid msgpack-numpy: {e}") from None
        if not isinstance(out, dict) or "actions" not in out:
            raise PolicyError("the policy server's reply has no 'actions'")
        return np.array(out["actions"], dtype=np.float64)


class HTTPPolicyServer:
    def __init__(self, make_policy: Callable[[int], Policy], host: str = "127.0.0.1", port: int = 0):
        sessions: dict[str, Policy] = {}
        lock = threading.Lock()

        class Handler(BaseHTTPRequestHandler):
            def log_message(self, *args):  # quiet
                pass

            def _reply(self, code: int, body: bytes, ctype: str = "text/plain") -> None:
                self.send_response(code)
                self.send_header("Content-Type", ctype)
                self.send_header("Content-Length", str(len(body)))
                self.end_headers()
                self.wfile.write(body)

            def do_GET(self):
                if self.path == "/healthz":
                    return self._reply(200, b"OK\n")
                self._reply(404, b"unknown path")

            def do_POST(self):
                n = int(self.headers.get("Content-Length") or 0)
                if n > MAX_BODY:
                    return self._reply(413, f"body of {n} bytes exceeds {MAX_BODY}".encode())
                body = self.rfile.read(n)
                url = urllib.parse.urlparse(self.path)
                try:
                    if url.path == "/reset":
                        d = json.loads(body)
                        pol = make_policy(int(d.get("episode_seed", 0)))
                        pol.reset(str(d["instruction"]))
                        sid = uuid.uuid4().hex
                        with lock:
                            sessions[sid] = pol
                        return self._reply(200, json.dumps({"session": sid}).encode(), "application/json")
                    if url.path == "/infer":
                        sid = urllib.parse.parse_qs(url.query).get("session", [""])[0]
                        with lock:
                            pol = sessions.get(sid)
                        if pol is None:
                            return self._reply(404, f"unknown session {sid!r}; POST /reset first".encode())
                        obs, _ = obs_from_wire(unpackb(body))
                        actions = np.asarray(pol.infer(obs))
                        return self._reply(200, packb({"actions": actions}), "application/msgpack")
                    return self._reply(404, b"unknown path")
                except (ValueError, KeyError, TypeError) as e:
                    return self._reply(HTTPStatus.BAD_REQUEST, f"bad request: {e}".encode())
                except Exception as e:
                    return self._reply(HTTPStatus.INTERNAL_SERVER_ERROR, f"{type(e).__name__}: {e}".encode())

        self._httpd = ThreadingHTTPServer((host, port), Handler)
        self.host, self.port = host, self._httpd.server_address[1]
        self._thread = threading.Thread(target=self._httpd.serve_forever, daemon=True)

    @property
    def url(self) -> str:
        return f"http://{self.host}:{self.port}"

    def __enter__(self) -> HTTPPolicyServer:
        self._thread.start()
        return self

    def __exit__(self, *exc) -> None:
        self._httpd.shutdown()
        self._httpd.server_close()
        self._thread.join(timeout=5)

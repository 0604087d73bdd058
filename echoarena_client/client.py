"""Python client of the EchoArena service.

``ArenaClient`` speaks msgpack-numpy by default (raw uint8 frames, no image codec on either side) or JSON, keeps
one persistent connection per thread, and turns the service's error bodies into ``ArenaError`` with the field and
reason. It needs numpy, msgpack, pydantic and Pillow only — no torch — so a policy's process can drive a remote
world model without the project's model stack (``echoarena.remote.HTTPEnvironment`` builds the closed loop on it).
"""

from __future__ import annotations

import http.client
import json
import threading
import urllib.parse
from pathlib import Path
from typing import Any

import numpy as np

from echoarena_client.images import decode_image, encode_image
from echoarena_client.msgpack_numpy import packb, unpackb

__all__ = ["ArenaClient", "ArenaError", "MSGPACK"]

MSGPACK = "application/msgpack"


class ArenaError(RuntimeError):
    """A non-2xx reply: ``status``, ``field`` (where in the request) and ``reason`` (what to change)."""

    def __init__(self, status: int, reason: str, field: str | None = None):
        super().__init__(f"HTTP {status}: {field + ': ' if field else ''}{reason}")
        self.status, self.reason, self.field = status, reason, field


def _decode_frames(frames: dict) -> dict[str, np.ndarray]:
    """Reply frames → camera: uint8 [T, H, W, 3] (msgpack arrays as they are; JSON images decoded)."""
    out = {}
    for cam, v in frames.items():
        if isinstance(v, np.ndarray):
            out[cam] = v
        elif isinstance(v, list):  # each image's header is checked before it is decoded
            out[cam] = np.stack([decode_image(im) for im in v])
        else:
            raise ValueError(f"reply frames[{cam!r}] is {type(v).__name__}, not a list of images or an array")
    return out


class ArenaClient:
    """The service's routes as methods; ``encoding`` picks msgpack-numpy (fast, raw arrays) or JSON."""

    def __init__(self, url: str, api_key: str, encoding: str = "msgpack", timeout_s: float = 600.0):
        if encoding not in ("msgpack", "json"):
            raise ValueError(f"encoding {encoding!r}: choose msgpack or json")
        u = urllib.parse.urlsplit(url)
        if u.scheme not in ("http", "https") or not u.hostname:
            raise ValueError(f"url {url!r}: expected http://HOST:PORT")
        self.url, self.api_key, self.encoding, self.timeout_s = url.rstrip("/"), api_key, encoding, timeout_s
        self._u = u
        self._local = threading.local()

    # -- transport ------------------------------------------------------------------------------------------------
    def _conn(self) -> http.client.HTTPConnection:
        c = getattr(self._local, "conn", None)
        if c is None:
            cls = http.client.HTTPSConnection if self._u.scheme == "https" else http.client.HTTPConnection
            c = self._local.conn = cls(self._u.hostname, self._u.port, timeout=self.timeout_s)
        return c

    def request(self, method: str, path: str, body: dict | None = None, raw: bool = False) -> Any:
        headers = {"Authorization": f"Bearer {self.api_key}"}
        data = None
        if body is not None:
            if self.encoding == "msgpack":
                data, headers["Content-Type"] = packb(body), MSGPACK
            else:
                data, headers["Content-Type"] = json.dumps(_jsonable(body)).encode(), "application/json"
        headers["Accept"] = MSGPACK if self.encoding == "msgpack" else "application/json"
        for attempt in range(2):  # a kept-alive connection the server closed is reopened once
            conn = self._conn()
            try:
                conn.request(method, self._u.path.rstrip("/") + path, body=data, headers=headers)
                resp = conn.getresponse()
                payload = resp.read()
                break
            except (http.client.RemoteDisconnected, BrokenPipeError, ConnectionResetError):
                conn.close()
                self._local.conn = None
                if attempt:
                    raise
            except OSError as e:
                conn.close()
                self._local.conn = None
                raise ConnectionError(f"cannot reach the EchoArena service at {self.url}: {e}") from None
        ctype = resp.getheader("content-type", "")
        if resp.status >= 400:
            try:
                err = json.loads(payload)["error"]
                raise ArenaError(resp.status, err.get("reason", ""), err.get("field"))
            except (ValueError, KeyError, TypeError):
                raise ArenaError(resp.status, payload[:500].decode(errors="replace")) from None
        if raw:
            return payload
        if ctype.startswith(MSGPACK):
            return unpackb(payload)
        if ctype.startswith("application/json"):
            return json.loads(payload)
        return payload.decode()

    # -- API ------------------------------------------------------------------------------------------------------
    def health(self) -> dict:
        return self.request("GET", "/healthz")

    def models(self) -> list[dict]:
        return self.request("GET", "/v1/models")

    def rollout(
        self,
        frames: dict[str, np.ndarray],
        actions: np.ndarray,
        joints=None,
        seed: int = 0,
        steps: int | None = None,
        model: str | None = None,
    ) -> dict:
        body = {"frames": _images(frames, self.encoding), "actions": np.asarray(actions, np.float64), "seed": seed}
        body |= {k: v for k, v in (("joints", joints), ("steps", steps), ("model", model)) if v is not None}
        r = self.request("POST", "/v1/rollout", body)
        r["frames"] = _decode_frames(r["frames"])
        return r

    def create_session(
        self,
        task: str | None = None,
        seed: int = 0,
        policy: str = "client",
        frames: dict[str, np.ndarray] | None = None,
        joints=None,
        instruction: str | None = None,
        model: str | None = None,
        steps: int | None = None,
    ) -> dict:
        body: dict[str, Any] = {"seed": seed, "policy": policy}
        if task is not None:
            body["task"] = task
        if frames is not None:
            body["frames"] = _images(frames, self.encoding)
        for k, v in (("joints", joints), ("instruction", instruction), ("model", model), ("steps", steps)):
            if v is not None:
                body[k] = np.asarray(v, np.float64) if k == "joints" else v
        r = self.request("POST", "/v1/sessions", body)
        r["frames"] = {c: f[0] for c, f in _decode_frames(r["frames"]).items()}
        return r

    def step(self, session: str, actions: np.ndarray, decode_last: int | None = None) -> dict:
        body: dict[str, Any] = {"actions": np.asarray(actions, np.float64)}
        if decode_last is not None:
            body["decode_last"] = decode_last
        r = self.request("POST", f"/v1/sessions/{session}/step", body)
        r["frames"] = _decode_frames(r["frames"])
        return r

    def close_session(self, session: str, label: str | None = None) -> dict:
        return self.request("POST", f"/v1/sessions/{session}/close", {"label": label} if label else {})

    def episodes(self, **filters) -> list[dict]:
        q = urllib.parse.urlencode({k: v for k, v in filters.items() if v is not None})
        return self.request("GET", "/v1/episodes" + (f"?{q}" if q else ""))

    def episode(self, episode: str) -> dict:
        return self.request("GET", f"/v1/episodes/{episode}")

    def download_mcap(self, episode: str, path) -> None:
        Path(path).write_bytes(self.request("GET", f"/v1/episodes/{episode}/mcap", raw=True))


def _images(frames: dict[str, np.ndarray], encoding: str) -> dict:
    if encoding == "msgpack":
        return {c: np.ascontiguousarray(f, dtype=np.uint8) for c, f in frames.items()}
    return {c: encode_image(np.asarray(f, np.uint8)) for c, f in frames.items()}


def _jsonable(obj):
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, dict):
        return {k: _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, np.generic):
        return obj.item()
    return obj

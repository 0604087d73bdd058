"""The openpi websocket policy protocol: a client adapter (any openpi-style server) and a server (any local policy).

Protocol (Physical-Intelligence/openpi, ``openpi-client`` 0.1.2): WebSocket without compression and without a size
limit; on connect the server sends one msgpack-numpy frame of metadata; each request is a packed observation dict and
each reply a packed ``{"actions": [H, D], "policy_timing": {...}, "server_timing": {...}}``. On an error the server
sends a *text* frame with the traceback and closes with 1011 (internal error). ``GET /healthz`` answers 200.

Observation layouts (``obs_format``):

- ``echoarena``: ``{"images": {view: uint8 [f, H, W, 3]}, "image_masks": {view: bool}, "state": [D], "prompt": str,
  "step": int, "episode_seed": int}`` — the arena's own observation, lossless;
- ``droid``: ``observation/exterior_image_1_left`` and ``observation/wrist_image_left`` (HWC uint8, latest frame),
  ``observation/joint_position`` [7], ``observation/gripper_position`` [1] (1 = closed, DROID's convention), ``prompt``;
  replies are joint positions [H, 8] with the gripper in the same 1 = closed convention.
"""

from __future__ import annotations

import contextlib
import threading
import time
import traceback
from collections.abc import Callable
from http import HTTPStatus

import numpy as np
from websockets.exceptions import ConnectionClosed
from websockets.sync.client import connect
from websockets.sync.server import ServerConnection, serve

from echoarena_client.msgpack_numpy import WireFormatError, packb, unpackb
from policies.base import Policy, PolicyError, PolicyObservation, PolicySpec
from policies.wire import OBS_FORMATS, obs_from_wire, obs_to_wire

__all__ = ["OpenPIPolicy", "OpenPIServer", "OBS_FORMATS"]


class OpenPIPolicy:
    """A policy served elsewhere over the openpi protocol; one connection per episode."""

    def __init__(
        self, uri: str, spec: PolicySpec, obs_format: str = "echoarena", seed: int = 0, timeout_s: float = 60.0
    ):
        if obs_format not in OBS_FORMATS:
            raise ValueError(f"obs_format {obs_format!r} is unknown; choose one of {', '.join(OBS_FORMATS)}")
        self.uri, self.spec, self.fmt, self.seed, self.timeout = uri, spec, obs_format, seed, timeout_s
        self._ws = None
        self.metadata: dict = {}

    def reset(self, instruction: str) -> None:
        self.close()
        try:
            self._stack = contextlib.ExitStack()
            self._ws = self._stack.enter_context(
                connect(self.uri, compression=None, max_size=None, open_timeout=self.timeout)
            )
            self.metadata = unpackb(self._ws.recv(timeout=self.timeout))
        except (OSError, TimeoutError, ConnectionClosed) as e:
            raise PolicyError(f"cannot reach the openpi server at {self.uri}: {e}") from None
        except WireFormatError as e:
            raise PolicyError(f"the openpi server's metadata is not valid msgpack-numpy: {e}") from None

    def infer(self, obs: PolicyObservation) -> np.ndarray:
        if self._ws is None:
            raise PolicyError("infer() before reset(): no connection to the openpi server")
        try:
            self._ws.send(packb(obs_to_wire(obs, self.fmt, self.seed)))
            reply = self._ws.recv(timeout=self.timeout)
        except TimeoutError:
            raise PolicyError(f"the openpi server at {self.uri} did not answer within {self.timeout:g} s") from None
        except ConnectionClosed as e:
            raise PolicyError(f"the openpi server closed the connection: {e}") from None
        if isinstance(reply, str):  # the protocol's error frame: the server's traceback
            raise PolicyError("the openpi server failed: " + reply.strip().splitlines()[-1])
        try:
            out = unpackb(reply)
        except WireFormatError as e:
            raise PolicyError(f"the openpi server's reply is not valid msgpack-numpy: {e}") from None
        if not isinstance(out, dict) or "actions" not in out:
            raise PolicyError(f"the openpi server's reply has no 'actions' (keys: {list(out)[:5]})")
        actions = np.array(out["actions"], dtype=np.float64)
        if self.fmt == "droid" and actions.ndim == 2 and actions.shape[1] == 8:
            actions[:, 7] = 1.0 - actions[:, 7]
        return actions

    def close(self) -> None:
        if self._ws is not None:
            self._stack.close()
            self._ws = None


class OpenPIServer:
    """Serve a local policy over the openpi protocol (``echoarena`` layout); a fresh policy per connection."""

    def __init__(
        self, make_policy: Callable[[int], Policy], host: str = "127.0.0.1", port: int = 0, metadata: dict | None = None
    ):
        self.make_policy = make_policy
        self.metadata = dict(metadata or {})
        self._server = serve(self._handle, host, port, compression=None, max_size=None, process_request=self._health)
        self.port = self._server.socket.getsockname()[1]
        self.host = host
        self._thread = threading.Thread(target=self._server.serve_forever, daemon=True)

    @property
    def uri(self) -> str:
        return f"ws://{self.host}:{self.port}"

    def _health(self, connection: ServerConnection, request):
        if request.path == "/healthz":
            return connection.respond(HTTPStatus.OK, "OK\n")
        return None

    def _handle(self, ws: ServerConnection) -> None:
        ws.send(packb(self.metadata))
        policy: Policy | None = None
        prompt = None
        while True:
            try:
                msg = ws.recv()
            except ConnectionClosed:
                return
            try:
                t0 = time.perf_counter()
                if isinstance(msg, str):
                    raise ValueError("expected a binary msgpack frame, got text")
                obs, seed = obs_from_wire(unpackb(msg))
                if policy is None or obs.instruction != prompt or obs.step == 0:
                    policy = self.make_policy(seed)
                    policy.reset(obs.instruction)
                    prompt = obs.instruction
                t1 = time.perf_counter()
                actions = np.asarray(policy.infer(obs))
                t2 = time.perf_counter()
                ws.send(
                    packb(
                        {
                            "actions": actions,
                            "policy_timing": {"infer_ms": (t2 - t1) * 1e3},
                            "server_timing": {"infer_ms": (t2 - t0) * 1e3},
                        }
                    )
                )
            except ConnectionClosed:
                return
            except Exception:
                try:
                    ws.send(traceback.format_exc())
                    ws.close(1011, "internal error")
                except ConnectionClosed:
                    pass
                return

    def start(self) -> OpenPIServer:
        self._thread.start()
        return self

    def stop(self) -> None:
        self._server.shutdown()
        self._thread.join(timeout=5)

    def __enter__(self) -> OpenPIServer:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()

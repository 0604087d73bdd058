"""The EchoArena service: policy clients drive the world model over HTTP; every session becomes an MCAP episode.

    POST /v1/rollout                      stateless: conditioning frames + a joint chunk → predicted frames
    POST /v1/sessions                     start an episode (a twin task's scene, or an uploaded observation)
    POST /v1/sessions/{id}/step           a joint chunk → its frames (15 per round), logged to the episode's MCAP
    POST /v1/sessions/{id}/close          → the episode id
    GET  /v1/episodes, /v1/episodes/{id}, /v1/episodes/{id}/mcap
    GET  /v1/models, /healthz, /metrics (Prometheus text)

Every route but ``/healthz`` needs an API key (``Authorization: Bearer KEY`` or ``X-API-Key``); keys are stored
hashed in the episode index and a key sees only its own sessions and episodes. Bodies are JSON or msgpack-numpy
(see ``api/schemas.py``). A client's mistake is always a 4xx whose body names the field and the fix.
Rounds of concurrent sessions meet in ``RoundBatcher`` and run as one world-model forward.
"""

from __future__ import annotations

import asyncio
import contextlib
import functools
import json
import logging
import secrets
import time
from collections import Counter, defaultdict
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.openapi.utils import get_openapi
from fastapi.responses import FileResponse, HTMLResponse, JSONResponse, PlainTextResponse, Response
from pydantic import BaseModel, ValidationError
from pydantic.json_schema import models_json_schema
from starlette.concurrency import run_in_threadpool
from starlette.exceptions import HTTPException as StarletteHTTPException

from api import schemas as S
from api.batcher import RoundBatcher
from echoarena_client.msgpack_numpy import WireFormatError, packb, unpackb

__all__ = ["ServiceConfig", "create_app", "ApiError"]

log = logging.getLogger("echoarena.api")
MSGPACK = "application/msgpack"


@dataclass
class ServiceConfig:
    """What the service serves and its limits (the defaults suit the twin model on a laptop)."""

    store: str = "out/store"  # episodes/<id>.mcap and index.sqlite
    steps: int = 1  # sampler steps by default (the twin model's best PSNR: BENCHMARKS.md)
    sampler: str = "ddim"
    max_chunk: int = 60  # actions per step request (4 rounds)
    max_body_bytes: int = 32 * 2**20
    session_ttl_s: float = 900.0  # an idle session expires (its episode is closed, marked expired)
    max_sessions_per_key: int = 64
    max_batch: int = 16
    max_wait_s: float = 0.02
    # A session counts as a batch peer (one whose next round the batcher waits for) only while it is stepping or
    # has stepped within this many seconds — or three of the model's latest rounds, if those take longer — so a
    # client that walked away without closing does not hold back everyone else's rounds until it expires.
    peer_idle_s: float = 5.0
    image_format: str = "jpeg"  # how episode frames are stored in MCAP


class ApiError(Exception):
    def __init__(self, status: int, reason: str, field: str | None = None):
        super().__init__(reason)
        self.status, self.reason, self.field = status, reason, field


@dataclass
class _Session:
    id: str
    owner: str
    model_id: str
    state: Any
    episode_id: str
    log: Any
    instruction: str
    steps_per_round: int
    image_format: str
    policy: str
    task: str | None
    seed: int
    steps: int = 0
    rounds: int = 0
    last_used: float = field(default_factory=time.monotonic)
    lock: asyncio.Lock = field(default_factory=asyncio.Lock)


class _Metrics:
    """Counters for /metrics (Prometheus text format 0.0.4), kept by hand: a handful of numbers needs no library."""

    def __init__(self) -> None:
        self.requests: Counter[tuple[str, str, int]] = Counter()
        self.latency: defaultdict[str, float] = defaultdict(float)
        self.rounds = 0
        self.frames = 0
        self.episodes = 0

    def render(self, sessions: int, batcher: RoundBatcher) -> str:
        lines = [
            "# HELP echoarena_requests_total HTTP requests by route and status.",
            "# TYPE echoarena_requests_total counter",
        ]
        for (method, route, status), n in sorted(self.requests.items()):
            lines.append(f'echoarena_requests_total{{method="{method}",route="{route}",status="{status}"}} {n}')
        lines += [
            "# HELP echoarena_request_seconds_total Time spent serving requests by route.",
            "# TYPE echoarena_request_seconds_total counter",
        ]
        for route, s in sorted(self.latency.items()):
            lines.append(f'echoarena_request_seconds_total{{route="{route}"}} {s:.6f}')
        lines += [
            "# TYPE echoarena_rounds_total counter",
            f"echoarena_rounds_total {self.rounds}",
            "# TYPE echoarena_frames_generated_total counter",
            f"echoarena_frames_generated_total {self.frames}",
            "# TYPE echoarena_episodes_closed_total counter",
            f"echoarena_episodes_closed_total {self.episodes}",
            "# TYPE echoarena_sessions_active gauge",
            f"echoarena_sessions_active {sessions}",
            "# HELP echoarena_batches_total World-model forwards by number of sessions batched together.",
            "# TYPE echoarena_batches_total counter",
        ]
        for size, n in sorted(batcher.batch_sizes.items()):
            lines.append(f'echoarena_batches_total{{size="{size}"}} {n}')
        lines += [
            "# TYPE echoarena_world_model_busy_seconds_total counter",
            f"echoarena_world_model_busy_seconds_total {batcher.busy_s:.6f}",
            "# TYPE echoarena_batch_queue_wait_seconds_total counter",
            f"echoarena_batch_queue_wait_seconds_total {batcher.queue_wait_s:.6f}",
        ]
        return "\n".join(lines) + "\n"


class _BodyLimit:
    """ASGI middleware: an oversized body is a 413 before it is read into memory (with or without Content-Length).

    A body streamed without a length is counted as it arrives; once it passes the limit the 413 is sent from here,
    the application is told the client went away (so it stops reading) and whatever it does next is dropped — no
    exception crosses the application's middleware, where it would surface as a 500.
    """

    def __init__(self, app, limit: int):
        self.app, self.limit = app, limit

    async def __call__(self, scope, receive, send):
        if scope["type"] != "http":
            return await self.app(scope, receive, send)
        headers = dict(scope.get("headers") or [])
        try:
            declared = int(headers.get(b"content-length", b"0"))
        except ValueError:
            declared = 0
        if declared > self.limit:
            return await _send_error(send, 413, f"body is {declared} bytes; the limit is {self.limit}", "body")
        seen, refused, started = 0, False, False

        async def limited():
            nonlocal seen, refused
            if refused:
                return {"type": "http.disconnect"}
            msg = await receive()
            if msg["type"] == "http.request":
                seen += len(msg.get("body", b""))
                if seen > self.limit:
                    refused = True
                    if not started:
                        await _send_error(send, 413, f"body exceeds the limit of {self.limit} bytes", "body")
                    return {"type": "http.disconnect"}
            return msg

        async def guarded(message):
            nonlocal started
            if refused:
                return  # the 413 went out; the application's own reply is dropped
            started = True
            await send(message)

        try:
            await self.app(scope, limited, guarded)
        except Exception:
            if not refused:
                raise  # the application's own failure, not ours to hide


async def _send_error(send, status: int, reason: str, field: str | None) -> None:
    body = json.dumps({"error": {"field": field, "reason": reason}}).encode()
    await send(
        {
            "type": "http.response.start",
            "status": status,
            "headers": [(b"content-type", b"application/json"), (b"content-length", str(len(body)).encode())],
        }
    )
    await send({"type": "http.response.body", "body": body})


def _body_doc(model: type[BaseModel]) -> dict:
    ref = {"$ref": f"#/components/schemas/{model.__name__}"}
    return {
        "requestBody": {"required": True, "content": {"application/json": {"schema": ref}, MSGPACK: {"schema": ref}}}
    }


_ERRORS = {
    400: {"model": S.ErrorBody, "description": "the body is not valid JSON or msgpack-numpy (the reason says where)"},
    401: {"model": S.ErrorBody, "description": "missing or unknown API key"},
    404: {"model": S.ErrorBody, "description": "unknown session, episode or model"},
    410: {"model": S.ErrorBody, "description": "the session expired (idle too long); start a new one"},
    413: {"model": S.ErrorBody, "description": "body too large"},
    415: {"model": S.ErrorBody, "description": "Content-Type is neither application/json nor application/msgpack"},
    422: {"model": S.ErrorBody, "description": "a field is invalid; the body names it"},
    429: {"model": S.ErrorBody, "description": "this key holds too many open sessions; close some"},
}
# Routes anyone may read: liveness, the API's own documentation, and the leaderboards an operator published with
# `serve --leaderboard` (their HTML shells and reports; the episodes and labels behind them need a key).
PUBLIC_PATHS = ("/healthz", "/docs", "/docs/oauth2-redirect", "/redoc", "/openapi.json")
PUBLIC_PREFIXES = ("/leaderboards",)


def create_app(
    models: dict[str, Any],
    config: ServiceConfig | None = None,
    default_model: str | None = None,
    index=None,
    leaderboards: dict[str, Path] | None = None,
) -> FastAPI:
    """``models``: id → loaded ``WorldModel``. ``index``: an ``EpisodeIndex`` (one under ``config.store`` if None).
    ``leaderboards``: name → leaderboard output folder, published as pages with annotation (``api/pages.py``)."""
    from echoarena.twin.tasks import TASKS
    from storage import EpisodeIndex

    cfg = config or ServiceConfig()
    if not models:
        raise ValueError("create_app needs at least one world model")
    default_model = default_model or next(iter(models))
    if default_model not in models:
        raise ValueError(f"default model {default_model!r} is not among {list(models)}")
    store = Path(cfg.store)
    (store / "episodes").mkdir(parents=True, exist_ok=True)
    index = index or EpisodeIndex(store / "index.sqlite")
    sessions: dict[str, _Session] = {}
    inflight = Counter()  # stateless rollouts being served, per model

    def _peers(model_id: str) -> int:
        # list() copies the dict in one step under the GIL: safe against the event loop adding sessions meanwhile
        now = time.monotonic()
        window = max(cfg.peer_idle_s, 3 * batchers[model_id].last_round_s)
        live = [
            s
            for s in list(sessions.values())
            if s.model_id == model_id and (s.lock.locked() or now - s.last_used < window)
        ]
        return len(live) + inflight[model_id]

    batchers = {
        k: RoundBatcher(m, cfg.max_batch, cfg.max_wait_s, peers=lambda k=k: _peers(k)) for k, m in models.items()
    }
    expired: dict[str, float] = {}
    metrics = _Metrics()
    kin_cache: dict[str, Any] = {}

    app = FastAPI(
        title="EchoArena",
        version="0.1",
        description=__doc__.split("\n\n")[0],
        responses=_ERRORS,
    )
    app.state.batchers, app.state.sessions, app.state.index, app.state.config = batchers, sessions, index, cfg

    # -- plumbing -------------------------------------------------------------------------------------------------
    def _model(model_id: str | None, field_name: str = "body.model"):
        mid = model_id or default_model
        if mid not in models:
            raise ApiError(404, f"unknown model {mid!r}; GET /v1/models lists {sorted(models)}", field_name)
        return mid, models[mid]

    async def _parse(request: Request, model: type[BaseModel]):
        ctype = request.headers.get("content-type", "application/json").split(";")[0].strip().lower()
        body = await request.body()
        try:
            if ctype in (MSGPACK, "application/x-msgpack"):
                obj = unpackb(body)
            elif ctype in ("application/json", ""):
                obj = json.loads(body or b"null")
            else:
                raise ApiError(
                    415, f"Content-Type {ctype!r}: send application/json or {MSGPACK}", "headers.content-type"
                )
        except ApiError:
            raise
        except WireFormatError as e:
            raise ApiError(400, f"body is not valid msgpack-numpy: {e.reason}", ".".join(("body", *e.path))) from None
        except Exception as e:
            raise ApiError(
                400, f"body is not valid {'msgpack' if 'msgpack' in ctype else 'JSON'}: {e}", "body"
            ) from None
        if not isinstance(obj, dict):
            raise ApiError(422, f"body must be an object with the fields of {model.__name__}", "body")
        # Images are checked from their headers against the model's size and one pixel budget per request, before
        # any is decoded (a small PNG can hold a huge picture).
        target = models.get(obj.get("model") or default_model) if isinstance(obj.get("model"), str | None) else None
        context = {
            "image_size": tuple(target.image_size) if target is not None else None,
            "pixel_budget": [S.MAX_REQUEST_PIXELS],
        }
        try:
            return await run_in_threadpool(functools.partial(model.model_validate, obj, context=context))
        except ValidationError as e:
            raise RequestValidationError([{**err, "loc": ("body", *err["loc"])} for err in e.errors()]) from None

    def _binary(request: Request) -> bool:
        return MSGPACK in request.headers.get("accept", "") or (
            MSGPACK in request.headers.get("content-type", "") and "json" not in request.headers.get("accept", "")
        )

    def _reply(request: Request, payload: dict, frames: dict[str, np.ndarray] | None, fmt: str = "png") -> Response:
        """``frames``: camera → uint8 [T, H, W, 3]; arrays in msgpack, PNG/JPEG base64 lists in JSON."""
        if _binary(request):
            if frames is not None:
                payload["frames"] = {c: np.ascontiguousarray(v) for c, v in frames.items()}
            return Response(packb(payload), media_type=MSGPACK)
        if frames is not None:
            payload["frames"] = {c: [S.encode_image(f, fmt) for f in v] for c, v in frames.items()}
        return JSONResponse(payload)

    async def _owner(request: Request) -> str:
        key = request.headers.get("x-api-key")
        auth = request.headers.get("authorization", "")
        if not key and auth.lower().startswith("bearer "):
            key = auth[7:].strip()
        if not key:
            raise ApiError(
                401,
                "an API key is required: send `Authorization: Bearer KEY` "
                "(create one with `echoarena keys create NAME --store DIR`)",
                "headers.authorization",
            )
        name = await run_in_threadpool(index.check_key, key)
        if name is None:
            raise ApiError(401, "unknown or revoked API key", "headers.authorization")
        return name

    def _check_chunk(wm, actions: np.ndarray, field_name: str = "body.actions") -> np.ndarray:
        if actions.shape[0] < 1:
            raise ApiError(422, "actions is empty; send at least one joint target", field_name)
        if actions.shape[0] > cfg.max_chunk:
            raise ApiError(
                422,
                f"a chunk of {actions.shape[0]} actions is over the limit of {cfg.max_chunk}; "
                "split it into several steps",
                field_name,
            )
        try:
            return wm.embodiment.check_actions(actions, "actions")
        except ValueError as e:
            raise ApiError(422, str(e), field_name) from None

    def _check_joints(wm, joints: np.ndarray | None) -> np.ndarray:
        from echoarena.arena import START_JOINTS

        if joints is None:
            return START_JOINTS.copy()
        try:
            return wm.embodiment.check_actions(joints, "joints")[0]
        except ValueError as e:
            raise ApiError(422, str(e), "body.joints") from None

    def _check_frames(wm, frames: dict[str, np.ndarray], field_name: str = "body.frames") -> dict[str, np.ndarray]:
        missing = [c for c in wm.cameras if c not in frames]
        extra = [c for c in frames if c not in wm.cameras]
        if missing or extra:
            raise ApiError(422, f"cameras {sorted(frames)}: this model needs exactly {wm.cameras}", field_name)
        H, W = wm.image_size
        for c, f in frames.items():
            if f.shape != (H, W, 3):
                raise ApiError(
                    422,
                    f"image is {f.shape[1]}x{f.shape[0]}; this model needs {W}x{H} (width x height)",
                    f"{field_name}.{c}",
                )
        return frames

    async def _round(model_id: str, state, chunk: np.ndarray, steps: int):
        fut = batchers[model_id].submit(state, chunk, steps, cfg.sampler)
        res = await asyncio.wrap_future(fut)
        metrics.rounds += int(np.ceil(len(chunk) / models[model_id].round_len))
        metrics.frames += len(chunk)
        return res

    def _link_poses(wm, chunk: np.ndarray) -> dict[str, np.ndarray]:
        kin = kin_cache.get(wm.embodiment.name)
        if kin is None:
            from echoarena.kinematics import Kinematics

            kin = kin_cache[wm.embodiment.name] = Kinematics(wm.embodiment)
        return kin.link_poses(chunk, check=False)

    # -- errors -------------------------------------------------------------------------------------------------
    @app.exception_handler(ApiError)
    async def _api_error(request: Request, e: ApiError):
        if request.url.path.startswith(PUBLIC_PREFIXES):  # a page: answer as a page
            return HTMLResponse(_error_page(e.status, e.reason), status_code=e.status)
        return JSONResponse({"error": {"field": e.field, "reason": e.reason}}, status_code=e.status)

    @app.exception_handler(RequestValidationError)
    async def _validation_error(request: Request, e: RequestValidationError):
        errs = e.errors()
        first = errs[0] if errs else {"loc": ("body",), "msg": "invalid"}
        loc = ".".join(str(p) for p in first["loc"])
        msg = first["msg"].removeprefix("Value error, ")
        return JSONResponse(
            {
                "error": {"field": loc, "reason": msg},
                "errors": [{"field": ".".join(map(str, x["loc"])), "reason": x["msg"]} for x in errs[:20]],
            },
            status_code=422,
        )

    @app.exception_handler(StarletteHTTPException)
    async def _http_error(request: Request, e: StarletteHTTPException):
        headers = getattr(e, "headers", None)  # e.g. a 405's Allow
        if request.url.path.startswith(PUBLIC_PREFIXES):
            return HTMLResponse(_error_page(e.status_code, str(e.detail)), status_code=e.status_code, headers=headers)
        return JSONResponse(
            {"error": {"field": None, "reason": str(e.detail)}}, status_code=e.status_code, headers=headers
        )

    @app.middleware("http")
    async def _count(request: Request, call_next):
        t0 = time.perf_counter()
        resp = await call_next(request)
        route = request.scope.get("route")
        path = getattr(route, "path", "unmatched")
        metrics.requests[(request.method, path, resp.status_code)] += 1
        metrics.latency[path] += time.perf_counter() - t0
        return resp

    # -- routes -------------------------------------------------------------------------------------------------
    @app.get("/healthz", tags=["service"])
    async def healthz() -> dict:
        """Liveness (no key needed)."""
        return {"ok": True, "models": sorted(models), "sessions": len(sessions)}

    @app.get("/metrics", tags=["service"], response_class=PlainTextResponse)
    async def prometheus(request: Request):
        """Counters in Prometheus text format."""
        await _owner(request)
        return PlainTextResponse(
            metrics.render(len(sessions), batchers[default_model]), media_type="text/plain; version=0.0.4"
        )

    @app.get("/v1/models", tags=["service"], response_model=list[S.ModelInfo])
    async def list_models(request: Request):
        await _owner(request)
        return [
            S.ModelInfo(
                id=k,
                default=k == default_model,
                action_interface=m.interface_name,
                embodiment=m.embodiment.name,
                cameras=m.cameras,
                image_size=list(m.image_size),
                joint_names=m.embodiment.action_names,
                round_frames=m.round_len,
                tasks=sorted(TASKS),
            )
            for k, m in models.items()
        ]

    @app.post(
        "/v1/rollout",
        tags=["world model"],
        openapi_extra=_body_doc(S.RolloutRequest),
        responses={200: {"model": S.RolloutResponse, "content": {MSGPACK: {}}}},
    )
    async def rollout(request: Request):
        """Stateless: the frames the world model predicts for one joint chunk from one conditioning observation."""
        await _owner(request)
        req: S.RolloutRequest = await _parse(request, S.RolloutRequest)
        mid, wm = _model(req.model)
        frames = _check_frames(wm, req.frames)
        chunk = _check_chunk(wm, req.actions)
        joints = _check_joints(wm, req.joints)
        t0 = time.perf_counter()
        state = (await run_in_threadpool(wm.start, [frames], [joints], [req.seed]))[0]
        inflight[mid] += 1
        try:
            res = await _round(mid, state, chunk, req.steps or cfg.steps)
        finally:
            inflight[mid] -= 1
        out = {c: res.frames[:, v] for v, c in enumerate(wm.cameras)}
        payload = {
            "model": mid,
            "ee_poses": res.ee_poses.tolist(),
            "rounds": state.rounds,
            "timings": {**_timings(res), "server_s": time.perf_counter() - t0},
        }
        return await run_in_threadpool(_reply, request, payload, out, req.image_format)

    @app.post(
        "/v1/sessions",
        tags=["sessions"],
        openapi_extra=_body_doc(S.SessionCreate),
        responses={200: {"model": S.SessionInfo, "content": {MSGPACK: {}}}},
    )
    async def create_session(request: Request):
        """Start a closed-loop episode; its first observation comes back, and its MCAP log is opened."""
        owner = await _owner(request)
        req: S.SessionCreate = await _parse(request, S.SessionCreate)
        mid, wm = _model(req.model)
        if sum(s.owner == owner for s in sessions.values()) >= cfg.max_sessions_per_key:
            raise ApiError(429, f"this key has {cfg.max_sessions_per_key} open sessions; close some first", None)
        if (req.task is None) == (req.frames is None):
            raise ApiError(
                422, "send either a twin task (with a seed) or uploaded frames, not both or neither", "body.task"
            )
        if req.task is not None:
            if req.task not in TASKS:
                raise ApiError(422, f"unknown task {req.task!r}; the twin tasks are {sorted(TASKS)}", "body.task")
            if req.joints is not None:
                raise ApiError(
                    422, "a twin task starts at its home pose; joints are only for uploaded frames", "body.joints"
                )
            first = await run_in_threadpool(_twin_first_frames, wm, req.task, req.seed)
            instruction = TASKS[req.task].instruction
        else:
            first = _check_frames(wm, req.frames)
            instruction = req.instruction or ""
        joints = _check_joints(wm, req.joints)
        state = (await run_in_threadpool(wm.start, [first], [joints], [req.seed]))[0]
        meta = {
            "policy": req.policy,
            "task": req.task,
            "seed": req.seed,
            "model": mid,
            "action_interface": wm.interface_name,
            "env": f"wm:{mid}",
            "instruction": instruction,
            "owner": owner,
        }
        ep_id = await run_in_threadpool(
            index.add_episode,
            owner=owner,
            policy=req.policy,
            task=req.task,
            seed=req.seed,
            env=f"wm:{mid}",
            model=mid,
            action_interface=wm.interface_name,
            path="",
            status="running",
        )
        path = store / "episodes" / f"{ep_id}.mcap"
        elog = await run_in_threadpool(_open_log, path, meta, wm, cfg, first, _link_poses(wm, joints[None]))
        await run_in_threadpool(index.update_episode, ep_id, path=str(path))
        sid = "s_" + secrets.token_urlsafe(12)
        sessions[sid] = _Session(
            sid,
            owner,
            mid,
            state,
            ep_id,
            elog,
            instruction,
            req.steps or cfg.steps,
            req.image_format,
            req.policy,
            req.task,
            req.seed,
        )
        payload = {
            "session": sid,
            "model": mid,
            "cameras": wm.cameras,
            "image_size": list(wm.image_size),
            "joint_names": wm.embodiment.action_names,
            "action_dim": wm.embodiment.action_dim,
            "instruction": instruction,
            "max_chunk": cfg.max_chunk,
            "joints": joints.tolist(),
            "expires_in_s": cfg.session_ttl_s,
            "episode": ep_id,
        }
        return await run_in_threadpool(
            _reply, request, payload, {c: first[c][None] for c in wm.cameras}, req.image_format
        )

    def _session(sid: str, owner: str) -> _Session:
        s = sessions.get(sid)
        if s is None or s.owner != owner:
            if sid in expired and s is None:
                raise ApiError(
                    410, f"session {sid} expired after {cfg.session_ttl_s:g} s idle; start a new one", "path.session"
                )
            raise ApiError(404, f"unknown session {sid!r}", "path.session")
        return s

    @app.post(
        "/v1/sessions/{session}/step",
        tags=["sessions"],
        openapi_extra=_body_doc(S.StepRequest),
        responses={200: {"model": S.StepResponse, "content": {MSGPACK: {}}}, 409: {"model": S.ErrorBody}},
    )
    async def step(session: str, request: Request):
        """Execute a joint chunk in the world model: one generated frame per action, logged to the episode."""
        owner = await _owner(request)
        s = _session(session, owner)
        req: S.StepRequest = await _parse(request, S.StepRequest)
        wm = models[s.model_id]
        chunk = _check_chunk(wm, req.actions)
        if s.lock.locked():
            raise ApiError(409, "a step of this session is still running; wait for its reply", "path.session")
        async with s.lock:
            t0 = time.perf_counter()
            res = await _round(s.model_id, s.state, chunk, s.steps_per_round)
            frames = {c: res.frames[:, v] for v, c in enumerate(wm.cameras)}
            t1 = time.perf_counter()
            links = _link_poses(wm, chunk)
            await run_in_threadpool(s.log.write_round, frames, chunk, res.ee_poses, links, _timings(res))
            s.steps += len(chunk)
            s.rounds = s.state.rounds
            s.last_used = time.monotonic()
            t2 = time.perf_counter()
        n = len(chunk) if req.decode_last is None else min(req.decode_last, len(chunk))
        payload = {
            "ee_poses": res.ee_poses.tolist(),
            "steps": s.steps,
            "rounds": s.rounds,
            "timings": {**_timings(res), "round_s": t1 - t0, "log_s": t2 - t1},
        }
        return await run_in_threadpool(
            _reply, request, payload, {c: f[len(f) - n :] for c, f in frames.items()}, s.image_format
        )

    async def _finish(s: _Session, label: str | None, status: str, failure: str | None = None) -> None:
        sessions.pop(s.id, None)
        async with s.lock:
            await run_in_threadpool(s.log.close, None)
            await run_in_threadpool(
                index.update_episode,
                s.episode_id,
                status=status,
                steps=s.steps,
                rounds=s.rounds,
                label=label,
                failure=failure,
                finished=time.time(),
            )
        metrics.episodes += 1

    @app.post("/v1/sessions/{session}/close", tags=["sessions"], openapi_extra=_body_doc(S.CloseRequest))
    async def close_session(session: str, request: Request) -> dict:
        """End the episode: its MCAP file is finished and indexed; returns the episode id."""
        owner = await _owner(request)
        s = _session(session, owner)
        body = await request.body()
        req = await _parse(request, S.CloseRequest) if body.strip() else S.CloseRequest()
        await _finish(s, req.label, "finished")
        return {
            "episode": s.episode_id,
            "steps": s.steps,
            "rounds": s.rounds,
            "mcap": f"/v1/episodes/{s.episode_id}/mcap",
        }

    def _episode(ep_id: str, owner: str) -> dict:
        row = index.get(ep_id, owner=owner)
        if row is None:
            raise ApiError(404, f"unknown episode {ep_id!r}", "path.episode")
        return row

    def _info(row: dict) -> S.EpisodeInfo:
        judge = row.get("judge")
        if isinstance(judge, str):
            judge = json.loads(judge)
        succ = row.get("success")
        return S.EpisodeInfo(
            id=row["id"],
            policy=row.get("policy"),
            task=row.get("task"),
            seed=row.get("seed"),
            model=row.get("model"),
            action_interface=row.get("action_interface"),
            status=row["status"],
            steps=row.get("steps"),
            rounds=row.get("rounds"),
            success=None if succ is None else bool(succ),
            judge=judge,
            label=row.get("label"),
            created=row["created"],
            finished=row.get("finished"),
            mcap=f"/v1/episodes/{row['id']}/mcap",
        )

    @app.get("/v1/episodes", tags=["episodes"], response_model=list[S.EpisodeInfo])
    async def list_episodes(request: Request, policy: str | None = None, task: str | None = None):
        owner = await _owner(request)
        filters = {k: v for k, v in (("policy", policy), ("task", task)) if v is not None}
        rows = await run_in_threadpool(index.list, owner=owner, **filters)
        return [_info(r) for r in rows]

    @app.get("/v1/episodes/{episode}", tags=["episodes"], response_model=S.EpisodeInfo)
    async def get_episode(episode: str, request: Request):
        owner = await _owner(request)
        return _info(await run_in_threadpool(_episode, episode, owner))

    @app.get(
        "/v1/episodes/{episode}/mcap",
        tags=["episodes"],
        response_class=FileResponse,
        responses={200: {"content": {"application/octet-stream": {}}}, 409: {"model": S.ErrorBody}},
    )
    async def get_mcap(episode: str, request: Request):
        """The episode's MCAP file (opens in Foxglove)."""
        owner = await _owner(request)
        row = await run_in_threadpool(_episode, episode, owner)
        if row["status"] == "running":
            raise ApiError(409, "the episode is still running; close its session first", "path.episode")
        return FileResponse(row["path"], media_type="application/octet-stream", filename=f"{episode}.mcap")

    # -- lifecycle -------------------------------------------------------------------------------------------------
    async def _sweep() -> None:
        while True:
            await asyncio.sleep(min(10.0, cfg.session_ttl_s / 4))
            now = time.monotonic()
            for s in [s for s in sessions.values() if now - s.last_used > cfg.session_ttl_s and not s.lock.locked()]:
                expired[s.id] = now
                await _finish(s, None, "failed", f"session expired after {cfg.session_ttl_s:g} s idle")

    @contextlib.asynccontextmanager
    async def lifespan(_app: FastAPI):
        sweeper = asyncio.create_task(_sweep())
        try:
            yield
        finally:
            sweeper.cancel()
            for s in list(sessions.values()):
                await _finish(s, None, "failed", "the server shut down during the episode")
            for b in batchers.values():
                b.close()

    app.router.lifespan_context = lifespan

    def openapi() -> dict:
        if app.openapi_schema:
            return app.openapi_schema
        schema = get_openapi(title=app.title, version=app.version, description=app.description, routes=app.routes)
        bodies = [S.RolloutRequest, S.SessionCreate, S.StepRequest, S.CloseRequest]
        _, defs = models_json_schema([(m, "validation") for m in bodies], ref_template="#/components/schemas/{model}")
        schema.setdefault("components", {}).setdefault("schemas", {}).update(defs.get("$defs", {}))
        # Every route needs a key (either header) but the public ones, which say so with an empty requirement.
        schema["components"]["securitySchemes"] = {
            "ApiKeyHeader": {"type": "apiKey", "in": "header", "name": "X-API-Key"},
            "Bearer": {"type": "http", "scheme": "bearer", "description": "Authorization: Bearer <key>"},
        }
        schema["security"] = [{"ApiKeyHeader": []}, {"Bearer": []}]
        for path, ops in schema.get("paths", {}).items():
            public = path in PUBLIC_PATHS or path.startswith(PUBLIC_PREFIXES)
            for op in ops.values():
                if public:
                    op["security"] = []
                    for code in ("400", "401", "410", "413", "415", "429"):
                        op.get("responses", {}).pop(code, None)
        app.openapi_schema = schema
        return schema

    from api.pages import add_pages

    add_pages(app, {k: Path(v) for k, v in (leaderboards or {}).items()}, _owner, ApiError)

    app.openapi = openapi
    app.add_middleware(_BodyLimit, limit=cfg.max_body_bytes)
    return app


def _error_page(status: int, reason: str) -> str:
    import html

    return (
        f"<!doctype html><meta charset='utf-8'><title>{status}</title>"
        f"<h1>{status}</h1><p>{html.escape(reason)}</p><p><a href='/leaderboards'>leaderboards</a></p>"
    )


def _timings(res) -> dict[str, float]:
    return {k: float(v) for k, v in res.timings.items() if k != "episodes"} | {"batch": float(res.timings["episodes"])}


def _twin_first_frames(wm, task: str, seed: int) -> dict[str, np.ndarray]:
    from echoarena.twin.env import TwinConfig, TwinEnv

    with TwinEnv(task, TwinConfig(image_size=tuple(wm.image_size), cameras=tuple(wm.cameras))) as env:
        return env.reset(seed).images


def _open_log(path: Path, meta: dict, wm, cfg: ServiceConfig, first: dict, links0: dict):
    from storage import EpisodeLog

    elog = EpisodeLog(
        path,
        meta,
        cameras=list(wm.cameras),
        joint_names=wm.embodiment.action_names,
        configs={"world_model": wm.meta, "service": {k: getattr(cfg, k) for k in cfg.__dataclass_fields__}},
        image_format=cfg.image_format,
        fps=10.0,
        link_names=list(links0),
    )
    elog.write_initial(first)
    return elog

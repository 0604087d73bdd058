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

``create_app`` only wires the parts: the engine (models and batchers), the session manager, metrics, the routers
of ``api/routes/``, error handlers, the body limit and the OpenAPI document.
"""

from __future__ import annotations

import asyncio
import contextlib
from pathlib import Path
from typing import Any

from fastapi import FastAPI

from api.auth import PUBLIC_PREFIXES
from api.body_limit import BodyLimit
from api.config import ServiceConfig
from api.engine import Engine
from api.errors import ERROR_RESPONSES, ApiError, add_error_handlers
from api.metrics import ServiceMetrics, count_requests
from api.openapi import service_openapi
from api.routes import ROUTERS
from api.sessions import SessionManager

__all__ = ["ServiceConfig", "create_app", "ApiError"]


def create_app(
    models: dict[str, Any],
    config: ServiceConfig | None = None,
    default_model: str | None = None,
    index=None,
    leaderboards: dict[str, Path] | None = None,
) -> FastAPI:
    """``models``: id → loaded ``WorldModel``. ``index``: an ``EpisodeIndex`` (one under ``config.store`` if None).
    ``leaderboards``: name → leaderboard output folder, published as pages with annotation (``api/routes/pages.py``).
    """
    from storage import EpisodeIndex

    cfg = config or ServiceConfig()
    engine = Engine(models, cfg, default_model)
    store = Path(cfg.store)
    (store / "episodes").mkdir(parents=True, exist_ok=True)
    index = index or EpisodeIndex(store / "index.sqlite")
    sessions = SessionManager(engine, index, cfg)
    metrics = ServiceMetrics(engine, sessions)

    @contextlib.asynccontextmanager
    async def lifespan(_app: FastAPI):
        sweeper = asyncio.create_task(_sweep(sessions, min(10.0, cfg.session_ttl_s / 4)))
        try:
            yield
        finally:
            sweeper.cancel()
            await sessions.close_all("the server shut down during the episode")
            engine.close()

    app = FastAPI(
        title="EchoArena",
        version="0.1",
        description=__doc__.split("\n\n")[0],
        responses=ERROR_RESPONSES,
        lifespan=lifespan,
    )
    app.state.engine, app.state.session_manager, app.state.metrics = engine, sessions, metrics
    app.state.batchers, app.state.sessions, app.state.index, app.state.config = (
        engine.batchers,
        sessions.sessions,
        index,
        cfg,
    )
    app.state.leaderboards = {k: Path(v) for k, v in (leaderboards or {}).items()}

    add_error_handlers(app, PUBLIC_PREFIXES)
    app.middleware("http")(count_requests)
    for router in ROUTERS:
        app.include_router(router)
    app.openapi = lambda: service_openapi(app)
    app.add_middleware(BodyLimit, limit=cfg.max_body_bytes)
    return app


async def _sweep(sessions: SessionManager, every_s: float) -> None:
    """Expire idle sessions, every ``every_s`` seconds for the app's lifetime."""
    while True:
        await asyncio.sleep(every_s)
        await sessions.expire_idle()

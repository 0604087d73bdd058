"""The routes' dependencies: the caller's key, the app's engine and sessions, parsed bodies, the session in the path.

Each app keeps its own engine, session manager and config on ``app.state``; routers are shared, so they reach those
through here. FastAPI resolves a route's dependencies in order, so a route that lists the key first refuses a
request without one before it reads the body.
"""

from __future__ import annotations

from collections.abc import Awaitable, Callable
from typing import Annotated, TypeVar

from fastapi import Depends, Request
from pydantic import BaseModel

from api.auth import require_key
from api.bodies import parse_body
from api.config import ServiceConfig
from api.engine import Engine
from api.errors import ApiError
from api.sessions import Session, SessionExpired, SessionManager, UnknownSession
from storage import EpisodeIndex

__all__ = ["Owner", "EngineDep", "SessionsDep", "ConfigDep", "IndexDep", "CurrentSession", "body", "optional_body"]

M = TypeVar("M", bound=BaseModel)


async def get_engine(request: Request) -> Engine:
    return request.app.state.engine


async def get_sessions(request: Request) -> SessionManager:
    return request.app.state.session_manager


async def get_config(request: Request) -> ServiceConfig:
    return request.app.state.config


Owner = Annotated[str, Depends(require_key)]
EngineDep = Annotated[Engine, Depends(get_engine)]
SessionsDep = Annotated[SessionManager, Depends(get_sessions)]
ConfigDep = Annotated[ServiceConfig, Depends(get_config)]


def body(model: type[M]) -> Callable[..., Awaitable[M]]:
    """A dependency: the request body parsed (JSON or msgpack-numpy) and validated as ``model``."""

    async def parsed(request: Request, engine: EngineDep) -> M:
        return await parse_body(request, model, engine.models, engine.default)

    return parsed


def optional_body(model: type[M]) -> Callable[..., Awaitable[M]]:
    """As ``body``, but an empty body means ``model()``'s defaults."""

    async def parsed(request: Request, engine: EngineDep) -> M:
        if not (await request.body()).strip():
            return model()
        return await parse_body(request, model, engine.models, engine.default)

    return parsed


async def current_session(session: str, owner: Owner, sessions: SessionsDep, config: ConfigDep) -> Session:
    """The caller's session named in the path: 410 if it expired, 404 if it is unknown (or another key's)."""
    try:
        return sessions.get(session, owner)
    except SessionExpired:
        raise ApiError(
            410, f"session {session} expired after {config.session_ttl_s:g} s idle; start a new one", "path.session"
        ) from None
    except UnknownSession:
        raise ApiError(404, f"unknown session {session!r}", "path.session") from None


CurrentSession = Annotated[Session, Depends(current_session)]


async def get_index(request: Request) -> EpisodeIndex:
    return request.app.state.index


IndexDep = Annotated[EpisodeIndex, Depends(get_index)]

"""Who may call what: every route needs an API key but the public ones; a key resolves to its owner's name.

Keys travel as ``Authorization: Bearer KEY`` or ``X-API-Key: KEY`` and are stored hashed in the episode index.
"""

from __future__ import annotations

from fastapi import Request
from starlette.concurrency import run_in_threadpool

from api.errors import ApiError

__all__ = ["PUBLIC_PATHS", "PUBLIC_PREFIXES", "require_key"]

# Routes anyone may read: liveness, the API's own documentation, and the leaderboards an operator published with
# `serve --leaderboard` (their HTML shells and reports; the episodes and labels behind them need a key).
PUBLIC_PATHS = ("/healthz", "/docs", "/docs/oauth2-redirect", "/redoc", "/openapi.json")
PUBLIC_PREFIXES = ("/leaderboards",)


async def require_key(request: Request) -> str:
    """The owner of the request's API key (a dependency); 401 naming the header if it is missing or unknown."""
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
    name = await run_in_threadpool(request.app.state.index.check_key, key)
    if name is None:
        raise ApiError(401, "unknown or revoked API key", "headers.authorization")
    return name

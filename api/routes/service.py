"""The service's own routes: liveness (public) and its Prometheus metrics."""

from __future__ import annotations

from fastapi import APIRouter, Depends, Request
from fastapi.responses import PlainTextResponse

from api.auth import require_key
from api.deps import EngineDep, SessionsDep
from api.metrics import CONTENT_TYPE

__all__ = ["router"]

router = APIRouter(tags=["service"])


@router.get("/healthz")
async def healthz(engine: EngineDep, sessions: SessionsDep) -> dict:
    """Liveness (no key needed)."""
    return {"ok": True, "models": sorted(engine.models), "sessions": len(sessions)}


@router.get("/metrics", response_class=PlainTextResponse, dependencies=[Depends(require_key)])
async def prometheus(request: Request):
    """Counters in Prometheus text format."""
    return PlainTextResponse(request.app.state.metrics.render(), media_type=CONTENT_TYPE)

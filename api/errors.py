"""How the service says no: ``ApiError`` and the handlers that turn every failure into a 4xx naming the field.

API routes answer ``{"error": {"field", "reason"}}`` in JSON; routes under a page prefix (the leaderboards people
open in a browser) answer the same as a small HTML page.
"""

from __future__ import annotations

import html

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import HTMLResponse, JSONResponse
from starlette.exceptions import HTTPException as StarletteHTTPException

from api import schemas as S

__all__ = ["ApiError", "ERROR_RESPONSES", "add_error_handlers", "error_page"]


class ApiError(Exception):
    """A client's mistake: ``status`` (4xx), ``reason`` (what to change) and ``field`` (where, e.g. body.actions)."""

    def __init__(self, status: int, reason: str, field: str | None = None):
        super().__init__(reason)
        self.status, self.reason, self.field = status, reason, field


# The error replies every route may give, as OpenAPI documents them.
ERROR_RESPONSES = {
    400: {"model": S.ErrorBody, "description": "the body is not valid JSON or msgpack-numpy (the reason says where)"},
    401: {"model": S.ErrorBody, "description": "missing or unknown API key"},
    404: {"model": S.ErrorBody, "description": "unknown session, episode or model"},
    410: {"model": S.ErrorBody, "description": "the session expired (idle too long); start a new one"},
    413: {"model": S.ErrorBody, "description": "body too large"},
    415: {"model": S.ErrorBody, "description": "Content-Type is neither application/json nor application/msgpack"},
    422: {"model": S.ErrorBody, "description": "a field is invalid; the body names it"},
    429: {"model": S.ErrorBody, "description": "this key holds too many open sessions; close some"},
}


def error_page(status: int, reason: str) -> str:
    """The error as a page, for a person who opened a leaderboard URL in a browser."""
    return (
        f"<!doctype html><meta charset='utf-8'><title>{status}</title>"
        f"<h1>{status}</h1><p>{html.escape(reason)}</p><p><a href='/leaderboards'>leaderboards</a></p>"
    )


def add_error_handlers(app: FastAPI, page_prefixes: tuple[str, ...]) -> None:
    """``ApiError``, pydantic's validation errors and Starlette's own (404, 405 …) in the service's error body."""

    @app.exception_handler(ApiError)
    async def _api_error(request: Request, e: ApiError):
        if request.url.path.startswith(page_prefixes):  # a page: answer as a page
            return HTMLResponse(error_page(e.status, e.reason), status_code=e.status)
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
        if request.url.path.startswith(page_prefixes):
            return HTMLResponse(error_page(e.status_code, str(e.detail)), status_code=e.status_code, headers=headers)
        return JSONResponse(
            {"error": {"field": None, "reason": str(e.detail)}}, status_code=e.status_code, headers=headers
        )

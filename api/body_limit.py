"""The body-size limit, as ASGI middleware: it sees the bytes before any route or parser does."""

from __future__ import annotations

import json

__all__ = ["BodyLimit"]


class BodyLimit:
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
            return await send_error(send, 413, f"body is {declared} bytes; the limit is {self.limit}", "body")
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
                        await send_error(send, 413, f"body exceeds the limit of {self.limit} bytes", "body")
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


async def send_error(send, status: int, reason: str, field: str | None) -> None:
    """The service's JSON error body, sent straight over ASGI (no application to answer for us)."""
    body = json.dumps({"error": {"field": field, "reason": reason}}).encode()
    await send(
        {
            "type": "http.response.start",
            "status": status,
            "headers": [(b"content-type", b"application/json"), (b"content-length", str(len(body)).encode())],
        }
    )
    await send({"type": "http.response.body", "body": body})

"""Request body size limits as a pure ASGI middleware, enforced while the body streams.

A declared Content-Length over the limit is refused before any byte is read; a chunked (or
lying) body is counted as it streams and refused as soon as it crosses the limit. Nothing
is buffered here: JSON bodies are read by the app (bounded by the limit), multipart uploads
are spooled to a temporary file by Starlette's parser as they arrive, so the API's memory
does not grow with the upload size. Uploads (multipart mesh uploads) have their own, larger
limit.
"""

from __future__ import annotations

import json
from collections.abc import Awaitable, Callable, MutableMapping
from typing import Any

from fastapi import HTTPException

Scope = MutableMapping[str, Any]
Message = MutableMapping[str, Any]
Receive = Callable[[], Awaitable[Message]]
Send = Callable[[Message], Awaitable[None]]
ASGIApp = Callable[[Scope, Receive, Send], Awaitable[None]]

MULTIPART_OVERHEAD = 64 * 1024


class BodyTooLarge(HTTPException):
    """Raised from ``receive`` when the streamed body crosses the limit. A FastAPI
    HTTPException, so the body parsers re-raise it and it becomes a 413 problem."""

    def __init__(self, limit: int) -> None:
        super().__init__(413, f"request body over the limit of {limit} bytes",
                         headers={"Connection": "close"})
        self.limit_bytes = limit


def too_large_body(limit: int) -> bytes:
    return json.dumps({
        "type": "urn:cellsvc:problem:content-too-large", "title": "Content Too Large",
        "status": 413, "detail": f"request body over the limit of {limit} bytes",
        "limit_bytes": limit,
    }).encode()


class BodyLimitMiddleware:
    def __init__(self, app: ASGIApp, *, max_body: int, max_upload: int,
                 upload_paths: tuple[str, ...] = ("/v1/workpieces",)) -> None:
        self.app = app
        self.max_body = max_body
        self.max_upload = max_upload
        self.upload_paths = upload_paths

    async def _too_large(self, send: Send, limit: int) -> None:
        body = too_large_body(limit)
        await send({"type": "http.response.start", "status": 413, "headers": [
            (b"content-type", b"application/problem+json"),
            (b"content-length", str(len(body)).encode()), (b"connection", b"close")]})
        await send({"type": "http.response.body", "body": body})

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http" or scope["method"] in ("GET", "HEAD", "OPTIONS"):
            await self.app(scope, receive, send)
            return
        path: str = scope.get("path", "")
        ctype = dict(scope.get("headers") or []).get(b"content-type", b"")
        is_upload = ctype.startswith(b"multipart/") and path.startswith(self.upload_paths)
        limit = self.max_upload + MULTIPART_OVERHEAD if is_upload else self.max_body
        for k, v in scope.get("headers") or []:
            if k == b"content-length":
                try:
                    if int(v) > limit:
                        await self._too_large(send, limit)
                        return
                except ValueError:
                    pass
        total = 0
        started = False

        async def counted() -> Message:
            nonlocal total
            msg = await receive()
            if msg["type"] == "http.request":
                total += len(msg.get("body", b""))
                if total > limit:
                    raise BodyTooLarge(limit)
            return msg

        async def tracked_send(msg: Message) -> None:
            nonlocal started
            if msg["type"] == "http.response.start":
                started = True
            await send(msg)

        try:
            await self.app(scope, counted, tracked_send)
        except BodyTooLarge:
            # Raised where no handler turned it into a response (e.g. read in a middleware).
            if not started:
                await self._too_large(send, limit)

"""Pure ASGI middlewares at the edge of the API, before routing and body parsing.

``EdgeMiddleware`` (outermost):
- refuses a path or query string with control characters (``%00``, CR, LF) with a 422
  problem naming the parameter: PostgreSQL cannot compare text with NUL (that was a 500);
- answers ``HEAD`` wherever ``GET`` exists (the GET handler runs, its body is dropped);
- runs the request with local file access off (``cellsvc.files``): a cell or job naming a
  path of the host is refused at creation and submission;
- turns an unhandled exception into a 500 problem *without* re-raising it, so the server
  keeps the keep-alive connection (Starlette's error middleware re-raises, and uvicorn then
  closes the connection).

``AuthGateMiddleware``: a request with a body (POST/PUT/PATCH/DELETE under /v1/) must carry
a valid bearer token, with the scope the route requires, before a single body byte is
read; the resolved principal goes into
``scope["state"]`` for the route's dependency. An anonymous 100 MB upload costs one
header check and a 401, not 100 MB of spooling.
"""

from __future__ import annotations

import json
import logging
from collections.abc import Iterator
from typing import Any
from urllib.parse import parse_qsl

from cellsvc.api.deps import INVALID_TOKEN, UNAUTHORIZED, bearer_token, resolve_token
from cellsvc.api.limits import ASGIApp, Message, Receive, Scope, Send
from cellsvc.api.problems import TITLES, is_db_unavailable
from cellsvc.files import no_local_files
from cellsvc.validation import CONTROL_CHARS as _CONTROL

log = logging.getLogger("cellsvc.api")
BODY_METHODS = ("POST", "PUT", "PATCH", "DELETE")


async def send_problem(send: Send, status: int, detail: str, *, field: str | None = None,
                       type_: str = "about:blank", headers: dict[str, str] | None = None,
                       instance: str | None = None) -> None:
    body: dict[str, Any] = {"type": type_, "title": TITLES.get(status, "Error"),
                            "status": status, "detail": detail}
    if field is not None:
        body["field"] = field
    if instance is not None:
        body["instance"] = instance
    data = json.dumps(body).encode()
    hdrs = [(b"content-type", b"application/problem+json"),
            (b"content-length", str(len(data)).encode())]
    hdrs += [(k.lower().encode(), v.encode()) for k, v in (headers or {}).items()]
    await send({"type": "http.response.start", "status": status, "headers": hdrs})
    await send({"type": "http.response.body", "body": data})


def bad_char_field(scope: Scope) -> str | None:
    """The first path/query element holding a control character, or None."""
    if _CONTROL.search(scope.get("path", "")):
        return "path"
    qs = scope.get("query_string", b"")
    if qs:
        for k, v in parse_qsl(qs.decode("latin-1"), keep_blank_values=True):
            if _CONTROL.search(k) or _CONTROL.search(v):
                return f"query.{k if not _CONTROL.search(k) else '?'}"
    return None


class EdgeMiddleware:
    def __init__(self, app: ASGIApp) -> None:
        self.app = app

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        bad = bad_char_field(scope)
        if bad is not None:
            await send_problem(send, 422, f"{bad}: control characters (e.g. NUL, CR, LF) are "
                               "not allowed", field=bad, type_="urn:cellsvc:problem:invalid-input",
                               instance=scope.get("path", "").encode("unicode_escape").decode())
            return
        head = scope["method"] == "HEAD"
        if head:
            scope = dict(scope, method="GET")
        started = False

        async def wrapped(msg: Message) -> None:
            nonlocal started
            if msg["type"] == "http.response.start":
                started = True
            elif head and msg["type"] == "http.response.body":
                msg = {**msg, "body": b""}  # headers (Content-Length included) as for GET
            await send(msg)

        try:
            # Request input names stored resources, never files of the API host (the
            # context is copied into the thread pool that runs the sync routes).
            with no_local_files():
                await self.app(scope, receive, wrapped)
        except Exception as exc:
            if started:
                raise  # half a response is out: only closing the connection is honest
            if is_db_unavailable(exc):
                await send_problem(send, 503, "database unavailable; retry later",
                                   type_="urn:cellsvc:problem:db-unavailable",
                                   headers={"Retry-After": "2"})
                return
            log.exception("unhandled error on %s %s", scope["method"], scope.get("path"))
            await send_problem(send, 500, "internal error", instance=scope.get("path"))


def _required_scope(dependant: Any) -> str | None:
    """The scope a route's ``require(scope)`` dependency asks for (searched recursively)."""
    for d in getattr(dependant, "dependencies", ()):
        sc = getattr(d.call, "required_scope", None)
        if isinstance(sc, str):
            return sc
        sc = _required_scope(d)
        if sc is not None:
            return sc
    return None


def _leaf_routes(routes: Any) -> Iterator[Any]:
    for r in routes:
        inner = getattr(r, "original_router", None)  # FastAPI's included routers
        if inner is not None:
            yield from _leaf_routes(inner.routes)
        else:
            yield r


def route_scope(app: Any, scope: Scope) -> str | None:
    """The scope the route matching this request requires (None: no route or none)."""
    from starlette.routing import Match

    for route in _leaf_routes(getattr(app, "routes", ())):
        match, _ = route.matches(scope)
        if match == Match.FULL:
            return _required_scope(getattr(route, "dependant", None))
    return None


class AuthGateMiddleware:
    def __init__(self, app: ASGIApp, *, prefix: str = "/v1/") -> None:
        self.app = app
        self.prefix = prefix

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if (scope["type"] != "http" or scope["method"] not in BODY_METHODS
                or not scope.get("path", "").startswith(self.prefix)):
            await self.app(scope, receive, send)
            return
        auth = None
        for k, v in scope.get("headers") or []:
            if k == b"authorization":
                auth = v.decode("latin-1")
                break
        token = bearer_token(auth)
        # The body is unread: close the connection rather than drain it.
        close = {"Connection": "close"}
        if token is None:
            await send_problem(send, 401, "missing bearer token",
                               headers={**UNAUTHORIZED, **close}, instance=scope.get("path"))
            return
        try:
            p = await resolve_token(scope["app"].state, token)
        except Exception as exc:
            if not is_db_unavailable(exc):
                raise
            await send_problem(send, 503, "database unavailable; retry later",
                               type_="urn:cellsvc:problem:db-unavailable",
                               headers={"Retry-After": "2", **close})
            return
        if p is None:
            await send_problem(send, 401, "invalid, expired or revoked token",
                               headers={**INVALID_TOKEN, **close}, instance=scope.get("path"))
            return
        # The route's scope too, before the body: a read token's 95 MB upload is one 403.
        need = route_scope(scope["app"], scope)
        if need is not None and not p.has(need):
            await send_problem(send, 403, f"token lacks the '{need}' scope",
                               headers=close, instance=scope.get("path"))
            return
        scope.setdefault("state", {})["principal"] = p
        await self.app(scope, receive, send)

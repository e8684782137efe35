"""RFC 9457 problem+json for every error the API returns."""

from __future__ import annotations

import logging
from typing import Any

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from pydantic import BaseModel, ConfigDict, ValidationError
from sqlalchemy import exc as sa_exc
from starlette.exceptions import HTTPException as StarletteHTTPException

from cellsvc.errors import CellsvcError

log = logging.getLogger("cellsvc.api")
PROBLEM = "application/problem+json"
TITLES = {
    400: "Bad Request", 401: "Unauthorized", 403: "Forbidden", 404: "Not Found",
    405: "Method Not Allowed", 409: "Conflict", 413: "Content Too Large",
    415: "Unsupported Media Type", 422: "Unprocessable Content", 428: "Precondition Required",
    412: "Precondition Failed", 429: "Too Many Requests", 500: "Internal Server Error",
    503: "Service Unavailable",
}


def is_db_unavailable(exc: BaseException) -> bool:
    """Connection-level database failures (server down/restarting, pool exhausted, SQLite
    busy): the request may succeed when retried, so they are a 503, not a 500."""
    if isinstance(exc, (sa_exc.OperationalError, sa_exc.InterfaceError, sa_exc.TimeoutError,
                        sa_exc.DisconnectionError)):
        return True
    return isinstance(exc, sa_exc.DBAPIError) and bool(exc.connection_invalidated)


def problem(
    status: int, detail: str, *, type_: str = "about:blank", field: str | None = None,
    instance: str | None = None, headers: dict[str, str] | None = None, **extra: Any,
) -> JSONResponse:
    body: dict[str, Any] = {"type": type_, "title": TITLES.get(status, "Error"),
                            "status": status, "detail": detail}
    if field is not None:
        body["field"] = field
    if instance is not None:
        body["instance"] = instance
    body.update({k: v for k, v in extra.items() if v is not None})
    return JSONResponse(body, status_code=status, media_type=PROBLEM, headers=headers)


def loc_to_field(loc: tuple[Any, ...] | list[Any]) -> str:
    return ".".join(str(p) for p in loc)


def validation_problem(errors: list[dict[str, Any]], instance: str, prefix: str = ""
                       ) -> JSONResponse:
    clean = [
        {"field": prefix + loc_to_field(e.get("loc", ())), "message": str(e.get("msg")),
         "type": e.get("type")}
        for e in errors
    ]
    first = clean[0] if clean else {"field": None, "message": "invalid input"}
    return problem(
        422, f"{first['field']}: {first['message']}" if first["field"] else first["message"],
        type_="urn:cellsvc:problem:invalid-input", field=first["field"] or None,
        instance=instance, errors=clean,
    )


def _jsonable(v: Any) -> Any:
    # details may carry exception objects (pydantic's error ctx): never a 500 for that
    import json

    return None if v is None else json.loads(json.dumps(v, default=str))


def _allowed(request: Request) -> list[str]:
    from starlette.routing import Match

    methods: set[str] = set()
    for route in request.app.routes:
        match, _ = route.matches(request.scope)
        if match != Match.NONE:
            methods |= set(getattr(route, "methods", None) or ())
    if "GET" in methods:
        methods.add("HEAD")  # EdgeMiddleware answers HEAD wherever GET exists
    return sorted(methods)


def install(app: FastAPI) -> None:
    @app.exception_handler(CellsvcError)
    async def _cellsvc(request: Request, exc: CellsvcError) -> JSONResponse:
        name = type(exc).__name__
        slug = "".join("-" + c.lower() if c.isupper() else c for c in name).lstrip("-")
        return problem(exc.http_status, exc.message, type_=f"urn:cellsvc:problem:{slug}",
                       field=exc.field, instance=request.url.path,
                       details=_jsonable(exc.details))

    @app.exception_handler(RequestValidationError)
    async def _reqval(request: Request, exc: RequestValidationError) -> JSONResponse:
        # FastAPI's loc starts with "body"/"query"/"header"; keep it: it says where.
        return validation_problem(list(exc.errors()), request.url.path)

    @app.exception_handler(ValidationError)
    async def _val(request: Request, exc: ValidationError) -> JSONResponse:
        return validation_problem(exc.errors(include_url=False), request.url.path, "body.")

    @app.exception_handler(StarletteHTTPException)
    async def _http(request: Request, exc: StarletteHTTPException) -> JSONResponse:
        headers = getattr(exc, "headers", None)
        if exc.status_code == 405:
            # Starlette lists the methods of the first route whose path matched; a path
            # served by several routes (GET here, PUT there) needs all of them.
            headers = {**(headers or {}), "Allow": ", ".join(_allowed(request))}
        return problem(exc.status_code, str(exc.detail), instance=request.url.path,
                       headers=headers,
                       limit_bytes=getattr(exc, "limit_bytes", None))

    @app.exception_handler(sa_exc.SQLAlchemyError)
    async def _db(request: Request, exc: sa_exc.SQLAlchemyError) -> JSONResponse:
        if is_db_unavailable(exc):
            log.warning("database unavailable on %s %s: %s", request.method, request.url.path,
                        type(exc).__name__)
            return problem(503, "database unavailable; retry later",
                           type_="urn:cellsvc:problem:db-unavailable", instance=request.url.path,
                           headers={"Retry-After": "2"})
        if isinstance(exc, sa_exc.DataError):
            # A value the database cannot hold (validation should have caught it first).
            log.warning("data error on %s %s: %s", request.method, request.url.path,
                        str(exc.orig)[:200])
            return problem(422, "a value in the request cannot be stored (out of range or "
                           "invalid characters)", type_="urn:cellsvc:problem:invalid-input",
                           instance=request.url.path)
        log.error("database error on %s %s", request.method, request.url.path, exc_info=exc)
        return problem(500, "internal error", instance=request.url.path)

    @app.exception_handler(Exception)
    async def _any(request: Request, exc: Exception) -> JSONResponse:
        log.exception("unhandled error on %s %s", request.method, request.url.path)
        return problem(500, "internal error", instance=request.url.path)


class Problem(BaseModel):
    """RFC 9457 problem details, as every error response of the API."""

    model_config = ConfigDict(extra="allow")
    type: str
    title: str
    status: int
    detail: str
    field: str | None = None
    instance: str | None = None


def _doc(desc: str) -> dict[str, Any]:
    return {"description": desc,
            "content": {PROBLEM: {"schema": {"$ref": "#/components/schemas/Problem"}}}}


# Error responses documented on every operation (by the openapi hook in app.py), so clients
# and schemathesis know each status and its problem+json body.
COMMON_ERRORS: dict[int, str] = {
    400: "malformed request (e.g. a body that is not UTF-8 JSON or multipart)",
    401: "missing, invalid, expired or revoked bearer token",
    403: "the token lacks the scope this operation needs",
    404: "no such resource in the caller's workspace",
    405: "method not allowed on this path",
    413: "request body over the size limit",
    422: "invalid input; `field` names the offending input",
    429: "a workspace quota is exhausted",
    503: "database unavailable or not migrated; retry later",
}
EXTRA_ERRORS: dict[int, str] = {
    409: "conflict (Idempotency-Key reused with another body, version mismatch, state)",
    412: "If-Match does not name the current version",
}


def error_responses(statuses: dict[int, str]) -> dict[int | str, dict[str, Any]]:
    return {s: _doc(d) for s, d in statuses.items()}

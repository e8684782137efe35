"""RFC 9457 problem+json for every error the API returns."""

from __future__ import annotations

import logging
from typing import Any

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from pydantic import ValidationError
from starlette.exceptions import HTTPException as StarletteHTTPException

from cellsvc.errors import CellsvcError

log = logging.getLogger("cellsvc.api")
PROBLEM = "application/problem+json"
TITLES = {
    400: "Bad Request", 401: "Unauthorized", 403: "Forbidden", 404: "Not Found",
    405: "Method Not Allowed", 409: "Conflict", 413: "Content Too Large",
    415: "Unsupported Media Type", 422: "Unprocessable Content", 429: "Too Many Requests",
    500: "Internal Server Error",
    503: "Service Unavailable",
}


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


def install(app: FastAPI) -> None:
    @app.exception_handler(CellsvcError)
    async def _cellsvc(request: Request, exc: CellsvcError) -> JSONResponse:
        name = type(exc).__name__
        slug = "".join("-" + c.lower() if c.isupper() else c for c in name).lstrip("-")
        return problem(exc.http_status, exc.message, type_=f"urn:cellsvc:problem:{slug}",
                       field=exc.field, instance=request.url.path, details=exc.details)

    @app.exception_handler(RequestValidationError)
    async def _reqval(request: Request, exc: RequestValidationError) -> JSONResponse:
        # FastAPI's loc starts with "body"/"query"/"header"; keep it: it says where.
        return validation_problem(list(exc.errors()), request.url.path)

    @app.exception_handler(ValidationError)
    async def _val(request: Request, exc: ValidationError) -> JSONResponse:
        return validation_problem(exc.errors(include_url=False), request.url.path, "body.")

    @app.exception_handler(StarletteHTTPException)
    async def _http(request: Request, exc: StarletteHTTPException) -> JSONResponse:
        return problem(exc.status_code, str(exc.detail), instance=request.url.path,
                       headers=getattr(exc, "headers", None))

    @app.exception_handler(Exception)
    async def _any(request: Request, exc: Exception) -> JSONResponse:
        log.exception("unhandled error on %s %s", request.method, request.url.path)
        return problem(500, "internal error", instance=request.url.path)

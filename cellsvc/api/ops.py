"""Health, Prometheus metrics, tokens, whoami."""

from __future__ import annotations

import hmac
import logging
import threading
import time
from typing import Annotated, Any, Literal

from fastapi import APIRouter, Depends, Path, Request
from fastapi.responses import JSONResponse, PlainTextResponse
from pydantic import BaseModel, ConfigDict, Field
from sqlalchemy import case, func, select, text
from sqlalchemy.orm import Session
from starlette.exceptions import HTTPException

from cellsvc.api.deps import SESSION, Principal, bearer_token, require
from cellsvc.store import repo, tokens
from cellsvc.store.migrate import current_revision, head_revision
from cellsvc.store.models import Job
from cellsvc.validation import SAFE_TEXT_PATTERN, SafeText

log = logging.getLogger("cellsvc.api")
router = APIRouter()
DURATION_BUCKETS = (0.01, 0.05, 0.1, 0.5, 1.0, 5.0, 10.0, 30.0, 60.0, 300.0, 1800.0)


class Health(BaseModel):
    status: str = Field(description="ok | not-migrated | error")
    revision: str | None = None
    head: str | None = None
    detail: str | None = None


@router.get("/livez", tags=["ops"], response_model=Health)
async def livez() -> Any:
    """Liveness: answered ON the event loop (an async route, no thread pool, no database),
    so a stuck loop fails the probe while a database outage does not restart the pod."""
    return {"status": "ok"}


@router.get("/healthz", tags=["ops"], response_model=Health,
            responses={503: {"model": Health, "description": "database unavailable or not "
                                                           "migrated"}})
def healthz(request: Request) -> Any:
    q = request.app.state.queue
    try:
        with q.engine.connect() as c:
            c.execute(text("SELECT 1"))
        rev, head = current_revision(q.engine), head_revision()
    except Exception as exc:
        # Anonymous endpoint: say what is wrong, not where the database is (the driver's
        # message names host and port); the operator finds the detail in the log.
        log.warning("healthz: database unavailable: %s", str(exc).strip().splitlines()[0][:300]
                    if str(exc).strip() else type(exc).__name__)
        return JSONResponse({"status": "error", "detail": "db unavailable"}, status_code=503)
    ok = rev == head
    return JSONResponse({"status": "ok" if ok else "not-migrated", "revision": rev,
                         "head": head}, status_code=200 if ok else 503)


_METRICS_CACHE: dict[int, tuple[float, str]] = {}
_METRICS_LOCK = threading.Lock()


def _metrics_auth(request: Request) -> None:
    """/metrics is for the operator's scraper: ``Authorization: Bearer
    $CELLSVC_METRICS_TOKEN`` (constant-time compare). Not an API token: the figures span
    every workspace."""
    want = request.app.state.settings.metrics_token
    got = bearer_token(request.headers.get("authorization"))
    if not want or got is None or not hmac.compare_digest(got.encode(), want.encode()):
        raise HTTPException(401, "metrics need the bearer token CELLSVC_METRICS_TOKEN",
                            headers={"WWW-Authenticate": 'Bearer realm="cellsvc-metrics"'})


@router.get("/metrics", tags=["ops"], response_class=PlainTextResponse)
def metrics(request: Request) -> PlainTextResponse:
    """Prometheus text. Job gauges are database-wide, the same on every API pod: aggregate
    them with ``max``, never ``sum`` (the scalers use the database itself, deploy/k8s).
    Cached per process for ``CELLSVC_METRICS_CACHE_S``: scrapes cost no query each."""
    _metrics_auth(request)
    ttl = request.app.state.settings.metrics_cache_s
    key = id(request.app)
    with _METRICS_LOCK:
        hit = _METRICS_CACHE.get(key)
        if hit is None or time.monotonic() - hit[0] >= ttl:
            with request.app.state.queue.read_session() as s:
                hit = (time.monotonic(), _metrics_text(s))
            _METRICS_CACHE[key] = hit
    return PlainTextResponse(hit[1], media_type="text/plain; version=0.0.4; charset=utf-8")


def _metrics_text(s: Session) -> str:
    lines = ["# HELP cellsvc_jobs Jobs by state and type (database-wide: aggregate with max).",
             "# TYPE cellsvc_jobs gauge"]
    rows = s.execute(select(Job.state, Job.type, func.count()).group_by(Job.state, Job.type))
    queued = 0
    for state, jt, n in rows:
        lines.append(f'cellsvc_jobs{{state="{state}",type="{_esc(jt)}"}} {n}')
        queued += n if state == "queued" else 0
    lines += ["# HELP cellsvc_queue_depth Queued jobs, database-wide (the same on every pod).",
              "# TYPE cellsvc_queue_depth gauge", f"cellsvc_queue_depth {queued}"]
    dur = Job.finished_at - Job.started_at
    cols = [func.sum(case((dur <= b, 1), else_=0)) for b in DURATION_BUCKETS]
    lines += ["# HELP cellsvc_job_duration_seconds Run time of the last attempt of finished "
              "jobs.", "# TYPE cellsvc_job_duration_seconds histogram"]
    q = (select(Job.type, func.count(), func.sum(dur), *cols)
         .where(Job.state.in_(("succeeded", "failed")), Job.started_at.is_not(None),
                Job.finished_at.is_not(None))
         .group_by(Job.type))
    for jt, count, total, *bks in s.execute(q):
        for b, n in zip(DURATION_BUCKETS, bks, strict=True):
            lines.append(f'cellsvc_job_duration_seconds_bucket{{type="{_esc(jt)}",le="{b}"}} '
                         f"{int(n or 0)}")
        lines.append(f'cellsvc_job_duration_seconds_bucket{{type="{_esc(jt)}",le="+Inf"}} '
                     f"{count}")
        lines.append(f'cellsvc_job_duration_seconds_sum{{type="{_esc(jt)}"}} {float(total or 0)}')
        lines.append(f'cellsvc_job_duration_seconds_count{{type="{_esc(jt)}"}} {count}')
    return "\n".join(lines) + "\n"


def _esc(v: str) -> str:
    return v.replace("\\", "\\\\").replace('"', '\\"').replace("\n", "\\n")


class TokenIn(BaseModel):
    model_config = ConfigDict(extra="forbid")
    scopes: list[Literal["read", "submit", "admin"]] = Field(min_length=1, max_length=3)
    name: SafeText | None = Field(default=None, max_length=128)
    expires_in_s: float | None = Field(default=None, ge=1, le=10 * 365 * 86400, strict=True,
                                       description="lifetime in seconds (at least 1); none: "
                                                   "until revoked")


class TokenOut(BaseModel):
    id: str
    workspace: str
    name: str | None
    scopes: list[str]
    created_at: float
    expires_at: float | None
    revoked_at: float | None
    state: str = Field(description="active | expired | revoked")


class TokenCreated(BaseModel):
    id: str
    token: str = Field(description="the secret; shown only in this response")
    workspace: str
    scopes: list[str]
    expires_at: float | None


class TokenList(BaseModel):
    items: list[TokenOut]


class WhoAmI(BaseModel):
    workspace: str
    token_id: str
    scopes: list[str]


@router.post("/v1/tokens", status_code=201, tags=["auth"], response_model=TokenCreated)
def create_token(data: TokenIn, p: Principal = Depends(require("admin")),
                 s: Session = SESSION) -> Any:
    """A new token of the caller's workspace (the secret is shown only in this response)."""
    t = repo.create_token(s, p.workspace, list(data.scopes), data.name,
                          expires_in_s=data.expires_in_s)
    repo.audit(s, p.workspace, p.token_id, "token.create", t["id"])
    return t


@router.get("/v1/tokens", tags=["auth"], response_model=TokenList)
def list_tokens(p: Principal = Depends(require("admin")), s: Session = SESSION) -> Any:
    """The workspace's tokens (never their secrets), revoked and expired ones included."""
    return {"items": tokens.list_tokens(s, p.workspace)}


@router.delete("/v1/tokens/{token_id}", tags=["auth"], response_model=TokenOut)
def revoke_token(token_id: Annotated[str, Path(max_length=32, pattern=SAFE_TEXT_PATTERN)],
                 request: Request, p: Principal = Depends(require("read")),
                 s: Session = SESSION) -> Any:
    """Revoke a token of the workspace (admin), or the caller's own token (any scope).
    Effective at once in this process, within 1 s in other API processes."""
    if token_id != p.token_id and not p.has("admin"):
        raise HTTPException(403, "token lacks the 'admin' scope")
    t = tokens.revoke_token(s, token_id, p.workspace)
    repo.audit(s, p.workspace, p.token_id, "token.revoke", token_id)
    # Commit first, then invalidate: a look-up racing with us either started after the
    # invalidation (and reads the committed revoke) or its answer is dropped (TokenCache).
    s.commit()
    request.app.state.token_cache.clear()
    return t


@router.get("/v1/whoami", tags=["auth"], response_model=WhoAmI)
def whoami(p: Principal = Depends(require("read"))) -> Any:
    return {"workspace": p.workspace, "token_id": p.token_id, "scopes": list(p.scopes)}

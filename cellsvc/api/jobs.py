"""Jobs and artifacts: submit (idempotent), status, list, cancel, retry, downloads."""

from __future__ import annotations

from typing import Any
from urllib.parse import quote

from fastapi import APIRouter, Depends, Header, Query, Request, Response
from pydantic import BaseModel, ConfigDict, Field
from sqlalchemy.orm import Session

from cellsvc.api.deps import SESSION, Principal, get_queue, require
from cellsvc.errors import NotFound
from cellsvc.queue.core import Queue
from cellsvc.store import repo

router = APIRouter(tags=["jobs"])


class ResourceRef(BaseModel):
    model_config = ConfigDict(extra="forbid")
    kind: str = Field(pattern="^(" + "|".join(repo.RESOURCE_KINDS) + ")$")
    id: str = Field(min_length=1, max_length=64)
    version: int | None = Field(default=None, ge=1)


class JobIn(BaseModel):
    model_config = ConfigDict(extra="forbid")
    type: str = Field(min_length=1, max_length=64)
    payload: dict[str, Any] = Field(default_factory=dict)
    resources: dict[str, ResourceRef] = Field(default_factory=dict, max_length=64,
                                              description="role -> resource reference")
    priority: int = Field(default=0, ge=-1000, le=1000)
    max_attempts: int | None = Field(default=None, ge=1, le=20)


class JobOut(BaseModel):
    id: str
    type: str
    state: str
    priority: int
    payload: dict[str, Any]
    resources: dict[str, Any]
    attempts: int
    max_attempts: int
    progress: float
    progress_message: str
    error: dict[str, Any] | None
    result: dict[str, Any] | None
    parent_id: str | None
    idempotency_key: str | None
    cancel_requested: bool
    created_at: float
    started_at: float | None
    finished_at: float | None


class JobPage(BaseModel):
    items: list[JobOut]
    next_cursor: str | None


@router.post("/v1/jobs", response_model=JobOut, status_code=201,
             responses={200: {"description": "replay of an earlier request with the same "
                                             "Idempotency-Key"},
                        409: {"description": "Idempotency-Key reused with another body"}})
def submit_job(data: JobIn, response: Response,
               idempotency_key: str | None = Header(None, max_length=255),
               p: Principal = Depends(require("submit")), s: Session = SESSION,
               q: Queue = Depends(get_queue)) -> Any:
    job, created = q.submit(
        s, p.workspace, data.type, data.payload,
        resources={k: v.model_dump() for k, v in data.resources.items()},
        priority=data.priority, max_attempts=data.max_attempts,
        idempotency_key=idempotency_key,
    )
    if created:
        repo.audit(s, p.workspace, p.token_id, "job.submit", job.id)
    response.status_code = 201 if created else 200
    response.headers["Location"] = f"/v1/jobs/{job.id}"
    return job.to_dict()


@router.get("/v1/jobs", response_model=JobPage)
def list_jobs(state: str | None = Query(None, pattern="^(" + "|".join(repo.JOB_STATES) + ")$"),
              type: str | None = Query(None, max_length=64),
              parent_id: str | None = Query(None, max_length=64),
              limit: int = Query(50, ge=1, le=200), cursor: str | None = None,
              p: Principal = Depends(require("read")), s: Session = SESSION) -> Any:
    items, nxt = repo.list_jobs(s, p.workspace, state=state, job_type=type, parent_id=parent_id,
                                limit=limit, cursor=cursor)
    return {"items": items, "next_cursor": nxt}


@router.get("/v1/jobs/{job_id}", response_model=JobOut)
def get_job(job_id: str, p: Principal = Depends(require("read")),
            s: Session = SESSION) -> Any:
    return repo.get_job(s, p.workspace, job_id)


@router.post("/v1/jobs/{job_id}/cancel", response_model=JobOut, status_code=202)
def cancel_job(job_id: str, p: Principal = Depends(require("submit")),
               s: Session = SESSION, q: Queue = Depends(get_queue)) -> Any:
    j = q.cancel(s, p.workspace, job_id)
    repo.audit(s, p.workspace, p.token_id, "job.cancel", job_id)
    return j.to_dict()


@router.post("/v1/jobs/{job_id}/retry", response_model=JobOut, status_code=202)
def retry_job(job_id: str, p: Principal = Depends(require("submit")),
              s: Session = SESSION, q: Queue = Depends(get_queue)) -> Any:
    j = q.retry(s, p.workspace, job_id)  # re-queues and NOTIFYs the workers
    repo.audit(s, p.workspace, p.token_id, "job.retry", job_id)
    return j.to_dict()


@router.get("/v1/jobs/{job_id}/artifacts")
def job_artifacts(job_id: str, p: Principal = Depends(require("read")),
                  s: Session = SESSION) -> Any:
    repo.get_job(s, p.workspace, job_id)
    items = repo.list_job_artifacts(s, job_id)
    for a in items:
        a["url"] = f"/v1/artifacts/{a['sha256']}"
    return {"items": items}


def _download(data: bytes, content_type: str, name: str) -> Response:
    ascii_name = name.encode("ascii", "replace").decode().replace('"', "_")
    return Response(
        data, media_type=content_type,
        headers={"Content-Disposition": f"attachment; filename=\"{ascii_name}\"; "
                                        f"filename*=UTF-8''{quote(name)}",
                 "Cache-Control": "private, max-age=31536000, immutable"},
    )


@router.get("/v1/jobs/{job_id}/artifacts/{name}")
def job_artifact_by_name(job_id: str, name: str, p: Principal = Depends(require("read")),
                         s: Session = SESSION) -> Response:
    repo.get_job(s, p.workspace, job_id)
    for a in repo.list_job_artifacts(s, job_id):
        if a["name"] == name:
            return _download(repo.get_artifact_bytes(s, a["sha256"]), a["content_type"], name)
    raise NotFound(f"job {job_id} has no artifact {name!r}", field="name")


@router.get("/v1/artifacts/{sha256}")
def artifact(sha256: str, request: Request, p: Principal = Depends(require("read")),
             s: Session = SESSION) -> Response:
    data, ctype, name = repo.get_artifact_for_workspace(s, p.workspace, sha256.lower())
    return _download(data, ctype, name)

"""Jobs and artifacts: submit (idempotent), status, list, cancel, retry, downloads."""

from __future__ import annotations

from typing import Annotated, Any
from urllib.parse import quote

from fastapi import APIRouter, Depends, Header, Path, Query, Request, Response
from pydantic import BaseModel, ConfigDict, Field, field_validator
from sqlalchemy.orm import Session

from cellsvc.api.deps import SESSION, Principal, get_queue, require
from cellsvc.audit.snapshot import record_submission
from cellsvc.errors import InvalidInput, NotFound
from cellsvc.naming import safe_name
from cellsvc.queue.core import Queue
from cellsvc.store import repo
from cellsvc.validation import MAX_INT32, SAFE_TEXT_PATTERN, SafeText, check_json

router = APIRouter(tags=["jobs"])
# Path parameters: printable text (ids are hex; anything else is simply not found).
JobId = Annotated[str, Path(max_length=64, pattern=SAFE_TEXT_PATTERN)]
ArtifactName = Annotated[str, Path(max_length=255, pattern=SAFE_TEXT_PATTERN)]
Sha256 = Annotated[str, Path(pattern=r"^[0-9a-fA-F]{64}$")]


class ResourceRef(BaseModel):
    model_config = ConfigDict(extra="forbid")
    kind: str = Field(pattern="^(" + "|".join(repo.RESOURCE_KINDS) + ")$")
    id: SafeText = Field(min_length=1, max_length=64)
    version: int | None = Field(default=None, ge=1, le=MAX_INT32, strict=True)


class JobIn(BaseModel):
    model_config = ConfigDict(extra="forbid")
    type: SafeText = Field(min_length=1, max_length=64)
    payload: dict[str, Any] = Field(default_factory=dict,
                                    description="job-type specific input (see the job types)")
    resources: dict[str, ResourceRef] = Field(default_factory=dict, max_length=64,
                                              description="role -> resource reference")
    # strict: a number is a number (not true, not "5"), as the OpenAPI document says
    priority: int = Field(default=0, ge=-1000, le=1000, strict=True)
    # the server's bound is CELLSVC_MAX_JOB_ATTEMPTS (the OpenAPI document states it)
    max_attempts: int | None = Field(default=None, ge=1, le=100, strict=True)

    @field_validator("payload")
    @classmethod
    def _payload(cls, v: dict[str, Any]) -> dict[str, Any]:
        from cellsvc.errors import InvalidInput

        try:
            check_json(v, "payload")
        except InvalidInput as exc:
            raise ValueError(exc.message.removeprefix("payload")) from None
        return v

    @field_validator("resources")
    @classmethod
    def _roles(cls, v: dict[str, ResourceRef]) -> dict[str, ResourceRef]:
        for k in v:
            if not 0 < len(k) <= 64 or any(ord(c) < 32 or ord(c) == 127 for c in k):
                raise ValueError(f"role names are 1..64 printable characters: {k!r}")
        return v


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


class ArtifactOut(BaseModel):
    sha256: str
    name: str
    content_type: str
    size: int
    url: str


class ArtifactList(BaseModel):
    items: list[ArtifactOut]


def redact(job: dict[str, Any], p: Principal) -> dict[str, Any]:
    """Server tracebacks (file paths, code) are for operators: only admin tokens see them."""
    err = job.get("error")
    if p.has("admin") or not isinstance(err, dict):
        return job
    details = err.get("details")
    if isinstance(details, dict) and "traceback" in details:
        details = {k: v for k, v in details.items() if k != "traceback"} or None
        err = {**err, "details": details}
        if details is None:
            err.pop("details")
    return {**job, "error": err}


@router.post("/v1/jobs", response_model=JobOut, status_code=201,
             responses={200: {"description": "replay of an earlier request with the same "
                                             "Idempotency-Key"},
                        409: {"description": "Idempotency-Key reused with another body"}})
def submit_job(data: JobIn, response: Response,
               idempotency_key: str | None = Header(None, max_length=255),
               p: Principal = Depends(require("submit")), s: Session = SESSION,
               q: Queue = Depends(get_queue)) -> Any:
    from cellsvc.queue.registry import get_handler

    if get_handler(data.type).internal:
        raise InvalidInput(f"job type {data.type!r} is internal (spawned by the service: "
                           "child jobs, POST /v1/jobs/{id}/rerun); it cannot be submitted",
                           field="type")
    job, created = q.submit(
        s, p.workspace, data.type, data.payload,
        resources={k: v.model_dump() for k, v in data.resources.items()},
        priority=data.priority, max_attempts=data.max_attempts,
        idempotency_key=idempotency_key,
    )
    if created:
        repo.audit(s, p.workspace, p.token_id, "job.submit", job.id, {"type": data.type})
        record_submission(s, job.to_dict(), p.token_id)  # the job's immutable input snapshot
    response.status_code = 201 if created else 200
    response.headers["Location"] = f"/v1/jobs/{job.id}"
    return redact(job.to_dict(), p)


@router.get("/v1/jobs", response_model=JobPage)
def list_jobs(state: str | None = Query(None, pattern="^(" + "|".join(repo.JOB_STATES) + ")$"),
              type: str | None = Query(None, max_length=64, pattern=SAFE_TEXT_PATTERN),
              parent_id: str | None = Query(None, max_length=64, pattern=SAFE_TEXT_PATTERN),
              limit: int = Query(50, ge=1, le=200),
              cursor: str | None = Query(None, max_length=256, pattern=SAFE_TEXT_PATTERN),
              p: Principal = Depends(require("read")), s: Session = SESSION) -> Any:
    items, nxt = repo.list_jobs(s, p.workspace, state=state, job_type=type, parent_id=parent_id,
                                limit=limit, cursor=cursor)
    return {"items": [redact(j, p) for j in items], "next_cursor": nxt}


@router.get("/v1/jobs/{job_id}", response_model=JobOut)
def get_job(job_id: JobId, p: Principal = Depends(require("read")),
            s: Session = SESSION) -> Any:
    return redact(repo.get_job(s, p.workspace, job_id), p)


@router.post("/v1/jobs/{job_id}/cancel", response_model=JobOut, status_code=202)
def cancel_job(job_id: JobId, p: Principal = Depends(require("submit")),
               s: Session = SESSION, q: Queue = Depends(get_queue)) -> Any:
    j = q.cancel(s, p.workspace, job_id)
    repo.audit(s, p.workspace, p.token_id, "job.cancel", job_id)
    return redact(j.to_dict(), p)


@router.post("/v1/jobs/{job_id}/retry", response_model=JobOut, status_code=202)
def retry_job(job_id: JobId, p: Principal = Depends(require("submit")),
              s: Session = SESSION, q: Queue = Depends(get_queue)) -> Any:
    before = repo.get_job(s, p.workspace, job_id)  # 404 first, like the retry itself
    # The run being replaced stays in the audit trail: its outcome, attempts and artifact
    # hashes (the retry drops its artifact links; a job's artifacts are its last run's).
    previous = {k: before[k] for k in ("state", "attempts", "error", "result", "started_at",
                                       "finished_at")}
    previous["artifacts"] = [{"name": a["name"], "sha256": a["sha256"], "size": a["size"]}
                             for a in repo.list_job_artifacts(s, job_id)]
    j = q.retry(s, p.workspace, job_id)  # re-queues and NOTIFYs the workers
    repo.audit(s, p.workspace, p.token_id, "job.retry", job_id, {"previous": previous})
    return redact(j.to_dict(), p)


@router.get("/v1/jobs/{job_id}/artifacts", response_model=ArtifactList)
def job_artifacts(job_id: JobId, p: Principal = Depends(require("read")),
                  s: Session = SESSION) -> Any:
    repo.get_job(s, p.workspace, job_id)
    items = repo.list_job_artifacts(s, job_id)
    for a in items:
        a["url"] = f"/v1/artifacts/{a['sha256']}"
    return {"items": items}


def _download(data: bytes, content_type: str, name: str) -> Response:
    name = safe_name(name)  # names stored before sanitising existed may hold CR/LF
    ascii_name = name.encode("ascii", "replace").decode().replace('"', "_")
    return Response(
        data, media_type=content_type,
        headers={"Content-Disposition": f"attachment; filename=\"{ascii_name}\"; "
                                        f"filename*=UTF-8''{quote(name)}",
                 "Cache-Control": "private, max-age=31536000, immutable"},
    )


DOWNLOAD = {200: {"description": "the artifact's bytes",
                  "content": {"*/*": {"schema": {"type": "string", "format": "binary"}}}}}


@router.get("/v1/jobs/{job_id}/artifacts/{name}", response_class=Response, responses=DOWNLOAD)
def job_artifact_by_name(job_id: JobId, name: ArtifactName, p: Principal = Depends(require("read")),
                         s: Session = SESSION) -> Response:
    repo.get_job(s, p.workspace, job_id)
    for a in repo.list_job_artifacts(s, job_id):
        if a["name"] == name:
            return _download(repo.get_artifact_bytes(s, a["sha256"]), a["content_type"], name)
    raise NotFound(f"job {job_id} has no artifact {name!r}", field="name")


@router.get("/v1/artifacts/{sha256}", response_class=Response, responses=DOWNLOAD)
def artifact(sha256: Sha256, request: Request, p: Principal = Depends(require("read")),
             s: Session = SESSION) -> Response:
    data, ctype, name = repo.get_artifact_for_workspace(s, p.workspace, sha256.lower())
    return _download(data, ctype, name)

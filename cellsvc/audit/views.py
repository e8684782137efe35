"""Plan views of stored jobs (the input of cellsvc.audit.diff), read from the database."""

from __future__ import annotations

import json
from typing import Any

from sqlalchemy.orm import Session

from cellsvc.audit.diff import is_program
from cellsvc.errors import InvalidInput
from cellsvc.store import repo
from cellsvc.store.models import JobSnapshot


def job_outputs(job: dict[str, Any]) -> tuple[dict[str, Any], list[dict[str, Any]]]:
    """(result-like dict, artifacts) of a finished job; a failed plan keeps its report and
    artifacts in error.details."""
    if job.get("result"):
        return job["result"], list(job["result"].get("artifacts") or [])
    details = (job.get("error") or {}).get("details") or {}
    return {"failure": details.get("failure")}, list(details.get("artifacts") or [])


def plan_view(s: Session, workspace_id: str, job_id: str) -> dict[str, Any]:
    job = repo.get_job(s, workspace_id, job_id)
    if job["state"] not in ("succeeded", "failed"):
        raise InvalidInput(f"job {job_id} is {job['state']}; only finished jobs can be "
                           "compared", field="id")
    result, arts = job_outputs(job)
    files: dict[str, bytes] = {}
    for a in arts:
        name = a.get("path") or a["name"]
        if is_program(name) or name.endswith("_plan.json"):
            files[name] = repo.get_artifact_bytes(s, a["sha256"])
    summary = dict(result.get("summary") or {})
    plan = None
    for name, data in files.items():
        if name.endswith("_plan.json"):
            pj = json.loads(data)
            plan = pj.get("plan")
            if not summary:
                summary = pj.get("summary") or {}
    snap = s.get(JobSnapshot, job_id)
    cell = None
    if snap is not None and snap.workspace_id == workspace_id:
        cell = (snap.snapshot.get("inputs") or {}).get("cell")
    env = result.get("environment") or (snap.snapshot.get("environment") if snap else None)
    programs = {}
    for name, data in files.items():
        if is_program(name):
            programs[name] = data.decode("utf-8", "replace")
    return {"job_id": job_id, "type": job["type"], "state": job["state"], "summary": summary,
            "plan": plan, "cell": cell, "programs": programs,
            "program_sha256": {a.get("path") or a["name"]: a["sha256"] for a in arts
                               if is_program(a.get("path") or a["name"])},
            "environment": env}

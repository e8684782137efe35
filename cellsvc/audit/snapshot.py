"""Job input snapshots: everything a job used, frozen when it is submitted.

A snapshot holds, per resource role, the exact version with its body and content hash (a
workpiece also its mesh sha256), the fully resolved inputs (payload with the resource bodies
merged in, exactly as the handler resolves them — what a rerun replans from), the robot
model's joint/velocity/acceleration/jerk limits, and the software environment. It is written
once (``record_submission``) and never updated; outcome, results and artifact hashes are read
from the job row and its artifact links, which only the worker writes.
"""

from __future__ import annotations

import copy
import functools
import importlib.metadata
import platform
from dataclasses import dataclass
from typing import Any

from sqlalchemy import and_, or_, select
from sqlalchemy.orm import Session

from cellsvc import __version__
from cellsvc.errors import NotFound
from cellsvc.store import repo
from cellsvc.store.db import now
from cellsvc.store.models import ApiToken, Job, JobSnapshot

LIBRARIES = ("numpy", "scipy", "pin", "coal", "toppra", "ruckig", "python-fcl", "trimesh",
             "pydantic", "cascadio")
SNAPSHOT_FORMAT = 1


def environment() -> dict[str, Any]:
    """Versions of cellsvc, Python and the numerical libraries of this process."""
    return copy.deepcopy(_environment())


@functools.cache
def _environment() -> dict[str, Any]:
    # importlib.metadata scans sys.path (~50 ms); the versions cannot change while a
    # process runs (an upgrade needs a restart to take effect), so look them up once.
    libs: dict[str, str | None] = {}
    for name in LIBRARIES:
        try:
            libs[name] = importlib.metadata.version(name)
        except importlib.metadata.PackageNotFoundError:
            libs[name] = None
    return {"cellsvc": __version__, "python": platform.python_version(), "libraries": libs}


APP_TYPES = ("pipeline", "commission")


def merge_resources(payload: dict[str, Any], resources: dict[str, dict[str, Any]]
                    ) -> dict[str, Any]:
    """The payload with the resource bodies merged in, exactly as the app handlers resolve
    them (``cellsvc.jobs._resolve``; tests/audit/test_snapshot_inputs.py holds the two
    together): payload values win, a workpiece becomes a mesh reference by artifact, roles
    ``paths.<i>`` become the ``paths`` list in index order. Payload ``$ref`` pins are not
    merged (handlers load those themselves)."""
    out = dict(payload)
    paths: list[tuple[int, Any]] = []
    for role, res in sorted(resources.items()):
        if role.startswith("payload."):
            continue
        body = res["body"]
        if role.startswith("paths."):
            paths.append((int(role.split(".", 1)[1]), body))
        elif res["kind"] == "workpiece":
            out.setdefault("workpiece", {"artifact": body["artifact"],
                                         "file_type": body.get("file_type"),
                                         "units": body.get("units", "mm")})
        else:
            out.setdefault(role, body)
    if paths:
        out.setdefault("paths", [b for _, b in sorted(paths)])
    return out


def resolve_inputs(job_type: str, payload: dict[str, Any],
                   resources: dict[str, dict[str, Any]]) -> dict[str, Any]:
    """What the job's handler plans from: for the app's job types the merged payload (a
    rerun replans from exactly this); other handlers load their resources themselves, so
    their payload and resource bodies are recorded side by side."""
    if job_type in APP_TYPES:
        return merge_resources(payload, resources)
    return {**payload, "resources": {k: v["body"] for k, v in resources.items()}}


def robot_limits(cell_body: Any) -> dict[str, Any] | None:
    """The robot model the cell resolves to, with the limits planning uses (SI)."""
    if not isinstance(cell_body, dict):
        return None
    try:
        from cellsvc.model import Cell
        from cellsvc.planning.setup import cell_kinematics

        # the robot with the effective limits (cell.limits applied), as planning sees it
        r = cell_kinematics(Cell.model_validate(cell_body))[0].robot
    except Exception as exc:  # an invalid cell fails the job later with its own reason
        return {"error": f"{type(exc).__name__}: {exc}"[:500]}
    return {"name": r.name, "dof": r.dof, "ik": r.ik_kind,
            **{k: [float(x) for x in getattr(r, k)]
               for k in ("q_min", "q_max", "v_max", "a_max", "j_max")}}


def _cell_robot_name(cell: Any) -> str | None:
    if not isinstance(cell, dict):
        return None
    rb = cell.get("robot")
    if isinstance(rb, str):
        return rb
    if isinstance(rb, dict):
        return str(rb.get("name") or rb.get("kind") or "custom")
    return None


def build_snapshot(s: Session, job: dict[str, Any]) -> dict[str, Any]:
    """The snapshot of a submitted job (reads the exact resource versions it pinned)."""
    ws = job["workspace"]
    resources: dict[str, dict[str, Any]] = {}
    for role, ref in sorted((job.get("resources") or {}).items()):
        d = repo.get_resource(s, ws, ref["kind"], ref["id"], ref["version"],
                              include_deleted=True)
        entry = {"kind": d["kind"], "id": d["id"], "version": d["version"], "name": d["name"],
                 "body": d["body"], "sha256": repo.canonical_hash(d["body"])}
        if d["kind"] == "workpiece":
            entry["mesh_sha256"] = d["body"].get("artifact")
        resources[role] = entry
    inputs = resolve_inputs(job["type"], job["payload"], resources)
    return {"format": SNAPSHOT_FORMAT, "job_type": job["type"], "payload": job["payload"],
            "resources": resources, "inputs": inputs,
            "inputs_sha256": repo.canonical_hash(inputs),
            "robot": robot_limits(inputs.get("cell")), "environment": environment()}


def _columns(snap: dict[str, Any]) -> dict[str, Any]:
    inputs = snap["inputs"]
    res = snap["resources"]
    cell = inputs.get("cell") if isinstance(inputs.get("cell"), dict) else {}
    wp = inputs.get("workpiece") if isinstance(inputs.get("workpiece"), dict) else {}
    product = inputs.get("name")
    if product is None:
        names = [r["name"] for k, r in sorted(res.items()) if r["kind"] == "path"]
        product = ", ".join(names) if names else None
    return {
        "cell_id": res.get("cell", {}).get("id"),
        "cell_version": res.get("cell", {}).get("version"),
        "cell_name": (cell or {}).get("name"),
        "robot": _cell_robot_name(cell),
        "tool": ((cell or {}).get("tool") or {}).get("name"),
        "product": None if product is None else str(product)[:255],
        "workpiece_sha256": (wp or {}).get("artifact"),
    }


def record_submission(s: Session, job: dict[str, Any], token_id: str | None, *,
                      snapshot: dict[str, Any] | None = None,
                      rerun_of: str | None = None) -> dict[str, Any]:
    """Store the snapshot of a newly created job (same transaction as the submit)."""
    snap = snapshot if snapshot is not None else build_snapshot(s, job)
    row = JobSnapshot(job_id=job["id"], workspace_id=job["workspace"], job_type=job["type"],
                      created_at=job.get("created_at") or now(), submitted_by=token_id,
                      rerun_of=rerun_of, inputs_sha256=snap["inputs_sha256"],
                      software_version=snap["environment"]["cellsvc"], snapshot=snap,
                      **_columns(snap))
    s.add(row)
    s.flush()
    return snap


def get_snapshot(s: Session, workspace_id: str, job_id: str) -> dict[str, Any]:
    row = s.get(JobSnapshot, job_id)
    if row is None or row.workspace_id != workspace_id:
        raise NotFound(f"job {job_id} has no input snapshot (not submitted through the API)",
                       field="id")
    return _row(row)


def _row(r: JobSnapshot) -> dict[str, Any]:
    return {"job_id": r.job_id, "job_type": r.job_type, "created_at": r.created_at,
            "submitted_by": r.submitted_by, "rerun_of": r.rerun_of, "cell_id": r.cell_id,
            "cell_version": r.cell_version, "cell_name": r.cell_name, "robot": r.robot,
            "tool": r.tool, "product": r.product, "workpiece_sha256": r.workpiece_sha256,
            "inputs_sha256": r.inputs_sha256, "software_version": r.software_version,
            "snapshot": r.snapshot}


# ---------------------------------------------------------------- search and records


def _summary(j: Job) -> dict[str, Any]:
    res = j.result or {}
    summ = res.get("summary") or {}
    cmp_ = res.get("comparison") or {}
    return {"plan_hash": summ.get("plan_hash"), "cycle_time_s": summ.get("cycle_time_s"),
            "planner": summ.get("planner"),
            "identical": cmp_.get("identical") if cmp_ else None,
            "error": None if j.error is None else {k: j.error.get(k)
                                                   for k in ("type", "message")}}


@dataclass(frozen=True)
class PlanQuery:
    """A search over past plans: ``cell`` matches the cell resource id or the cell's name,
    ``product`` the program or path name (prefix), ``workpiece`` the mesh sha256,
    ``since``/``until`` the submission time (epoch s), ``outcome`` the job state,
    ``submitted_by`` a token id or token name; ``limit`` and ``cursor`` page."""

    cell: str | None = None
    robot: str | None = None
    product: str | None = None
    workpiece: str | None = None
    since: float | None = None
    until: float | None = None
    outcome: str | None = None
    submitted_by: str | None = None
    job_type: str | None = None
    limit: int = 50
    cursor: str | None = None


def search_plans(s: Session, workspace_id: str, query: PlanQuery | None = None,
                 **kw: Any) -> tuple[list[dict[str, Any]], str | None]:
    """Past plans of a workspace, newest first (``query``: :class:`PlanQuery`, or its
    fields as keywords)."""
    q = query if query is not None else PlanQuery(**kw)
    cell, robot, product, workpiece = q.cell, q.robot, q.product, q.workpiece
    since, until, outcome, submitted_by = q.since, q.until, q.outcome, q.submitted_by
    job_type, limit, cursor = q.job_type, q.limit, q.cursor
    stmt = (select(JobSnapshot, Job).join(Job, Job.id == JobSnapshot.job_id)
            .where(JobSnapshot.workspace_id == workspace_id))
    if cell:
        stmt = stmt.where(or_(JobSnapshot.cell_id == cell, JobSnapshot.cell_name == cell))
    if robot:
        stmt = stmt.where(JobSnapshot.robot == robot)
    if product:
        stmt = stmt.where(JobSnapshot.product.startswith(product))
    if workpiece:
        stmt = stmt.where(JobSnapshot.workpiece_sha256 == workpiece.lower())
    if since is not None:
        stmt = stmt.where(JobSnapshot.created_at >= since)
    if until is not None:
        stmt = stmt.where(JobSnapshot.created_at < until)
    if outcome:
        stmt = stmt.where(Job.state == outcome)
    if job_type:
        stmt = stmt.where(JobSnapshot.job_type == job_type)
    if submitted_by:
        ids = select(ApiToken.id).where(ApiToken.workspace_id == workspace_id,
                                        ApiToken.name == submitted_by)
        stmt = stmt.where(or_(JobSnapshot.submitted_by == submitted_by,
                              JobSnapshot.submitted_by.in_(ids)))
    if cursor:
        ts, id_ = repo.decode_cursor(cursor)
        stmt = stmt.where(or_(JobSnapshot.created_at < ts,
                              and_(JobSnapshot.created_at == ts, JobSnapshot.job_id < id_)))
    rows = s.execute(stmt.order_by(JobSnapshot.created_at.desc(), JobSnapshot.job_id.desc())
                     .limit(limit + 1)).all()
    from cellsvc.audit.log import token_names

    names = token_names(s, workspace_id, {r.submitted_by for r, _ in rows if r.submitted_by})
    items = []
    for r, j in rows[:limit]:
        d = _row(r)
        d.pop("snapshot")
        d["submitted_by"] = {"token_id": r.submitted_by,
                             "name": names.get(r.submitted_by or "")}
        d.update(state=j.state, finished_at=j.finished_at, **_summary(j))
        items.append(d)
    nxt = None
    if len(rows) > limit:
        last = rows[limit - 1][0]
        nxt = repo.encode_cursor(last.created_at, last.job_id)
    return items, nxt


def plan_record(s: Session, workspace_id: str, job_id: str) -> dict[str, Any]:
    """The full audit record of one job: snapshot, outcome, result, artifact hashes."""
    snap = get_snapshot(s, workspace_id, job_id)
    job = repo.get_job(s, workspace_id, job_id)
    from cellsvc.audit.log import token_names

    names = token_names(s, workspace_id, {snap["submitted_by"]} if snap["submitted_by"]
                        else set())
    snap["submitted_by"] = {"token_id": snap["submitted_by"],
                            "name": names.get(snap["submitted_by"] or "")}
    result = job["result"] or {}
    return {**snap, "state": job["state"], "attempts": job["attempts"],
            "started_at": job["started_at"], "finished_at": job["finished_at"],
            "error": job["error"], "result": job["result"],
            "executed_with": result.get("environment"),
            "artifacts": repo.list_job_artifacts(s, job_id)}

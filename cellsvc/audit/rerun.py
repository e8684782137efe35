"""The ``rerun`` job: re-plan a past job from its input snapshot alone (registered by
``cellsvc.jobs``, which passes in the commission handler: this module imports no handler).

``POST /v1/jobs/{id}/rerun`` submits ``rerun`` with payload ``{"of": <job id>}``. The handler
reads the original's snapshot (never the current resources: they may have changed since),
runs the same core with the original job id as the programs' provenance, stores the outputs
under the rerun job, and compares: plan hash, the planned joint path, and every program's
bytes; what differs is given as line diffs. A different software version is allowed; it is
shown next to the original's.
"""

from __future__ import annotations

import hashlib
import json
from typing import Any

from cellsvc.audit.diff import is_program, program_diffs
from cellsvc.audit.snapshot import environment
from cellsvc.errors import InvalidInput, NotFound

RERUNNABLE = ("pipeline", "commission")


def validate(payload: dict[str, Any], roles: set[str]) -> None:
    """Submission check of a rerun payload: ``{"of"}``, or after a calibration
    ``{"of", "cell", "calibration"}`` (the measured cell body replaces the snapshot's cell;
    ``calibration`` says where it came from: cellsvc.api.calibration)."""
    keys = set(payload)
    if keys not in ({"of"}, {"of", "cell", "calibration"}) or \
            not isinstance(payload.get("of"), str):
        raise InvalidInput("rerun payload is {\"of\": <job id>} (+ \"cell\", "
                           "\"calibration\" after a calibration)", field="payload.of")
    if "cell" in keys and not isinstance(payload["cell"], dict):
        raise InvalidInput("rerun payload.cell must be a cell body", field="payload.cell")


def _load_original(ctx: Any, job_id: str) -> tuple[dict[str, Any], dict[str, Any],
                                                     dict[str, str]]:
    """(snapshot, original job, original files by path -> text) of this workspace."""
    from cellsvc.audit.views import job_outputs
    from cellsvc.store import repo
    from cellsvc.store.models import JobSnapshot

    # The job context has no query API for other jobs; read through its queue's session.
    with ctx._queue.read_session() as s:
        row = s.get(JobSnapshot, job_id)
        if row is None or row.workspace_id != ctx.workspace:
            raise NotFound(f"job {job_id} has no input snapshot", field="payload.of")
        snap = dict(row.snapshot)
        job = repo.get_job(s, ctx.workspace, job_id)
        _, arts = job_outputs(job)
        files = {a.get("path") or a["name"]: repo.get_artifact_bytes(s, a["sha256"])
                 for a in arts if is_program(a.get("path") or a["name"])}
        if not (job.get("result") or {}).get("summary"):
            # a failed plan has no result; its stored plan json holds the summary
            for a in arts:
                if a["name"].endswith("_plan.json"):
                    summ = json.loads(repo.get_artifact_bytes(s, a["sha256"])).get("summary")
                    job = {**dict(job.to_dict() if hasattr(job, "to_dict") else job),
                           "failed_summary": summ}
    return snap, job, {k: v.decode("utf-8", "replace") for k, v in files.items()}


def rerun(ctx: Any, payload: dict[str, Any], *, commission: Any) -> dict[str, Any]:
    """Run a rerun job; ``commission`` is the commission handler (ctx, payload) -> result."""
    of = payload["of"]
    snap, orig, orig_files = _load_original(ctx, of)
    kind = snap.get("job_type")
    if kind not in RERUNNABLE:
        raise InvalidInput(f"job {of} is a {kind!r} job; reruns exist for {RERUNNABLE}",
                           field="payload.of")
    orig_result = orig.get("result") or {}
    env_now = environment()
    env_orig = orig_result.get("environment") or snap.get("environment") or {}
    software = {"original": env_orig, "rerun": env_now,
                "same_version": env_orig.get("cellsvc") == env_now["cellsvc"],
                "same_libraries": env_orig.get("libraries") == env_now["libraries"]}
    if "cell" in payload:
        if kind != "pipeline":
            raise InvalidInput(f"job {of} is a {kind!r} job; a calibrated rerun re-plans a "
                               "pipeline job", field="payload.of")
        # The measured cell in place of the snapshot's: same path, process, options.
        snap = {**snap, "inputs": {**snap["inputs"], "cell": payload["cell"]}}
    if kind == "commission":
        return _rerun_commission(ctx, of, snap, orig_result, software, commission)
    kept: list[Any] = []
    out = _rerun_pipeline(ctx, of, snap, orig, orig_files, software, kept)
    if "calibration" in payload:
        from cellsvc.audit.calibrated import commissioning

        out["comparison"]["calibration"] = payload["calibration"]
        orig_snap = _load_original(ctx, of)[0]
        figs = commissioning(ctx, orig_snap, payload["cell"], kept[0], payload["calibration"])
        out["commissioning"] = {"robustness": figs["robustness"]}
        out["artifacts"].append(figs["artifact"])
    return out


def _rerun_pipeline(ctx: Any, of: str, snap: dict[str, Any], orig: dict[str, Any],
                    orig_files: dict[str, str], software: dict[str, Any],
                    kept: list[Any] | None = None) -> dict[str, Any]:
    from pydantic import ValidationError

    from cellsvc.pipeline import PipelineSpec, content_type, run_pipeline

    try:
        spec = PipelineSpec.model_validate(snap["inputs"])
    except ValidationError as exc:  # a snapshot of an older, incompatible version
        e = exc.errors()[0]
        loc = ".".join(str(x) for x in e.get("loc", ()))
        raise InvalidInput(f"the snapshot of job {of} no longer validates: {loc}: "
                           f"{e.get('msg')}", field=f"snapshot.inputs.{loc}") from None
    # The original job id as provenance: a reproduction of job X writes X's programs.
    out = run_pipeline(spec, progress=ctx.progress, get_artifact=ctx.get_artifact, job_id=of)
    if kept is not None:
        kept.append(out)
    artifacts = []
    for path_name, data in sorted(out.files.items()):
        name = path_name.rsplit("/", 1)[-1]
        sha = ctx.put_artifact(data, name=name, content_type=content_type(name))
        artifacts.append({"name": name, "path": path_name, "sha256": sha,
                          "content_type": content_type(name), "bytes": len(data)})
    orig_summary = ((orig.get("result") or {}).get("summary") or orig.get("failed_summary")
                    or {"plan_hash": None, "plan_ok": False})
    new_files = {k: v.decode("utf-8", "replace") for k, v in out.files.items()
                 if is_program(k)}
    progs = program_diffs(orig_files, new_files)
    for name, p in progs.items():
        if name in orig_files:
            p["sha256_original"] = hashlib.sha256(orig_files[name].encode()).hexdigest()
        if name in new_files:
            p["sha256_rerun"] = hashlib.sha256(out.files[name]).hexdigest()
    same_hash = orig_summary.get("plan_hash") == out.summary["plan_hash"]
    comparison = {
        "of": of,
        # a plan that fails again at the same pose with the same hash is reproduced too
        "identical": bool(same_hash and all(p["identical"] for p in progs.values())
                          and (bool(progs) or not out.ok)
                          and (orig["state"] == "succeeded") == out.ok
                          and (out.ok or orig_summary.get("failure") ==
                               out.summary.get("failure"))),
        "plan_hash": {"original": orig_summary.get("plan_hash"),
                      "rerun": out.summary["plan_hash"], "same": same_hash},
        "plan_ok": {"original": orig["state"] == "succeeded", "rerun": out.ok},
        "failure": {"original": orig_summary.get("failure"),
                    "rerun": out.summary.get("failure")},
        "cycle_time_s": {"original": orig_summary.get("cycle_time_s"),
                         "rerun": out.summary.get("cycle_time_s")},
        "programs": progs,
        "software": software,
        "inputs_sha256": snap.get("inputs_sha256"),
    }
    ctx.progress(1.0, "done: " + ("identical" if comparison["identical"] else "differs"))
    return {"ok": out.ok, "summary": out.summary, "artifacts": artifacts,
            "comparison": comparison, "environment": software["rerun"]}


def _rerun_commission(ctx: Any, of: str, snap: dict[str, Any], orig_result: dict[str, Any],
                      software: dict[str, Any], commission: Any) -> dict[str, Any]:
    from cellsvc.audit.commission import commission_record, compare_records

    # The inputs carry every resource body inline: the handler resolves nothing else.
    res = commission(ctx, dict(snap["inputs"]))
    a, b = commission_record(orig_result), commission_record(res)
    cmp_ = compare_records(a, b)
    comparison = {"of": of, "identical": cmp_["same_decisions"] and cmp_["same_proposals"],
                  **cmp_, "software": software, "inputs_sha256": snap.get("inputs_sha256")}
    return {**res, "comparison": comparison, "environment": software["rerun"]}

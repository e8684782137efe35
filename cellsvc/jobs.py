"""Planning job handlers: thin adapters between the queue and the planning core.

Each handler validates its payload into core values (InvalidInput names the field),
resolves stored resources through the job context, calls the core, and stores outputs as
artifacts. No planning logic lives here.
"""

from __future__ import annotations

import json
from typing import Any, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, TypeAdapter, ValidationError

from cellsvc.errors import Infeasible, InvalidInput
from cellsvc.model import Cell, ManufacturingPath, ProcessSpec
from cellsvc.model._types import Transform
from cellsvc.naming import safe_name
from cellsvc.pipeline import PipelineSpec
from cellsvc.queue.registry import register


def _validation_error(exc: ValidationError, prefix: str = "") -> InvalidInput:
    err = exc.errors()[0]
    loc = ".".join(str(p) for p in err.get("loc", ()))
    field = f"{prefix}{loc}" if loc else prefix.rstrip(".") or None
    return InvalidInput(f"{field}: {err.get('msg')}" if field else str(err.get("msg")),
                        field=field, details={"errors": exc.errors(include_url=False,
                                                                   include_input=False)})


def _partial_validator(model: type[BaseModel], *, resource_fields: dict[str, str],
                       ignore: tuple[str, ...] = ("resources",)) -> Any:
    """Validate a payload at submission, field by field, against ``model``: unknown fields,
    wrong types and missing required fields become InvalidInput naming ``payload.<field>``.
    Fields that a resource role supplies (``resource_fields``: field -> role prefix) may be
    absent. Cross-field rules run in the worker, where the resources are loaded."""
    adapters = {k: TypeAdapter(f.annotation) for k, f in model.model_fields.items()}

    def validate(payload: dict[str, Any], roles: set[str]) -> None:
        for k, v in payload.items():
            if k in ignore:
                continue
            if k not in adapters:
                raise InvalidInput(f"payload.{k}: unknown field; expected one of "
                                   f"{sorted(adapters)}", field=f"payload.{k}")
            try:
                adapters[k].validate_python(v)
            except ValidationError as exc:
                raise _validation_error(exc, prefix=f"payload.{k}.") from None
        for k, f in model.model_fields.items():
            role = resource_fields.get(k)
            supplied = role is not None and any(r == role or r.startswith(role + ".")
                                                for r in roles)
            if f.is_required() and k not in payload and not supplied:
                raise InvalidInput(f"payload.{k}: required", field=f"payload.{k}")

    return validate


def _resolve(ctx: Any, payload: dict[str, Any]) -> tuple[dict[str, Any], dict[str, Any]]:
    """Merge the job's stored resources (exact versions) into the payload.

    ``ctx.resources`` maps a role ("cell", "workpiece", "path", ...) to {kind, id, version};
    inline payload values win. A workpiece resource becomes a mesh reference by artifact.
    Returns (payload, the versions used) so the result records what was planned against.
    """
    out = dict(payload)
    out.pop("resources", None)  # the worker mirrors ctx.resources into the payload
    used: dict[str, Any] = {}
    for role, ref in sorted((getattr(ctx, "resources", None) or {}).items()):
        res = ctx.load_resource(ref["kind"], ref["id"], ref.get("version"))
        used[role] = {"kind": res["kind"], "id": res["id"], "version": res["version"]}
        body = res["body"]
        if role.startswith("paths."):
            out.setdefault("_paths", []).append((int(role.split(".", 1)[1]), body))
        elif res["kind"] == "workpiece":
            mesh = {"artifact": body["artifact"], "file_type": body.get("file_type"),
                    "units": body.get("units", "mm")}
            if body.get("force"):  # an upload confirmed as implausibly sized (load_mesh)
                mesh["force"] = True
            out.setdefault("workpiece", mesh)
        else:
            out.setdefault(role, body)
    if "_paths" in out:
        out.setdefault("paths", [b for _, b in sorted(out.pop("_paths"))])
    return out, used


@register("pipeline", max_attempts=2, validate=_partial_validator(
    PipelineSpec, resource_fields={"cell": "cell", "workpiece": "workpiece", "path": "path"}))
def pipeline_job(ctx: Any, payload: dict[str, Any]) -> dict[str, Any]:
    from cellsvc.pipeline import content_type, run_pipeline

    body, used = _resolve(ctx, payload)
    try:
        spec = PipelineSpec.model_validate(body)
    except ValidationError as exc:
        raise _validation_error(exc) from None
    out = run_pipeline(spec, progress=ctx.progress, get_artifact=ctx.get_artifact,
                       job_id=ctx.job_id)
    artifacts = []
    for path_name, data in sorted(out.files.items()):
        # Artifacts are flat file names; a target's sub-folder (Sunrise's package dir)
        # is kept in "path" so a client can rebuild the project tree.
        # User text (the pipeline's name) is in these: one sanitiser for every component.
        path_name = "/".join(safe_name(part) for part in path_name.split("/") if part)
        name = path_name.rsplit("/", 1)[-1]
        sha = ctx.put_artifact(data, name=name, content_type=content_type(name))
        artifacts.append({"name": name, "path": path_name, "sha256": sha,
                          "content_type": content_type(name), "bytes": len(data)})
    if not out.ok:
        # The job fails with the precise reason; the report stays downloadable.
        failure = out.summary.get("failure") or {}
        raise Infeasible(
            f"plan failed at pose {failure.get('pose_index')}: {failure.get('message')}",
            details={"failure": failure, "artifacts": artifacts},
        )
    ctx.progress(1.0, "done")
    return {"ok": True, "summary": out.summary, "artifacts": artifacts, "inputs": used,
            "environment": _environment()}


# ---------------------------------------------------------------- placement on the queue


def _objective_spec(obj: Any) -> dict[str, Any]:
    """Everything a child job needs to rebuild a PlacementObjective (JSON)."""
    q_min, q_max = obj._q_override
    return {
        "cell": obj.cell.model_dump(mode="json"),
        "paths": [p.model_dump(mode="json") for p in obj.paths],
        "variable": {"kind": obj.variable.kind,
                     "frame": None if obj.variable.frame is None
                     else np.asarray(obj.variable.frame).tolist()},
        "options": {"weights": list(obj.weights), "e_max": obj.e_max, "q_dist": obj.q_dist,
                    "q_min": None if q_min is None else np.asarray(q_min).tolist(),
                    "q_max": None if q_max is None else np.asarray(q_max).tolist(),
                    "psi_step": obj.psi_step, "executable_bonus": obj.executable_bonus,
                    "graph": obj.graph},
    }


_OBJECTIVES: dict[str, Any] = {}  # per worker process: objective spec sha -> objective


def _objective_from_artifact(ctx: Any, sha: str) -> Any:
    from cellsvc.model import Cell, ManufacturingPath
    from cellsvc.placement import PlacementObjective, Variable

    if sha not in _OBJECTIVES:
        d = json.loads(ctx.get_artifact(sha))
        v = d["variable"]
        var = Variable(v["kind"], None if v["frame"] is None else np.asarray(v["frame"]))
        o = dict(d["options"])
        o["weights"] = tuple(o["weights"])
        _OBJECTIVES.clear()  # one optimisation at a time per process is the common case
        _OBJECTIVES[sha] = PlacementObjective(
            Cell.model_validate(d["cell"]),
            [ManufacturingPath.model_validate(p) for p in d["paths"]], var, **o)
    return _OBJECTIVES[sha]


class QueueEvaluator:
    """Evaluates a batch of placement candidates as child jobs, so the workers of several
    machines share one optimisation. The objective travels once, as an artifact."""

    def __init__(self, ctx: Any, objective: Any) -> None:
        self.ctx = ctx
        data = json.dumps(_objective_spec(objective), sort_keys=True).encode()
        self.sha = ctx.put_artifact(data, name="placement_objective.json",
                                    content_type="application/json")
        self.n_evals = 0

    def evaluate(self, batch: list[np.ndarray]) -> list[float]:
        ids = self.ctx.spawn([("placement_eval", {"objective": self.sha,
                                                  "x": np.asarray(x, dtype=float).tolist()})
                              for x in batch])
        results = self.ctx.wait(ids)
        self.n_evals += len(batch)
        return [float(r["value"]) for r in results]


class QueueEvaluatorFactory:
    def __init__(self, ctx: Any) -> None:
        self.ctx = ctx
        self.evaluators: list[QueueEvaluator] = []

    def for_objective(self, objective: Any) -> QueueEvaluator:
        ev = QueueEvaluator(self.ctx, objective)
        self.evaluators.append(ev)
        return ev


@register("placement_eval", max_attempts=3)
def placement_eval_job(ctx: Any, payload: dict[str, Any]) -> dict[str, Any]:
    sha = payload.get("objective")
    x = payload.get("x")
    if not isinstance(sha, str) or not isinstance(x, list):
        raise InvalidInput("placement_eval needs objective (sha256) and x (list)",
                           field="objective" if not isinstance(sha, str) else "x")
    obj = _objective_from_artifact(ctx, sha)
    ev = obj.details(np.asarray(x, dtype=float))
    return {"value": float(ev.value), "n_executable": int(ev.n_executable)}


class CommissionSpec(BaseModel):
    model_config = ConfigDict(extra="forbid", arbitrary_types_allowed=True)
    cell: Cell
    paths: list[ManufacturingPath] = Field(min_length=1, max_length=500)
    process: ProcessSpec | str | None = None
    tcp_bounds: tuple[list[float], list[float]] | None = None
    tcp_frame: Transform | None = None  # H_E_F: the frame the TCP variables live in
    base_bounds: tuple[list[float], list[float]] | None = None
    base_variable: Literal["base_xy", "base_xyz_yaw", "base_w_in_b"] = "base_xy"
    budget: int = Field(default=40, ge=4, le=2000)
    map_grid: tuple[int, int] | None = (25, 25)
    q_min: list[float] | None = None
    q_max: list[float] | None = None
    distributed: bool = True  # evaluate candidates as child jobs on the queue
    seed: int = 0


@register("commission", max_attempts=2, validate=_partial_validator(
    CommissionSpec, resource_fields={"cell": "cell", "paths": "paths"}))
def commission_job(ctx: Any, payload: dict[str, Any]) -> dict[str, Any]:
    """Commission a product (a set of paths) against a cell: executable as is? If not,
    propose a TCP and a base change (verified by re-planning), with before/after maps."""
    import tempfile
    from pathlib import Path

    from cellsvc.placement import commission

    body, used = _resolve(ctx, payload)
    try:
        spec = CommissionSpec.model_validate(body)
    except ValidationError as exc:
        raise _validation_error(exc) from None
    process = (ProcessSpec.preset(spec.process) if isinstance(spec.process, str)
               else spec.process)
    factory = QueueEvaluatorFactory(ctx) if spec.distributed else None
    ctx.progress(0.05, f"commissioning {len(spec.paths)} paths")
    with tempfile.TemporaryDirectory() as tmp:
        rep = commission(
            spec.cell, spec.paths, process,
            tcp_bounds=None if spec.tcp_bounds is None else tuple(map(np.asarray,
                                                                       spec.tcp_bounds)),
            base_bounds=None if spec.base_bounds is None else tuple(map(np.asarray,
                                                                         spec.base_bounds)),
            tcp_frame=spec.tcp_frame, base_variable=spec.base_variable, budget=spec.budget,
            seed=spec.seed,
            evaluator=factory, map_grid=spec.map_grid, out_dir=tmp,
            q_min=spec.q_min, q_max=spec.q_max)
        artifacts = []
        for f in sorted(Path(tmp).glob("*.png")) + sorted(Path(tmp).glob("*.html")):
            ctype = "image/png" if f.suffix == ".png" else "text/html; charset=utf-8"
            sha = ctx.put_artifact(f.read_bytes(), name=f.name, content_type=ctype)
            artifacts.append({"name": f.name, "sha256": sha, "content_type": ctype})
    report = rep.to_dict()
    report.pop("images", None)
    data = json.dumps(report, default=str).encode()
    sha = ctx.put_artifact(data, name="commissioning.json", content_type="application/json")
    artifacts.append({"name": "commissioning.json", "sha256": sha,
                      "content_type": "application/json"})
    ctx.progress(1.0, "done")
    return {
        "all_executable": rep.all_executable,
        "paths": rep.paths,
        "tcp_proposal": None if rep.tcp_proposal is None else
        {k: v for k, v in rep.tcp_proposal.items() if k != "optimizer"},
        "base_proposal": None if rep.base_proposal is None else
        {k: v for k, v in rep.base_proposal.items() if k != "optimizer"},
        "child_evaluations": sum(e.n_evals for e in factory.evaluators) if factory else 0,
        "artifacts": artifacts,
        "inputs": used,
        "environment": _environment(),
    }



def _environment() -> dict[str, Any]:
    """Software versions this worker planned with (recorded in every result, for audits)."""
    from cellsvc.audit.snapshot import environment

    return environment()


def _rerun_validate(payload: dict[str, Any], roles: set[str]) -> None:
    from cellsvc.audit.rerun import validate

    validate(payload, roles)


@register("rerun", max_attempts=2, validate=_rerun_validate)
def rerun_job(ctx: Any, payload: dict[str, Any]) -> dict[str, Any]:
    """Re-plan a past pipeline/commission job from its input snapshot; compare the bytes."""
    from cellsvc.audit.rerun import rerun

    return rerun(ctx, payload, commission=commission_job)

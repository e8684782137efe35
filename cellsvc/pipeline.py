"""The main job: project -> plan -> time -> post-process -> report.

Pure orchestration over the planning core (no database): the queue handler in
``cellsvc.jobs`` resolves stored resources into a :class:`PipelineSpec` and stores the
returned files as artifacts. The demo that drives it through the service is
``cellsvc.demo``.
"""

from __future__ import annotations

import hashlib
import json
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, model_validator

from cellsvc import __version__
from cellsvc.errors import InvalidInput
from cellsvc.model import Cell, ManufacturingPath, ProcessSpec
from cellsvc.validation import XmlText

Progress = Callable[[float, str], None]


class MeshInput(BaseModel):
    """A workpiece mesh: a stored artifact, inline bytes (base64 is the API's job), or a
    generated test part (``generate`` names a function of ``cellsvc.geometry.generate``)."""

    model_config = ConfigDict(extra="forbid")
    artifact: str | None = Field(default=None, pattern=r"^[0-9a-f]{64}$")
    file_type: str | None = Field(default=None, description="stl, obj, ply, glb")
    units: Literal["mm", "m"] = "mm"
    # confirms a mesh whose size is implausible in ``units`` (1 mm .. 5 m); see load_mesh
    force: bool = False
    generate: str | None = None
    params: dict[str, Any] = Field(default_factory=dict)

    @model_validator(mode="after")
    def _one(self) -> MeshInput:
        if (self.artifact is None) == (self.generate is None):
            raise ValueError("give exactly one of artifact or generate")
        return self


class ProjectionInput(BaseModel):
    model_config = ConfigDict(extra="forbid")
    method: Literal["parallel", "lscm"] = "lscm"
    anchor: tuple[float, float, float] | None = None
    direction: tuple[float, float, float] | None = None
    location: tuple[float, float] | None = None
    rotation: float = 0.0
    scale: float = Field(default=1.0, gt=0)
    resolution: float | None = Field(default=None, gt=0)
    options: dict[str, Any] = Field(default_factory=dict)


class PatternInput(BaseModel):
    """SVG text, polylines (metres), or a generated pattern (``cellsvc.geometry.generate``)."""

    model_config = ConfigDict(extra="forbid")
    svg: XmlText | None = None  # XXE/entity declarations refused at submission
    polylines: list[list[tuple[float, float]]] | None = None
    generate: str | None = None
    params: dict[str, Any] = Field(default_factory=dict)

    @model_validator(mode="after")
    def _one(self) -> PatternInput:
        if sum(x is not None for x in (self.svg, self.polylines, self.generate)) != 1:
            raise ValueError("give exactly one of svg, polylines or generate")
        return self


class TimingInput(BaseModel):
    model_config = ConfigDict(extra="forbid")
    mode: Literal["time_optimal", "process_speed"] = "process_speed"
    cycle: float = Field(default=0.012, gt=0, le=1.0)


def _check_program_name(v: str) -> str:
    from pydantic_core import PydanticCustomError

    from postprocessors import check_program_name

    try:
        return check_program_name(v)
    except InvalidInput as e:
        # a custom error carries no exception object (the problem details stay JSON)
        raise PydanticCustomError("program_name", str(e).replace("{", "(").replace("}", ")")
                                  ) from None


class ProgramName(str):
    """A program name: 1..64 characters, not a name the KUKA controller reserves. A type (not
    a field validator) so that the job's submission check, which validates field by field
    against the annotations, refuses it with a 422 naming ``payload.name``."""

    @classmethod
    def __get_pydantic_core_schema__(cls, source: Any, handler: Any) -> Any:
        from pydantic_core import core_schema

        return core_schema.no_info_after_validator_function(
            _check_program_name, core_schema.str_schema(min_length=1, max_length=64))


class PipelineSpec(BaseModel):
    model_config = ConfigDict(extra="forbid", arbitrary_types_allowed=True)

    name: ProgramName = Field(default="PART_1")
    cell: Cell
    path: ManufacturingPath | None = None
    workpiece: MeshInput | None = None
    pattern: PatternInput | None = None
    projection: ProjectionInput = Field(default_factory=ProjectionInput)
    process: ProcessSpec | str = "drawing"
    planner: Literal["fast", "graph", "optimal", "auto"] = "auto"
    planner_options: dict[str, Any] = Field(default_factory=dict)
    timing: TimingInput = Field(default_factory=TimingInput)
    targets: list[Literal["kuka_krl", "kuka_sunrise", "csv", "json"]] = Field(
        default_factory=lambda: ["kuka_krl"]
    )
    target_options: dict[str, dict[str, Any]] = Field(default_factory=dict)
    # Pose x tool-spin feasibility map in the report (what integrators look at first).
    feasibility_map: bool = True
    seed: int = 0

    @model_validator(mode="after")
    def _source(self) -> PipelineSpec:
        if self.path is None and (self.workpiece is None or self.pattern is None):
            raise ValueError("give either path (poses) or workpiece + pattern to project")
        self._contact_targets()
        if self.cell.external_axes and "kuka_sunrise" in self.targets:
            # Sunrise (LBR iiwa) has no external axes to command (issue 26).
            raise InvalidInput("targets: kuka_sunrise cannot command external axes; the cell "
                               f"has {len(self.cell.external_axes)} (cell.external_axes); use "
                               "kuka_krl", field="targets")
        return self

    def _contact_targets(self) -> None:
        """A contact process is refused for KRL before any work (issue 27)."""
        proc = self.process
        if isinstance(proc, str):
            try:
                proc = ProcessSpec.preset(proc)
            except InvalidInput:
                return  # reported where the process is resolved
        if proc.kind == "contact":
            from postprocessors import check_contact_target

            for t in self.targets:
                check_contact_target(t, field="targets")

    def process_spec(self) -> ProcessSpec:
        from cellsvc.planning.setup import resolve_process

        proc = resolve_process(self.process)
        assert proc is not None
        return proc


@dataclass
class PipelineOutput:
    ok: bool
    files: dict[str, bytes] = field(default_factory=dict)
    summary: dict[str, Any] = field(default_factory=dict)
    plan: Any = None
    trajectory: Any = None
    path: ManufacturingPath | None = None


CONTENT_TYPES = {
    ".src": "text/plain; charset=utf-8",
    ".dat": "text/plain; charset=utf-8",
    ".java": "text/x-java-source; charset=utf-8",
    ".csv": "text/csv; charset=utf-8",
    ".json": "application/json",
    ".html": "text/html; charset=utf-8",
    ".png": "image/png",
    ".txt": "text/plain; charset=utf-8",
}


def content_type(filename: str) -> str:
    return CONTENT_TYPES.get(Path(filename).suffix.lower(), "application/octet-stream")


def _generator(name: str, what: str) -> Callable[..., Any]:
    """A public function of cellsvc.geometry.generate, or InvalidInput naming the field."""
    from cellsvc.geometry import generate

    fn = getattr(generate, name, None)
    if fn is None or name.startswith("_") or not callable(fn):
        raise InvalidInput(f"unknown generated {what} {name!r}", field=f"{what}.generate")
    return fn  # type: ignore[no-any-return]


def _load_mesh(m: MeshInput, get_artifact: Callable[[str], bytes] | None) -> Any:
    from cellsvc import geometry

    if m.generate is not None:
        return geometry.load_mesh(_generator(m.generate, "workpiece")(**m.params), units="m")
    if get_artifact is None:
        raise InvalidInput("mesh artifacts need the service", field="workpiece.artifact")
    assert m.artifact is not None
    return geometry.load_mesh(get_artifact(m.artifact), units=m.units, file_type=m.file_type,
                              force=m.force)


def _load_pattern(p: PatternInput) -> Any:
    from cellsvc import geometry

    if p.svg is not None:
        return geometry.load_pattern(p.svg)
    if p.polylines is not None:
        return geometry.load_pattern([np.asarray(pl, dtype=float) for pl in p.polylines])
    return geometry.load_pattern(_generator(str(p.generate), "pattern")(**p.params))


def plan_hash(spec: PipelineSpec) -> str:
    """Identity of a plan: inputs + version. Same hash => same plan (determinism)."""
    body = spec.model_dump_json()
    return hashlib.sha256(f"{__version__}\n{body}".encode()).hexdigest()


def run_pipeline(
    spec: PipelineSpec,
    *,
    progress: Progress | None = None,
    get_artifact: Callable[[str], bytes] | None = None,
    job_id: str | None = None,
) -> PipelineOutput:
    from cellsvc.planning import plan
    from cellsvc.planning.options import AutoOptions, parse_planner_options
    from cellsvc.planning.setup import PlanningSetup
    from cellsvc.reports import build_report
    from cellsvc.timing import TimingOptions, time_parametrize

    say = progress or (lambda f, m: None)
    t0 = time.perf_counter()
    timings: dict[str, float] = {}
    process = spec.process_spec()
    digest = plan_hash(spec)

    # 1. path
    say(0.02, "preparing path")
    mesh = None
    if spec.path is not None:
        path = spec.path
    else:
        from cellsvc.geometry import project

        assert spec.workpiece is not None and spec.pattern is not None
        mesh = _load_mesh(spec.workpiece, get_artifact)
        pattern = _load_pattern(spec.pattern)
        pr = spec.projection
        kwargs: dict[str, Any] = dict(pr.options)
        for k in ("anchor", "direction", "location", "resolution"):
            if getattr(pr, k) is not None:
                kwargs[k] = getattr(pr, k)
        path = project(mesh, pattern, method=pr.method, rotation=pr.rotation, scale=pr.scale,
                       **kwargs)
    timings["path_s"] = time.perf_counter() - t0

    # 2. plan, on the setup (compiled once) that every later stage takes too
    say(0.15, f"planning {len(path)} poses ({spec.planner})")
    t1 = time.perf_counter()
    options = parse_planner_options(spec.planner, spec.planner_options)
    setup = PlanningSetup.build(spec.cell, path, process, seed=spec.seed)
    res = plan(setup, options)
    timings["plan_s"] = time.perf_counter() - t1
    # 2b. task space between the poses (issue 13): verified, densified where it fails
    from cellsvc.planning import fidelity

    n_input = len(path)
    t1 = time.perf_counter()
    path0, setup0 = path, setup
    res, path, fid_plan = fidelity.check_plan(setup, path, process, res)
    if (not res.ok and res.failure is not None and res.failure.reason == "tolerance"
            and str(res.failure.constraint).startswith("between_poses")
            and isinstance(options, AutoOptions) and res.planner != "optimal"
            and process is not None):
        # auto: a stage whose motion leaves the path between the poses has not planned it;
        # hand on to the optimal stage (its deviations change smoothly from pose to pose)
        first = res
        res = plan(setup0, options.optimal)
        res, path, fid_plan = fidelity.check_plan(setup0, path0, process, res)
        res.report["auto"] = [
            *first.report.get("auto", []),
            {"planner": first.planner, "ok": False, "outcome": "between_poses",
             "failure": None if first.failure is None else first.failure.to_dict()},
            {"planner": "optimal", "ok": res.ok, "outcome": "planned" if res.ok else "failed",
             "failure": None if res.failure is None else res.failure.to_dict()}]
        fid_plan["auto_handed_on_from"] = first.planner
    if len(path) != n_input:
        setup = setup.with_path(path)  # the densified path: later stages see its rows
    timings["fidelity_s"] = time.perf_counter() - t1
    robot = setup.robot
    summary: dict[str, Any] = {
        "program": spec.name,
        "robot": robot.name,
        "planner": res.planner,
        "poses": n_input,
        "segments": len(path.segments),
        "plan_ok": res.ok,
        "plan_hash": digest,
        "cellsvc_version": __version__,
        "seed": spec.seed,
    }
    if job_id:
        summary["job_id"] = job_id
    if fid_plan:
        summary["fidelity"] = {"plan": fid_plan}
    files: dict[str, bytes] = {}
    traj = None
    contact_images: list[tuple[str, bytes]] = []
    if res.ok:
        # 3. time
        say(0.6, "time parametrisation")
        t2 = time.perf_counter()
        traj = time_parametrize(setup, res, TimingOptions(mode=spec.timing.mode))

        def retime(r: Any, p: ManufacturingPath, tol: float | None) -> Any:
            return time_parametrize(setup.with_path(p), r,
                                    TimingOptions(mode=spec.timing.mode, tolerance=tol))

        traj, res, path2, fid_rep, fid_traj = fidelity.check_trajectory(
            setup, path, process, traj, res, retime)
        if path2 is not path:
            path, setup = path2, setup.with_path(path2)
        summary.setdefault("fidelity", {})["trajectory"] = fid_traj
        timings["timing_s"] = time.perf_counter() - t2
        if not fid_rep.ok:
            res.ok = False
            res.failure = fid_rep.failure()
            summary["plan_ok"] = False
    if res.ok and traj is not None:
        summary["cycle_time_s"] = round(traj.duration, 3)
        for k in ("speed_not_held", "utilisation"):
            if k in traj.report:
                summary[k] = traj.report[k]
        if "torque" in traj.report:  # issue 27: RNEA-verified torque use per joint
            summary["torque_peak_use"] = [round(u, 4) for u in traj.report["torque"]["peak_use"]]
        # issue 27: a contact process presses on the part (commanded path offset by f_d/k)
        contact_opts: dict[str, Any] = {}
        if process is not None and process.kind == "contact":
            from cellsvc.contact import plan_contact
            from cellsvc.reports.dynamics_plots import contact_force

            cplan = plan_contact(setup.with_path(path), traj, process, mesh=mesh)
            summary["contact"] = cplan.report
            contact_images.append(("Predicted contact force along the strokes",
                                   contact_force(cplan.figure_data())))
            contact_opts = {"contact": cplan}
        # 4. post-process
        say(0.8, "post-processing " + ", ".join(spec.targets))
        t3 = time.perf_counter()
        from postprocessors import render_with_report

        for target in spec.targets:
            out, rep = render_with_report(target, traj, cell=spec.cell, name=spec.name,
                                          job_id=job_id or "", plan_hash=digest,
                                          controller=setup.controller, **contact_opts,
                                          **spec.target_options.get(target, {}))
            for fname, text in out.items():
                files[fname] = text.encode() if isinstance(text, str) else text
            # what the controller model says the cabinet does with the program
            if rep.get("controller"):
                summary.setdefault("controller", {})[target] = rep["controller"]
        timings["postprocess_s"] = time.perf_counter() - t3
    elif res.failure is not None:
        summary["failure"] = res.failure.to_dict()
    if res.deviations is not None and np.size(res.deviations):
        d = np.abs(np.asarray(res.deviations))
        summary["max_position_deviation_mm"] = round(float(d[:, :3].max()) * 1e3, 4)
        summary["max_orientation_deviation_deg"] = round(float(np.degrees(d[:, 3:].max())), 4)
    if res.clearance is not None and np.size(res.clearance):
        summary["min_clearance_mm"] = round(float(np.min(res.clearance)) * 1e3, 2)
    # the limits the planner used: the setup's, tightened by the planner's q_min/q_max
    # (on the path as planned: the fidelity check may have densified it)
    limited = (setup if setup.path is path else setup.with_path(path)).with_joint_limits(
        getattr(options, "q_min", None), getattr(options, "q_max", None))
    if res.ok:
        # One definition everywhere (report, plan JSON, summary): 1 - max|q_bar| of (3.66).
        from cellsvc.planning.solutions import joint_margin

        summary["min_joint_margin"] = round(float(joint_margin(res.q, limited.q_min,
                                                               limited.q_max).min()), 4)
        if res.deviations is not None and np.size(res.deviations):
            from cellsvc.viewer import tolerance_use

            _, use = tolerance_use(np.asarray(res.deviations, dtype=float), process, path)
            summary["max_tolerance_use"] = round(float(use.max()), 4)
    if traj is not None:
        split = {"process": 0.0, "air": 0.0}
        for s in traj.segments:
            dt = float(traj.t[min(s.stop, len(traj.t) - 1)] - traj.t[s.start])
            split["process" if s.kind == "process" else "air"] += dt
        summary["cycle_time_split_s"] = {k: round(v, 3) for k, v in split.items()}
    images: list[tuple[str, bytes]] = list(contact_images)
    if spec.feasibility_map:
        say(0.9, "feasibility map")
        t4 = time.perf_counter()
        images.append(("Feasibility map: pose x rotation about the tool axis",
                       _feasibility_png(setup, res)))
        timings["feasibility_map_s"] = time.perf_counter() - t4
    summary["timings_s"] = {k: round(v, 4) for k, v in timings.items()}
    say(0.95, "report")
    limits = (traj.report.get("limits") or {}) if traj is not None else {}
    report = build_report(title=f"cellsvc plan {spec.name}", summary=summary, plan=res,
                          traj=traj, files=sorted(files), setup=limited,
                          v_max=np.asarray(limits.get("v_max", robot.v_max)),
                          a_max=np.asarray(limits.get("a_max", robot.a_max)),
                          extra_images=images, process=process, mesh=mesh)
    files[f"{spec.name}_report.html"] = report.encode()
    files[f"{spec.name}_plan.json"] = json.dumps(
        {"summary": summary, "plan": res.to_dict(), "path_report": path.report},
        default=_json_default).encode()
    return PipelineOutput(ok=res.ok, files=files, summary=summary, plan=res, trajectory=traj,
                          path=path)


def _feasibility_png(setup: Any, res: Any) -> bytes:
    from cellsvc.planning.feasibility import feasibility_map

    fm = feasibility_map(setup, axis="rz", max_poses=60, plan=res)
    return fm.to_png()


def _json_default(o: Any) -> Any:
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, np.generic):
        return o.item()
    return str(o)

"""The calibrated rerun's commissioning figures: the misplacement robustness of the
original program around the CAD pose ("before"), of the same unchanged program against the
measured cell ("unchanged, measured part": does it still hold, with what margin), and of
the program re-planned on the measured cell ("after"); plus the calibration section
(residuals, verdict, conditioning, the robustness table and plot) as an HTML artifact.

The original program is reproduced from its snapshot (a rerun is deterministic: same plan
hash), so its path (with any poses the fidelity repair inserted) and joint rows are exact.
"""

from __future__ import annotations

from typing import Any


def _robustness(spec: Any, out: Any) -> dict[str, Any]:
    from cellsvc.calibration.robustness import misplacement_robustness
    from cellsvc.planning.setup import resolve_process

    if not out.ok or out.plan is None or out.path is None:
        return {"baseline_ok": False, "baseline_reason": "no plan", "limits": [],
                "sentence": "no plan to analyse"}
    rep = misplacement_robustness(spec.cell, out.path, resolve_process(spec.process),
                                  out.plan.q)
    return rep.to_dict()


def commissioning(ctx: Any, snap: dict[str, Any], measured_cell: dict[str, Any],
                  new_out: Any, calibration: dict[str, Any]) -> dict[str, Any]:
    """Robustness before / unchanged against the measured part / after, and the HTML
    section stored as ``<name>_calibration.html``; returns the figures."""
    from cellsvc.calibration.report import calibration_page
    from cellsvc.model import Cell
    from cellsvc.pipeline import PipelineSpec, run_pipeline

    orig_spec = PipelineSpec.model_validate(snap["inputs"]).model_copy(
        update={"feasibility_map": False})
    ctx.progress(0.8, "reproducing the original program")
    orig_out = run_pipeline(orig_spec, get_artifact=ctx.get_artifact)
    new_spec = orig_spec.model_copy(update={"cell": Cell.model_validate(measured_cell)})
    ctx.progress(0.9, "misplacement robustness")
    tables = {"before (CAD pose)": _robustness(orig_spec, orig_out),
              "unchanged program, measured part": _robustness(new_spec, orig_out),
              "after re-planning": _robustness(new_spec, new_out)}
    page = calibration_page(f"cellsvc commissioning in the cell: {orig_spec.name}",
                            calibration.get("result"), tables)
    name = f"{orig_spec.name}_calibration.html"
    sha = ctx.put_artifact(page.encode(), name=name, content_type="text/html; charset=utf-8")
    return {"robustness": tables, "artifact": {"name": name, "path": name, "sha256": sha,
                                               "content_type": "text/html; charset=utf-8",
                                               "bytes": len(page.encode())}}

"""A calibration result applied to a cell body (a new cell version is the service's job):
TCP -> ``tool.tcp`` (H_E_T); BASE -> ``workpiece_pose`` = H_W_B H_B_Base (the measured
fixture frame is the workpiece frame, as KUKA's BASE_DATA); registration ->
``workpiece_pose`` (H_W_P)."""

from __future__ import annotations

from typing import Any

import numpy as np

from cellsvc.calibration.results import CalibrationResult
from cellsvc.errors import InvalidInput
from cellsvc.kinematics.cell import tool_on_flange
from cellsvc.model import Cell


def applied_cell(cell: Cell | dict[str, Any], result: CalibrationResult) -> Cell:
    """The cell with the measured frame in place of the nominal one."""
    c = cell if isinstance(cell, Cell) else Cell.model_validate(cell)
    if not tool_on_flange(c):
        raise InvalidInput("applying a measured frame is implemented for a tool on the "
                           "flange", field="cell")
    H = np.asarray(result.H, float)
    if result.kind in ("tcp", "tcp_abc"):
        return c.model_copy(update={"tool": c.tool.model_copy(update={"tcp": H})})
    if result.kind in ("base", "base_lsq"):
        return c.model_copy(update={"workpiece_pose": np.asarray(c.base, float) @ H})
    if result.kind == "registration":
        return c.model_copy(update={"workpiece_pose": H})
    raise InvalidInput(f"result kind {result.kind!r} cannot be applied", field="kind")


def cell_changes(before: Cell, after: Cell) -> dict[str, Any]:
    """What applying changed, in KUKA units (for the audit event and the report)."""
    from cellsvc.units import matrix_to_kuka_frame

    out: dict[str, Any] = {}
    for name, a, b in (("tool.tcp", before.tool.tcp, after.tool.tcp),
                       ("workpiece_pose", before.workpiece_pose, after.workpiece_pose)):
        if not np.allclose(np.asarray(a, float), np.asarray(b, float), atol=1e-12):
            out[name] = {"before": list(matrix_to_kuka_frame(a)),
                         "after": list(matrix_to_kuka_frame(b))}
    return out

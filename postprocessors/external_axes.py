"""External axes in the posts (issue 26): which model columns are E1..Em, the checks a
program with external axes needs, and the machine data it assumes (a comment block).

The trajectory's joints are [q (robot, n), e (external, m)] in the order of
``cell.external_axes``; the controller's E-axis k is the axis whose ``controller_name`` is
``Ek`` (values in mm for linear axes, deg for rotary ones, times ``controller_sign`` plus
``controller_offset``: :meth:`cellsvc.kinematics.external.ExternalChain.to_controller`).
KRL programs are written as E6AXIS joint targets (SPTP/PTP); Cartesian KRL motions with
external axes (E6POS relative to a $BASE coupled to the external kinematic) are refused.
"""

from __future__ import annotations

from typing import Any

from cellsvc.errors import InvalidInput
from cellsvc.model.cell import Cell

__all__ = ["check_external_motion", "external_columns", "machine_data"]


def external_columns(cell: Cell, n_robot: int) -> list[int] | None:
    """Model joint indices of E1..Em (None without external axes). The controller names
    must be E1..Em without gaps (the program indexes $VEL_EXTAX[k] / $ACC_EXTAX[k])."""
    axes = cell.external_axes
    if not axes:
        return None
    names = [a.controller_name for a in axes]
    want = [f"E{i + 1}" for i in range(len(axes))]
    if sorted(names, key=lambda s: int(s[1:])) != want:
        i = next(i for i, a in enumerate(axes) if a.controller_name not in want)
        raise InvalidInput(f"cell.external_axes[{i}].controller_name: the program writes "
                           f"E1..E{len(axes)} without gaps; got {names}",
                           field=f"cell.external_axes[{i}].controller_name")
    order = sorted(range(len(axes)), key=lambda i: int(names[i][1:]))
    return [n_robot + i for i in order]


def check_external_motion(cell: Cell, motion: str) -> None:
    """Cartesian KRL motions with external axes are not written (yet): refused."""
    if cell.external_axes and motion in ("slin", "lin"):
        raise InvalidInput(f"options.motion: {motion!r} with external axes needs a $BASE "
                           "coupled to the external kinematic; this version writes E6AXIS "
                           "joint targets (motion 'sptp' or 'ptp')", field="options.motion")


def machine_data(cell: Cell) -> tuple[tuple[str, str], ...]:
    """The machine data a program with external axes assumes, as header (key, value)
    pairs: $EX_AX_NUM, each axis's name, type, unit, sign/offset, limits and speed, and the
    kinematic coupling it implies ($ERSYSROOT for a track under the robot, $ET1_... for a
    turntable carrying the part)."""
    axes = cell.external_axes
    if not axes:
        return ()
    out: list[tuple[str, str]] = [
        ("external axes", f"$EX_AX_NUM={len(axes)}  written as E6AXIS joint targets; the "
                          "controller's machine data must match")]
    ets = 0
    for a in sorted(axes, key=lambda x: int(x.controller_name[1:])):
        lin = a.type == "linear"
        unit, k = ("mm", 1000.0) if lin else ("deg", 57.29577951308232)
        lo, hi = sorted((a.controller_sign * a.limits[0] * k + a.controller_offset,
                         a.controller_sign * a.limits[1] * k + a.controller_offset))
        if a.carries == "robot":
            coupling = ("robot on the axis: $ERSYSROOT / $ROBROOT coupled (KL track)" if lin
                        else "robot on a rotary axis: $ROBROOT coupled")
        else:
            ets += 1
            coupling = (f"part on the axis: external kinematic $ET{ets}_NAME[] "
                        f"\"{a.name[:20]}\", $ET{ets}_AX ({a.controller_name}), "
                        f"$ET{ets}_TA1KR / $ET{ets}_TFLA3 measured (base coupled to the "
                        "table: not used by this program)")
        out.append((f"{a.controller_name}", f"{a.name}  {a.type} {unit}  sign "
                    f"{a.controller_sign:+d} offset {a.controller_offset:g} {unit}  limits "
                    f"[{lo:.1f}, {hi:.1f}] {unit}  v_max {a.v_max * k:.1f} {unit}/s  "
                    f"{coupling}"))
    return tuple((key, val.replace(";", ",")) for key, val in out)


def external_options(cell: Cell, n_robot: int, given: Any) -> Any:
    """``options.external_joints`` for a cell with external axes: the given value if any,
    else the columns of E1..Em."""
    if given is not None:
        return given
    return external_columns(cell, n_robot)

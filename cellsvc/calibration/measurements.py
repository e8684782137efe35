"""Measurement files: CSV of flange poses as E6POS (X, Y, Z mm, A, B, C deg; KUKA Z-Y-X)
or joint values (A1..An deg), one measurement per row, and the one entry point the CLI and
the API call (:func:`calibrate`).

Header row required (case-insensitive). Pose columns: ``X,Y,Z,A,B,C`` (E6POS's S, T, E1..E6
are ignored) or ``A1..An``. Optional columns: ``label`` (names the row in verdicts),
``role`` (origin | x | xy, BASE least squares), ``NX,NY,NZ`` (mm, nominal coordinates of
the point in the BASE frame). Bad input is an :class:`~cellsvc.errors.InvalidInput`
naming the file, the row (file line number, the header is row 1) and the column.

E6POS rows are the flange in the robot base (``$TOOL``/``$BASE`` = NULLFRAME, as the KRC
displays them with no tool selected) unless ``frame="tcp"``: then the TCP in the robot base
(tool active), and the TCP offset is not applied again.
"""

from __future__ import annotations

import csv
import io
import math
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np

from cellsvc.calibration.results import DEFAULT_THRESHOLD, CalibrationResult, FloatArray
from cellsvc.errors import InvalidInput
from cellsvc.units import MM, kuka_frame_to_matrix

MAX_ROWS = 10_000
MAX_COORD_MM = 1e5  # 100 m: any cell coordinate beyond is a unit or typing error
POSE_COLS = ("x", "y", "z", "a", "b", "c")
IGNORED = {"s", "t", "e1", "e2", "e3", "e4", "e5", "e6"}


@dataclass
class Measurements:
    kind: Literal["e6pos", "joints"]
    H: FloatArray                  # (n, 4, 4): flange (or TCP) poses in the robot base, m
    labels: list[str]
    rows: list[int]                # file line of each measurement
    roles: list[str] | None = None
    nominal: FloatArray | None = None   # (n, 3) m
    frame: Literal["flange", "tcp"] = "flange"

    def points_B(self, H_E_T: Any = None) -> FloatArray:
        """Touched points in the robot base: the TCP of every row (m)."""
        if self.frame == "tcp" or H_E_T is None:
            return self.H[:, :3, 3].copy()
        t = np.asarray(H_E_T, float)
        return np.einsum("nij,j->ni", self.H, t[:, 3])[:, :3]


def _num(v: str, name: str, row: int, col: str) -> float:
    try:
        x = float(v)
    except ValueError:
        raise InvalidInput(f"{name}: row {row}, column {col}: {v[:40]!r} is not a number",
                           field=f"{name}.row{row}.{col}",
                           details={"row": row, "column": col}) from None
    if not math.isfinite(x):
        raise InvalidInput(f"{name}: row {row}, column {col}: not finite",
                           field=f"{name}.row{row}.{col}", details={"row": row, "column": col})
    return x


def _header(fields: list[str], name: str, dof: int | None) -> tuple[str, list[str]]:
    low = [f.strip().lower() for f in fields]
    if all(c in low for c in POSE_COLS):
        return "e6pos", low
    joints = [f"a{i}" for i in range(1, (dof or 6) + 1)]
    if all(c in low for c in joints):
        return "joints", low
    raise InvalidInput(f"{name}: row 1 must be a header naming X,Y,Z,A,B,C (E6POS) or "
                       f"{','.join(j.upper() for j in joints)} (joint values, deg); got "
                       f"{','.join(fields)[:80]!r}", field=f"{name}.row1",
                       details={"row": 1})


def parse_measurements(text: str | bytes, *, robot: Any = None, name: str = "file",
                       frame: Literal["flange", "tcp"] = "flange") -> Measurements:
    """Parse a measurement CSV; joint rows need ``robot`` (a RobotModel) for the FK."""
    if isinstance(text, bytes):
        try:
            text = text.decode("utf-8-sig")
        except UnicodeDecodeError:
            raise InvalidInput(f"{name}: not UTF-8 text", field=name) from None
    rows = [r for r in csv.reader(io.StringIO(text.lstrip("\ufeff")))]
    if not rows or not any(c.strip() for c in rows[0]):
        raise InvalidInput(f"{name}: empty file", field=name)
    dof = int(robot.dof) if robot is not None else None
    kind, cols = _header(rows[0], name, dof)
    if kind == "joints" and robot is None:
        raise InvalidInput(f"{name}: joint values need the robot (name a robot or a cell)",
                           field="robot")
    unknown = [c for c in cols if c and c not in (*POSE_COLS, *IGNORED, "label", "role",
                                                 "nx", "ny", "nz")
               and not (c.startswith("a") and c[1:].isdigit())]
    if unknown:
        raise InvalidInput(f"{name}: row 1: unknown column {unknown[0]!r}",
                           field=f"{name}.row1", details={"row": 1, "column": unknown[0]})
    data = [(i + 1, r) for i, r in enumerate(rows) if i > 0 and any(c.strip() for c in r)]
    if len(data) > MAX_ROWS:
        raise InvalidInput(f"{name}: more than {MAX_ROWS} rows", field=name)
    idx = {c: k for k, c in enumerate(cols)}
    H, labels, lines, roles, nominal = [], [], [], [], []
    for line, r in data:
        if len(r) != len(cols):
            raise InvalidInput(f"{name}: row {line} has {len(r)} fields, the header "
                               f"{len(cols)}", field=f"{name}.row{line}", details={"row": line})
        get = {c: r[k].strip() for c, k in idx.items()}
        if kind == "e6pos":
            v = [_num(get[c], name, line, c.upper()) for c in POSE_COLS]
            for c, x in zip("XYZ", v[:3], strict=True):
                if abs(x) > MAX_COORD_MM:
                    raise InvalidInput(f"{name}: row {line}, column {c}: {x:g} mm is beyond "
                                       "±100 m", field=f"{name}.row{line}.{c}",
                                       details={"row": line, "column": c})
            for c, x in zip("ABC", v[3:], strict=True):
                if abs(x) > 360.0:
                    raise InvalidInput(f"{name}: row {line}, column {c}: {x} deg is beyond "
                                       "±360 (radians given?)", field=f"{name}.row{line}.{c}",
                                       details={"row": line, "column": c})
            H.append(kuka_frame_to_matrix(v))
        else:
            H.append(_joint_pose(robot, get, name, line))
        labels.append(get.get("label") or f"row {line}")
        lines.append(line)
        roles.append(get.get("role", "").lower())
        if "nx" in idx:
            nom = [_num(get[c], name, line, c.upper()) for c in ("nx", "ny", "nz")]
            if max(abs(x) for x in nom) > MAX_COORD_MM:
                raise InvalidInput(f"{name}: row {line}: nominal coordinates beyond ±100 m",
                                   field=f"{name}.row{line}.NX", details={"row": line})
            nominal.append([x * MM for x in nom])
    if not H:
        raise InvalidInput(f"{name}: no measurement rows", field=name)
    return Measurements(kind, np.array(H), labels, lines,
                        roles if "role" in idx else None,
                        np.array(nominal) if nominal else None, frame)


def _joint_pose(robot: Any, get: dict[str, str], name: str, line: int) -> FloatArray:
    a = np.array([_num(get[f"a{i}"], name, line, f"A{i}") for i in range(1, robot.dof + 1)])
    q = np.asarray(robot.from_controller(a), float)
    lo, hi = np.asarray(robot.q_min), np.asarray(robot.q_max)
    bad = np.flatnonzero((q < lo - 1e-9) | (q > hi + 1e-9))
    if bad.size:
        j = int(bad[0])
        raise InvalidInput(f"{name}: row {line}, column A{j + 1}: {a[j]:.3f} deg is outside "
                           f"the axis range [{np.degrees(lo[j]):.1f}, {np.degrees(hi[j]):.1f}]",
                           field=f"{name}.row{line}.A{j + 1}",
                           details={"row": line, "column": f"A{j + 1}"})
    return np.asarray(robot.fk(q), float)


def measuring_robot(cell: Any = None, name: str | None = None) -> Any:
    """The robot model whose FK turns joint rows into flange poses: ``name``, else the
    cell's robot (through the cell's frame chain, compiled where kinematics is compiled)."""
    from cellsvc.model import Cell
    from cellsvc.planning.setup import cell_kinematics

    if name is None and cell is None:
        return None
    c = cell if name is None else Cell(robot=name)
    return cell_kinematics(c)[0].robot


# ------------------------------------------------------------------------------ entry point
def calibrate(method: str, m: Measurements, *, tcp: Any = None, abc: Measurements | None = None,
              mesh: Any = None, H_W_B: Any = None, H_W_P_guess: Any = None,
              threshold: float = DEFAULT_THRESHOLD) -> CalibrationResult:
    """One calibration from parsed measurements: ``tcp`` (4-point, then ABC 2-point from
    ``abc`` if given), ``base`` (3 rows without roles/nominal: 3-point; else least
    squares), ``register`` (touched points on ``mesh`` in P from the CAD pose
    ``H_W_P_guess``; ``H_W_B`` maps the robot base to W). ``tcp``: H_E_T used to turn
    flange poses into touched points (base, register)."""
    from cellsvc.calibration import frames, registration

    if method == "tcp":
        res = frames.tcp_4point(m.H, threshold=threshold, labels=m.labels)
        if abc is not None:
            r2 = frames.tcp_abc_2point(abc.H, res.H[:3, 3], threshold=threshold)
            r2.residuals, r2.verdict = res.residuals, res.verdict
            r2.extra = {**res.extra, "abc": r2.conditioning.to_dict()}
            r2.conditioning = res.conditioning
            r2.kind = "tcp"
            return r2
        return res
    pts = m.points_B(tcp)
    if method == "base":
        if m.nominal is not None:
            return frames.base_least_squares(pts, nominal=m.nominal, threshold=threshold,
                                             labels=m.labels)
        if m.roles is not None and any(m.roles):
            return frames.base_least_squares(pts, roles=m.roles, threshold=threshold,
                                             labels=m.labels)
        return frames.base_3point(pts, threshold=threshold)
    if method == "register":
        if mesh is None:
            raise InvalidInput("register: the workpiece mesh is needed", field="workpiece")
        HWB = np.eye(4) if H_W_B is None else np.asarray(H_W_B, float)
        pts_W = pts @ HWB[:3, :3].T + HWB[:3, 3]
        guess = np.eye(4) if H_W_P_guess is None else H_W_P_guess
        return registration.register_part(
            pts_W, mesh, guess, registration.RegistrationOptions(threshold=threshold),
            labels=m.labels)
    raise InvalidInput(f"method {method!r}: one of tcp, base, register", field="method")

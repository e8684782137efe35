"""``cellsvc calibrate tcp|base|register``: calibration from measurement CSV files, offline
(no server): prints the result (frame in KUKA units, residuals, verdict, conditioning) as
JSON; ``--write`` stores the cell with the measured frame applied. Exit 0 when the verdict
is ok, 1 when it is not, 2 on bad input (one line naming the file, row and column)."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

import numpy as np

from cellsvc.errors import InvalidInput


def _robot(args: argparse.Namespace, cell: Any) -> Any:
    from cellsvc.calibration.measurements import measuring_robot

    return measuring_robot(cell, args.robot)


def _read(path: str, field: str) -> bytes:
    p = Path(path)
    if not p.is_file():
        raise InvalidInput(f"{field} file {path!r} does not exist", field=field)
    return p.read_bytes()


def cmd_calibrate(args: argparse.Namespace) -> int:
    from cellsvc.calibration.apply import applied_cell, cell_changes
    from cellsvc.calibration.measurements import calibrate, parse_measurements
    from cellsvc.cli_workflow import read_cell
    from cellsvc.model import Cell
    from cellsvc.units import MM, kuka_frame_to_matrix

    cell = Cell.model_validate(read_cell(args.cell)) if args.cell else None
    robot = _robot(args, cell)
    m = parse_measurements(_read(args.file, "file"), robot=robot, name=Path(args.file).name,
                           frame=args.frame)
    abc = (parse_measurements(_read(args.abc, "abc"), robot=robot, name=Path(args.abc).name)
           if getattr(args, "abc", None) else None)
    tcp = (kuka_frame_to_matrix([float(x) for x in args.tcp.split(",")]) if args.tcp
           else (np.asarray(cell.tool.tcp, float) if cell is not None else None))
    mesh = None
    if args.method == "register":
        from cellsvc.geometry import load_mesh

        if not args.mesh:
            raise InvalidInput("register needs --mesh", field="mesh")
        mesh = load_mesh(args.mesh, units=args.units)
    if args.method in ("base", "register") and tcp is None and args.frame == "flange":
        raise InvalidInput("flange poses need the TCP: --tcp X,Y,Z,A,B,C or --cell",
                           field="tcp")
    res = calibrate(args.method, m, tcp=tcp, abc=abc, mesh=mesh,
                    H_W_B=None if cell is None else cell.base,
                    H_W_P_guess=None if cell is None else cell.workpiece_pose,
                    threshold=args.threshold_mm * MM)
    out: dict[str, Any] = {"result": res.to_dict()}
    if args.write:
        if cell is None:
            raise InvalidInput("--write needs --cell", field="cell")
        new = applied_cell(cell, res)
        out["cell_changes"] = cell_changes(cell, new)
        Path(args.write).write_text(json.dumps(new.model_dump(mode="json"), indent=1))
    print(json.dumps(out, indent=1))
    if not res.verdict.ok:
        print(f"cellsvc: verdict: {res.verdict.message}", file=sys.stderr)
    return 0 if res.verdict.ok else 1


def register(sub: Any) -> None:
    from cellsvc.cli_workflow import _guard

    sp = sub.add_parser("calibrate", help="TCP / BASE / part pose from measurement CSV files")
    csub = sp.add_subparsers(dest="method", required=True)
    for name, hlp in (("tcp", "TCP by the 4-point method (+ ABC 2-point with --abc)"),
                      ("base", "BASE by 3 points, or least squares (role / NX,NY,NZ columns)"),
                      ("register", "the part's pose from touched points on its mesh")):
        s = csub.add_parser(name, help=hlp)
        s.add_argument("file", help="CSV: X,Y,Z,A,B,C (mm/deg) or A1..An (deg) per row")
        s.add_argument("--cell", help="cell file (robot, tool TCP, base, CAD workpiece pose)")
        s.add_argument("--robot", help="robot name for joint-value rows (default: the cell's)")
        s.add_argument("--frame", choices=("flange", "tcp"), default="flange",
                       help="E6POS rows are the flange (no tool active) or the TCP")
        s.add_argument("--tcp", help="TCP X,Y,Z,A,B,C (mm/deg) instead of the cell's")
        s.add_argument("--threshold-mm", type=float, default=0.5,
                       help="verdict limit on the worst residual (mm)")
        s.add_argument("--write", help="write the cell with the measured frame applied")
        if name == "tcp":
            s.add_argument("--abc", help="CSV of the 3 poses of the ABC 2-point method")
        if name == "register":
            s.add_argument("--mesh", help="the part's mesh (STL/OBJ/PLY/STEP)")
            s.add_argument("--units", default="mm", help="units of the mesh file")
        s.set_defaults(fn=_guard(cmd_calibrate))

"""KUKA KRL (KRC4, KSS 8.x): a ``.src`` + ``.dat`` pair per module.

Program layout (main module ``NAME``; sub-modules ``NAME_001``... when the motion lines exceed
``lines_per_file``)::

    &ACCESS RVP / &REL 1
    DEF NAME( )
      ;FOLD PROVENANCE   generator, job id, plan hash, robot, tool/base frames, thinning
      ;FOLD INI          BAS(#INITMOV,0), $BWDSTART=FALSE, default speeds/accelerations, $APO
      ;FOLD TOOL_BASE    $TOOL/$BASE from TOOL_DATA[n]/BASE_DATA[n] or explicit frames
      SPTP XPHOME        exact stop, home speed
      SPTP XPSTART       first knot of the trajectory, exact stop, home speed
      ;FOLD SEG i KIND   one fold per trajectory segment: approach, process..., retract
        SPTP XP1 WITH $VEL_AXIS[1] = SVEL_JOINT(37.0) C_SPL      (timed moves)
      NAME_001( )        (or calls of the sub-modules)
      SPTP XPHOME
    END

Motion modes (option ``motion``): ``"sptp"`` (default, KSS 8 spline PTP, E6AXIS points, C_SPL,
speed per move ``WITH $VEL_AXIS[1] = SVEL_JOINT(pct)``); ``"ptp"`` (classic PTP ... C_PTP with
``$VEL_AXIS[i]``/``$VEL_EXTAX[i]`` assignments for older KSS); ``"slin"`` / ``"lin"`` (Cartesian
E6POS of the TCP in the workpiece frame with the S/T bits of the planned joint solution,
``$VEL.CP`` in m/s). Joint-speed percentages are integers by default (``speed_decimals=0``:
KSS shows and stores them as whole percent); :func:`postprocessors._common.quantise_speeds`
diffuses the rounding error so the total time still matches the plan.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from cellsvc.errors import InvalidInput
from cellsvc.model.cell import Cell
from cellsvc.timing.trajectory import TimedTrajectory
from cellsvc.transforms import inv
from cellsvc.units import matrix_to_kuka_frame, rad_to_deg
from postprocessors import krl_check
from postprocessors._common import (
    KRL_RESERVED,
    Move,
    Wait,
    build_program,
    controller_data,
    fixed,
    provenance,
    safe_comment,
    sanitize_identifier,
    tcp_kinematics,
)

MAX_NAME = 24
MOTIONS = ("sptp", "ptp", "slin", "lin")
HEADER = ["&ACCESS RVP", "&REL 1"]


def krl_name(name: str) -> str:
    return sanitize_identifier(name, max_len=MAX_NAME, reserved=KRL_RESERVED,
                               upper_reserved=True)


def frame_literal(H: np.ndarray) -> str:
    x, y, z, a, b, c = matrix_to_kuka_frame(H)
    return (f"{{X {fixed(x, 3)},Y {fixed(y, 3)},Z {fixed(z, 3)},"
            f"A {fixed(a, 4)},B {fixed(b, 4)},C {fixed(c, 4)}}}")


# --------------------------------------------------------------------------- S/T bits


def _circumcenter(a: np.ndarray, b: np.ndarray, c: np.ndarray) -> np.ndarray:
    ab, ac = b - a, c - a
    n = np.cross(ab, ac)
    den = 2.0 * float(n @ n)
    if den < 1e-18:
        raise InvalidInput("degenerate robot geometry for S/T bits", field="cell.robot")
    return a + (np.cross(n, ab) * float(ac @ ac) + np.cross(ac, n) * float(ab @ ab)) / den


class StatusTurn:
    """KUKA Status/Turn bits of a joint solution of a 6-axis robot with a spherical wrist.

    Turn: bit i set when axis A(i+1) < 0. Status: bit 0 set when the wrist point lies behind
    the A1 axis in the A1 coordinate system (overhead area); bit 1 set when A3 >= phi, the A3
    angle at which the wrist point lies on the extension of the A2-A3 link (stretched arm);
    bit 2 set when A5 <= 0. The wrist point, the A1/A2 axes and phi are found numerically from
    the robot's FK (flange x along the flange normal), so any KR-type robot works.
    """

    def __init__(self, robot: Any) -> None:
        if robot.dof < 6:
            raise InvalidInput("S/T bits need a 6-axis robot", field="cell.robot")
        self.robot = robot
        q0 = np.clip(np.zeros(robot.dof), robot.q_min, robot.q_max)
        d = 0.2
        qa = q0.copy()
        qa[4] = q0[4] + d
        pa, pb = robot.fk(q0)[:3, 3], robot.fk(qa)[:3, 3]
        self.L = float(np.linalg.norm(pa - pb) / (2 * math.sin(d / 2)))
        wc = [self.wrist(self._set(q0, 0, v)) for v in (0.0, 0.5, 1.0)]
        self.c1 = _circumcenter(*wc)  # a point on the A1 axis
        self.z1 = np.cross(wc[1] - wc[0], wc[2] - wc[0])
        self.z1 /= np.linalg.norm(self.z1)
        w2 = [self.wrist(self._set(q0, 1, v)) for v in (-0.3, 0.0, 0.3)]
        c2 = _circumcenter(*w2)  # a point on the A2 axis at A1 = q0[0]
        f = c2 - self.c1
        f -= (f @ self.z1) * self.z1
        if np.linalg.norm(f) < 1e-6:
            raise InvalidInput("robot has no A1-A2 offset; S bit 0 undefined here",
                               field="cell.robot")
        self.f0 = f / np.linalg.norm(f)
        self.q0 = q0
        self.c2_0 = c2
        # dist^2(wrist, A2 axis) = a + b cos(q3) + c sin(q3): fit, max at q3 = atan2(c, b)
        vals = [0.0, 2 * math.pi / 3, 4 * math.pi / 3]
        r2 = [float(np.sum((self.wrist(self._set(q0, 2, v)) - c2) ** 2)) for v in vals]
        A = np.array([[1, math.cos(v), math.sin(v)] for v in vals])
        _, b, c = np.linalg.solve(A, np.array(r2))
        phi_model = math.atan2(c, b)
        qp = q0.copy()
        qp[2] = phi_model
        self.phi = float(np.asarray(robot.to_controller(qp)).reshape(-1)[2])
        # check the spherical-wrist assumption
        qt = q0.copy()
        qt[3:6] += (0.4, 0.3, 0.5)
        if np.linalg.norm(self.wrist(qt) - self.wrist(q0)) > 1e-6:
            raise InvalidInput("S/T bits need a spherical wrist", field="cell.robot")

    @staticmethod
    def _set(q: np.ndarray, j: int, v: float) -> np.ndarray:
        q = q.copy()
        q[j] = v
        return q

    def wrist(self, q: np.ndarray) -> np.ndarray:
        H = self.robot.fk(q)
        return H[:3, 3] - self.L * H[:3, 0]

    def __call__(self, q: np.ndarray) -> tuple[int, int]:
        a = np.asarray(self.robot.to_controller(q), float).reshape(-1)
        turn = sum(1 << i for i in range(6) if a[i] < 0)
        # wrist point in the A1 frame: evaluate with A1 at its reference value
        w = self.wrist(self._set(q, 0, float(self.q0[0])))
        x = float((w - self.c1) @ self.f0)
        s = 1 if x < 0 else 0
        if ((a[2] - self.phi + 180.0) % 360.0) - 180.0 >= 0.0:
            s |= 2
        if a[4] <= 0:
            s |= 4
        return s, turn


# --------------------------------------------------------------------------- writer


class _Module:
    """Lines of one .src/.dat pair being written."""

    def __init__(self, name: str) -> None:
        self.name = name
        self.src: list[str] = []
        self.dat: list[str] = []
        self.motion_lines = 0
        self.open_folds: list[str] = []


def _axis_format(names: list[str], ext_pad: bool) -> str:
    """printf template of an E6AXIS aggregate (fast path for large programs)."""
    parts = [f"{n} %.4f" for n in names]
    if ext_pad:
        have = {n for n in names if n.startswith("E")}
        parts += [f"E{i} 0.0" for i in range(1, 7) if f"E{i}" not in have]
    return "{" + ",".join(parts) + "}"


def _axis_literal(v: np.ndarray, names: list[str], ext_pad: bool) -> str:
    s = _axis_format(names, ext_pad) % tuple(v.tolist())
    return s.replace(" -0.0000", " 0.0000") if " -0.0000" in s else s


def render(traj: TimedTrajectory, *, cell: Cell, name: str = "PART_1",
           **options: Any) -> tuple[dict[str, str], dict[str, Any]]:
    """Render the KRL program; returns (files, report). See the module docstring."""
    opts = dict(options)
    motion = str(opts.pop("motion", "sptp")).lower()
    if motion not in MOTIONS:
        raise InvalidInput(f"motion must be one of {MOTIONS}", field="options.motion")
    lines_per_file = int(opts.pop("lines_per_file", 2000))
    if lines_per_file < 1:
        raise InvalidInput("lines_per_file must be >= 1", field="options.lines_per_file")
    approximate = bool(opts.pop("approximate", True))
    # $APO.CPTP is an INT percentage (of the maximum approximation distance), not mm
    apo_cptp = float(opts.pop("apo_cptp", 20))
    apo_cdis = float(opts.pop("apo_cdis", 1.0))
    if not (1 <= apo_cptp <= 100 and apo_cptp == int(apo_cptp)):
        raise InvalidInput("apo_cptp is a whole percentage (1..100)", field="options.apo_cptp")
    home_speed = float(opts.pop("home_speed", 20.0))
    acc_pct = float(opts.pop("acc_pct", 100.0))
    if not (0 < home_speed <= 100 and 0 < acc_pct <= 100):
        raise InvalidInput("home_speed and acc_pct are percentages (0..100]",
                           field="options.home_speed")
    speed_decimals = int(opts.pop("speed_decimals", 0))
    # PUBLIC is only needed when other programs import the main module's data; all our
    # points are module-local, so the default is a private DEFDAT.
    public = bool(opts.pop("public", False))
    max_bytes = int(opts.pop("max_program_bytes", 3_500_000))
    tool_index = opts.pop("tool_index", cell.tool.controller_index)
    base_index = opts.pop("base_index", cell.base_controller_index)
    prov = provenance(traj, cell, opts)

    data = controller_data(traj, cell, opts)
    prog = build_program(data, cell, opts, speed_decimals=speed_decimals,
                         speed_min=1.0 if speed_decimals == 0 else 10.0 ** -speed_decimals,
                         max_points_default=12_000)
    for k in list(opts):
        if k.startswith("_"):
            opts.pop(k)
    if opts:
        raise InvalidInput(f"unknown options for kuka_krl: {sorted(opts)}", field="options")

    main = krl_name(name)
    cart = motion in ("slin", "lin")
    ext_pad = data.robot_axes < len(data.axis_names)
    names = data.axis_names

    # Cartesian targets: TCP in the workpiece frame + S/T of the planned solution
    poses: list[str] = []
    if cart:
        ck = tcp_kinematics(data, cell)
        st = StatusTurn(data.robot)
        ext_names = names[data.robot_axes:]
        Hs = ck.tcp_in_workpiece_batch(data.q[prog.knots])
        for i, kn in enumerate(prog.knots.tolist()):
            H = Hs[i]
            s, t = st(data.q[kn])
            x, y, z, a, b, c = matrix_to_kuka_frame(H)
            ev = [f"{n} {fixed(v, 4)}" for n, v in
                  zip(ext_names, prog.points[i, data.robot_axes:].tolist(), strict=True)]
            poses.append("{" + ",".join(
                [f"X {fixed(x, 3)}", f"Y {fixed(y, 3)}", f"Z {fixed(z, 3)}",
                 f"A {fixed(a, 4)}", f"B {fixed(b, 4)}", f"C {fixed(c, 4)}", f"S {s}",
                 f"T {t}", *ev]) + "}")

    # ---------- motion body, split into modules
    def start_module(mod_name: str) -> _Module:
        return _Module(mod_name)

    def vel_lines(pct: float) -> list[str]:
        p = fixed(pct, max(speed_decimals, 0))
        out = [f"$VEL_AXIS[{i + 1}]={p}" for i in range(data.robot_axes)]
        out += [f"$VEL_EXTAX[{i + 1}]={p}" for i in range(len(names) - data.robot_axes)]
        return out

    pct_fmt = max(1, speed_decimals)
    modules: list[_Module] = []
    body: list[tuple[str, Any]] = []  # ("fold", text) / ("endfold",) / ("move", ...) / wait
    all_items = [(bi, it) for bi, b in enumerate(prog.blocks) for it in b.items]
    last_move = max((j for j, (_, it) in enumerate(all_items) if isinstance(it, Move)),
                    default=-1)
    for bi, b in enumerate(prog.blocks):
        # "SEG i KIND [name]": distinct from the untimed HOME/START folds of the main program
        label = f"SEG {bi} {b.kind.upper()}" + (f" {safe_comment(b.name)}" if b.name else "")
        body.append(("fold", label))
        for it in b.items:
            body.append(("item", it))
        body.append(("endfold", label))

    # exact stop before waits and at the very end; approximate elsewhere
    exact: set[int] = set()
    prev: Move | None = None
    for j, (_, it) in enumerate(all_items):
        if isinstance(it, Wait) and prev is not None:
            exact.add(id(prev))
        if isinstance(it, Move):
            prev = it
        if j == last_move and isinstance(it, Move):
            exact.add(id(it))

    n_motion = prog.n_moves
    split = n_motion > lines_per_file
    n_files = max(1, math.ceil(n_motion / lines_per_file)) if split else 0
    width = max(3, len(str(n_files)))
    sub_names = [f"{main[:MAX_NAME - width - 1]}_{k + 1:0{width}d}" for k in range(n_files)]

    cur_vel: list[float | None] = [None]

    def motion_lines(it: Move) -> list[str]:
        pn = f"XP{it.point}"
        ap = approximate and id(it) not in exact
        if motion == "sptp":
            w = f" WITH $VEL_AXIS[1] = SVEL_JOINT({fixed(it.pct, pct_fmt)})"
            return [f"SPTP {pn}{w}{' C_SPL' if ap else ''}"]
        if motion == "ptp":
            out = [] if cur_vel[0] == it.pct else vel_lines(it.pct)
            cur_vel[0] = it.pct
            return [*out, f"PTP {pn}{' C_PTP' if ap else ''}"]
        # Cartesian: TCP speed from the chord, m/s
        kn0, kn1 = prog.knots[it.point - 1], prog.knots[it.point]
        v = _tcp_speed(cell, data, int(kn0), int(kn1), it.t_plan)
        out = [] if cur_vel[0] == v else [f"$VEL.CP={fixed(v, 4)}"]
        cur_vel[0] = v
        kw = "SLIN" if motion == "slin" else "LIN"
        ap_kw = " C_SPL" if motion == "slin" else " C_DIS"
        return [*out, f"{kw} {pn}{ap_kw if ap else ''}"]

    afmt = _axis_format(names, ext_pad)
    plist = prog.points.tolist()

    def point_decl(i: int) -> str:
        if cart:
            return f"DECL E6POS XP{i}={poses[i]}"
        s = afmt % tuple(plist[i])
        if " -0.0000" in s:
            s = s.replace(" -0.0000", " 0.0000")
        return f"DECL E6AXIS XP{i}={s}"

    mains = _Module(main)
    target = mains
    if split:
        target = start_module(sub_names[0])
        modules.append(target)
    folds_open: list[str] = []
    for entry in body:
        kind = entry[0]
        if kind == "fold":
            target.src.append(f";FOLD {entry[1]}")
            folds_open.append(entry[1])
        elif kind == "endfold":
            target.src.append(";ENDFOLD")
            folds_open.pop()
        else:
            it = entry[1]
            if isinstance(it, Wait):
                target.src.append(f"WAIT SEC {fixed(it.seconds, 3)}")
                continue
            if split and target.motion_lines >= lines_per_file:
                for _ in folds_open:
                    target.src.append(";ENDFOLD")
                target = start_module(sub_names[len(modules)])
                modules.append(target)
                for f in folds_open:
                    target.src.append(f";FOLD {f} (cont.)")
            target.src.extend(motion_lines(it))
            target.dat.append(point_decl(it.point))
            target.motion_lines += 1

    # ---------- main module
    speed_mode = motion if motion in ("sptp", "ptp") else ("sptp" if motion == "slin"
                                                           else "ptp")

    def untimed(pt: str) -> list[str]:
        if speed_mode == "sptp":
            return [f"SPTP {pt} WITH $VEL_AXIS[1] = SVEL_JOINT({fixed(home_speed, pct_fmt)})"]
        return [*vel_lines(home_speed), f"PTP {pt}"]

    if base_index is not None:
        base_line = f"$BASE=BASE_DATA[{int(base_index)}]"
    else:
        base_line = f"$BASE={frame_literal(_base_frame(cell))}"
    if tool_index is not None:
        tool_line = f"$TOOL=TOOL_DATA[{int(tool_index)}]"
    else:
        tool_line = f"$TOOL={frame_literal(_tool_frame(cell))}"
    ipo = "#TCP" if cell.mounting == "stationary" else "#BASE"
    th = data.report["thinning"]
    acc_lines: list[str] = []
    if speed_mode == "ptp":  # classic motions read $ACC_AXIS/$ACC_EXTAX directly
        a = fixed(acc_pct, 0)
        acc_lines = [f"$ACC_AXIS[{i + 1}]={a}" for i in range(data.robot_axes)]
        acc_lines += [f"$ACC_EXTAX[{i + 1}]={a}" for i in range(len(names) - data.robot_axes)]
    src = [*HEADER, f"DEF {main}( )", ";FOLD PROVENANCE"]
    src += [f"; {k}: {safe_comment(v)}" for k, v in prov.items()]
    src += [
        f"; axes: {','.join(names)}",
        f"; mounting: {cell.mounting}  ipo_mode: {ipo}",
        f"; tool frame (H_E_T or H_E_P): {frame_literal(_tool_frame(cell))}",
        f"; base frame (in robot base): {frame_literal(_base_frame(cell))}",
        f"; robroot (cell.base, H_W_B): {frame_literal(cell.base)}",
        f"; motion: {motion}  points: {len(prog.points)}  knots: {th['knots']}  "
        f"max_joint_step: {th['max_joint_step']:.4g}  tolerance: {th['tolerance']:.4g}",
        f"; planned duration s: {prog.planned_duration:.3f}  replay s: "
        f"{prog.replay_duration:.3f}  modules: {1 + len(modules)}",
        ";ENDFOLD",
        ";FOLD INI",
        "BAS(#INITMOV,0)",
        "$BWDSTART=FALSE",
        f"BAS(#VEL_PTP,{fixed(home_speed, 1)})",
        f"BAS(#ACC_PTP,{fixed(acc_pct, 1)})",
        *acc_lines,
        "$VEL.CP=0.2",
        "$ADVANCE=3",
        f"$APO.CPTP={int(apo_cptp)}",
        f"$APO.CDIS={fixed(apo_cdis, 3)}",
        ";ENDFOLD",
        ";FOLD TOOL_BASE",
        tool_line,
        base_line,
        f"$IPO_MODE={ipo}",
        ";ENDFOLD",
        ";FOLD HOME",
        *untimed("XPHOME"),
        ";ENDFOLD",
        ";FOLD START",
        *untimed("XPSTART"),
        ";ENDFOLD",
    ]
    if split:
        src += [f"{m.name}( )" for m in modules]
    else:
        src += mains.src
    src += [";FOLD HOME", *untimed("XPHOME"), ";ENDFOLD", "END"]
    start_decl = f"DECL E6AXIS XPSTART={_axis_literal(prog.points[0], names, ext_pad)}"
    home_decl = f"DECL E6AXIS XPHOME={_axis_literal(prog.home, names, ext_pad)}"
    files: dict[str, str] = {}
    files[f"{main}.src"] = "\n".join(src) + "\n"
    files[f"{main}.dat"] = _dat(main, [home_decl, start_decl, *([] if split else mains.dat)],
                                public=public)
    for m in modules:
        msrc = [*HEADER, f"DEF {m.name}( )", *m.src, "END"]
        files[f"{m.name}.src"] = "\n".join(msrc) + "\n"
        files[f"{m.name}.dat"] = _dat(m.name, m.dat)

    data.report.pop("_tcp_kin", None)
    total = sum(len(v) for v in files.values())
    if total > max_bytes:
        raise InvalidInput(
            f"program is {total} bytes, over max_program_bytes={max_bytes}; raise "
            "max_joint_step/tolerance or lower max_points", field="options.max_points")
    krl_check.assert_valid(files)
    report = {"target": "kuka_krl", "main": main, "modules": [main, *[m.name for m in modules]],
              "points": len(prog.points), "moves": n_motion, "bytes": total,
              "planned_duration_s": prog.planned_duration,
              "replay_duration_s": prog.replay_duration, **data.report}
    return files, report


def _dat(name: str, decls: list[str], public: bool = False) -> str:
    lines = [*HEADER, f"DEFDAT {name}{' PUBLIC' if public else ''}",
             ";FOLD EXTERNAL DECLARATIONS",
             "EXT BAS (BAS_COMMAND :IN,REAL :IN )", ";ENDFOLD", ";FOLD POINTS", *decls,
             ";ENDFOLD", "ENDDAT"]
    return "\n".join(lines) + "\n"


def _tool_frame(cell: Cell) -> np.ndarray:
    """$TOOL: the TCP on the flange (H_E_T), or the workpiece on the flange (H_E_P)."""
    return np.asarray(cell.tool.tcp if cell.mounting == "flange" else cell.workpiece_pose)


def _base_frame(cell: Cell) -> np.ndarray:
    """$BASE relative to the robot base ($WORLD = $ROBROOT assumed): the workpiece (flange
    tool) or the fixed external tool (stationary tool)."""
    other = cell.workpiece_pose if cell.mounting == "flange" else cell.tool.tcp
    return inv(np.asarray(cell.base)) @ np.asarray(other)


def _tcp_speed(cell: Cell, data: Any, k0: int, k1: int, t_plan: float) -> float:
    """Mean TCP speed (m/s) along the chord between two knots."""
    key = "_tcp_kin"
    ck = data.report.get(key)
    if ck is None:
        ck = tcp_kinematics(data, cell)
        data.report[key] = ck
    p0 = ck.tcp_in_workpiece(data.q[k0])[:3, 3]
    p1 = ck.tcp_in_workpiece(data.q[k1])[:3, 3]
    v = float(np.linalg.norm(p1 - p0)) / max(t_plan, 1e-9)
    return max(round(v, 4), 0.0001)


def axis_speeds_deg(robot: Any) -> np.ndarray:
    """Machine axis speeds in controller units (for replay)."""
    return rad_to_deg(np.asarray(robot.v_max, float))

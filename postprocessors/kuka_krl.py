"""KUKA KRL (KRC4, KSS 8.x): a ``.src`` + ``.dat`` pair per module.

Program layout (main module ``NAME``; sub-modules ``NAME_<hash>_001``... when the program
exceeds ``lines_per_file`` physical lines)::

    &ACCESS RVP / &REL 1
    DEF NAME( )
      ;FOLD PROVENANCE   generator, job id, plan hash, robot, tool/base frames, thinning
      ;FOLD INI          INTERRUPT 3 (IR_STOPM), BAS(#INITMOV,0), $BWDSTART=FALSE, default
                         speeds/accelerations, $ADVANCE (from the braking distance), $APO
      ;FOLD TOOL_BASE    LOAD_DATA[n] + BAS(#TOOL,n) / BAS(#BASE,n), or explicit frames + $LOAD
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
``$VEL.CP`` in m/s, ``$VEL.ORI1/2`` in deg/s). Joint-speed percentages are whole percent
(``$VEL_AXIS`` is an INT on KSS 8), rounded down on process moves and then fitted against the
controller model (:mod:`postprocessors.controller_sim`), which also judges the result.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from cellsvc.errors import Infeasible, InvalidInput
from cellsvc.model.cell import Cell
from cellsvc.timing.trajectory import TimedTrajectory
from cellsvc.units import m_to_mm, matrix_to_kuka_frame, rad_to_deg
from postprocessors import krl_check
from postprocessors._common import (
    DEFAULT_SPEED_TOLERANCE,
    KRL_RESERVED,
    NON_PROCESS_FASTER,
    Move,
    Wait,
    build_program,
    check_program_name,
    controller_data,
    fixed,
    peak_speed_pct,
    provenance,
    safe_comment,
    sanitize_identifier,
    short_hash,
    tcp_kinematics,
)
from postprocessors.controller_sim import (
    KRC4_IPO_S,
    MAX_SPEED_RATIO,
    figures,
    fit_speeds,
    required_advance,
    simulate,
)
from postprocessors.parsers import parse_krl

MAX_NAME = 24
MIN_LINES_PER_FILE = 12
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


def program_names(name: str) -> tuple[str, list[str]]:
    """Main module name for ``name`` (sanitised, at most 24 characters) and warnings.

    Reserved names are refused (:func:`postprocessors._common.check_program_name`). A name
    cut to 24 characters gets a 4-hex-digit hash of the full name so that two long names
    that differ only after the cut stay two programs."""
    check_program_name(name)
    warnings: list[str] = []
    full = sanitize_identifier(name, max_len=10_000, reserved=KRL_RESERVED,
                               upper_reserved=True)
    main = krl_name(name)
    if len(full) > MAX_NAME:
        main = f"{full[:MAX_NAME - 5].rstrip('_')}_{short_hash(name)}"
        warnings.append(f"program name {name!r} is longer than {MAX_NAME} characters; "
                        f"written as {main}")
    elif main != str(name):
        warnings.append(f"program name {name!r} written as {main}")
    return main, warnings


def sub_module_names(main: str, name: str, count: int) -> list[str]:
    """Names of the sub-modules: unique per program (hash of the full program name), at
    most 24 characters."""
    width = max(3, len(str(count)))
    h = short_hash("sub:" + str(name))
    room = MAX_NAME - width - 1 - len(h) - 1
    return [f"{main[:room].rstrip('_')}_{h}_{k + 1:0{width}d}" for k in range(count)]


def load_literal(mass: float, com_mm: np.ndarray, inertia: np.ndarray) -> str:
    """KRL LOAD aggregate: mass kg, centre of mass (mm, frame of the flange), principal
    moments of inertia kg m^2 about the centre of mass."""
    x, y, z = (float(v) for v in com_mm)
    jx, jy, jz = (float(v) for v in inertia)
    return (f"{{M {fixed(mass, 4)},CM {{X {fixed(x, 3)},Y {fixed(y, 3)},Z {fixed(z, 3)},"
            f"A 0.0,B 0.0,C 0.0}},J {{X {fixed(jx, 6)},Y {fixed(jy, 6)},Z {fixed(jz, 6)}}}}}")


def render(traj: TimedTrajectory, *, cell: Cell, name: str = "PART_1",
           **options: Any) -> tuple[dict[str, str], dict[str, Any]]:
    """Render the KRL program; returns (files, report). See the module docstring.

    The written program is read back and replayed by the controller model
    (:mod:`postprocessors.controller_sim`); its figures are ``report["controller"]``. If the
    model finds a process move running more than 2 % faster than planned or a stop inside a
    process segment, the trajectory is thinned again with a longer minimum move duration
    (up to 4 times), then refused (``controller_check="refuse"``, default) or only reported
    (``"warn"``)."""
    opts = dict(options)
    check_mode = str(opts.pop("controller_check", "refuse"))
    if check_mode not in ("refuse", "warn"):
        raise InvalidInput("controller_check must be 'refuse' or 'warn'",
                           field="options.controller_check")
    ipo = float(opts.get("ipo_s", KRC4_IPO_S))
    min_move = float(opts.pop("min_move_s", 3 * ipo))
    if opts.get("controller") is None:
        # the controller facts once for all attempts (callers without a setup)
        from cellsvc.planning.setup import controller_frames

        opts["controller"] = controller_frames(cell, opts.pop("robot_model", None))
    last: tuple[dict[str, str], dict[str, Any]] | None = None
    problems: list[str] = []
    notes: list[str] = []
    for attempt in range(5):
        files, report, problems = _render_once(
            traj, cell, name, {**opts, "min_move_s": min_move})
        last = (files, report)
        if not problems or not report["thinning"]["enabled"] or attempt == 4:
            break
        notes.append(f"controller model: {problems[0]}; re-thinned with a minimum move "
                     f"duration of {1.5 * min_move:.3f} s")
        min_move *= 1.5
    assert last is not None
    files, report = last
    report["warnings"].extend(notes)
    if problems:
        msg = "controller model: " + "; ".join(problems[:3])
        if check_mode == "refuse":
            raise Infeasible(msg + " (options: min_move_s, max_joint_step, or "
                             "controller_check='warn')",
                             details={"constraint": "controller", "problems": problems[:20],
                                      "controller": report["controller"]})
        report["warnings"].append(msg)
    return files, report


def _render_once(traj: TimedTrajectory, cell: Cell, name: str, opts: dict[str, Any]
                 ) -> tuple[dict[str, str], dict[str, Any], list[str]]:
    motion = str(opts.pop("motion", "sptp")).lower()
    if motion not in MOTIONS:
        raise InvalidInput(f"motion must be one of {MOTIONS}", field="options.motion")
    lines_per_file = int(opts.pop("lines_per_file", 2000))
    if lines_per_file < MIN_LINES_PER_FILE:
        raise InvalidInput(f"lines_per_file must be >= {MIN_LINES_PER_FILE}",
                           field="options.lines_per_file")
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
    if home_speed != int(home_speed) or acc_pct != int(acc_pct):
        raise InvalidInput("home_speed and acc_pct are whole percentages on KSS 8",
                           field="options.home_speed")
    speed_decimals = int(opts.pop("speed_decimals", 0))
    if speed_decimals != 0:
        raise InvalidInput("$VEL_AXIS is a whole percentage (1..100) on KSS 8: "
                           "speed_decimals must be 0", field="options.speed_decimals")
    advance_opt = opts.pop("advance", None)
    if advance_opt is not None and not (isinstance(advance_opt, int)
                                        and 0 <= advance_opt <= 5):
        raise InvalidInput("advance ($ADVANCE) must be an integer 0..5 or None (chosen from "
                           "the braking distance)", field="options.advance")
    # PUBLIC is only needed when other programs import the main module's data; all our
    # points are module-local, so the default is a private DEFDAT.
    public = bool(opts.pop("public", False))
    max_bytes = int(opts.pop("max_program_bytes", 3_500_000))
    tool_index = opts.pop("tool_index", cell.tool.controller_index)
    base_index = opts.pop("base_index", cell.base_controller_index)
    ctrl = opts["controller"]  # set by render(); controller_data() pops it
    prov = provenance(traj, cell, opts)
    ipo = float(opts.get("ipo_s", KRC4_IPO_S))
    faster = float(opts.get("speed_tolerance", DEFAULT_SPEED_TOLERANCE))
    fit = bool(opts.pop("fit_speeds", True))

    main, name_warnings = program_names(name)
    data = controller_data(traj, cell, opts)
    data.report["warnings"].extend(name_warnings)
    opts["_speed_grid"] = True
    prog = build_program(data, cell, opts, speed_decimals=0, speed_min=1.0,
                         max_points_default=12_000)
    for k in list(opts):
        if k.startswith("_"):
            opts.pop(k)
    if opts:
        raise InvalidInput(f"unknown options for kuka_krl: {sorted(opts)}", field="options")

    cart = motion in ("slin", "lin")
    ext_pad = data.robot_axes < len(data.axis_names)
    names = data.axis_names
    Hs = tcp_kinematics(data, cell).tcp_in_workpiece_batch(data.q[prog.knots])

    # Cartesian targets: TCP in the workpiece frame + S/T of the planned solution
    poses: list[str] = []
    if cart:
        st = StatusTurn(data.robot)
        ext_names = names[data.robot_axes:]
        for i, kn in enumerate(prog.knots.tolist()):
            s, t = st(data.q[kn])
            x, y, z, a, b, c = matrix_to_kuka_frame(Hs[i])
            ev = [f"{n} {fixed(v, 4)}" for n, v in
                  zip(ext_names, prog.points[i, data.robot_axes:].tolist(), strict=True)]
            poses.append("{" + ",".join(
                [f"X {fixed(x, 3)}", f"Y {fixed(y, 3)}", f"Z {fixed(z, 3)}",
                 f"A {fixed(a, 4)}", f"B {fixed(b, 4)}", f"C {fixed(c, 4)}", f"S {s}",
                 f"T {t}", *ev]) + "}")

    def vel_lines(pct: float) -> list[str]:
        p = fixed(pct, 0)
        out = [f"$VEL_AXIS[{i + 1}]={p}" for i in range(data.robot_axes)]
        out += [f"$VEL_EXTAX[{i + 1}]={p}" for i in range(len(names) - data.robot_axes)]
        return out

    all_items = [it for b in prog.blocks for it in b.items]
    moves = [it for it in all_items if isinstance(it, Move)]
    # exact stop before waits and at the very end; approximate elsewhere
    exact: set[int] = set()
    prev: Move | None = None
    for it in all_items:
        if isinstance(it, Wait) and prev is not None:
            exact.add(id(prev))
        if isinstance(it, Move):
            prev = it
    if moves:
        exact.add(id(moves[-1]))
    exact |= {id(m) for m in moves if m.stop}  # the plan is at rest there
    if not approximate:
        exact |= {id(m) for m in moves}

    # controller units: axis accelerations (the cell's limits override the robot's)
    a_model = np.asarray(cell.limits.a_max if cell.limits.a_max is not None
                         else data.robot.a_max, dtype=float)
    lin_m = data.linear[np.argsort(data.perm)]
    a_ctrl = np.where(lin_m, m_to_mm(a_model), rad_to_deg(a_model))[data.perm]
    pct_arr = np.array([m.pct for m in moves])
    move_pts = np.array([m.point for m in moves], dtype=np.int64)
    sim_pts = prog.points[np.concatenate([[0], move_pts])] if moves else prog.points[:1]
    stop_arr = np.array([id(m) in exact for m in moves], dtype=bool)
    move_kinds = np.array([b.kind for b in prog.blocks for it in b.items
                           if isinstance(it, Move)], dtype=object)

    def need_advance(pct: np.ndarray) -> int:
        if advance_opt is not None:
            return int(advance_opt)
        return required_advance(sim_pts, pct, data.v_max, a_ctrl, acc_pct=acc_pct,
                                exact_stop=stop_arr, ipo_s=ipo)

    advance = need_advance(pct_arr)
    if moves and not cart and fit:
        t_plan_arr = np.array([m.t_plan for m in moves])
        pct_arr = peak_speed_pct(data, prog.knots[np.concatenate([[0], move_pts])], pct_arr)
        for _ in range(2):  # speeds against the controller model, then $ADVANCE again
            pct_arr = fit_speeds(sim_pts, pct_arr, t_plan_arr, data.v_max, a_ctrl,
                                 exact_stop=stop_arr, advance=advance,
                                 faster=np.where(move_kinds == "process", faster,
                                                 NON_PROCESS_FASTER),
                                 ipo_s=ipo, acc_pct=acc_pct)
            again = need_advance(pct_arr)
            if again <= advance:
                break
            advance = again
        for m, pv in zip(moves, pct_arr.tolist(), strict=True):
            m.pct = float(pv)

    cur: dict[str, Any] = {"vel": None, "ori": None}

    def motion_lines(it: Move) -> list[str]:
        pn = f"XP{it.point}"
        ap = id(it) not in exact
        if motion == "sptp":
            return [f"SPTP {pn} WITH $VEL_AXIS[1] = SVEL_JOINT({fixed(it.pct, 1)})"
                    f"{' C_SPL' if ap else ''}"]
        if motion == "ptp":
            out = [] if cur["vel"] == it.pct else vel_lines(it.pct)
            cur["vel"] = it.pct
            return [*out, f"PTP {pn}{' C_PTP' if ap else ''}"]
        # Cartesian: TCP and orientation speed from the chord, m/s and deg/s
        H0, H1 = Hs[it.point - 1], Hs[it.point]
        t = max(it.t_plan, 1e-9)
        v = max(round(float(np.linalg.norm(H1[:3, 3] - H0[:3, 3])) / t, 4), 0.0001)  # m/s
        R = H0[:3, :3].T @ H1[:3, :3]
        ang = math.degrees(math.acos(max(-1.0, min(1.0, (float(np.trace(R)) - 1) / 2))))
        ori = max(round(ang / t, 2), 0.01)
        out = [] if cur["vel"] == v else [f"$VEL.CP={fixed(v, 4)}"]
        if cur["ori"] != ori:
            out += [f"$VEL.ORI1={fixed(ori, 2)}", f"$VEL.ORI2={fixed(ori, 2)}"]
        cur["vel"], cur["ori"] = v, ori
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

    # ---------- motion body as (fold label | None, lines, dat declaration) entries
    body: list[tuple[str, Any]] = []
    for bi, b in enumerate(prog.blocks):
        # "SEG i KIND [name]": distinct from the untimed HOME/START folds of the main program
        label = f"SEG {bi} {b.kind.upper()}" + (f" {safe_comment(b.name)}" if b.name else "")
        body.append(("fold", label))
        for it in b.items:
            if isinstance(it, Wait):
                body.append(("lines", ([f"WAIT SEC {fixed(it.seconds, 3)}"], None)))
            else:
                body.append(("lines", (motion_lines(it), point_decl(it.point))))
        body.append(("endfold", label))

    # ---------- main module head
    speed_mode = motion if motion in ("sptp", "ptp") else ("sptp" if motion == "slin"
                                                           else "ptp")

    def untimed(pt: str) -> list[str]:
        if speed_mode == "sptp":
            return [f"SPTP {pt} WITH $VEL_AXIS[1] = SVEL_JOINT({fixed(home_speed, 1)})"]
        return [*vel_lines(home_speed), f"PTP {pt}"]

    tool_lines, base_lines = _tool_base_lines(cell, ctrl, tool_index, base_index, data.report)
    ipo_mode = ctrl.ipo_mode
    th = data.report["thinning"]
    acc_lines: list[str] = []
    if speed_mode == "ptp":  # classic motions read $ACC_AXIS/$ACC_EXTAX directly
        a = fixed(acc_pct, 0)
        acc_lines = [f"$ACC_AXIS[{i + 1}]={a}" for i in range(data.robot_axes)]
        acc_lines += [f"$ACC_EXTAX[{i + 1}]={a}" for i in range(len(names) - data.robot_axes)]

    def head(n_modules: int) -> list[str]:
        src = [*HEADER, f"DEF {main}( )", ";FOLD PROVENANCE"]
        src += [f"; {k}: {safe_comment(v)}" for k, v in prov.items()]
        src += [
            f"; axes: {','.join(names)}",
            f"; mounting: {'flange' if ipo_mode == '#BASE' else 'stationary'}  "
            f"ipo_mode: {ipo_mode}",
            f"; tool frame (H_E_T or H_E_P): {frame_literal(ctrl.tool_frame)}",
            f"; base frame (in robot base): {frame_literal(ctrl.base_frame)}",
            f"; robroot (cell.base, H_W_B): {frame_literal(cell.base)}",
            f"; motion: {motion}  points: {len(prog.points)}  knots: {th['knots']}  "
            f"max_joint_step: {th['max_joint_step']:.4g}  tolerance: {th['tolerance']:.4g}  "
            f"min_move_s: {th['min_move_s']:.4g}",
            f"; planned duration s: {prog.planned_duration:.3f}  replay s: "
            f"{prog.replay_duration:.3f}  modules: {n_modules}",
            ";ENDFOLD",
            ";FOLD INI",
            # KUKA's standard template: stop messages call IR_STOPM (stops the robot)
            "GLOBAL INTERRUPT DECL 3 WHEN $STOPMESS==TRUE DO IR_STOPM ( )",
            "INTERRUPT ON 3",
            "BAS(#INITMOV,0)",
            "$BWDSTART=FALSE",
            f"BAS(#VEL_PTP,{fixed(home_speed, 1)})",
            f"BAS(#ACC_PTP,{fixed(acc_pct, 1)})",
            *acc_lines,
            "$VEL.CP=0.2",
            f"$ADVANCE={advance}",
            f"$APO.CPTP={int(apo_cptp)}",
            f"$APO.CDIS={fixed(apo_cdis, 3)}",
            ";ENDFOLD",
            ";FOLD TOOL_BASE",
            *tool_lines,
            *base_lines,
            f"$IPO_MODE={ipo_mode}",
            ";ENDFOLD",
            ";FOLD HOME",
            *untimed("XPHOME"),
            ";ENDFOLD",
            ";FOLD START",
            *untimed("XPSTART"),
            ";ENDFOLD",
        ]
        return src

    tail = [";FOLD HOME", *untimed("XPHOME"), ";ENDFOLD", "END"]
    body_lines = sum(len(e[1][0]) if e[0] == "lines" else 1 for e in body)
    single_len = len(head(1)) + body_lines + len(tail)
    mods: list[_Module] = []
    mains = _Module(main)
    if single_len <= lines_per_file:
        for kind, val in body:
            if kind == "fold":
                mains.src.append(f";FOLD {val}")
            elif kind == "endfold":
                mains.src.append(";ENDFOLD")
            else:
                mains.src.extend(val[0])
                if val[1] is not None:
                    mains.dat.append(val[1])
                    mains.motion_lines += 1
    else:
        # Pack into sub-modules by physical lines: header (2) + DEF + END, the open fold
        # re-opened at the top and closed at the bottom.
        chunks: list[_Module] = []
        folds_open: list[str] = []
        curm: _Module | None = None
        for kind, val in body:
            # a fold costs its line and its ;ENDFOLD; an ;ENDFOLD is already counted
            need = 2 if kind == "fold" else 0 if kind == "endfold" else len(val[0])
            if kind != "endfold" and (curm is None or len(curm.src) + need + len(folds_open)
                                      + 4 > lines_per_file):
                if curm is not None:
                    curm.src.extend(";ENDFOLD" for _ in folds_open)
                curm = _Module("")
                chunks.append(curm)
                curm.src.extend(f";FOLD {f} (cont.)" for f in folds_open)
            assert curm is not None
            if kind == "fold":
                curm.src.append(f";FOLD {val}")
                folds_open.append(val)
            elif kind == "endfold":
                curm.src.append(";ENDFOLD")
                folds_open.pop()
            else:
                curm.src.extend(val[0])
                if val[1] is not None:
                    curm.dat.append(val[1])
                    curm.motion_lines += 1
        sub = sub_module_names(main, name, len(chunks))
        for c, nm in zip(chunks, sub, strict=True):
            c.name = nm
        mods = chunks
    n_motion = prog.n_moves
    src = head(1 + len(mods))
    src += [f"{m.name}( )" for m in mods] if mods else mains.src
    src += tail
    start_decl = f"DECL E6AXIS XPSTART={_axis_literal(prog.points[0], names, ext_pad)}"
    home_decl = f"DECL E6AXIS XPHOME={_axis_literal(prog.home, names, ext_pad)}"
    files: dict[str, str] = {}
    files[f"{main}.src"] = "\n".join(src) + "\n"
    files[f"{main}.dat"] = _dat(main, [home_decl, start_decl, *([] if mods else mains.dat)],
                                public=public)
    for m in mods:
        msrc = [*HEADER, f"DEF {m.name}( )", *m.src, "END"]
        files[f"{m.name}.src"] = "\n".join(msrc) + "\n"
        files[f"{m.name}.dat"] = _dat(m.name, m.dat)

    total = sum(len(v) for v in files.values())
    if total > max_bytes:
        raise InvalidInput(
            f"program is {total} bytes, over max_program_bytes={max_bytes}; raise "
            "max_joint_step/tolerance or lower max_points", field="options.max_points")
    krl_check.assert_valid(files)
    report = {"target": "kuka_krl", "main": main, "modules": [main, *[m.name for m in mods]],
              "points": len(prog.points), "moves": n_motion, "bytes": total,
              "lines": {fn[:-4]: v.count("\n") for fn, v in files.items()
                        if fn.endswith(".src")},
              "planned_duration_s": prog.planned_duration,
              "replay_duration_s": prog.replay_duration, "advance": advance, **data.report}

    # ---------- the controller model on the written program
    problems: list[str] = []
    if not cart and moves:
        parsed = parse_krl(files)
        sim = simulate("kuka_krl", parsed, v_max=data.v_max, a_max=a_ctrl, ipo_s=ipo)
        chord = 1000.0 * np.linalg.norm(
            np.diff(Hs[np.concatenate([[0], move_pts]), :3, 3], axis=0), axis=1)  # mm
        t_plan = np.array([m.t_plan for m in moves])
        fig = figures(sim, t_plan, chord)
        report["controller"] = fig
        report["controller_per_move"] = {
            "t_plan_s": t_plan.round(5).tolist(), "t_cmd_s": sim.t_cmd.round(5).tolist(),
            "t_sim_s": sim.t_sim.round(5).tolist(),
            "tcp_mm_s_planned": np.where(t_plan > 0, chord / np.maximum(t_plan, 1e-12), 0.0)
            .round(3).tolist(),
            "tcp_mm_s_commanded": np.where(sim.t_cmd > 0, chord / np.maximum(sim.t_cmd, 1e-12),
                                           0.0).round(3).tolist(),
            "tcp_mm_s_simulated": np.where(sim.t_sim > 0, chord / np.maximum(sim.t_sim, 1e-12),
                                           0.0).round(3).tolist()}
        problems = controller_problems(sim, t_plan, [f"XP{m.point}" for m in moves],
                                       [b for b in prog.blocks for it in b.items
                                        if isinstance(it, Move)])
    elif cart:
        report["controller"] = {"model": None, "note": "Cartesian motions are not replayed "
                                "by the controller model"}
    return files, report, problems


def controller_problems(sim: Any, t_plan: np.ndarray, point_names: list[str],
                        blocks: list[Any]) -> list[str]:
    """Precise messages for what the controller model refuses: a process move more than 2 %
    faster than planned, a stop inside a process segment."""
    out: list[str] = []
    proc = np.array([k == "process" for k in sim.kinds], dtype=bool)
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = np.where(sim.t_sim > 0, t_plan / sim.t_sim, 1.0)
    fast = np.flatnonzero(proc & (ratio > MAX_SPEED_RATIO))
    for k in fast[:3].tolist():
        b = blocks[k]
        out.append(f"process move into {point_names[k]} (segment {b.seg_index}) runs "
                   f"{100 * (ratio[k] - 1):.1f} % faster than planned ({sim.t_sim[k] * 1e3:.1f}"
                   f" ms for {t_plan[k] * 1e3:.1f} ms)")
    for k in sim.stops("process")[:3].tolist():
        b = blocks[k]
        out.append(f"the controller stops at {point_names[k]} inside process segment "
                   f"{b.seg_index} (look-ahead of {sim.advance} moves cannot brake from the "
                   f"commanded speed; simulated speed {100 * sim.v_exit[k]:.0f} % of commanded)")
    return out


def _tool_base_lines(cell: Cell, ctrl: Any, tool_index: int | None, base_index: int | None,
                     report: dict[str, Any]) -> tuple[list[str], list[str]]:
    """Tool and base the controller's own way: ``BAS(#TOOL,n)`` / ``BAS(#BASE,n)`` set
    $TOOL, $LOAD and $ACT_TOOL (resp. $BASE, $ACT_BASE) from the indexed data; with a load
    on the cell's tool LOAD_DATA[n] is written first, so the dynamic model gets the payload
    of this tool. Without an index the frame and the load are assigned directly."""
    load = cell.tool.load
    lit = None
    if load is not None:
        lit = load_literal(load.mass, m_to_mm(np.asarray(load.com, float)),
                           np.asarray(load.inertia, float))
    tool: list[str] = []
    if tool_index is not None:
        n = int(tool_index)
        if lit is not None:
            tool.append(f"LOAD_DATA[{n}]={lit}")
        else:
            report["warnings"].append(
                f"tool {cell.tool.name!r} has no load data: BAS(#TOOL,{n}) uses the "
                f"controller's LOAD_DATA[{n}]")
        tool.append(f"BAS(#TOOL,{n})")
    else:
        tool.append(f"$TOOL={frame_literal(ctrl.tool_frame)}")
        if lit is not None:
            tool.append(f"$LOAD={lit}")
        else:
            report["warnings"].append(
                f"tool {cell.tool.name!r} has no load data and no controller index: $LOAD "
                "keeps the controller's previous payload")
    if base_index is not None:
        base = [f"BAS(#BASE,{int(base_index)})"]
    else:
        base = [f"$BASE={frame_literal(ctrl.base_frame)}"]
    return tool, base


def _dat(name: str, decls: list[str], public: bool = False) -> str:
    lines = [*HEADER, f"DEFDAT {name}{' PUBLIC' if public else ''}",
             ";FOLD EXTERNAL DECLARATIONS",
             "EXT BAS (BAS_COMMAND :IN,REAL :IN )", ";ENDFOLD", ";FOLD POINTS", *decls,
             ";ENDFOLD", "ENDDAT"]
    return "\n".join(lines) + "\n"


"""KUKA Sunrise (LBR iiwa): one Java application class, Java 6 compatible source.

The iiwa controller takes no time stamps (thesis Remark 4): each move gets
``setJointVelocityRel(r)`` with ``r`` = the leading joint's minimum time at 100 % over the
planned interval time, so the fastest joint reproduces the planned speed. Moves are grouped
into ``SplineJP`` motions of ``spline_points`` points (default 50) chained with ``moveAsync``
and relative blending (``blending_rel``, default 0.05; 0 = exact stop between splines), or,
with ``motion="batch"``, into ``MotionBatch`` es of ``ptp`` with ``setBlendingRel`` per move.

The points are a table of rows ``{kind, value, A1..A7}`` (radians): kind 3 = start point,
0 = timed move (value = relative joint velocity), 1 = wait (value = seconds), 2 = segment
marker (value = segment index). ``points="inline"`` keeps the table in the class, split
into static methods of at most ``rows_per_method`` rows (default 150) so that no method
comes near the 64 KB bytecode limit; ``points="resource"`` writes it to a text file next to
the class, read in ``initialize()``. Default ``"auto"``: inline up to 1,000 rows (the
constant pool of one class holds roughly 3,000 rows of distinct doubles).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from cellsvc.errors import InvalidInput
from cellsvc.model.cell import Cell
from cellsvc.timing.trajectory import TimedTrajectory
from cellsvc.units import deg_to_rad, matrix_to_kuka_frame
from postprocessors._common import (
    JAVA_RESERVED,
    Move,
    Wait,
    build_program,
    controller_data,
    fixed,
    provenance,
    safe_comment,
    sanitize_identifier,
)
from postprocessors.sunrise_load import injected_load_report, tool_load_lines

INLINE_MAX_ROWS = 1000
# One class's constant pool (65,535 entries) holds roughly 3,000 rows of 9 distinct doubles
# (each double takes two entries); above that javac fails with "too many constants".
INLINE_HARD_MAX_ROWS = 3000


def java_identifier(name: str, max_len: int = 64) -> str:
    return sanitize_identifier(name, max_len=max_len, reserved=JAVA_RESERVED,
                               upper_reserved=False, prefix="P")


def java_package(pkg: str) -> str:
    parts = [p for p in str(pkg).split(".") if p]
    if not parts:
        raise InvalidInput("package must not be empty", field="options.package")
    return ".".join(java_identifier(p.lower()) for p in parts)


def _java_string(s: str) -> str:
    return '"' + safe_comment(s).replace("\\", "\\\\").replace('"', '\\"') + '"'


def _row(kind: int, value: float, q: np.ndarray | None) -> str:
    vals = [str(kind), fixed(value, 6)]
    if q is not None:
        vals += [fixed(v, 8) for v in q.tolist()]
    return ", ".join(vals)


def render(traj: TimedTrajectory, *, cell: Cell, name: str = "PART_1",
           **options: Any) -> tuple[dict[str, str], dict[str, Any]]:
    opts = dict(options)
    contact = opts.pop("contact", None)
    if contact is not None:  # issue 27 hook: contact processes (postprocessors.sunrise_contact)
        from postprocessors.sunrise_contact import render_contact

        return render_contact(traj, cell=cell, name=name, contact=contact,
                              package=java_package(opts.pop("package", "application")),
                              cls=java_identifier(name), opts=opts)
    motion = str(opts.pop("motion", "spline")).lower()
    if motion not in ("spline", "batch"):
        raise InvalidInput("motion must be 'spline' or 'batch'", field="options.motion")
    spline_points = int(opts.pop("spline_points", 50))
    if not 2 <= spline_points <= 500:
        raise InvalidInput("spline_points must be in 2..500", field="options.spline_points")
    blending = float(opts.pop("blending_rel", 0.05))
    if not 0.0 <= blending <= 1.0:
        raise InvalidInput("blending_rel must be in 0..1", field="options.blending_rel")
    home_vel = float(opts.pop("home_speed", 20.0)) / 100.0
    if not 0 < home_vel <= 1:
        raise InvalidInput("home_speed is a percentage (0..100]", field="options.home_speed")
    storage = str(opts.pop("points", "auto")).lower()
    if storage not in ("auto", "inline", "resource"):
        raise InvalidInput("points must be auto, inline or resource", field="options.points")
    rows_per_method = int(opts.pop("rows_per_method", 150))
    if not 1 <= rows_per_method <= 400:
        raise InvalidInput("rows_per_method must be in 1..400", field="options.rows_per_method")
    package = java_package(opts.pop("package", "application"))
    tool_name = str(opts.pop("tool_name", cell.tool.name))
    attach_tool = bool(opts.pop("attach_tool", True))
    # How the application gets the robot and the tool: "lookup" (portable, default: the
    # robot from getContext().getDeviceFromType(LBR.class), the tool built from the cell's
    # TCP) or "inject" (@Inject fields; the tool from a Sunrise template named tool_name).
    access = str(opts.pop("robot_access", "lookup")).lower()
    if access not in ("lookup", "inject"):
        raise InvalidInput("robot_access must be 'lookup' or 'inject'",
                           field="options.robot_access")
    prov = provenance(traj, cell, opts)

    data = controller_data(traj, cell, opts, max_robot_axes=7, max_external_axes=0)
    if len(data.axis_names) != 7:
        raise InvalidInput(f"Sunrise needs a 7-axis LBR, robot has {len(data.axis_names)}",
                           field="cell.robot")
    prog = build_program(data, cell, opts, speed_decimals=2, speed_min=0.01,
                         max_points_default=None)
    if opts:
        raise InvalidInput(f"unknown options for kuka_sunrise: {sorted(opts)}",
                           field="options")

    cls = java_identifier(name)
    rad = deg_to_rad(prog.points)
    rad_l = rad.tolist()
    move_fmt = "0, %.6f, " + ", ".join(["%.8f"] * rad.shape[1])
    rows = [_row(3, 0.0, rad[0])]
    seg_comments = []
    for b in prog.blocks:
        rows.append(_row(2, float(b.seg_index), None))
        seg_comments.append(f"    // segment {b.seg_index}: {b.kind}"
                            + (f" {safe_comment(b.name)}" if b.name else ""))
        for it in b.items:
            if isinstance(it, Move):
                r = move_fmt % (it.pct / 100.0, *rad_l[it.point])
                rows.append(r.replace("-0.00000000", "0.00000000") if "-0.00000000," in r
                            or r.endswith("-0.00000000") else r)
            elif isinstance(it, Wait):
                rows.append(_row(1, it.seconds, None))
    if storage == "auto":
        storage = "inline" if len(rows) <= INLINE_MAX_ROWS else "resource"
    if storage == "inline" and len(rows) > INLINE_HARD_MAX_ROWS:
        raise InvalidInput(
            f'points="inline" with {len(rows)} rows: a Java class holds about '
            f'{INLINE_HARD_MAX_ROWS} rows of doubles before javac fails with "too many '
            'constants"; use points="resource" (or "auto"), or thin more',
            field="options.points")
    home = deg_to_rad(prog.home)

    pkg_path = package.replace(".", "/")
    resource = f"{cls}_points.txt"
    th = data.report["thinning"]
    j: list[str] = [
        f"package {package};",
        "",
        "import java.io.BufferedReader;",
        "import java.io.IOException;",
        "import java.io.InputStream;",
        "import java.io.InputStreamReader;",
        "import java.util.ArrayList;",
        "import java.util.List;",
        "",
        *(["import javax.inject.Inject;", "import javax.inject.Named;", ""]
          if access == "inject" else []),
        "import com.kuka.common.ThreadUtil;",
        "import com.kuka.roboticsAPI.applicationModel.RoboticsAPIApplication;",
        "import com.kuka.roboticsAPI.deviceModel.JointPosition;",
        "import com.kuka.roboticsAPI.deviceModel.LBR;",
        "import com.kuka.roboticsAPI.geometricModel.Tool;",
        *(["import com.kuka.roboticsAPI.geometricModel.math.Transformation;"]
          if access == "lookup" and attach_tool else []),
        "import com.kuka.roboticsAPI.motionModel.MotionBatch;",
        "import com.kuka.roboticsAPI.motionModel.PTP;",
        "import com.kuka.roboticsAPI.motionModel.SplineJP;",
        "",
        "import static com.kuka.roboticsAPI.motionModel.BasicMotions.ptp;",
        "",
        "/**",
        " * Generated by cellsvc post-processor kuka_sunrise. Do not edit by hand.",
        *[f" * {k}: {safe_comment(v).replace('*/', '* /')}" for k, v in prov.items()],
        f" * points: {len(prog.points)} (from {th['knots']} knots), planned duration "
        f"{prog.planned_duration:.3f} s, replay {prog.replay_duration:.3f} s",
        " */",
        f"public class {cls} extends RoboticsAPIApplication {{",
        *seg_comments,
        f"    private static final int SPLINE_POINTS = {spline_points};",
        f"    private static final double BLENDING_REL = {fixed(blending, 4)};",
        f"    private static final double HOME_VEL = {fixed(home_vel, 4)};",
        "    private static final boolean USE_SPLINE = "
        + ("true;" if motion == "spline" else "false;"),
        "    private static final double[] HOME = {" + ", ".join(fixed(v, 8) for v in
                                                         home.tolist()) + "};",
    ]
    if storage == "resource":
        j.append(f"    private static final String RESOURCE = {_java_string(resource)};")
    if access == "inject":
        j += ["", "    @Inject", "    private LBR robot;"]
        if attach_tool:
            j += ["", "    @Inject", f"    @Named({_java_string(tool_name)})",
                  "    private Tool tool;"]
    else:
        j += ["", "    private LBR robot;"]
        if attach_tool:
            j += ["", "    private Tool tool;"]
    init = ["        robot = getContext().getDeviceFromType(LBR.class);"] if \
        access == "lookup" else []
    load_imports: list[str] = []
    load_rep: dict[str, Any] = {"source": None}
    if attach_tool and access == "lookup":
        x, y, z, a, b, c = matrix_to_kuka_frame(np.asarray(cell.tool.tcp, float))
        # issue 27 hook: LoadData (mass, centre of mass, inertia) in postprocessors.sunrise_load
        load_imports, load_init, load_rep = tool_load_lines(cell, tool_name,
                                                            data.report["warnings"])
        init += load_init
        init += ["        // TCP of the cell's tool on the flange: mm, deg (A about Z, B about Y,"
                 " C about X)",
                 f"        tool.attachTo(robot.getFlange(), Transformation.ofDeg({fixed(x, 4)}, "
                 f"{fixed(y, 4)}, {fixed(z, 4)}, {fixed(a, 5)}, {fixed(b, 5)}, {fixed(c, 5)}));"]
    elif attach_tool:
        load_rep = injected_load_report(cell, data.report["warnings"])
        init.append("        tool.attachTo(robot.getFlange());")
    at = j.index("import com.kuka.roboticsAPI.geometricModel.Tool;")
    j[at:at] = load_imports
    j += [
        "",
        "    private double[][] rows;",
        "",
        "    @Override",
        "    public void initialize() {",
        *init,
        "        rows = loadRows();",
        "    }",
        "",
        "    @Override",
        "    public void run() {",
        "        robot.move(ptp(new JointPosition(HOME)).setJointVelocityRel(HOME_VEL));",
        "        List<PTP> pending = new ArrayList<PTP>();",
        "        for (int i = 0; i < rows.length; i++) {",
        "            double[] r = rows[i];",
        "            int kind = (int) r[0];",
        "            if (kind == 3) {",
        "                robot.move(ptp(joints(r)).setJointVelocityRel(HOME_VEL));",
        "            } else if (kind == 0) {",
        "                PTP m = ptp(joints(r));",
        "                m.setJointVelocityRel(r[1]);",
        "                if (!USE_SPLINE && BLENDING_REL > 0.0) {",
        "                    m.setBlendingRel(BLENDING_REL);",
        "                }",
        "                pending.add(m);",
        "                if (pending.size() >= SPLINE_POINTS) {",
        "                    // asynchronous only while more motion follows: before a wait",
        "                    // or the end the robot must have arrived",
        "                    flush(pending, moreMotion(i));",
        "                }",
        "            } else if (kind == 1) {",
        "                flush(pending, false);",
        "                ThreadUtil.milliSleep((long) (r[1] * 1000.0));",
        "            }",
        "        }",
        "        flush(pending, false);",
        "        robot.move(ptp(new JointPosition(HOME)).setJointVelocityRel(HOME_VEL));",
        "    }",
        "",
        "    /** Sends the pending moves as one spline (or batch); 'more' means motion follows. */",
        "    private void flush(List<PTP> pending, boolean more) {",
        "        if (pending.isEmpty()) {",
        "            return;",
        "        }",
        "        PTP[] moves = pending.toArray(new PTP[pending.size()]);",
        "        pending.clear();",
        "        if (USE_SPLINE) {",
        "            SplineJP spline = new SplineJP(moves);",
        "            if (more && BLENDING_REL > 0.0) {",
        "                spline.setBlendingRel(BLENDING_REL);",
        "                robot.moveAsync(spline);",
        "            } else {",
        "                robot.move(spline);",
        "            }",
        "        } else {",
        "            MotionBatch batch = new MotionBatch(moves);",
        "            if (more && BLENDING_REL > 0.0) {",
        "                batch.setBlendingRel(BLENDING_REL);",
        "                robot.moveAsync(batch);",
        "            } else {",
        "                robot.move(batch);",
        "            }",
        "        }",
        "    }",
        "",
        "    /** True if a move follows row i before the next wait (segment markers skipped). */",
        "    private boolean moreMotion(int i) {",
        "        for (int j = i + 1; j < rows.length; j++) {",
        "            int kind = (int) rows[j][0];",
        "            if (kind == 0) {",
        "                return true;",
        "            }",
        "            if (kind == 1) {",
        "                return false;",
        "            }",
        "        }",
        "        return false;",
        "    }",
        "",
        "    private static JointPosition joints(double[] r) {",
        "        return new JointPosition(r[2], r[3], r[4], r[5], r[6], r[7], r[8]);",
        "    }",
        "",
    ]
    files: dict[str, str] = {}
    if storage == "inline":
        chunks = [rows[i:i + rows_per_method] for i in range(0, len(rows), rows_per_method)]
        j += [
            "    private static double[][] loadRows() {",
            "        List<double[]> all = new ArrayList<double[]>();",
            *[f"        addAll(all, rows{k}());" for k in range(len(chunks))],
            "        return all.toArray(new double[all.size()][]);",
            "    }",
            "",
            "    private static void addAll(List<double[]> all, double[][] part) {",
            "        for (int i = 0; i < part.length; i++) {",
            "            all.add(part[i]);",
            "        }",
            "    }",
        ]
        for k, ch in enumerate(chunks):
            j += ["", f"    private static double[][] rows{k}() {{",
                  "        return new double[][] {",
                  *[f"            {{{r}}}," for r in ch],
                  "        };", "    }"]
    else:
        j += [
            "    /** Reads the point table (one row per line, '#' comments) next to the class. */",
            "    private double[][] loadRows() {",
            "        InputStream in = getClass().getResourceAsStream(RESOURCE);",
            "        if (in == null) {",
            "            throw new IllegalStateException(\"missing resource \" + RESOURCE);",
            "        }",
            "        List<double[]> all = new ArrayList<double[]>();",
            "        BufferedReader reader = null;",
            "        try {",
            "            reader = new BufferedReader(new InputStreamReader(in, \"US-ASCII\"));",
            "            String line;",
            "            while ((line = reader.readLine()) != null) {",
            "                line = line.trim();",
            "                if (line.length() == 0 || line.charAt(0) == '#') {",
            "                    continue;",
            "                }",
            "                String[] parts = line.split(\"[,\\\\s]+\");",
            "                double[] r = new double[parts.length];",
            "                for (int i = 0; i < parts.length; i++) {",
            "                    r[i] = Double.parseDouble(parts[i]);",
            "                }",
            "                all.add(r);",
            "            }",
            "        } catch (IOException e) {",
            "            throw new IllegalStateException(\"cannot read \" + RESOURCE, e);",
            "        } finally {",
            "            try {",
            "                if (reader != null) {",
            "                    reader.close();",
            "                } else {",
            "                    in.close();",
            "                }",
            "            } catch (IOException e) {",
            "                getLogger().warn(\"closing \" + RESOURCE + \": \" + e);",
            "            }",
            "        }",
            "        return all.toArray(new double[all.size()][]);",
            "    }",
        ]
        head = [f"# {k}: {safe_comment(v)}" for k, v in prov.items()]
        head.append("# kind value A1..A7 (rad); kind 3 start, 0 move (value = relative "
                    "joint velocity), 1 wait (s), 2 segment")
        files[f"{pkg_path}/{resource}"] = "\n".join(head + rows) + "\n"
    j.append("}")
    files[f"{pkg_path}/{cls}.java"] = "\n".join(j) + "\n"
    # the (simpler) Sunrise controller model: splines planned whole, blended only when sent
    # with moveAsync, a stop where move() waits; no cycle-time minimum per move
    from postprocessors.controller_sim import figures, simulate
    from postprocessors.parsers import parse_sunrise

    moves = [it for b in prog.blocks for it in b.items if isinstance(it, Move)]
    ctrl: dict[str, Any] = {}
    if moves:
        a_model = np.asarray(cell.limits.a_max if cell.limits.a_max is not None
                             else data.robot.a_max, dtype=float)[data.perm]
        v_model = deg_to_rad(data.v_max)
        sim = simulate("kuka_sunrise", parse_sunrise(files), v_max=v_model, a_max=a_model,
                       ipo_s=0.0)
        ctrl = figures(sim, np.array([m.t_plan for m in moves]))
        ctrl["model"] = "sunrise-splinejp"
    report = {"target": "kuka_sunrise", "class": f"{package}.{cls}", "storage": storage,
              "rows": len(rows), "points": len(prog.points), "moves": prog.n_moves,
              "planned_duration_s": prog.planned_duration,
              "replay_duration_s": prog.replay_duration, "controller": ctrl,
              "robot_access": access, "tool_load": load_rep, **data.report}
    return files, report

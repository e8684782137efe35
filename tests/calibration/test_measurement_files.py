"""Measurement files (CSV of E6POS or joint values, mm/deg) through the CLI: results
recovered, applied to a cell file, bad rows named."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from cellsvc.calibration.measurements import parse_measurements
from cellsvc.cli import main
from cellsvc.errors import InvalidInput
from cellsvc.kinematics import robot_model
from cellsvc.model import Cell, Tool
from cellsvc.transforms import inv, make_transform, rot_y
from cellsvc.units import kuka_frame_to_matrix, matrix_to_kuka_frame

R0 = Rotation.from_euler("y", 90, degrees=True).as_matrix()
ORIENTS = ([0, 0, 0], [30, 0, 0], [0, 30, 0], [-25, -20, 40], [20, -25, -60])


def _e6pos_csv(H: np.ndarray, labels: bool = False) -> str:
    lines = ["X,Y,Z,A,B,C,S,T" + (",label" if labels else "")]
    for i, h in enumerate(H):
        v = matrix_to_kuka_frame(h)
        lines.append(",".join(f"{x:.6f}" for x in v) + ",2,10"
                     + (f",P{i + 1}" if labels else ""))
    return "\n".join(lines) + "\n"


def _tcp_poses(H_E_T: np.ndarray, tip: np.ndarray) -> np.ndarray:
    out = []
    for a in ORIENTS:
        R = R0 @ Rotation.from_euler("xyz", a, degrees=True).as_matrix()
        out.append(make_transform(R, tip - R @ H_E_T[:3, 3]))
    return np.array(out)


@pytest.fixture
def cell_file(tmp_path: Path) -> Path:
    cell = Cell(robot="kuka_kr8_r1620",
                tool=Tool(name="pen", tcp=make_transform(rot_y(np.pi / 2), [0.15, 0, 0])),
                workpiece_pose=make_transform(None, [0.9, 0.0, 0.3]))
    p = tmp_path / "cell.json"
    p.write_text(json.dumps(cell.model_dump(mode="json")))
    return p


def test_cli_tcp_from_e6pos_and_apply(tmp_path: Path, cell_file: Path,
                                      capsys: pytest.CaptureFixture[str]) -> None:
    H_E_T = make_transform(None, [0.012, -0.004, 0.187])
    f = tmp_path / "tcp.csv"
    f.write_text(_e6pos_csv(_tcp_poses(H_E_T, np.array([0.9, 0.05, 0.35])), labels=True))
    out_cell = tmp_path / "cell2.json"
    rc = main(["calibrate", "tcp", str(f), "--cell", str(cell_file), "--write", str(out_cell)])
    out = json.loads(capsys.readouterr().out)
    assert rc == 0
    k = out["result"]["kuka"]
    assert np.allclose([k["X"], k["Y"], k["Z"]], [12.0, -4.0, 187.0], atol=1e-3)
    assert out["result"]["verdict"]["ok"] and "P" in out["result"]["verdict"]["message"]
    new = Cell.model_validate(json.loads(out_cell.read_text()))
    assert np.allclose(np.asarray(new.tool.tcp)[:3, 3], H_E_T[:3, 3], atol=1e-6)
    assert "tool.tcp" in out["cell_changes"]


def test_cli_base_from_joint_values(tmp_path: Path, cell_file: Path,
                                    capsys: pytest.CaptureFixture[str]) -> None:
    """Joint values (deg) -> robot FK -> TCP points -> BASE 3-point."""
    r = robot_model("kuka_kr8_r1620")
    H_E_T = make_transform(rot_y(np.pi / 2), [0.15, 0, 0])
    H_B_base = make_transform(Rotation.from_euler("z", 10, degrees=True).as_matrix(),
                              [0.85, -0.1, 0.2])
    pts = [H_B_base[:3, :3] @ p + H_B_base[:3, 3]
           for p in ([0, 0, 0], [0.2, 0, 0], [0.1, 0.15, 0])]
    rows = ["A1,A2,A3,A4,A5,A6"]
    for p in pts:
        # the TCP pointing down (tool x = -z of the base) onto p
        q = r.ik(make_transform(rot_y(np.pi / 2), p) @ inv(H_E_T))[0]
        assert np.allclose(r.fk(q) @ H_E_T[:, 3], [*p, 1.0], atol=1e-9)
        rows.append(",".join(f"{a:.9f}" for a in r.to_controller(q)))
    f = tmp_path / "base.csv"
    f.write_text("\n".join(rows) + "\n")
    rc = main(["calibrate", "base", str(f), "--cell", str(cell_file)])
    res = json.loads(capsys.readouterr().out)["result"]
    assert rc == 0
    H = np.asarray(res["H"])
    assert np.allclose(H, H_B_base, atol=1e-6)


def test_bad_rows_are_named(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    good = _e6pos_csv(_tcp_poses(make_transform(None, [0, 0, 0.2]), np.array([0.9, 0, 0.3])))
    lines = good.splitlines()
    lines[3] = lines[3].replace(lines[3].split(",")[1], "12,5", 1)   # a decimal comma
    f = tmp_path / "bad.csv"
    f.write_text("\n".join(lines))
    rc = main(["calibrate", "tcp", str(f)])
    err = capsys.readouterr().err
    assert rc == 2 and "row 4" in err
    with pytest.raises(InvalidInput) as e:
        parse_measurements("X,Y,Z,A,B,C\n1,2,3,0,0,0\n1,2,3,0,x,0\n", name="m.csv")
    assert e.value.field == "m.csv.row3.B" and e.value.details["row"] == 3
    with pytest.raises(InvalidInput) as e:
        parse_measurements("X,Y,Z,A,B,C\n1,2,3,0,0,0\n1,2,3,0,400,0\n", name="m.csv")
    assert "row 3" in e.value.message and "radians" in e.value.message
    with pytest.raises(InvalidInput) as e:
        parse_measurements("A1,A2,A3,A4,A5,A6\n0,-90,90,0,45,0\n0,-90,90,0,45,400\n",
                           robot=robot_model("kuka_kr8_r1620"), name="j.csv")
    assert e.value.field == "j.csv.row3.A6"
    with pytest.raises(InvalidInput) as e:
        parse_measurements("1,2,3,0,0,0\n", name="m.csv")
    assert e.value.field == "m.csv.row1"
    m = parse_measurements("X,Y,Z,A,B,C\n100,0,0,90,0,0\n", name="m.csv")
    assert np.allclose(m.H[0], kuka_frame_to_matrix([100, 0, 0, 90, 0, 0]))


def test_cli_register_with_a_mesh_and_write(tmp_path: Path, cell_file: Path,
                                            capsys: pytest.CaptureFixture[str]) -> None:
    from cellsvc.calibration.registration import suggest_touch_points
    from cellsvc.geometry import generate
    from cellsvc.transforms import rot_z

    mesh = generate.blob(radius=0.15, bumps=8, amplitude=0.8, width=0.4, seed=3)
    stl = tmp_path / "part.stl"
    stl.write_bytes(mesh.copy().apply_scale(1000.0).export(file_type="stl"))
    cell = Cell.model_validate(json.loads(cell_file.read_text()))
    H_true = np.asarray(cell.workpiece_pose) @ make_transform(rot_z(np.radians(0.4)),
                                                              [1e-3, -5e-4, 2e-4])
    H_E_T = np.asarray(cell.tool.tcp)
    pts = suggest_touch_points(mesh, 8) @ H_true[:3, :3].T + H_true[:3, 3]
    H = np.array([make_transform(rot_y(np.pi / 2), p) @ inv(H_E_T) for p in pts])  # W = B
    f = tmp_path / "touch.csv"
    f.write_text(_e6pos_csv(H))
    out_cell = tmp_path / "measured.json"
    rc = main(["calibrate", "register", str(f), "--cell", str(cell_file), "--mesh", str(stl),
               "--units", "mm", "--write", str(out_cell)])
    out = json.loads(capsys.readouterr().out)
    assert rc == 0, out
    new = Cell.model_validate(json.loads(out_cell.read_text()))
    assert np.allclose(np.asarray(new.workpiece_pose), H_true, atol=2e-5)
    corr = out["result"]["extra"]["correction_from_cad"]
    assert corr["rpy_deg"][2] == pytest.approx(0.4, abs=0.01)
    # All points on one face of a box: exit 1, the verdict names the free DoF.
    box = tmp_path / "box.stl"
    box.write_bytes(generate.box((0.3, 0.2, 0.1)).apply_scale(1000.0).export(file_type="stl"))
    top = np.array([[0.1, 0.05, 0.05], [-0.1, 0.02, 0.05], [0.0, -0.08, 0.05],
                    [0.05, -0.05, 0.05], [-0.12, 0.08, 0.05], [0.0, 0.0, 0.05]])
    W = top + np.asarray(cell.workpiece_pose)[:3, 3]
    f.write_text(_e6pos_csv(np.array([make_transform(rot_y(np.pi / 2), p) @ inv(H_E_T)
                                      for p in W])))
    rc = main(["calibrate", "register", str(f), "--cell", str(cell_file), "--mesh", str(box),
               "--units", "mm"])
    cap = capsys.readouterr()
    assert rc == 1 and "do not constrain all six DoF" in cap.err
    assert json.loads(cap.out)["result"]["conditioning"]["degenerate"] is True

"""Over HTTP (SQLite, in-process worker): a plan; the part registered from a measurement
file and applied as a new cell version (audited); bad rows answered 422 naming the row;
the job re-planned on the measured cell as a rerun tied to the original, its diff in the
rerun's comparison and the plans diff, the rerun in the audit log."""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any

import numpy as np
import pytest
from fastapi.testclient import TestClient

from cellsvc.api.app import create_app
from cellsvc.calibration.registration import suggest_touch_points
from cellsvc.demo import demo_jobs
from cellsvc.geometry import load_mesh
from cellsvc.settings import Settings
from cellsvc.store import repo
from cellsvc.transforms import inv, make_transform, rot_y, rot_z
from cellsvc.units import matrix_to_kuka_frame
from tests.service.helpers import ThreadWorkers, wait_job


@pytest.fixture
def svc(db_url: str) -> Iterator[tuple[TestClient, dict[str, str]]]:
    app = create_app(Settings(database_url=db_url, poll_interval_s=0.05, lease_seconds=30))
    with app.state.queue.session() as s:
        tok = repo.create_token(s, "plant", ["submit"], "alice")
        adm = repo.create_token(s, "plant", ["admin"], "root")
    with TestClient(app, raise_server_exceptions=False) as c, \
            ThreadWorkers(app.state.queue, 1):
        yield c, {"user": {"Authorization": f"Bearer {tok['token']}"},
                  "admin": {"Authorization": f"Bearer {adm['token']}"}}
    app.state.queue.engine.dispose()


def _touch_csv(pts_W: np.ndarray, H_W_B: np.ndarray, H_E_T: np.ndarray) -> str:
    """E6POS flange poses (mm/deg) that put the TCP on each point (pen pointing down)."""
    lines = ["X,Y,Z,A,B,C,label"]
    for i, p in enumerate(pts_W):
        p_B = (inv(H_W_B) @ np.append(p, 1.0))[:3]
        H_B_E = make_transform(rot_y(np.pi / 2) @ rot_z(0.1 * i), p_B) @ inv(H_E_T)
        lines.append(",".join(f"{v:.5f}" for v in matrix_to_kuka_frame(H_B_E)) + f",T{i + 1}")
    return "\n".join(lines) + "\n"


@pytest.mark.parametrize("db_url", ["sqlite"], indirect=True)
def test_register_apply_rerun_and_audit(svc: Any) -> None:
    c, h = svc
    demo = demo_jobs()[0]
    cell_body = demo["resources"]["cell"]["body"]
    cell = c.post("/v1/cells", headers=h["user"], json={"name": "kr8", "body": cell_body}).json()
    stl = demo["resources"]["workpiece"]["data"]
    part = c.post("/v1/workpieces", headers=h["user"], data={"name": "blob", "units": "mm"},
                  files={"file": ("blob.stl", stl, "model/stl")}).json()
    payload = {**demo["payload"], "pattern": {"generate": "circle", "params": {"radius": 0.02}},
               "targets": ["kuka_krl"], "feasibility_map": False, "seed": 7,
               "planner": "fast"}
    req = {"type": "pipeline", "payload": payload,
           "resources": {"cell": {"kind": "cell", "id": cell["id"]},
                         "workpiece": {"kind": "workpiece", "id": part["id"]}}}
    a = wait_job(c, h["user"], c.post("/v1/jobs", headers=h["user"], json=req).json()["id"])
    assert a["state"] == "succeeded", a["error"]

    # The real part sits 1.5 mm off in y and 0.3 deg about z.
    mesh = load_mesh(stl, units="mm", file_type="stl")
    H_cad = np.asarray(cell_body["workpiece_pose"], float)
    H_true = H_cad @ make_transform(rot_z(np.radians(0.3)), [0.0, 1.5e-3, 0.0])
    pts_P = suggest_touch_points(mesh, 10)
    pts_W = pts_P @ H_true[:3, :3].T + H_true[:3, 3]
    csv = _touch_csv(pts_W, np.asarray(cell_body["base"], float),
                     np.asarray(cell_body["tool"]["tcp"], float))
    form = {"cell": cell["id"], "workpiece": part["id"], "apply": "true"}
    r = c.post("/v1/calibration/register", headers=h["user"], data=form,
               files={"file": ("touch.csv", csv, "text/csv")})
    assert r.status_code == 200, r.text
    out = r.json()
    res = out["result"]
    assert res["verdict"]["ok"] and not res["conditioning"]["degenerate"]
    H = np.asarray(res["H"])
    assert np.linalg.norm(H[:3, 3] - H_true[:3, 3]) < 1e-5
    assert len(res["residuals_mm"]) == 10
    assert out["applied"]["version"] == 2 and "workpiece_pose" in out["applied"]["changes"]
    got = c.get(f"/v1/cells/{cell['id']}", headers=h["user"]).json()
    assert got["version"] == 2
    assert np.allclose(got["body"]["workpiece_pose"], H, atol=1e-9)

    # A bad row: 422 problem+json naming the file, the row and the column.
    bad = csv.splitlines()
    bad[4] = bad[4].replace(bad[4].split(",")[2], "n/a", 1)
    r = c.post("/v1/calibration/register", headers=h["user"], data=form,
               files={"file": ("touch.csv", "\n".join(bad), "text/csv")})
    assert r.status_code == 422, r.text
    prob = r.json()
    assert prob["field"] == "touch.csv.row5.Z" and "row 5" in prob["detail"]
    assert c.get(f"/v1/cells/{cell['id']}", headers=h["user"]).json()["version"] == 2

    # Re-plan the job on the measured cell: a rerun tied to the original, with the diff.
    r = c.post("/v1/calibration/rerun", headers=h["user"],
               json={"of": a["id"], "cell": cell["id"]})
    assert r.status_code == 201, r.text
    rr = wait_job(c, h["user"], r.json()["id"])
    assert rr["state"] == "succeeded", rr["error"]
    cmp_ = rr["result"]["comparison"]
    assert cmp_["of"] == a["id"] and cmp_["identical"] is False
    assert not cmp_["plan_hash"]["same"]
    assert cmp_["calibration"]["cell_version"] == 2
    assert any(p["changed_lines"] > 0 for p in cmp_["programs"].values()
               if not p["identical"])
    assert cmp_["calibration"]["method"] == "register"
    assert len(cmp_["calibration"]["result"]["residuals_mm"]) == 10
    # Robustness: the original program around the CAD pose, the same program against the
    # measured part (1.5 mm off in y: beyond its 0.1 mm band, it no longer holds), the
    # re-planned program at the measured pose.
    rob = rr["result"]["commissioning"]["robustness"]
    before, unchanged, after = (rob["before (CAD pose)"],
                                rob["unchanged program, measured part"],
                                rob["after re-planning"])
    assert before["baseline_ok"] and after["baseline_ok"]
    assert not unchanged["baseline_ok"] and "does not hold" in unchanged["sentence"]
    assert 0 < before["symmetric"]["y"] < 1.5
    names = {x["name"] for x in rr["result"]["artifacts"]}
    assert "DEMO_KR8_STAR_calibration.html" in names
    page = c.get(f"/v1/jobs/{rr['id']}/artifacts/DEMO_KR8_STAR_calibration.html",
                 headers=h["user"])
    assert page.status_code == 200 and "Misplacement robustness" in page.text
    assert "T1" in page.text and "<svg" in page.text
    assert "registered vs CAD pose" in page.text and "+1.5" in page.text
    assert "distance to the surface at the CAD pose" in page.text
    rec = c.get(f"/v1/plans/{rr['id']}", headers=h["user"]).json()
    assert rec["rerun_of"] == a["id"]
    assert rec["cell_version"] == 2 and rec["snapshot"]["resources"]["cell"]["version"] == 2
    d = c.get("/v1/plans/diff", params={"a": a["id"], "b": rr["id"]}, headers=h["user"])
    assert d.status_code == 200, d.text
    assert any("workpiece_pose" in k for k in d.json()["cell_changes"])
    ev = c.get("/v1/audit/events", headers=h["admin"]).json()["items"]
    acts = {(e["action"], e["subject"].split("@")[0]) for e in ev}
    assert ("job.rerun", rr["id"]) in acts and ("cell.update", cell["id"]) in acts
    upd = next(e for e in ev if e["action"] == "cell.update")
    assert upd["details"]["calibration"] == "register"


@pytest.mark.parametrize("db_url", ["sqlite"], indirect=True)
def test_tcp_from_joint_values_applied_and_bad_rows_422(svc: Any) -> None:
    from scipy.spatial.transform import Rotation

    from cellsvc.kinematics import robot_model

    c, h = svc
    cell_body = demo_jobs()[0]["resources"]["cell"]["body"]
    cell = c.post("/v1/cells", headers=h["user"], json={"name": "kr8", "body": cell_body}).json()
    r8 = robot_model("kuka_kr8_r1620")
    t_true = np.array([0.16, 0.01, -0.005])
    tip = np.array([0.85, 0.05, 0.25])
    rows = ["A1,A2,A3,A4,A5,A6,label"]
    for i, a in enumerate(([0, 0, 0], [25, 0, 0], [0, 25, 0], [-20, -15, 30], [15, -20, -40])):
        R = rot_y(np.pi / 2) @ Rotation.from_euler("xyz", a, degrees=True).as_matrix()
        q = r8.ik(make_transform(R, tip - R @ t_true))[0]
        rows.append(",".join(f"{v:.8f}" for v in r8.to_controller(q)) + f",pose{i + 1}")
    csv = "\n".join(rows) + "\n"
    r = c.post("/v1/calibration/tcp", headers=h["user"],
               data={"cell": cell["id"], "apply": "true"},
               files={"file": ("tcp.csv", csv, "text/csv")})
    assert r.status_code == 200, r.text
    out = r.json()
    assert np.allclose(np.asarray(out["result"]["H"])[:3, 3], t_true, atol=1e-6)
    assert out["applied"]["version"] == 2 and "tool.tcp" in out["applied"]["changes"]
    tcp = np.asarray(c.get(f"/v1/cells/{cell['id']}", headers=h["user"]).json()
                     ["body"]["tool"]["tcp"])
    assert np.allclose(tcp[:3, 3], t_true, atol=1e-6)
    # A6 beyond its range on row 4: 422 naming it; nothing applied.
    bad = csv.splitlines()
    f = bad[3].split(",")
    f[5] = "400"
    bad[3] = ",".join(f)
    r = c.post("/v1/calibration/tcp", headers=h["user"], data={"cell": cell["id"],
                                                               "apply": "true"},
               files={"file": ("tcp.csv", "\n".join(bad), "text/csv")})
    assert r.status_code == 422 and r.json()["field"] == "tcp.csv.row4.A6", r.text
    assert c.get(f"/v1/cells/{cell['id']}", headers=h["user"]).json()["version"] == 2
    # Four times the same pose: degenerate, answered (not a 500), nothing to apply blindly.
    same = "\n".join([csv.splitlines()[0]] + [csv.splitlines()[1]] * 4) + "\n"
    r = c.post("/v1/calibration/tcp", headers=h["user"], data={"cell": cell["id"]},
               files={"file": ("same.csv", same, "text/csv")})
    assert r.status_code == 200, r.text
    res = r.json()["result"]
    assert res["conditioning"]["degenerate"] and not res["verdict"]["ok"]
    # No header: 422 naming row 1.
    r = c.post("/v1/calibration/base", headers=h["user"], data={"cell": cell["id"]},
               files={"file": ("b.csv", "1,2,3,0,0,0\n", "text/csv")})
    assert r.status_code == 422 and r.json()["field"] == "b.csv.row1"


@pytest.mark.parametrize("db_url", ["sqlite"], indirect=True)
def test_upload_page_is_static_and_locked_down(svc: Any) -> None:
    c, _ = svc
    r = c.get("/calibration")
    assert r.status_code == 200 and "text/html" in r.headers["content-type"]
    csp = r.headers["content-security-policy"]
    assert "script-src 'self'" in csp and "form-action 'none'" in csp and "unsafe-inline'" \
        not in csp.split("script-src")[1].split(";")[0]
    assert '<script src="/calibration/calibration.js">' in r.text
    js = c.get("/calibration/calibration.js")
    assert js.status_code == 200 and "/v1/calibration/" in js.text
    assert "innerHTML" not in js.text            # server text only through textContent
    assert "/calibration" not in c.get("/v1/openapi.json").json()["paths"]

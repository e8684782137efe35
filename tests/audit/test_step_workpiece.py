"""STEP workpieces: a STEP file written by the test (tests/geometry/step_text.py) loads
through OpenCASCADE (cascadio) to the chordal tolerance asked for, uploads as a workpiece
(tessellated once; the STEP source stays stored) and plans through the queue."""

from __future__ import annotations

import math

import numpy as np
import pytest
from fastapi.testclient import TestClient

from cellsvc.api.app import create_app
from cellsvc.demo import demo_jobs
from cellsvc.errors import InvalidInput
from cellsvc.geometry import load_mesh
from cellsvc.settings import Settings
from cellsvc.store import repo
from tests.geometry.step_text import box_step, cylinder_step
from tests.service.helpers import ThreadWorkers, wait_job


def test_box_loads_exactly_in_metres() -> None:
    m = load_mesh(box_step((40.0, 30.0, 20.0)).encode(), units="mm")
    assert np.allclose(m.extents, [0.04, 0.03, 0.02], atol=1e-7)
    assert m.is_watertight and m.volume == pytest.approx(0.04 * 0.03 * 0.02, rel=1e-5)
    assert m.metadata["cellsvc_report"]["step"]["chordal_tolerance_mm"] == 0.05


@pytest.mark.parametrize("tol_mm", [0.5, 0.02])
def test_cylinder_within_the_chordal_tolerance(tol_mm: float) -> None:
    r, h = 25.0, 40.0
    m = load_mesh(cylinder_step(r, h).encode(), file_type="step", chordal_tolerance_mm=tol_mm)
    assert m.is_watertight
    # every vertex on the exact surface; every triangle within tol of it (chord sagitta)
    rad = np.hypot(m.vertices[:, 0], m.vertices[:, 1]) * 1e3
    side = m.vertices[:, 2] * 1e3
    on_rim = rad > r - 1e-3
    assert np.all(rad <= r + 1e-3) and on_rim.sum() >= 6
    assert side.min() == pytest.approx(0, abs=1e-4) and side.max() == pytest.approx(h, abs=1e-4)
    tri = m.vertices[m.faces] * 1e3
    cen = tri.mean(axis=1)
    lateral = np.abs(m.face_normals[:, 2]) < 0.5
    dist = r - np.hypot(cen[lateral, 0], cen[lateral, 1])
    assert dist.max() <= tol_mm + 1e-6
    v_exact = math.pi * (r * 1e-3) ** 2 * h * 1e-3
    assert 0 < v_exact - m.volume <= 2 * math.pi * r * 1e-3 * tol_mm * 1e-3 * h * 1e-3


def test_finer_tolerance_gives_more_triangles_and_garbage_is_refused() -> None:
    data = cylinder_step().encode()
    coarse = load_mesh(data, chordal_tolerance_mm=0.5)
    fine = load_mesh(data, chordal_tolerance_mm=0.02)
    assert len(fine.faces) > 2 * len(coarse.faces)
    with pytest.raises(InvalidInput):
        load_mesh(b"ISO-10303-21;\nHEADER;\nENDSEC;\nDATA;\nENDSEC;\nEND-ISO-10303-21;\n")


def test_step_upload_and_plan(sqlite_url: str) -> None:
    app = create_app(Settings(database_url=sqlite_url, poll_interval_s=0.05))
    with app.state.queue.session() as s:
        tok = repo.create_token(s, "plant", ["submit"], "cad")
    h = {"Authorization": f"Bearer {tok['token']}"}
    step = box_step((200.0, 160.0, 40.0), name="plate").encode()
    demo = demo_jobs()[0]
    with TestClient(app, raise_server_exceptions=False) as c, \
            ThreadWorkers(app.state.queue, 1):
        bad = c.post("/v1/workpieces", headers=h, data={"name": "x", "chordal_tolerance_mm": "0"},
                     files={"file": ("plate.step", step, "model/step")})
        assert bad.status_code == 422, bad.text
        r = c.post("/v1/workpieces", headers=h,
                   data={"name": "plate", "chordal_tolerance_mm": "0.1"},
                   files={"file": ("plate.stp", step, "model/step")})
        assert r.status_code == 201, r.text
        body = r.json()["body"]
        assert body["file_type"] == "stl" and body["units"] == "m"
        assert body["source"]["file_type"] == "stp"
        assert body["source"]["chordal_tolerance_mm"] == 0.1
        assert np.allclose(body["stats"]["extent_m"], [0.2, 0.16, 0.04], atol=1e-6)
        src = c.get(f"/v1/artifacts/{body['source']['artifact']}", headers=h)
        assert src.status_code == 200 and src.content == step
        cell = c.post("/v1/cells", headers=h, json={
            "name": "kr8", "body": demo["resources"]["cell"]["body"]}).json()
        payload = {**demo["payload"], "name": "PLATE",
                   "pattern": {"generate": "circle", "params": {"radius": 0.03}},
                   "projection": {"method": "parallel"}, "targets": ["kuka_krl"],
                   "feasibility_map": False}
        r = c.post("/v1/jobs", headers=h, json={"type": "pipeline", "payload": payload,
                                                "resources": {
                                                    "cell": {"kind": "cell", "id": cell["id"]},
                                                    "workpiece": {"kind": "workpiece",
                                                                  "id": r.json()["id"]}}})
        assert r.status_code == 201, r.text
        job = wait_job(c, h, r.json()["id"])
        assert job["state"] == "succeeded", job["error"]
        assert job["result"]["summary"]["poses"] > 20
        names = {a["name"] for a in job["result"]["artifacts"]}
        assert {"PLATE.src", "PLATE.dat", "PLATE_report.html"} <= names
        rec = c.get(f"/v1/plans/{job['id']}", headers=h).json()
        assert rec["workpiece_sha256"] == body["artifact"]
        assert rec["snapshot"]["resources"]["workpiece"]["body"]["source"]["artifact"] == \
            body["source"]["artifact"]
    app.state.queue.engine.dispose()

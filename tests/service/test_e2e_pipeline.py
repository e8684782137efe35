"""End to end on PostgreSQL, the way an integrator uses the product: resources over HTTP,
the main pipeline job run by real `cellsvc worker` processes, the KRL program downloaded
over HTTP and read back; then a cell edit makes a new version while the old plan stays
auditable against the version it was planned for."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
from collections.abc import Iterator

import pytest
from fastapi.testclient import TestClient

from cellsvc.api.app import create_app
from cellsvc.demo import demo_jobs
from cellsvc.settings import Settings
from cellsvc.store import repo
from tests.service.helpers import wait_job

pytestmark = pytest.mark.postgres


@pytest.fixture
def service(pg_url: str) -> Iterator[tuple[TestClient, dict[str, str], str]]:
    app = create_app(Settings(database_url=pg_url))
    with app.state.queue.session() as s:
        tok = repo.create_token(s, "plant-1", ["submit"])
    with TestClient(app, raise_server_exceptions=False) as c:
        yield c, {"Authorization": f"Bearer {tok['token']}"}, pg_url
    app.state.queue.engine.dispose()


def test_pipeline_over_http_with_worker_processes(
        service: tuple[TestClient, dict[str, str], str]) -> None:
    from postprocessors import parse

    c, h, url = service
    job = demo_jobs()[0]
    cell_body = job["resources"]["cell"]["body"]
    r = c.post("/v1/cells", headers=h, json={"name": "kr8", "body": cell_body})
    assert r.status_code == 201, r.text
    cell = r.json()
    stl = job["resources"]["workpiece"]["data"]
    r = c.post("/v1/workpieces", headers=h, data={"name": "blob", "units": "mm"},
               files={"file": ("blob.stl", stl, "model/stl")})
    assert r.status_code == 201, r.text
    part = r.json()
    payload = {**job["payload"], "pattern": {"generate": "circle", "params": {"radius": 0.02}}}
    req = {"type": "pipeline", "payload": payload,
           "resources": {"cell": {"kind": "cell", "id": cell["id"]},
                         "workpiece": {"kind": "workpiece", "id": part["id"]}}}
    bad = c.post("/v1/jobs", headers=h, json={**req, "payload": {**payload, "planer": "x"}})
    assert bad.status_code == 422 and bad.headers["content-type"].startswith(
        "application/problem+json") and bad.json()["field"] == "payload.planer", bad.text
    r = c.post("/v1/jobs", headers={**h, "Idempotency-Key": "order-1"}, json=req)
    assert r.status_code in (200, 201), r.text
    jid = r.json()["id"]

    env = {**os.environ, "CELLSVC_DATABASE_URL": url, "OPENBLAS_NUM_THREADS": "1"}
    worker = subprocess.Popen([sys.executable, "-m", "cellsvc.cli", "worker",
                               "--concurrency", "2"], env=env,
                              stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
    try:
        done = wait_job(c, h, jid, timeout=300, poll=0.2)
    finally:
        worker.send_signal(signal.SIGTERM)  # drains: no job is left half-done
        out, _ = worker.communicate(timeout=60)
    assert done["state"] == "succeeded", (done.get("error"), out.decode()[-2000:])
    assert worker.returncode == 0, out.decode()[-2000:]

    arts = c.get(f"/v1/jobs/{jid}/artifacts", headers=h).json()
    items = arts["items"] if isinstance(arts, dict) else arts
    names = {a["name"] for a in items}
    assert {"DEMO_KR8_STAR.src", "DEMO_KR8_STAR.dat", "DEMO_KR8_STAR_report.html"} <= names
    files = {}
    for n in ("DEMO_KR8_STAR.src", "DEMO_KR8_STAR.dat"):
        r = c.get(f"/v1/jobs/{jid}/artifacts/{n}", headers=h)
        assert r.status_code == 200 and r.headers["content-type"].startswith("text/plain")
        assert n in r.headers.get("content-disposition", "")
        files[n] = r.text
    prog = parse("kuka_krl", files)
    assert len(prog.points) > 10 and done["result"]["summary"]["cycle_time_s"] > 0

    # Deterministic planning: the in-process core, from the same inputs, writes the same
    # points and speeds as the two worker processes did (only the job id differs).
    from cellsvc.pipeline import PipelineSpec, run_pipeline

    spec = PipelineSpec.model_validate({**payload, "cell": cell_body, "workpiece": {
        "artifact": part["body"]["artifact"], "file_type": "stl", "units": "mm"}})
    local = run_pipeline(spec, get_artifact=lambda sha: stl)
    assert local.files["DEMO_KR8_STAR.dat"].decode() == files["DEMO_KR8_STAR.dat"]
    strip = [ln for ln in files["DEMO_KR8_STAR.src"].splitlines() if not ln.startswith("; job")]
    assert [ln for ln in local.files["DEMO_KR8_STAR.src"].decode().splitlines()
            if not ln.startswith("; job")] == strip

    # The same idempotency key and body returns the same job; another body is a conflict.
    again = c.post("/v1/jobs", headers={**h, "Idempotency-Key": "order-1"}, json=req)
    assert again.status_code == 200 and again.json()["id"] == jid
    other = c.post("/v1/jobs", headers={**h, "Idempotency-Key": "order-1"},
                   json={**req, "priority": 5})
    assert other.status_code == 409

    # Editing the cell makes version 2; the finished job still names version 1, which
    # stays readable for audits.
    moved = {**cell_body, "name": "kr8-moved"}
    r = c.put(f"/v1/cells/{cell['id']}", headers=h, json={"name": "kr8", "body": moved})
    assert r.status_code == 200 and r.json()["version"] == 2
    assert done["result"]["inputs"]["cell"]["version"] == 1
    v1 = c.get(f"/v1/cells/{cell['id']}?version=1", headers=h).json()
    assert v1["body"]["name"] == cell_body["name"]

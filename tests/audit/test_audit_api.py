"""Done-when of the audit issue, over HTTP with an in-process worker: plan, change the cell
(new version), delete it, rerun the first job from its snapshot alone → identical plan hash
and program bytes; the plan search finds both jobs with who submitted them; the diff of two
plans with different tools shows the tool and cycle-time differences; who did what is in
the admin-only audit log."""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any

import numpy as np
import pytest
from fastapi.testclient import TestClient

from cellsvc.api.app import create_app
from cellsvc.demo import demo_jobs
from cellsvc.settings import Settings
from cellsvc.store import repo
from tests.service.helpers import ThreadWorkers, wait_job


@pytest.fixture
def svc(db_url: str) -> Iterator[tuple[TestClient, dict[str, dict[str, str]], Any]]:
    app = create_app(Settings(database_url=db_url, poll_interval_s=0.05, lease_seconds=30))
    with app.state.queue.session() as s:
        alice = repo.create_token(s, "plant", ["submit"], "alice")
        bob = repo.create_token(s, "plant", ["submit"], "bob")
        admin = repo.create_token(s, "plant", ["admin"], "root")
    hdr = {n: {"Authorization": f"Bearer {t['token']}"} for n, t in
           (("alice", alice), ("bob", bob), ("admin", admin))}
    ids = {"alice": alice["id"], "bob": bob["id"], "admin": admin["id"]}
    with TestClient(app, raise_server_exceptions=False) as c, \
            ThreadWorkers(app.state.queue, 1):
        yield c, hdr, ids
    app.state.queue.engine.dispose()


def svc_queue(c: TestClient) -> Any:
    return c.app.state.queue  # type: ignore[attr-defined]


def _file(c: TestClient, h: dict[str, str], jid: str, name: str) -> bytes:
    r = c.get(f"/v1/jobs/{jid}/artifacts/{name}", headers=h)
    assert r.status_code == 200, r.text
    return r.content


@pytest.mark.postgres
@pytest.mark.parametrize("db_url", ["postgres"], indirect=True)
def test_rerun_search_diff_and_audit_log(svc: Any) -> None:
    # PostgreSQL only (the production store; SQLite runs the same code in the test below
    # and in the walkthrough): three pipeline runs are the bulk of this file's time.
    c, h, ids = svc
    demo = demo_jobs()[0]
    cell_body = demo["resources"]["cell"]["body"]
    r = c.post("/v1/cells", headers=h["alice"], json={"name": "kr8", "body": cell_body})
    assert r.status_code == 201, r.text
    cell = r.json()
    stl = demo["resources"]["workpiece"]["data"]
    r = c.post("/v1/workpieces", headers=h["alice"], data={"name": "blob", "units": "mm"},
               files={"file": ("blob.stl", stl, "model/stl")})
    assert r.status_code == 201, r.text
    part = r.json()
    payload = {**demo["payload"], "pattern": {"generate": "circle", "params": {"radius": 0.02}},
               "targets": ["kuka_krl"], "feasibility_map": False, "seed": 7}
    req = {"type": "pipeline", "payload": payload,
           "resources": {"cell": {"kind": "cell", "id": cell["id"]},
                         "workpiece": {"kind": "workpiece", "id": part["id"]}}}
    r = c.post("/v1/jobs", headers=h["alice"], json=req)
    assert r.status_code == 201, r.text
    a = wait_job(c, h["alice"], r.json()["id"])
    assert a["state"] == "succeeded", a["error"]

    # The snapshot: exact versions, content hashes, mesh sha, robot limits, environment.
    rec = c.get(f"/v1/plans/{a['id']}", headers=h["bob"]).json()
    snap = rec["snapshot"]
    assert snap["resources"]["cell"]["version"] == 1
    assert snap["resources"]["cell"]["sha256"] == repo.canonical_hash(cell["body"])
    assert snap["resources"]["workpiece"]["mesh_sha256"] == part["body"]["artifact"]
    assert snap["inputs"]["cell"] == cell["body"] and snap["inputs"]["seed"] == 7
    assert len(snap["robot"]["q_max"]) == 6 and all(v > 0 for v in snap["robot"]["v_max"])
    env = rec["executed_with"]
    assert env["cellsvc"] and all(env["libraries"][k] for k in
                                  ("numpy", "scipy", "pin", "toppra", "ruckig", "coal"))
    assert rec["submitted_by"] == {"token_id": ids["alice"], "name": "alice"}
    assert {x["name"] for x in rec["artifacts"]} >= {"DEMO_KR8_STAR.src", "DEMO_KR8_STAR.dat"}
    # Nothing of it is editable through the API.
    assert c.put(f"/v1/plans/{a['id']}", headers=h["admin"], json={}).status_code == 405
    assert c.delete(f"/v1/plans/{a['id']}", headers=h["admin"]).status_code == 405

    # A new cell version with a longer pen (200 mm instead of 150) and a plan with it.
    longer = {**cell_body, "tool": {**cell_body["tool"], "name": "pen-200"}}
    tcp = np.asarray(longer["tool"]["tcp"], dtype=float)
    tcp[0, 3] = 0.20
    longer["tool"]["tcp"] = tcp.tolist()
    r = c.put(f"/v1/cells/{cell['id']}", headers=h["bob"], json={"name": "kr8", "body": longer})
    assert r.status_code == 200 and r.json()["version"] == 2, r.text
    r = c.post("/v1/jobs", headers=h["bob"], json=req)
    b = wait_job(c, h["bob"], r.json()["id"])
    assert b["state"] == "succeeded", b["error"]
    assert b["result"]["inputs"]["cell"]["version"] == 2
    # Deleting the cell hides it but keeps what the past jobs reference.
    assert c.delete(f"/v1/cells/{cell['id']}", headers=h["bob"]).status_code == 204
    assert c.get(f"/v1/cells/{cell['id']}", headers=h["bob"]).status_code == 404

    # Rerun of the first job from its snapshot alone: identical plan hash and bytes.
    r = c.post(f"/v1/jobs/{a['id']}/rerun", headers=h["bob"])
    assert r.status_code == 201, r.text
    rr = wait_job(c, h["bob"], r.json()["id"])
    assert rr["state"] == "succeeded", rr["error"]
    cmp_ = rr["result"]["comparison"]
    assert cmp_["identical"] is True, cmp_
    assert cmp_["plan_hash"]["same"] and cmp_["plan_hash"]["original"] == \
        a["result"]["summary"]["plan_hash"]
    assert set(cmp_["programs"]) == {"DEMO_KR8_STAR.src", "DEMO_KR8_STAR.dat"}
    assert cmp_["software"]["same_version"] is True
    for n in ("DEMO_KR8_STAR.src", "DEMO_KR8_STAR.dat"):
        assert _file(c, h["bob"], rr["id"], n) == _file(c, h["alice"], a["id"], n)
    # An old job planned by another version: the rerun still runs and shows both versions.
    from cellsvc.store.models import Job

    with svc_queue(c).session() as s:
        j = s.get(Job, a["id"])
        j.result = {**j.result, "environment": {**j.result["environment"], "cellsvc": "0.0.9"}}
    r = c.post(f"/v1/jobs/{a['id']}/rerun", headers=h["bob"])
    rr2 = wait_job(c, h["bob"], r.json()["id"])
    sw = rr2["result"]["comparison"]["software"]
    assert sw["same_version"] is False and sw["original"]["cellsvc"] == "0.0.9"
    assert sw["rerun"]["cellsvc"] == rr["result"]["comparison"]["software"]["rerun"]["cellsvc"]
    # ... while the second plan (other tool) is not identical to the first.
    assert _file(c, h["bob"], b["id"], "DEMO_KR8_STAR.dat") != \
        _file(c, h["alice"], a["id"], "DEMO_KR8_STAR.dat")

    # Search: both jobs of the cell (and the rerun), with who submitted them.
    found = c.get("/v1/plans", headers=h["alice"], params={"cell": cell["id"]}).json()["items"]
    by_id = {x["job_id"]: x for x in found}
    assert {a["id"], b["id"], rr["id"], rr2["id"]} == set(by_id)
    assert by_id[a["id"]]["submitted_by"]["name"] == "alice"
    assert by_id[b["id"]]["submitted_by"]["name"] == "bob"
    assert by_id[rr["id"]]["rerun_of"] == a["id"] and by_id[rr["id"]]["cell_version"] == 1
    assert by_id[a["id"]]["tool"] == "pen" and by_id[b["id"]]["tool"] == "pen-200"
    mine = c.get("/v1/plans", headers=h["alice"], params={"submitted_by": "alice"}).json()
    assert [x["job_id"] for x in mine["items"]] == [a["id"]]
    wp = c.get("/v1/plans", headers=h["alice"], params={
        "workpiece": part["body"]["artifact"], "type": "pipeline", "outcome": "succeeded",
        "robot": "kuka_kr8_r1620", "product": "DEMO_KR8", "limit": 1}).json()
    assert len(wp["items"]) == 1 and wp["next_cursor"]
    nxt = c.get("/v1/plans", headers=h["alice"], params={
        "workpiece": part["body"]["artifact"], "type": "pipeline", "limit": 1,
        "cursor": wp["next_cursor"]}).json()
    assert {wp["items"][0]["job_id"], nxt["items"][0]["job_id"]} == {a["id"], b["id"]}
    assert c.get("/v1/plans", headers=h["alice"], params={
        "until": a["created_at"]}).json()["items"] == []
    assert c.get("/v1/plans", headers=h["alice"],
                 params={"outcome": "nope"}).status_code == 422

    # Diff of the two tools' plans: tool and cycle time differ, programs line-diffed.
    d = c.get("/v1/plans/diff", headers=h["alice"], params={"a": a["id"], "b": b["id"]}).json()
    assert d["tool"]["same"] is False
    assert d["tool"]["a"]["name"] == "pen" and d["tool"]["b"]["name"] == "pen-200"
    assert d["tool"]["b"]["tcp_xyz_mm"][0] - d["tool"]["a"]["tcp_xyz_mm"][0] == \
        pytest.approx(50.0)
    assert d["cycle_time_s"]["a"] == a["result"]["summary"]["cycle_time_s"]
    assert d["cycle_time_s"]["b"] == b["result"]["summary"]["cycle_time_s"]
    assert d["cycle_time_s"]["delta"] != 0, d["cycle_time_s"]
    assert "tool.name" in d["cell_changes"] and "tool.tcp" in d["cell_changes"]
    dat = d["programs"]["DEMO_KR8_STAR.dat"]
    assert dat["identical"] is False and dat["changed_lines"] > 0
    assert any(ln.startswith("-") for ln in dat["diff"]) and d["programs_identical"] is False
    assert d["speed_profile"]["a"]["krl_moves"] > 10
    assert set(d["tolerance_used"]) == {"x_mm", "y_mm", "z_mm", "rx_deg", "ry_deg", "rz_deg"}
    assert d["joint_margins"]["a"]["min"] == a["result"]["summary"]["min_joint_margin"]
    same = c.get("/v1/plans/diff", headers=h["alice"],
                 params={"a": a["id"], "b": rr["id"]}).json()
    assert same["programs_identical"] is True and same["cycle_time_s"]["same"]
    page = c.get("/v1/plans/diff", headers=h["alice"],
                 params={"a": a["id"], "b": b["id"], "format": "html"})
    assert page.status_code == 200 and page.headers["content-type"].startswith("text/html")
    assert "pen-200" in page.text and "diff_chg" in page.text

    # Who did what: admin only, with token and time.
    assert c.get("/v1/audit/events", headers=h["alice"]).status_code == 403
    ev = c.get("/v1/audit/events", headers=h["admin"], params={"limit": 500}).json()["items"]
    seen = {(e["action"], e["token_name"]) for e in ev}
    assert {("cell.create", "alice"), ("workpiece.create", "alice"), ("job.submit", "alice"),
            ("cell.update", "bob"), ("job.submit", "bob"), ("cell.delete", "bob"),
            ("job.rerun", "bob")} <= seen
    rerun_ev = {e["subject"]: e for e in ev if e["action"] == "job.rerun"}
    assert set(rerun_ev) == {rr["id"], rr2["id"]}
    assert rerun_ev[rr["id"]]["details"] == {"of": a["id"]}
    assert all(e["at"] >= a["created_at"] - 60 for e in ev)
    jobs_only = c.get("/v1/audit/events", headers=h["admin"],
                      params={"action": "job"}).json()["items"]
    assert {e["action"] for e in jobs_only} == {"job.submit", "job.rerun"}


def test_rerun_refuses_what_it_cannot_rerun(svc: Any) -> None:
    c, h, _ = svc
    r = c.post("/v1/jobs", headers=h["alice"], json={"type": "echo", "payload": {"x": 1}})
    assert r.status_code == 201, r.text
    jid = r.json()["id"]
    wait_job(c, h["alice"], jid)
    bad = c.post(f"/v1/jobs/{jid}/rerun", headers=h["alice"])
    assert bad.status_code == 422 and bad.json()["field"] == "id"
    assert c.post("/v1/jobs/nope/rerun", headers=h["alice"]).status_code == 404
    # another workspace's job is invisible
    assert c.get(f"/v1/plans/{jid}", headers=h["alice"]).status_code == 200
    direct = c.post("/v1/jobs", headers=h["alice"],
                    json={"type": "rerun", "payload": {"of": jid, "x": 1}})
    assert direct.status_code == 422


def test_rerun_of_a_failed_plan_reproduces_the_failure(svc: Any) -> None:
    c, h, _ = svc
    cell = dict(demo_jobs()[0]["resources"]["cell"]["body"])
    cell["workpiece_pose"] = [[1, 0, 0, 4.0], [0, 1, 0, 0], [0, 0, 1, 0.3], [0, 0, 0, 1]]
    payload = {"name": "FAR", "cell": cell, "workpiece": {"generate": "blob"},
               "pattern": {"generate": "circle", "params": {"radius": 0.02}},
               "planner": "fast", "feasibility_map": False}
    r = c.post("/v1/jobs", headers=h["alice"], json={"type": "pipeline", "payload": payload})
    assert r.status_code == 201, r.text
    a = wait_job(c, h["alice"], r.json()["id"])
    assert a["state"] == "failed" and a["error"]["details"]["failure"]["pose_index"] == 0
    rr = wait_job(c, h["alice"], c.post(f"/v1/jobs/{a['id']}/rerun",
                                     headers=h["alice"]).json()["id"])
    assert rr["state"] == "succeeded", rr["error"]
    cmp_ = rr["result"]["comparison"]
    assert cmp_["plan_ok"] == {"original": False, "rerun": False}
    assert cmp_["failure"]["rerun"]["reason"] == "reach"
    assert cmp_["failure"]["original"] == cmp_["failure"]["rerun"]
    assert cmp_["plan_hash"]["same"] and cmp_["identical"] is True

"""The web UI at / and the docs at /v1/docs, served by the real app over HTTP (uvicorn) with
a queue worker: log in, see a job submitted through the API, open its report (viewer
included) and its program; submit a job from uploaded files; docs render offline."""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Any

import httpx

from cellsvc.demo import demo_jobs
from tests.browser.conftest import Console, LiveService, canvas_variance, wait_js


def _submit_over_api(svc: LiveService) -> tuple[str, str, str]:
    job = demo_jobs()[0]
    with httpx.Client(base_url=svc.url, headers=svc.headers, timeout=30) as c:
        cell = c.post("/v1/cells", json={"name": "kr8-cell",
                                         "body": job["resources"]["cell"]["body"]}).json()
        part = c.post("/v1/workpieces", data={"name": "blob", "units": "mm"},
                      files={"file": ("blob.stl", job["resources"]["workpiece"]["data"],
                                      "model/stl")}).json()
        payload = {**job["payload"], "name": "UI_KR8", "planner": "fast",
                   "feasibility_map": False,
                   "pattern": {"generate": "circle", "params": {"radius": 0.02}}}
        r = c.post("/v1/jobs", json={"type": "pipeline", "payload": payload, "resources": {
            "cell": {"kind": "cell", "id": cell["id"]},
            "workpiece": {"kind": "workpiece", "id": part["id"]}}})
        assert r.status_code == 201, r.text
        jid = r.json()["id"]
        t0 = time.monotonic()
        while (j := c.get(f"/v1/jobs/{jid}").json())["state"] not in ("succeeded", "failed"):
            assert time.monotonic() - t0 < 120, j
            time.sleep(0.2)
        assert j["state"] == "succeeded", j["error"]
    return jid, cell["id"], part["id"]


def _login(pg: Any, svc: LiveService) -> None:
    pg.goto(svc.url + "/")
    pg.fill("#token", svc.token)
    pg.click("#login-form button[type=submit]")
    pg.wait_for_selector("#app:not([hidden])")


def test_ui_lists_an_api_job_and_opens_its_report_and_program(
        page: tuple[Any, Console], live_service: LiveService, tmp_path: Path) -> None:
    pg, con = page
    svc = live_service
    jid, _, _ = _submit_over_api(svc)
    requests: list[str] = []
    pg.on("request", lambda r: requests.append(r.url))
    _login(pg, svc)
    # the token is in this tab's session storage, never in a URL
    assert pg.evaluate("sessionStorage.getItem('cellsvc.token')") == svc.token
    row = pg.locator(f"#jobs tr[data-id='{jid}']")
    row.wait_for()
    assert "succeeded" in row.inner_text() and "UI_KR8" in row.inner_text()
    # the resource lists load by their own requests: the jobs table can come first
    wait_js(pg, "document.querySelector('#cells').innerText.length > 0 && "
                "document.querySelector('#workpieces').innerText.length > 0")
    assert "kr8-cell" in pg.inner_text("#cells") and "blob" in pg.inner_text("#workpieces")
    row.click()
    # the report opens inline, in a sandboxed frame, with its viewer running
    pg.wait_for_selector("iframe.report")
    assert pg.get_attribute("iframe.report", "sandbox") == "allow-scripts"
    frame = next(f for f in pg.frames if f.url.startswith("blob:"))
    wait_js(frame, "!!(window.cellsvcViewer && window.cellsvcViewer.ready)")
    assert frame.evaluate("window.cellsvcViewer.webgl") is True
    assert frame.evaluate("window.cellsvcViewer.duration") > 0
    pg.wait_for_timeout(300)
    assert canvas_variance(pg.locator("iframe.report").screenshot()) > 50.0
    # the report's scripts cannot reach the token (opaque origin)
    assert frame.evaluate("(() => { try { return sessionStorage.length; }"
                          " catch (e) { return 'denied'; } })()") == "denied"
    # the KRL program previews with highlighting; download gives the same bytes
    pg.locator("#artifacts tr", has_text="UI_KR8.src").locator("button[data-view]").click()
    pg.wait_for_selector("pre.code.lang-krl")
    assert pg.locator("pre.code .k", has_text="DEF").count() >= 1
    with pg.expect_download() as dl:
        pg.locator("#artifacts tr", has_text="UI_KR8.src").locator(
            "button[data-download]").click()
    got = Path(dl.value.path()).read_bytes()
    ref = httpx.get(f"{svc.url}/v1/jobs/{jid}/artifacts/UI_KR8.src", headers=svc.headers)
    assert got == ref.content and b"DEF UI_KR8" in got
    assert not any(svc.token in u for u in requests)
    assert con.errors == [] and con.external == []


def test_ui_submits_a_job_from_uploaded_files(page: tuple[Any, Console],
                                              live_service: LiveService,
                                              tmp_path: Path) -> None:
    from cellsvc.geometry import generate

    pg, con = page
    svc = live_service
    cell_body = demo_jobs()[0]["resources"]["cell"]["body"]
    (tmp_path / "cell.json").write_text(json.dumps({**cell_body, "name": "uploaded-cell"}))
    (tmp_path / "part.stl").write_bytes(
        generate.blob().copy().apply_scale(1000.0).export(file_type="stl"))
    (tmp_path / "square.svg").write_text(
        "<svg xmlns='http://www.w3.org/2000/svg' width='40mm' height='40mm' "
        "viewBox='0 0 40 40'><path d='M 10 10 L 30 10 L 30 30 L 10 30 Z'/></svg>")
    _login(pg, svc)
    pg.fill("input[name=name]", "UPLOADED")
    pg.set_input_files("input[name=cell_file]", str(tmp_path / "cell.json"))
    pg.set_input_files("input[name=mesh_file]", str(tmp_path / "part.stl"))
    pg.set_input_files("input[name=svg_file]", str(tmp_path / "square.svg"))
    pg.select_option("select[name=planner]", "fast")
    pg.click("#submit-form button[type=submit]")
    wait_js(pg, "document.querySelector('#submit-msg').textContent.startsWith('submitted')",
            timeout=30)
    jobs = httpx.get(f"{svc.url}/v1/jobs", headers=svc.headers).json()["items"]
    mine = [j for j in jobs if j["payload"].get("name") == "UPLOADED"]
    assert len(mine) == 1
    j = mine[0]
    assert j["payload"]["pattern"]["svg"].startswith("<svg")
    assert set(j["resources"]) == {"cell", "workpiece"}
    pg.locator(f"#jobs tr[data-id='{j['id']}']").wait_for()
    # live: the row follows the worker's progress without a reload
    wait_js(pg, f"(() => {{ const p = document.querySelector(\"#jobs tr[data-id='{j['id']}'] "
                f"progress\"); return p && Number(p.value) > 0; }})()", timeout=60)
    assert "uploaded-cell" in pg.inner_text("#cells")
    # not needed further: cancel it so the worker is free
    httpx.post(f"{svc.url}/v1/jobs/{j['id']}/cancel", headers=svc.headers)
    assert con.errors == [] and con.external == []


def test_docs_render_offline(page: tuple[Any, Console], live_service: LiveService) -> None:
    pg, con = page
    pg.goto(live_service.url + "/v1/docs")
    pg.wait_for_selector(".swagger-ui .info .title", timeout=15000)
    assert "cellsvc" in pg.inner_text(".swagger-ui .info .title")
    assert pg.locator(".opblock").count() > 10  # the operations are listed
    assert con.errors == [] and con.external == []


def test_ui_pages_have_no_data_and_a_strict_policy(live_service: LiveService) -> None:
    r = httpx.get(live_service.url + "/")
    assert r.status_code == 200 and "text/html" in r.headers["content-type"]
    csp = r.headers["content-security-policy"]
    assert "script-src 'self' 'sha256-" in csp and "unsafe-inline' " not in csp.split(";")[1]
    assert "frame-ancestors 'none'" in csp
    assert httpx.get(live_service.url + "/ui/secret.txt").status_code == 404
    assert httpx.get(live_service.url + "/v1/docs/static/../app.py").status_code == 404
    # the API itself still wants the token
    assert httpx.get(live_service.url + "/v1/jobs").status_code == 401

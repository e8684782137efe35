"""The measurement upload page (/calibration) in a real browser against the live service:
a TCP measured from an uploaded E6POS file, applied as a new cell version; a bad row shown
with the field the API names."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import httpx
import numpy as np
from scipy.spatial.transform import Rotation

from cellsvc.demo import demo_jobs
from cellsvc.transforms import make_transform, rot_y
from cellsvc.units import matrix_to_kuka_frame
from tests.browser.conftest import Console, LiveService, wait_js


def _tcp_csv(t: np.ndarray, tip: np.ndarray) -> str:
    rows = ["X,Y,Z,A,B,C"]
    for a in ([0, 0, 0], [30, 0, 0], [0, 30, 0], [-25, -20, 40], [20, -25, -60]):
        R = rot_y(np.pi / 2) @ Rotation.from_euler("xyz", a, degrees=True).as_matrix()
        rows.append(",".join(f"{v:.5f}" for v in matrix_to_kuka_frame(
            make_transform(R, tip - R @ t))))
    return "\n".join(rows) + "\n"


def test_upload_page_calibrates_and_applies(page: tuple[Any, Console],
                                            live_service: LiveService, tmp_path: Path) -> None:
    pg, con = page
    svc = live_service
    body = demo_jobs()[0]["resources"]["cell"]["body"]
    with httpx.Client(base_url=svc.url, headers=svc.headers, timeout=30) as c:
        cell = c.post("/v1/cells", json={"name": "kr8-cal", "body": body}).json()
    t = np.array([0.155, 0.004, -0.002])
    good = tmp_path / "tcp.csv"
    good.write_text(_tcp_csv(t, np.array([0.9, 0.0, 0.3])))
    pg.goto(svc.url + "/calibration")
    pg.fill("#token", svc.token)
    pg.select_option("#method", "tcp")
    pg.fill("#cell", cell["id"])
    pg.set_input_files("#file", str(good))
    pg.check("#apply")
    pg.click("#go")
    wait_js(pg, "document.querySelector('#out h3') !== null", timeout=30)
    text = pg.inner_text("#out")
    assert "X 155.000" in text and "applied: cell" in text and "version 2" in text
    with httpx.Client(base_url=svc.url, headers=svc.headers, timeout=30) as c:
        got = c.get(f"/v1/cells/{cell['id']}").json()
    assert got["version"] == 2
    assert np.allclose(np.asarray(got["body"]["tool"]["tcp"])[:3, 3], t, atol=1e-6)
    bad = tmp_path / "bad.csv"
    lines = good.read_text().splitlines()
    lines[2] = "1,2,three,0,0,0"
    bad.write_text("\n".join(lines))
    pg.set_input_files("#file", str(bad))
    pg.uncheck("#apply")
    pg.click("#go")
    wait_js(pg, "document.querySelector('#out .bad') !== null", timeout=30)
    assert "bad.csv.row3.Z" in pg.inner_text("#out")
    # a 422 answered by fetch is logged by chromium as a failed resource load; nothing else
    assert all("422" in e for e in con.errors) and con.external == []

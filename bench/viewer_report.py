"""Plan report with the 3D viewer for a ~1,000-pose plan (a fixture beside the part, so the
per-sample contact distances are in it): size (budget 3 MB) and the time
headless chromium needs to open it from disk until the viewer is ready and has drawn
(budget 2 s). Medians of a few opens; machine load printed.

    .venv/bin/python bench/viewer_report.py [--opens 3]
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np

from cellsvc.pipeline import PipelineSpec, run_pipeline
from cellsvc.transforms import make_transform, rot_y

FLAGS = ["--no-sandbox", "--disable-gpu", "--use-angle=swiftshader",
         "--enable-unsafe-swiftshader", "--disable-quic", "--no-first-run",
         "--disable-background-networking", "--disable-component-update", "--disable-sync"]


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--opens", type=int, default=3)
    args = ap.parse_args()
    print(f"machine: {os.cpu_count()} cores, load {os.getloadavg()[0]:.2f}")
    spec = PipelineSpec.model_validate({
        "name": "BENCH_1000",
        "cell": {"robot": "kuka_kr8_r1620",
                 "tool": {"name": "pen", "tcp": make_transform(rot_y(np.pi / 2), [0.15, 0, 0])},
                 "workpiece_pose": make_transform(None, [0.9, 0.0, 0.3]),
                 "home": np.radians([0.0, -90.0, 90.0, 0.0, 45.0, 0.0]),
                 # a fixture beside the part: the report carries the per-sample distances
                 # of links, tool and obstacle (collision / near-miss highlighting)
                 "obstacles": [{"name": "fixture", "shape": {"type": "box",
                                                             "size": [0.2, 0.3, 0.25]},
                                "pose": make_transform(None, [0.9, -0.45, 0.125])}]},
        "workpiece": {"generate": "blob"},
        "pattern": {"generate": "meander", "params": {"width": 0.08, "height": 0.06,
                                                      "spacing": 0.012}},
        "projection": {"method": "lscm", "resolution": 0.0005},
        "process": "drawing", "planner": "fast", "targets": ["kuka_krl"],
        "feasibility_map": False,
    })
    t0 = time.perf_counter()
    out = run_pipeline(spec)
    t_pipe = time.perf_counter() - t0
    assert out.ok, out.summary.get("failure")
    html = out.files["BENCH_1000_report.html"]
    from playwright.sync_api import sync_playwright

    opens: list[float] = []
    in_page: list[float] = []
    with tempfile.TemporaryDirectory() as tmp:
        p = Path(tmp) / "report.html"
        p.write_bytes(html)
        with sync_playwright() as pw:
            b = pw.chromium.launch(executable_path="/usr/bin/chromium", args=FLAGS)
            for _ in range(args.opens):
                pg = b.new_page()
                t0 = time.perf_counter()
                pg.goto(p.as_uri())
                while not pg.evaluate("!!(window.cellsvcViewer && window.cellsvcViewer.ready)"):
                    time.sleep(0.01)
                pg.evaluate("new Promise(r => requestAnimationFrame(() => r(1)))")
                opens.append(time.perf_counter() - t0)
                in_page.append(pg.evaluate("window.cellsvcViewer.readyMs") / 1e3)
                pg.close()
            b.close()
    fig = {"poses": out.summary["poses"], "report_mb": round(len(html) / 1e6, 3),
           "open_to_viewer_ready_s_median": round(statistics.median(opens), 3),
           "viewer_ready_after_navigation_s_median": round(statistics.median(in_page), 3),
           "pipeline_s": round(t_pipe, 2), "load_1min": round(os.getloadavg()[0], 2)}
    print(json.dumps(fig))


if __name__ == "__main__":
    main()

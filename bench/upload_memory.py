#!/usr/bin/env python
"""Peak memory of the API process during mesh uploads of 10, 50 and 95 MB (issue 29).

Starts ``cellsvc serve`` (one process, SQLite, uploads up to 110 MB) and uploads, per size:
a binary STL of real random triangles (10 MB = 200 k faces ... 95 MB = 1.9 M faces: parsed
by the worker's loader in the capped child process) and an OBJ of that size that is mostly
comments (cheap to parse: the upload is stored, so spooling, hashing and chunked storage
are measured). The peak is the server's kernel high-water mark (VmHWM, reset after a
warm-up upload) above its idle RSS. Target: < 300 MB above idle whatever the body. Files
are generated in pieces on disk (tests/service/uploadmem.py). Medians over --runs.

    .venv/bin/python bench/upload_memory.py [--runs 1] [--sizes 10,50,95]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from tests.service.uploadmem import binary_stl, comment_obj, serve  # noqa: E402

MB = 1 << 20


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=1)
    ap.add_argument("--sizes", default="10,50,95", help="MB, comma separated")
    a = ap.parse_args()
    sizes = [int(x) for x in a.sizes.split(",")]
    print(f"machine: {os.cpu_count()} cores, {platform.machine()}, load "
          f"{os.getloadavg()[0]:.1f}; child cap CELLSVC_UPLOAD_CHECK_MEMORY_MB=1536")
    figures: dict[str, float] = {}
    with tempfile.TemporaryDirectory() as tmp_s:
        tmp = Path(tmp_s)
        with serve(f"sqlite:///{tmp / 'b.db'}", tmp, CELLSVC_MAX_UPLOAD_BYTES="110000000",
                   CELLSVC_LOAD_APP_HANDLERS="false") as srv:
            for mb in sizes:
                for kind in ("stl", "obj"):
                    peaks, secs, codes = [], [], []
                    for run in range(a.runs):
                        f = tmp / f"u{mb}_{run}.{kind}"
                        if kind == "stl":
                            binary_stl(f, (mb * 1_000_000 - 84) // 50, seed=run)
                        else:
                            comment_obj(f, mb - 0.001 * run)
                        r, peak, s = srv.peak_above_idle(f, name=f.name)
                        peaks.append(peak / MB)
                        secs.append(s)
                        codes.append(r.status_code)
                        detail = "" if r.status_code < 300 else r.json().get("detail", "")[:90]
                        print(f"{kind} {mb:3d} MB run {run}: HTTP {r.status_code} {detail} "
                              f"peak {peak / MB:6.1f} MB above idle, {s:5.1f} s")
                        f.unlink()
                    figures[f"{kind}_{mb}mb_peak_above_idle_mb_median"] = round(
                        statistics.median(peaks), 1)
                    figures[f"{kind}_{mb}mb_upload_s_median"] = round(statistics.median(secs), 1)
                    figures[f"{kind}_{mb}mb_http_status"] = codes[-1]
    figures["target_peak_above_idle_mb"] = 300
    figures["max_peak_above_idle_mb"] = max(v for k, v in figures.items()
                                           if k.endswith("peak_above_idle_mb_median"))
    print(json.dumps(figures))
    return 0 if figures["max_peak_above_idle_mb"] < 300 else 1


if __name__ == "__main__":
    sys.exit(main())

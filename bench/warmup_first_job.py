"""First job vs rerun on a fresh kernel cache (issue 25, item 7).

On an empty numba cache (``NUMBA_CACHE_DIR`` = a new temporary directory, as on a fresh
clone), in fresh processes each:

1. ``cellsvc warm-up`` -- what ``make demo``, ``cellsvc serve`` and ``cellsvc worker`` now do
   once at start (its wall time is what the first job used to pay);
2. the iiwa optimisation demo job (``DemoIiwaLogo``, planner "optimal") through
   ``run_pipeline``: its planning time (``timings_s.plan_s``) -- the first job;
3. the same job again in a new process: the rerun.

Target: first / rerun <= 1.5. Optionally (``--cold``) the job on another empty cache without
the warm-up, to show what it paid before. The last line of output is JSON.

Run: .venv/bin/python bench/warmup_first_job.py [--cold]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

JOB = r"""
import hashlib, json, sys, time
from cellsvc.demo import demo_jobs
from cellsvc.pipeline import PipelineSpec, run_pipeline
job = demo_jobs()[1]
data = job["resources"]["workpiece"]["data"]
sha = hashlib.sha256(data).hexdigest()
spec = PipelineSpec.model_validate({**job["payload"], "cell": job["resources"]["cell"]["body"],
    "workpiece": {"artifact": sha, "file_type": "stl", "units": "mm"},
    "feasibility_map": False})
t0 = time.perf_counter()
out = run_pipeline(spec, get_artifact={sha: data}.__getitem__)
print(json.dumps({"ok": out.ok, "plan_s": out.summary["timings_s"]["plan_s"],
                  "job_s": time.perf_counter() - t0}))
"""


def _run(args: list[str], cache: str) -> tuple[float, str]:
    env = {**os.environ, "NUMBA_CACHE_DIR": cache, "OPENBLAS_NUM_THREADS": "1"}
    t0 = time.perf_counter()
    r = subprocess.run([sys.executable, *args], env=env, capture_output=True, text=True,
                       check=True, cwd=Path(__file__).resolve().parents[1])
    return time.perf_counter() - t0, r.stdout.strip().splitlines()[-1]


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--cold", action="store_true", help="also the job without the warm-up")
    a = ap.parse_args()
    out: dict[str, float | bool] = {}
    with tempfile.TemporaryDirectory(prefix="cellsvc-numba-") as cache:
        wall, line = _run(["-m", "cellsvc.cli", "warm-up"], cache)
        print("warm-up:", line, flush=True)
        out["warm_up_fresh_cache_s"] = round(wall, 2)
        _, line = _run(["-c", JOB], cache)
        first = json.loads(line)
        print("first job:", first, flush=True)
        _, line = _run(["-c", JOB], cache)
        rerun = json.loads(line)
        print("rerun:", rerun, flush=True)
        wall, line = _run(["-m", "cellsvc.cli", "warm-up"], cache)
        out["warm_up_warm_cache_s"] = round(wall, 2)
    out.update({"first_plan_s": round(first["plan_s"], 2),
                "rerun_plan_s": round(rerun["plan_s"], 2),
                "first_job_s": round(first["job_s"], 2), "rerun_job_s": round(rerun["job_s"], 2),
                "first_over_rerun_plan": round(first["plan_s"] / rerun["plan_s"], 3),
                "jobs_ok": bool(first["ok"] and rerun["ok"])})
    if a.cold:
        with tempfile.TemporaryDirectory(prefix="cellsvc-numba-cold-") as cache:
            _, line = _run(["-c", JOB], cache)
            out["cold_first_plan_s"] = round(json.loads(line)["plan_s"], 2)
    print(f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
          f"load {os.getloadavg()[0]:.1f}")
    print(json.dumps(out))


if __name__ == "__main__":
    main()

"""Queue under a PostgreSQL restart: N worker processes run jobs on their last attempt while
a PRIVATE cluster (initdb + pg_ctl in /tmp, never the shared server) restarts; reports the
restart time, attempts spent, jobs failed, and submit→start pickup latency before and in
the seconds after the restart (LISTEN re-established, no polling fallback: poll every 5 s).

Last output line: one JSON object of figures.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from cellsvc.queue.registry import load_handlers  # noqa: E402
from cellsvc.store import repo  # noqa: E402
from cellsvc.store.migrate import upgrade  # noqa: E402
from tests.service.helpers import make_queue  # noqa: E402
from tests.service.pgcluster import PrivateCluster, unavailable_reason  # noqa: E402
from tests.service.test_queue_faults import start_worker, stop_all  # noqa: E402


def _pickups(q, n: int) -> list[float]:
    out = []
    for i in range(n):
        with q.session() as s:
            j, _ = q.submit(s, "b", "echo", {"i": i})
        while not (d := q.job(j.id)).terminal:
            time.sleep(0.002)
        out.append(float(d.started_at) - float(d.created_at))
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--pickups", type=int, default=20)
    a = ap.parse_args()
    why = unavailable_reason()
    if why:
        print(json.dumps({"skipped": why}))
        return
    load_handlers(["tests.service.qhandlers"], app=False)
    print(f"machine: {platform.platform()}, {os.cpu_count()} CPUs, load "
          f"{os.getloadavg()[0]:.1f}; {a.workers} worker processes, lease 2 s")
    cluster = PrivateCluster().start()
    log_dir = Path(cluster.root) / "logs"
    log_dir.mkdir()
    procs = []
    try:
        url = cluster.create_db("bench")
        upgrade(url)
        q = make_queue(url, db_retry_s=20)
        with q.session() as s:
            repo.ensure_workspace(s, "b")
        procs = [start_worker(url, log_dir / f"w{i}.log", lease=2.0)
                 for i in range(a.workers)]
        _pickups(q, 2 * a.workers)
        before = _pickups(q, a.pickups)
        with q.session() as s:
            jobs = [q.submit(s, "b", "sleep", {"seconds": 2.0}, max_attempts=1)[0].id
                    for _ in range(a.workers)]
        while not all(q.job(j).progress > 0 for j in jobs):
            time.sleep(0.02)
        restart_s = cluster.restart()
        t_up = time.monotonic()
        while not all(q.job(j).terminal for j in jobs):
            time.sleep(0.02)
        done = [q.job(j) for j in jobs]
        after = _pickups(q, a.pickups)
        window = time.monotonic() - t_up
        q.engine.dispose()
    finally:
        stop_all(*procs)
        cluster.destroy()
    fig = {"db_restart_s": round(restart_s, 3),
           "jobs_failed": sum(d.state != "succeeded" for d in done),
           "attempts_spent_extra": sum(d.attempts - 1 for d in done),
           "pickup_p50_before_ms": round(float(np.median(before)) * 1e3, 2),
           "pickup_p50_after_ms": round(float(np.median(after)) * 1e3, 2),
           "pickup_p99_after_ms": round(float(np.percentile(after, 99)) * 1e3, 2),
           "after_window_s": round(window, 2)}
    print(json.dumps(fig))


if __name__ == "__main__":
    main()

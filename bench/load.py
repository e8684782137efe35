#!/usr/bin/env python
"""Service load: C loopback clients submitting and polling jobs against W worker processes
on PostgreSQL, with 1 and with N API processes (``cellsvc serve --workers N``).

Each client loops for --seconds: POST /v1/jobs (a ``record`` job, with an Idempotency-Key),
then GET /v1/jobs/{id} every 50 ms until it is terminal; then the next job. After the time
is up the clients stop submitting and wait for their outstanding jobs. The ``record``
handler (tests/service/qhandlers.py) creates one file per execution with O_EXCL, so a job
run twice leaves a ``dup-`` marker: lost = submitted jobs not succeeded, duplicated = extra
executions. Figures per API-process count: jobs/s, requests/s, request p50/p99, job
submit-to-done p50/p99, lost, duplicated. A scratch database on the PostgreSQL server
(bench/_pg.py); last line: JSON.

    .venv/bin/python bench/load.py [--clients 50] [--workers 4] [--api-procs 1,4] [--seconds 20]
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import platform
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import httpx
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from _pg import scratch_database  # noqa: E402

from cellsvc.settings import Settings  # noqa: E402
from cellsvc.store import repo  # noqa: E402
from cellsvc.store.db import make_engine, make_sessionmaker, session_scope  # noqa: E402
from cellsvc.store.migrate import upgrade  # noqa: E402

DEFAULT_PG = "postgresql+psycopg://postgres@127.0.0.1:5432/test"
BIN = Path(sys.executable).parent


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _env(url: str) -> dict[str, str]:
    # The bench job type lives with the tests; API and workers import it, not cellsvc.jobs.
    return {**os.environ, "CELLSVC_DATABASE_URL": url, "CELLSVC_LOG_LEVEL": "WARNING",
            "CELLSVC_HANDLER_MODULES": '["tests.service.qhandlers"]',
            "CELLSVC_LOAD_APP_HANDLERS": "false", "CELLSVC_POLL_INTERVAL_S": "0.5",
            "PYTHONPATH": str(ROOT)}


def _wait_up(base: str, proc: subprocess.Popen[bytes]) -> None:
    t0 = time.monotonic()
    while True:
        try:
            if httpx.get(base + "/healthz", timeout=1).status_code == 200:
                return
        except httpx.HTTPError:
            pass
        if proc.poll() is not None or time.monotonic() - t0 > 90:
            raise RuntimeError("cellsvc serve did not come up")
        time.sleep(0.2)


async def _clients(base: str, tok: str, n: int, seconds: float, rundir: str, tag: str
                   ) -> dict[str, Any]:
    req_lat: list[float] = []
    job_lat: list[float] = []
    submitted: list[str] = []
    errors: dict[str, int] = {"n": 0}
    one = httpx.Limits(max_connections=1, max_keepalive_connections=1)
    # One keep-alive connection per client, like separate users. Plain HTTP on loopback: no
    # CA bundle to load per client (that alone takes seconds for 50 clients here).
    conns = [httpx.AsyncClient(base_url=base, headers={"Authorization": f"Bearer {tok}"},
                               limits=one, timeout=60, verify=False) for _ in range(n)]
    deadline = time.monotonic() + seconds

    async def timed(c: httpx.AsyncClient, method: str, path: str, **kw: Any) -> httpx.Response:
        t0 = time.perf_counter()
        r = await c.request(method, path, **kw)
        req_lat.append(time.perf_counter() - t0)
        if r.status_code >= 400:
            errors["n"] += 1
            errors[str(r.status_code)] = errors.get(str(r.status_code), 0) + 1
        return r

    async def client(k: int) -> None:
        c, i = conns[k], 0
        while time.monotonic() < deadline:
            i += 1
            t0 = time.perf_counter()
            r = await timed(c, "POST", "/v1/jobs",
                            json={"type": "record", "payload": {"dir": rundir, "i": i}},
                            headers={"Idempotency-Key": f"{tag}-{k}-{i}"})
            if r.status_code not in (200, 201):
                await asyncio.sleep(0.1)
                continue
            jid = r.json()["id"]
            submitted.append(jid)
            wait_until = time.monotonic() + 120
            while time.monotonic() < wait_until:
                await asyncio.sleep(0.05)
                j = await timed(c, "GET", f"/v1/jobs/{jid}")
                if j.status_code == 200 and j.json()["state"] in repo.TERMINAL_STATES:
                    job_lat.append(time.perf_counter() - t0)
                    break

    t0 = time.monotonic()
    try:
        await asyncio.gather(*(client(k) for k in range(n)))
    finally:
        for c in conns:
            await c.aclose()
    return {"wall": time.monotonic() - t0, "req_lat": np.array(req_lat) * 1e3,
            "job_lat": np.array(job_lat) * 1e3, "submitted": submitted,
            "errors": errors["n"], "statuses": errors}


def run_config(url: str, tok: str, api_procs: int, clients: int, seconds: float,
               tmp: str) -> dict[str, float]:
    rundir = tempfile.mkdtemp(dir=tmp, prefix=f"api{api_procs}-")
    port = _free_port()
    base = f"http://127.0.0.1:{port}"
    api = subprocess.Popen([str(BIN / "cellsvc"), "serve", "--port", str(port), "--workers",
                            str(api_procs)], env=_env(url), cwd=ROOT, start_new_session=True)
    try:
        _wait_up(base, api)
        res = asyncio.run(_clients(base, tok, clients, seconds, rundir, f"a{api_procs}"))
    finally:
        os.killpg(api.pid, signal.SIGTERM)
        api.wait(timeout=30)
    ids = set(res["submitted"])
    eng = make_engine(url)
    with session_scope(make_sessionmaker(eng)) as s:
        states = {i: repo.get_job(s, "bench", i)["state"] for i in ids}
    eng.dispose()
    runs = [p.name for p in Path(rundir).iterdir()]
    executed = {n.removeprefix("run-") for n in runs if n.startswith("run-")}
    dups = sum(n.startswith("dup-") for n in runs)
    done = sum(st == "succeeded" for st in states.values())
    rl, jl = res["req_lat"], res["job_lat"]
    if len(rl) == 0 or len(jl) == 0:
        raise RuntimeError(f"no request or job completed: {len(rl)} requests, {len(jl)} jobs, "
                           f"{len(res['submitted'])} submitted, HTTP errors {res['statuses']}")
    if res["errors"]:
        print(f"API {api_procs}: HTTP errors by status: {res['statuses']}")
    return {"jobs_per_s": done / res["wall"], "req_per_s": len(rl) / res["wall"],
            "req_p50_ms": float(np.percentile(rl, 50)), "req_p99_ms": float(np.percentile(rl, 99)),
            "job_p50_ms": float(np.percentile(jl, 50)), "job_p99_ms": float(np.percentile(jl, 99)),
            "jobs": float(len(ids)), "lost": float(len(ids) - done),
            "not_executed": float(len(ids - executed)), "duplicated": float(dups),
            "http_errors": float(res["errors"])}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--clients", type=int, default=50)
    ap.add_argument("--workers", type=int, default=4, help="worker processes")
    ap.add_argument("--api-procs", default="1,4", help="comma-separated API process counts")
    ap.add_argument("--seconds", type=float, default=20.0, help="submitting time per config")
    ap.add_argument("--pg", default=os.environ.get("CELLSVC_TEST_PG_URL", DEFAULT_PG))
    a = ap.parse_args()
    procs = [int(x) for x in a.api_procs.split(",")]
    print(f"machine: {platform.platform()}, {os.cpu_count()} CPUs, Python "
          f"{platform.python_version()}, load average {os.getloadavg()[0]:.1f} at the start; "
          f"{a.clients} clients, {a.workers} worker processes, {a.seconds:g} s per config")
    results: dict[int, dict[str, float]] = {}
    with tempfile.TemporaryDirectory() as tmp, scratch_database(a.pg, "bench_load") as url:
        if url is None:
            print("PostgreSQL is required for this bench")
            return 1
        upgrade(url)
        eng = make_engine(url)
        with session_scope(make_sessionmaker(eng)) as s:
            tok = repo.create_token(s, "bench", ["submit"])["token"]
        eng.dispose()
        Settings(database_url=url)  # fail early on a bad URL
        workers = subprocess.Popen([str(BIN / "cellsvc"), "worker", "--concurrency",
                                    str(a.workers)], env=_env(url), cwd=ROOT,
                                   start_new_session=True)
        try:
            time.sleep(3)  # let the worker processes start and LISTEN
            for n in procs:
                results[n] = run_config(url, tok, n, a.clients, a.seconds, tmp)
        finally:
            os.killpg(workers.pid, signal.SIGTERM)
            try:
                workers.wait(timeout=60)
            except subprocess.TimeoutExpired:
                os.killpg(workers.pid, signal.SIGKILL)
    print(f"\n{'API procs':>9s} {'jobs/s':>7s} {'req/s':>7s} {'req p50':>8s} {'req p99':>8s} "
          f"{'job p50':>8s} {'job p99':>8s} {'jobs':>6s} {'lost':>5s} {'dup':>4s} {'errors':>6s}")
    for n, r in results.items():
        print(f"{n:9d} {r['jobs_per_s']:7.1f} {r['req_per_s']:7.0f} {r['req_p50_ms']:8.1f} "
              f"{r['req_p99_ms']:8.1f} {r['job_p50_ms']:8.1f} {r['job_p99_ms']:8.1f} "
              f"{int(r['jobs']):6d} {int(r['lost']):5d} {int(r['duplicated']):4d} "
              f"{int(r['http_errors']):6d}")
    print(f"load average at the end: {os.getloadavg()[0]:.1f} (2-core shared machine: clients, "
          "API and workers compete for the same cores; ms figures are wall clock)")
    out: dict[str, float] = {}
    for n, r in results.items():
        for k, v in r.items():
            unit = "" if k.endswith(("_ms", "_per_s")) else "_count"
            out[f"load_api{n}_{k}{unit}"] = round(v, 2)
    out["load_clients"] = a.clients
    out["load_workers"] = a.workers
    print(json.dumps(out))
    return 0 if all(r["lost"] == 0 and r["duplicated"] == 0 for r in results.values()) else 1


if __name__ == "__main__":
    sys.exit(main())

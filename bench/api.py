#!/usr/bin/env python
"""API benchmark: GET latency p50/p99 under C concurrent clients on loopback.

Starts ``cellsvc serve`` (uvicorn, one process) in a subprocess on 127.0.0.1 and a free
port, seeds a workspace with a few cells and jobs, then C asyncio httpx clients issue GETs
(job status, cell, job list) until --requests in total are done or --seconds pass. SQLite
and, when reachable, PostgreSQL run side by side. Last line of output: JSON figures.

    .venv/bin/python bench/api.py [--clients 50] [--requests 3000] [--seconds 30]
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import platform
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import httpx
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from _pg import scratch_database  # noqa: E402

from cellsvc.queue.core import Queue  # noqa: E402
from cellsvc.queue.registry import load_handlers  # noqa: E402
from cellsvc.settings import Settings  # noqa: E402
from cellsvc.store import repo  # noqa: E402
from cellsvc.store.migrate import upgrade  # noqa: E402

DEFAULT_PG = "postgresql+psycopg://postgres@127.0.0.1:5432/test"


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _cpu_s(pid: int) -> float:
    """user + system CPU seconds of a process (Linux /proc; NaN elsewhere)."""
    try:
        f = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
        return (int(f[11]) + int(f[12])) / os.sysconf("SC_CLK_TCK")
    except (OSError, IndexError, ValueError):
        return float("nan")


def _seed(url: str) -> tuple[str, list[str]]:
    upgrade(url)
    q = Queue(Settings(database_url=url))
    paths: list[str] = []
    with q.session() as s:
        tok = repo.create_token(s, "bench", ["read", "submit"])["token"]
        for i in range(20):
            r = repo.create_resource(s, "bench", "cell", f"c{i}", {"robot": "kuka_kr8_r1620"})
            paths.append(f"/v1/cells/{r['id']}")
            j, _ = q.submit(s, "bench", "echo", {"i": i})
            paths.append(f"/v1/jobs/{j.id}")
    paths.append("/v1/jobs?limit=20")
    q.engine.dispose()
    return tok, paths


async def _load(base: str, tok: str, paths: list[str], clients: int, total: int,
                seconds: float) -> tuple[np.ndarray, float, int]:
    """``clients`` independent clients (one httpx.AsyncClient with one keep-alive connection
    each: like separate users, and far cheaper for httpx than one big shared pool)."""
    lat: list[float] = []
    errors = 0
    budget = {"left": total}
    deadline = time.monotonic() + seconds
    hdr = {"Authorization": f"Bearer {tok}"}
    one = httpx.Limits(max_connections=1, max_keepalive_connections=1)
    conns = [httpx.AsyncClient(base_url=base, headers=hdr, limits=one, timeout=30)
             for _ in range(clients)]
    try:
        for k, c in enumerate(conns):  # warm-up: open every connection
            await c.get(paths[k % len(paths)])

        async def client(k: int) -> None:
            nonlocal errors
            c, i = conns[k], k
            while budget["left"] > 0 and time.monotonic() < deadline:
                budget["left"] -= 1
                t0 = time.perf_counter()
                r = await c.get(paths[i % len(paths)])
                lat.append(time.perf_counter() - t0)
                errors += r.status_code != 200
                i += 7

        t0 = time.monotonic()
        await asyncio.gather(*(client(k) for k in range(clients)))
        wall = time.monotonic() - t0
    finally:
        for c in conns:
            await c.aclose()
    return np.array(lat) * 1e3, wall, errors


def run(url: str, clients: int, total: int, seconds: float) -> dict[str, float]:
    tok, paths = _seed(url)
    port = _free_port()
    env = {**os.environ, "CELLSVC_LOAD_APP_HANDLERS": "0", "CELLSVC_LOG_LEVEL": "WARNING"}
    proc = subprocess.Popen([sys.executable, "-m", "cellsvc.cli", "serve", "--db", url,
                             "--host", "127.0.0.1", "--port", str(port)], cwd=ROOT, env=env)
    base = f"http://127.0.0.1:{port}"
    try:
        t0 = time.monotonic()
        while True:
            try:
                if httpx.get(base + "/healthz", timeout=1).status_code == 200:
                    break
            except httpx.HTTPError:
                pass
            if time.monotonic() - t0 > 60 or proc.poll() is not None:
                raise RuntimeError("server did not come up")
            time.sleep(0.1)
        cpu0, own0 = _cpu_s(proc.pid), time.process_time()
        lat, wall, errors = asyncio.run(_load(base, tok, paths, clients, total, seconds))
        cpu, own = _cpu_s(proc.pid) - cpu0, time.process_time() - own0
    finally:
        proc.terminate()
        proc.wait(timeout=30)
    return {"get_p50_ms": float(np.percentile(lat, 50)),
            "get_p99_ms": float(np.percentile(lat, 99)),
            "req_per_s": len(lat) / wall, "requests": float(len(lat)), "errors": float(errors),
            # Server CPU per request (includes the warm-up): less sensitive to a busy machine
            # than wall-clock latency.
            "server_cpu_ms_per_req": cpu / (len(lat) + clients) * 1e3,
            "client_cpu_ms_per_req": own / (len(lat) + clients) * 1e3}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--clients", type=int, default=50)
    ap.add_argument("--requests", type=int, default=3000)
    ap.add_argument("--seconds", type=float, default=30.0)
    ap.add_argument("--pg", default=os.environ.get("CELLSVC_TEST_PG_URL", DEFAULT_PG))
    a = ap.parse_args()
    load_handlers(["tests.service.qhandlers"], app=False)  # echo: a test-only handler
    print(f"machine: {platform.platform()}, {os.cpu_count()} CPUs, Python "
          f"{platform.python_version()}; {a.clients} concurrent clients, up to {a.requests} "
          f"GETs or {a.seconds} s per backend, uvicorn single process on loopback")
    results: dict[str, dict[str, float]] = {}
    with tempfile.TemporaryDirectory() as d:
        results["sqlite"] = run(f"sqlite:///{d}/bench.db", a.clients, a.requests, a.seconds)
    with scratch_database(a.pg, "bench_api") as url:
        if url is not None:
            results["postgres"] = run(url, a.clients, a.requests, a.seconds)
    print(f"\n{'backend':10s} {'GET p50 ms':>11s} {'p99 ms':>9s} {'req/s':>8s} {'n':>6s} "
          f"{'errors':>6s} {'server CPU ms/req':>18s} {'client CPU ms/req':>18s}")
    for k, r in results.items():
        print(f"{k:10s} {r['get_p50_ms']:11.1f} {r['get_p99_ms']:9.1f} {r['req_per_s']:8.0f} "
              f"{int(r['requests']):6d} {int(r['errors']):6d} "
              f"{r['server_cpu_ms_per_req']:18.2f} {r['client_cpu_ms_per_req']:18.2f}")
    print(f"load average at the end: {os.getloadavg()[0]:.1f} (shared machine: the client "
          "and other processes compete for the same cores)")
    out = {f"api_{k}_{m}": round(v, 2) for k, r in results.items() for m, v in r.items()}
    out["api_clients"] = a.clients
    print(json.dumps(out))


if __name__ == "__main__":
    main()

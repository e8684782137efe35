#!/usr/bin/env python
"""schemathesis against a real ``cellsvc serve`` (production handlers only): every
operation of /v1/openapi.json, ``--checks all``, bounded examples per operation.

Starts the server on a fresh SQLite database (``--pg URL``: a scratch PostgreSQL database
on that server instead), mints an admin token, runs ``schemathesis run`` and prints its
summary; exit status 0 only with zero failures (no 5xx, no schema violation, every check).
Used by ``make fuzz`` (default 100 examples per operation) and, bounded, by
tests/service/test_api_fuzz.py. Last line: JSON figures.

    .venv/bin/python tests/service/fuzz_api.py [--max-examples 100] [--pg URL] [--seed 1]
"""

from __future__ import annotations

import argparse
import json
import os
import re
import socket
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator
from contextlib import contextmanager, nullcontext
from pathlib import Path

import httpx

ROOT = Path(__file__).resolve().parents[2]
BIN = Path(sys.executable).parent
REVOKE = "revoke_token_v1_tokens__token_id__delete"


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@contextmanager
def serve(url: str, migrate: bool = True) -> Iterator[tuple[str, str]]:
    """(base URL, admin token) of a ``cellsvc serve`` on ``url`` (migrated here)."""
    from cellsvc.queue.core import Queue
    from cellsvc.settings import Settings
    from cellsvc.store import repo
    from cellsvc.store.migrate import upgrade

    if migrate:
        upgrade(url)
    q = Queue(Settings(database_url=url))
    with q.session() as s:
        tok = repo.create_token(s, "fuzz", ["admin"], "fuzz")["token"]
    q.engine.dispose()
    port = _free_port()
    # /metrics takes the scraper's token: the fuzzer's own token here, so it is fuzzed too
    env = {**os.environ, "CELLSVC_DATABASE_URL": url, "CELLSVC_LOG_LEVEL": "WARNING",
           "CELLSVC_METRICS_TOKEN": tok}
    proc = subprocess.Popen([str(BIN / "cellsvc"), "serve", "--port", str(port)], env=env,
                            cwd=ROOT)
    base = f"http://127.0.0.1:{port}"
    try:
        t0 = time.monotonic()
        while True:
            try:
                if httpx.get(base + "/healthz", timeout=2).status_code == 200:
                    break
            except httpx.HTTPError:
                pass
            if proc.poll() is not None or time.monotonic() - t0 > 60:
                raise RuntimeError("cellsvc serve did not come up")
            time.sleep(0.2)
        yield base, tok
    finally:
        proc.terminate()
        try:
            proc.wait(10)
        except subprocess.TimeoutExpired:
            proc.kill()


def run(max_examples: int, seed: int, pg: str | None, workers: int = 1,
        max_time: float | None = None, phases: str | None = None) -> dict[str, object]:
    with tempfile.TemporaryDirectory() as tmp:
        if pg:
            sys.path.insert(0, str(ROOT / "bench"))
            from _pg import scratch_database

            ctx = scratch_database(pg, "fuzz")
        else:
            ctx = nullcontext(f"sqlite:///{tmp}/fuzz.db")
        with ctx as url:
            assert url, "PostgreSQL unavailable"
            with serve(url) as (base, tok):
                cmd = [str(BIN / "schemathesis"), "--config-file",
                       str(ROOT / "schemathesis.toml"), "run", f"{base}/v1/openapi.json",
                       "--checks", "all", "--max-examples", str(max_examples),
                       "--seed", str(seed), "--workers", str(workers), "--no-color",
                       "--request-timeout", "30", "--generation-database", "none",
                       "-H", f"Authorization: Bearer {tok}",
                       # our token, not generated ones (ignored_auth still probes without)
                       "--generation-with-security-parameters", "false",
                       "--report", "junit", "--report-junit-path", f"{tmp}/junit.xml"]
                if max_time:
                    cmd += ["--max-time", str(max_time)]
                if phases:
                    cmd += ["--phases", phases]
                t0 = time.monotonic()
                # Run 1: everything but token revocation (the stateful phase would follow
                # whoami's token_id and revoke the fuzzer's own token, after which every
                # request is a 401). Run 2: revocation alone, with a fresh token.
                p = subprocess.run([*cmd, "--exclude-operation-id", REVOKE], capture_output=True,
                                   text=True, cwd=tmp)
            with serve(url, migrate=False) as (base2, tok2):
                cmd2 = [c.replace(base, base2).replace(tok, tok2) for c in cmd]
                p2 = subprocess.run([*cmd2, "--include-operation-id", REVOKE],
                                    capture_output=True, text=True, cwd=tmp)
                wall = time.monotonic() - t0
    out = p.stdout + p.stderr + "\n" + p2.stdout + p2.stderr
    rc = p.returncode or p2.returncode
    print(out[-12000:])
    figures: dict[str, object] = {"backend": "postgresql" if pg else "sqlite",
                                  "phases": phases or "all",
                                  "max_examples_per_operation": max_examples, "seed": seed,
                                  "wall_s": round(wall, 1), "exit_code": rc}
    figures["test_cases"] = sum(int(x) for x in re.findall(r"(\d+) generated", out))
    figures["operations"] = sum(int(x) for x in re.findall(r"Tested: (\d+)", out))
    figures["server_errors_5xx"] = len(re.findall(r"Server error", out))
    figures["failures"] = 0 if rc == 0 else len(re.findall(r"^\d+\. Test Case ID", out,
                                                           re.M)) or -1
    return figures


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--max-examples", type=int, default=100)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--workers", type=int, default=1)
    ap.add_argument("--max-time", type=float)
    ap.add_argument("--phases", help="e.g. fuzzing,stateful (default: all)")
    ap.add_argument("--pg", help="PostgreSQL server URL (a scratch database is made there)")
    a = ap.parse_args()
    sys.path.insert(0, str(ROOT))
    fig = run(a.max_examples, a.seed, a.pg, a.workers, a.max_time, a.phases)
    print(json.dumps(fig))
    return 0 if fig["exit_code"] == 0 else 1


if __name__ == "__main__":
    sys.exit(main())

"""Issue 29, finding 12, the probes' behaviour: the API's /livez fails on a stuck event
loop (a real uvicorn server whose loop is blocked) and queries no database; a worker's
alive file is touched by its loop AND by the heartbeat while a job runs, and goes stale
when the worker stops (``cellsvc alive`` exits 1: the kubelet restarts it)."""

from __future__ import annotations

import threading
import time
from pathlib import Path

import httpx
import pytest


def test_livez_fails_on_a_stuck_event_loop(sqlite_url: str
                                                                       ) -> None:
    import asyncio

    from cellsvc.api.app import create_app
    from tests.service.helpers import settings
    from tests.service.test_api_hardening import _Server

    app = create_app(settings(sqlite_url))
    with _Server(app) as srv:
        base = f"http://127.0.0.1:{srv.port}"
        assert httpx.get(f"{base}/livez", timeout=5).json()["status"] == "ok"
        app.state.queue.engine.dispose()
        # block the event loop (as a sync call inside an async route would)
        ev_loop: asyncio.AbstractEventLoop = srv.server.servers[0].get_loop()
        ev_loop.call_soon_threadsafe(time.sleep, 3.0)
        time.sleep(0.1)
        with pytest.raises(httpx.TimeoutException):
            httpx.get(f"{base}/livez", timeout=1.0)
        time.sleep(3.0)
        assert httpx.get(f"{base}/livez", timeout=5).status_code == 200


def test_worker_alive_file_is_touched_by_the_loop_and_the_heartbeat(sqlite_url: str,
                                                                      tmp_path: Path) -> None:
    from cellsvc.cli import main
    from cellsvc.queue.worker import Worker
    from tests.service.helpers import make_queue, submit

    alive = tmp_path / "alive"
    q = make_queue(sqlite_url, worker_alive_file=str(alive), lease_seconds=0.6)
    assert main(["alive", "--file", str(alive), "--max-age", "60"]) == 1  # none yet
    submit(q, "ws", "sleep", {"seconds": 1.5})
    stop = threading.Event()
    w = Worker(q, worker_id="alive-test")
    t = threading.Thread(target=w.run, args=(stop,), daemon=True)
    t.start()
    try:
        time.sleep(0.5)  # the job runs now: only the heartbeat can touch the file
        m0 = alive.stat().st_mtime
        time.sleep(0.6)
        assert alive.stat().st_mtime > m0, "not touched while the job ran"
        assert main(["alive", "--file", str(alive), "--max-age", "5"]) == 0
    finally:
        stop.set()
        t.join(timeout=10)
        q.engine.dispose()
    time.sleep(1.2)
    assert main(["alive", "--file", str(alive), "--max-age", "1"]) == 1  # stale: restart

"""Real-browser tests: Debian's chromium driven by Playwright's Python package (the system
browser via ``executable_path``; Playwright's own browser downloads are never used).
``.ci/run`` installs chromium; without it these tests fail and say so (they never skip)."""

from __future__ import annotations

import os
import shutil
import socket
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest

CHROMIUM = os.environ.get("CELLSVC_CHROMIUM", "/usr/bin/chromium")
# Headless, no network side channels, a software WebGL (SwiftShader through ANGLE) so the
# 3D canvas renders on a machine without a GPU.
FLAGS = ["--no-sandbox", "--disable-gpu", "--use-angle=swiftshader",
         "--enable-unsafe-swiftshader", "--disable-quic", "--no-first-run",
         "--disable-background-networking", "--disable-component-update", "--disable-sync"]


class Console:
    """Console errors and uncaught page errors of a page (and its frames)."""

    def __init__(self, page: Any) -> None:
        self.errors: list[str] = []
        self.external: list[str] = []
        page.on("console", lambda m: self.errors.append(m.text) if m.type == "error" else None)
        page.on("pageerror", lambda e: self.errors.append(f"pageerror: {e}"))

        def route(r: Any) -> None:
            # offline: anything but the page's own files or the local service is refused
            url = r.request.url
            if url.startswith(("file:", "data:", "blob:", "http://127.0.0.1")):
                r.continue_()
            else:
                self.external.append(url)
                r.abort()

        page.route("**/*", route)


@pytest.fixture(scope="session")
def browser(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Any]:
    if not Path(CHROMIUM).exists():
        pytest.fail(f"chromium not found at {CHROMIUM}: run `apt-get install -y chromium` "
                    "(.ci/run does) or set CELLSVC_CHROMIUM")
    from playwright.sync_api import sync_playwright

    profile = tmp_path_factory.mktemp("chromium-profile")  # a fresh profile per run
    with sync_playwright() as p:
        ctx = p.chromium.launch_persistent_context(
            str(profile), executable_path=CHROMIUM, headless=True, args=FLAGS,
            viewport={"width": 1200, "height": 900})
        yield ctx
        ctx.close()


@pytest.fixture
def page(browser: Any) -> Iterator[tuple[Any, Console]]:
    pg = browser.new_page()
    con = Console(pg)
    yield pg, con
    pg.close()


def wait_js(target: Any, expr: str, timeout: float = 15.0) -> Any:
    """Poll ``expr`` in a page or frame until truthy. (Playwright's wait_for_function
    evaluates a string, which a strict Content-Security-Policy rightly refuses.)"""
    t0 = time.monotonic()
    while True:
        v = target.evaluate(expr)
        if v:
            return v
        if time.monotonic() - t0 > timeout:
            raise AssertionError(f"{expr!r} still falsy after {timeout} s")
        time.sleep(0.05)


def canvas_variance(png: bytes) -> float:
    """Pixel variance of a screenshot (grey levels): ~0 for a blank canvas."""
    import io

    from PIL import Image

    im = np.asarray(Image.open(io.BytesIO(png)).convert("L"), dtype=float)
    return float(im.var())


# ---------------------------------------------------------------- a live service


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


class LiveService:
    """`cellsvc serve` in-process on a free port (uvicorn, real HTTP) + a queue worker
    thread, on a migrated SQLite database."""

    def __init__(self, db_url: str) -> None:
        import uvicorn

        from cellsvc.api.app import create_app
        from cellsvc.queue.worker import Worker
        from cellsvc.settings import Settings
        from cellsvc.store import repo

        self.settings = Settings(database_url=db_url, poll_interval_s=0.05, lease_seconds=60)
        self.app = create_app(self.settings)
        with self.app.state.queue.session() as s:
            self.token = repo.create_token(s, "ui-test", ["submit"])["token"]
        self.port = _free_port()
        self.url = f"http://127.0.0.1:{self.port}"
        cfg = uvicorn.Config(self.app, host="127.0.0.1", port=self.port, log_level="warning",
                             access_log=False)
        self.server = uvicorn.Server(cfg)
        self.thread = threading.Thread(target=self.server.run, daemon=True)
        self.thread.start()
        self.stop = threading.Event()
        self.worker = Worker(self.app.state.queue)
        self.wthread = threading.Thread(target=self.worker.run, args=(self.stop,), daemon=True)
        self.wthread.start()
        t0 = time.monotonic()
        while not self.server.started:
            if time.monotonic() - t0 > 20:
                raise RuntimeError("uvicorn did not start")
            time.sleep(0.05)

    @property
    def headers(self) -> dict[str, str]:
        return {"Authorization": f"Bearer {self.token}"}

    def close(self) -> None:
        self.stop.set()
        self.server.should_exit = True
        self.thread.join(10)
        self.wthread.join(30)
        self.app.state.queue.engine.dispose()


@pytest.fixture(scope="module")
def live_service(tmp_path_factory: pytest.TempPathFactory) -> Iterator[LiveService]:
    from cellsvc.store.migrate import upgrade

    p = tmp_path_factory.mktemp("ui-db") / "cellsvc.db"
    upgrade(f"sqlite:///{p}")
    svc = LiveService(f"sqlite:///{p}")
    try:
        yield svc
    finally:
        svc.close()
        shutil.rmtree(p.parent, ignore_errors=True)

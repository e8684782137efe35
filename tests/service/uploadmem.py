"""Peak memory of a real ``cellsvc serve`` process during uploads (shared by
tests/service/test_upload_memory.py and bench/upload_memory.py).

Files are generated on disk in pieces (never whole in memory) and streamed by httpx; the
server's peak is its kernel high-water mark (``VmHWM``), reset with ``clear_refs`` after a
warm-up upload, so "above idle" means above the warmed-up process."""

from __future__ import annotations

import os
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

import httpx
import numpy as np

CELLS = 10_000


def comment_obj(path: Path, mb: float) -> Path:
    """A tetrahedron (0.1 m) and ``mb`` MB of comment lines: cheap to parse, big to carry."""
    line = b"# " + b"c" * 97 + b"\n"
    block = line * CELLS  # 1 MB
    with open(path, "wb") as f:
        f.write(b"v 0 0 0\nv 0.1 0 0\nv 0 0.1 0\nv 0 0 0.1\nf 1 2 3\nf 1 2 4\nf 1 3 4\n"
                b"f 2 3 4\n")
        whole, rest = divmod(int(mb * 1_000_000), len(block))
        for _ in range(whole):
            f.write(block)
        f.write(line * (rest // len(line)))
    return path


def binary_stl(path: Path, n_faces: int, seed: int = 0, piece: int = 200_000) -> Path:
    """``n_faces`` random small triangles in a 0.5 m box (binary STL), written in pieces."""
    rng = np.random.default_rng(seed)
    dt = np.dtype([("n", "<f4", 3), ("v", "<f4", (3, 3)), ("a", "<u2")])
    with open(path, "wb") as f:
        f.write(b"\0" * 80 + np.uint32(n_faces).tobytes())
        done = 0
        while done < n_faces:
            k = min(piece, n_faces - done)
            a = np.zeros(k, dt)
            base = rng.random((k, 3), dtype=np.float32) * 0.5
            a["v"] = base[:, None, :] + rng.random((k, 3, 3), dtype=np.float32) * 0.002
            f.write(a.tobytes())
            done += k
    return path


def header_only_stl(path: Path, n_faces: int) -> Path:
    """A binary STL whose size matches ``n_faces`` but whose triangles are all zero (sparse)."""
    with open(path, "wb") as f:
        f.write(b"\0" * 80 + np.uint32(n_faces).tobytes())
        f.truncate(84 + 50 * n_faces)
    return path


def _status(pid: int, key: str) -> int:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith(key + ":"):
            return int(line.split()[1]) * 1024
    raise KeyError(key)


def rss(pid: int) -> int:
    return _status(pid, "VmRSS")


def hwm(pid: int) -> int:
    return _status(pid, "VmHWM")


def reset_hwm(pid: int) -> None:
    Path(f"/proc/{pid}/clear_refs").write_text("5")


@dataclass
class Server:
    base: str
    pid: int
    token: str

    @property
    def headers(self) -> dict[str, str]:
        return {"Authorization": f"Bearer {self.token}"}

    def upload(self, path: Path, units: str = "m", name: str | None = None,
               timeout: float = 600) -> httpx.Response:
        with open(path, "rb") as f:
            return httpx.post(f"{self.base}/v1/workpieces", headers=self.headers,
                              data={"name": name or path.stem, "units": units},
                              files={"file": (path.name, f, "application/octet-stream")},
                              timeout=timeout)

    def peak_above_idle(self, path: Path, **kw: object) -> tuple[httpx.Response, int, float]:
        """(response, peak RSS above the idle process in bytes, seconds)."""
        idle = rss(self.pid)
        reset_hwm(self.pid)
        t0 = time.monotonic()
        r = self.upload(path, **kw)  # type: ignore[arg-type]
        return r, hwm(self.pid) - idle, time.monotonic() - t0


@contextmanager
def serve(db_url: str, tmp: Path, **env_extra: str) -> Iterator[Server]:
    """``cellsvc serve`` (one process) on a migrated database with a submit token."""
    from cellsvc.queue.core import Queue
    from cellsvc.settings import Settings
    from cellsvc.store import repo
    from cellsvc.store.migrate import upgrade

    upgrade(db_url)
    q = Queue(Settings(database_url=db_url, load_app_handlers=False))
    with q.session() as s:
        token = repo.create_token(s, "mem", ["submit"])["token"]
    q.engine.dispose()
    with socket.socket() as sk:
        sk.bind(("127.0.0.1", 0))
        port = sk.getsockname()[1]
    root = str(Path(__file__).resolve().parents[2])
    env = {**os.environ, "CELLSVC_DATABASE_URL": db_url, "OPENBLAS_NUM_THREADS": "1",
           "PYTHONPATH": root + os.pathsep + os.environ.get("PYTHONPATH", ""),
           "CELLSVC_LOG_LEVEL": "WARNING", **env_extra}
    log = open(tmp / "serve.log", "wb")
    srv = subprocess.Popen([sys.executable, "-m", "cellsvc.cli", "serve", "--port", str(port)],
                           env=env, cwd=str(tmp), stdout=log, stderr=subprocess.STDOUT)
    base = f"http://127.0.0.1:{port}"
    try:
        t0 = time.monotonic()
        while True:
            try:
                if httpx.get(f"{base}/healthz", timeout=2).status_code == 200:
                    break
            except httpx.TransportError:
                pass
            if srv.poll() is not None or time.monotonic() - t0 > 90:
                raise RuntimeError((tmp / "serve.log").read_text()[-3000:])
            time.sleep(0.2)
        server = Server(base, srv.pid, token)
        warm = comment_obj(tmp / "warm.obj", 0.01)  # imports and first-request costs
        assert server.upload(warm).status_code in (200, 201)
        yield server
    finally:
        srv.terminate()
        try:
            srv.wait(timeout=30)
        except subprocess.TimeoutExpired:
            srv.kill()
        log.close()

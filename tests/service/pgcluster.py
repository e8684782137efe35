"""A private, throw-away PostgreSQL cluster for fault tests that restart the database:
``initdb`` + ``pg_ctl`` on a free port in a temporary directory. Never the shared server.

PostgreSQL refuses to run as root; as root the cluster runs as the ``postgres`` system user
(``runuser``), otherwise as the current user.
"""

from __future__ import annotations

import glob
import os
import pwd
import shutil
import socket
import subprocess
import tempfile
import time
from pathlib import Path


def pg_bindir() -> Path | None:
    for d in sorted(glob.glob("/usr/lib/postgresql/*/bin"), reverse=True):
        if Path(d, "initdb").is_file():
            return Path(d)
    initdb = shutil.which("initdb")
    return Path(initdb).resolve().parent if initdb else None


def unavailable_reason() -> str | None:
    if pg_bindir() is None:
        return "PostgreSQL server binaries (initdb, pg_ctl) not found"
    if os.geteuid() == 0:
        try:
            pwd.getpwnam("postgres")
        except KeyError:
            return "running as root without a 'postgres' user to run the private cluster"
        if shutil.which("runuser") is None:
            return "running as root without runuser"
    return None


def free_port(host: str = "127.0.0.1") -> int:
    with socket.socket() as s:
        s.bind((host, 0))
        return int(s.getsockname()[1])


class PrivateCluster:
    def __init__(self, listen: str = "127.0.0.1", port: int | None = None,
                 trust_net: str | None = None) -> None:
        """``listen``: comma-separated addresses; ``trust_net``: a CIDR whose clients may
        connect without a password (besides loopback)."""
        bindir = pg_bindir()
        assert bindir is not None, unavailable_reason()
        self.bindir = bindir
        self.listen = listen
        self.host = listen.split(",")[0]
        self.trust_net = trust_net
        self.port = port or free_port(self.host)
        self.root = Path(tempfile.mkdtemp(prefix="cellsvc-pg-", dir="/tmp"))
        self.data = self.root / "data"
        self.log = self.root / "server.log"
        self._as: list[str] = []
        if os.geteuid() == 0:
            pw = pwd.getpwnam("postgres")
            os.chown(self.root, pw.pw_uid, pw.pw_gid)
            self._as = ["runuser", "-u", "postgres", "--"]

    def _run(self, *args: str, timeout: float = 60) -> None:
        subprocess.run([*self._as, *args], check=True, timeout=timeout, capture_output=True)

    def start(self) -> PrivateCluster:
        if not self.data.exists():
            self._run(str(self.bindir / "initdb"), "-D", str(self.data), "-U", "postgres",
                      "-A", "trust", "--no-sync", "-E", "UTF8")
            if self.trust_net:
                with open(self.data / "pg_hba.conf", "a") as f:
                    f.write(f"host all all {self.trust_net} trust\n")
        # Durability off: a test database; restarts stay well under a second.
        opts = (f"-p {self.port} -h {self.listen} -k {self.root} -c fsync=off "
                "-c synchronous_commit=off -c full_page_writes=off -c max_connections=60")
        self._run(str(self.bindir / "pg_ctl"), "-D", str(self.data), "-l", str(self.log),
                  "-o", opts, "-w", "-t", "30", "start")
        return self

    def stop(self, mode: str = "fast") -> None:
        self._run(str(self.bindir / "pg_ctl"), "-D", str(self.data), "-m", mode, "-w", "stop")

    def restart(self) -> float:
        """Fast restart (running transactions are cut off); returns its duration (s)."""
        t0 = time.monotonic()
        self.stop("fast")
        self.start()
        return time.monotonic() - t0

    def url(self, db: str = "postgres", host: str | None = None) -> str:
        return f"postgresql+psycopg://postgres@{host or self.host}:{self.port}/{db}"

    def create_db(self, name: str) -> str:
        import psycopg

        with psycopg.connect(f"postgresql://postgres@{self.host}:{self.port}/postgres",
                             autocommit=True) as c:
            c.execute(f'CREATE DATABASE "{name}"')
        return self.url(name)

    def destroy(self) -> None:
        try:
            self.stop("immediate")
        except Exception:
            pass
        shutil.rmtree(self.root, ignore_errors=True)

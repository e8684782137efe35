"""Multi-host: two workers in separate network namespaces (``ip netns`` + a veth pair each)
reach one PostgreSQL (a private cluster listening on the host ends of the veths — a
non-loopback address for every worker) and share the child jobs of one commission job; the
result is identical to the local optimiser's.

Needs root and ``ip`` (network namespaces); without them it is skipped with the reason.
"""

from __future__ import annotations

import os
import secrets
import shutil
import subprocess
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

from cellsvc.queue.job import JobState
from cellsvc.store import repo
from cellsvc.store.migrate import upgrade
from tests.service.helpers import make_queue, wait_for
from tests.service.pgcluster import PrivateCluster, unavailable_reason
from tests.service.test_queue_faults import start_worker, stop_all


def _ip(*args: str) -> None:
    subprocess.run(["ip", *args], check=True, capture_output=True, timeout=20)


def _why_not() -> str | None:
    if os.geteuid() != 0:
        return "network namespaces need root"
    if shutil.which("ip") is None:
        return "the `ip` tool (iproute2) is missing"
    return unavailable_reason()


class Hosts:
    """Two namespaces ``<tag>a``/``<tag>b``; namespace i reaches the host at 10.X.i.1."""

    def __init__(self) -> None:
        self.tag = "csq" + secrets.token_hex(3)
        self.net = 64 + secrets.randbelow(128)
        self.names = [f"{self.tag}a", f"{self.tag}b"]
        self.host_addrs = [f"10.{self.net}.{i + 1}.1" for i in range(2)]

    def up(self) -> None:
        for i, ns in enumerate(self.names):
            h, n = f"{self.tag}h{i}", f"{self.tag}n{i}"
            _ip("netns", "add", ns)
            _ip("link", "add", h, "type", "veth", "peer", "name", n)
            _ip("link", "set", n, "netns", ns)
            _ip("addr", "add", f"{self.host_addrs[i]}/24", "dev", h)
            _ip("link", "set", h, "up")
            _ip("-n", ns, "addr", "add", f"10.{self.net}.{i + 1}.2/24", "dev", n)
            _ip("-n", ns, "link", "set", n, "up")
            _ip("-n", ns, "link", "set", "lo", "up")

    def down(self) -> None:
        for ns in self.names:  # deleting a namespace deletes its veth end and the pair
            subprocess.run(["ip", "netns", "del", ns], capture_output=True, timeout=20)


@pytest.fixture
def two_hosts() -> Iterator[tuple[Hosts, PrivateCluster]]:
    why = _why_not()
    if why is not None:
        pytest.skip(f"multi-host test NOT run: {why}")
    hosts = Hosts()
    cluster = None
    try:
        hosts.up()
        cluster = PrivateCluster(listen=",".join(hosts.host_addrs),
                                 trust_net=f"10.{hosts.net}.0.0/16").start()
        yield hosts, cluster
    finally:
        if cluster is not None:
            cluster.destroy()
        hosts.down()


@pytest.mark.postgres
def test_commission_children_spread_over_two_hosts(two_hosts: tuple[Hosts, PrivateCluster],
                                                   tmp_path: Path) -> None:
    from cellsvc.kinematics import robot_model
    from cellsvc.placement import commission
    from cellsvc.scenarios.trim import (
        H_E_6,
        TCP_BOUNDS_THESIS,
        trim_cell,
        trim_joint_limits,
        trim_paths,
    )

    hosts, cluster = two_hosts
    url = cluster.create_db("multihost")
    upgrade(url)
    q = make_queue(url, load_app_handlers=True)
    from cellsvc.queue.registry import load_handlers

    load_handlers()
    q_min, q_max = trim_joint_limits(robot_model("kuka_kr8_r1620"))
    cell = trim_cell((0.9, 0.0))
    paths = trim_paths(n_paths=4, n_poses=40)
    kw = {"tcp_bounds": TCP_BOUNDS_THESIS, "tcp_frame": H_E_6, "budget": 8, "seed": 3,
          "map_grid": None, "q_min": q_min, "q_max": q_max}
    local = commission(cell, paths, None, **kw)

    # each worker reaches PostgreSQL through its own veth, at its own host address
    workers = [start_worker(cluster.url("multihost", host=hosts.host_addrs[i]),
                            tmp_path / f"w{i}.log", lease=10,
                            env={"CELLSVC_LOAD_APP_HANDLERS": "1", "CELLSVC_HANDLER_MODULES":
                                 "[]", "CELLSVC_POLL_INTERVAL_S": "0.2"},
                            prefix=["ip", "netns", "exec", ns])
               for i, ns in enumerate(hosts.names)]
    try:
        for i in range(2):  # both hosts up before the job, so both can take children
            wait_for(lambda i=i: "ready for" in (tmp_path / f"w{i}.log").read_text(),
                     timeout=120, what=f"worker {i} ready")
        with q.session() as s:
            repo.ensure_workspace(s, "w")
            job, _ = q.submit(s, "w", "commission", {
                "cell": cell.model_dump(mode="json"),
                "paths": [p.model_dump(mode="json") for p in paths],
                "tcp_bounds": [TCP_BOUNDS_THESIS[0].tolist(), TCP_BOUNDS_THESIS[1].tolist()],
                "tcp_frame": H_E_6.tolist(), "budget": 8, "seed": 3, "map_grid": None,
                "q_min": q_min.tolist(), "q_max": q_max.tolist(), "distributed": True})
        d = wait_for(lambda: (x := q.job(job.id)).terminal and x, timeout=300,
                     what="commission job")
        assert d.state is JobState.SUCCEEDED, d.error
        res = d.result
        assert res["all_executable"] == local.all_executable
        assert [r["executable"] for r in res["paths"]] == [r["executable"] for r in local.paths]
        if local.tcp_proposal is not None:
            assert res["tcp_proposal"]["found"] == local.tcp_proposal["found"]
            if local.tcp_proposal["found"]:
                np.testing.assert_allclose(res["tcp_proposal"]["x"], local.tcp_proposal["x"],
                                           atol=1e-12)
        with q.read_session() as s:
            kids, _ = repo.list_jobs(s, "w", parent_id=job.id, limit=200)
            names = [a["name"] for a in repo.list_job_artifacts(s, job.id)]
        assert len(names) == len(set(names)) and "placement_objective_0.json" in names
        # candidates go in batches (issue 30): 8 evaluations in 2 surrogate batches of 4,
        # each split into 2 child jobs
        assert len(kids) == res["child_jobs"] >= 4
        assert all(k["state"] == "succeeded" for k in kids)
        pid_host = {w.pid: i for i, w in enumerate(workers)}
        hosts_of = [pid_host[int(k["worker_id"].split(":")[1])] for k in kids]
        print("children per namespace:", [hosts_of.count(i) for i in range(2)])
        ran_on = set(hosts_of)
        assert ran_on == {0, 1}, "children should run in both namespaces"
    finally:
        stop_all(*workers)
        q.engine.dispose()

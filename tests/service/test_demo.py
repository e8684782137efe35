"""The embedded demo service (``cellsvc demo``'s submit/wait callables) on SQLite."""

from __future__ import annotations

from pathlib import Path

import trimesh

from cellsvc.demo import EmbeddedService as Demo


def test_demo_submit_wait_writes_artifacts(tmp_path: Path) -> None:
    demo = Demo(tmp_path / "out", None)
    try:
        stl = trimesh.creation.box(extents=(10, 10, 10)).export(file_type="stl")
        jid = demo.submit("fanout", {"n": 3}, resources={
            "cell": {"kind": "cell", "body": {"robot": "kuka_kr8_r1620"}},
            "part": {"kind": "workpiece", "data": stl, "filename": "part.stl"},
        })
        job = demo.wait(jid, timeout_s=30)
        assert job["state"] == "succeeded" and job["result"]["sum"] == 3
        assert set(job["resources"]) == {"cell", "part"}
        assert job["resources"]["cell"]["version"] == 1
        art = demo.wait(demo.submit("artifact", {"name": "a.src", "text": "x"}), timeout_s=30)
        out = Path(art["artifacts_dir"]) / "a.src"
        assert out.read_text() == "x" and out.is_relative_to(tmp_path / "out")
    finally:
        demo.close()

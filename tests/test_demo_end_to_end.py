"""README's first command, `make demo`, runs cellsvc.demo.run_demo through the embedded
service: every demo job must succeed and write real programs, reports and maps."""

from __future__ import annotations

from pathlib import Path


def test_demo_runs_every_job_and_writes_programs(tmp_path: Path) -> None:
    from cellsvc.demo import Demo, run_demo
    from postprocessors import parse
    from postprocessors.krl_check import check

    out = tmp_path / "demo-out"
    demo = Demo(out, None)
    try:
        assert run_demo(demo.submit, demo.wait, out) is True
    finally:
        demo.close()
    summary = (out / "SUMMARY.txt").read_text()
    assert summary.count("succeeded") == 3 and "12 of 12 paths run after re-planning" in summary
    files = {p.name: p for p in (out / "artifacts").rglob("*") if p.is_file()}
    krl = {n: files[n].read_text() for n in ("DEMO_KR8_STAR.src", "DEMO_KR8_STAR.dat")}
    assert check(krl) == [] and len(parse("kuka_krl", krl).points) > 10
    java = files["DemoIiwaLogo.java"].read_text()
    assert "extends RoboticsAPIApplication" in java and "setJointVelocityRel" in java
    for n in ("DEMO_KR8_STAR_report.html", "DemoIiwaLogo_report.html", "base_before.png",
              "base_after_tcp.png", "commissioning.json"):
        assert files[n].stat().st_size > 1000, n

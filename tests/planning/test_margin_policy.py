"""The joint-margin policy (cellsvc.planning.margin): a plan nearer to a joint limit than the
cell's threshold is re-planned away from the limits when a path that keeps clear exists,
flagged when none does, refused with strict_margin -- for the real fast planner on a KR8."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from cellsvc.demo import demo_jobs
from cellsvc.geometry import generate
from cellsvc.model import Cell
from cellsvc.planning import FastOptions, build_setup, plan
from cellsvc.planning.solutions import limit_distance, margin_check


@pytest.fixture(scope="module")
def kr8() -> tuple[Any, np.ndarray]:
    cell = Cell.model_validate(demo_jobs()[0]["resources"]["cell"]["body"])
    path = generate.planar_path(generate.circle(radius=0.05), z=0.0)
    setup = build_setup(cell, path, "drawing")
    r = plan(setup, FastOptions())
    assert r.ok and not r.report["margin"]["low"]
    return setup, np.asarray(r.q)


def _limits(setup: Any, q: np.ndarray, j: int, side: str, gap: float = 0.01
            ) -> tuple[list[float], list[float]]:
    lo, hi = setup.q_min.copy(), setup.q_max.copy()
    if side == "max":
        hi[j] = q[:, j].max() + gap
    else:
        lo[j] = q[:, j].min() - gap
    return lo.tolist(), hi.tolist()


def test_margin_check_is_the_distance_to_the_nearest_limit() -> None:
    lo, hi = np.array([-1.0, -2.0]), np.array([1.0, 2.0])
    q = np.array([[0.0, 0.0], [0.97, 0.5], [0.0, -1.9]])
    c = margin_check(q, lo, hi, 0.05)
    assert (c.pose, c.joint) == (1, 0) and c.distance == pytest.approx(0.03) and c.low
    assert limit_distance(q, lo, hi).tolist() == pytest.approx([1.0, 0.03, 0.1])
    assert not margin_check(q, lo, hi, 0.02).low
    assert "A1" in c.message() and "pose 1" in c.message()


def test_low_margin_plan_is_replanned_away_from_the_limit(kr8: tuple[Any, np.ndarray]) -> None:
    setup, q = kr8
    lo, hi = _limits(setup, q, 3, "max")  # A4's limit 0.01 rad above the plan's A4
    r = plan(setup, FastOptions(q_min=lo, q_max=hi))
    m = r.report["margin"]
    assert r.ok and m["replanned"] and m["replan_ok"] and not m["low"]
    # measured against the limits the planner was given, not the pulled-in ones
    got = margin_check(r.q, np.array(lo), np.array(hi), 0.05)
    assert got.distance >= 0.05 and got.distance == pytest.approx(m["distance_rad"])
    assert r.report["min_joint_margin"] == pytest.approx(got.normalised)


def test_low_margin_without_alternative_is_flagged_or_refused(
        kr8: tuple[Any, np.ndarray]) -> None:
    setup, q = kr8
    lo, hi = _limits(setup, q, 0, "max")  # A1: no path keeps 0.05 rad from this limit
    r = plan(setup, FastOptions(q_min=lo, q_max=hi))
    m = r.report["margin"]
    assert r.ok and m["low"] and m["replanned"] and not m["replan_ok"]
    assert m["joint"] == 0 and m["distance_rad"] == pytest.approx(0.01, abs=1e-6)
    assert "A1" in m["message"]
    strict = build_setup(setup.cell.model_copy(update={"strict_margin": True}), setup.path,
                         "drawing")
    r2 = plan(strict, FastOptions(q_min=lo, q_max=hi))
    assert not r2.ok and r2.failure is not None
    assert r2.failure.reason == "joint_limit" and r2.failure.constraint == "joint_margin"
    assert r2.failure.value == pytest.approx(0.01, abs=1e-6)
    # a threshold under the distance: plain success, no re-plan
    loose = build_setup(setup.cell.model_copy(update={"joint_margin_threshold": 0.005}),
                        setup.path, "drawing")
    r3 = plan(loose, FastOptions(q_min=lo, q_max=hi))
    assert r3.ok and not r3.report["margin"]["low"] and "replanned" not in r3.report["margin"]


def test_cli_warns_amber_and_strict_margin_refuses(tmp_path: Any,
                                                   capsys: pytest.CaptureFixture[str]) -> None:
    """A tool spun 699.5° about its axis along a 140 mm line: A6 (±350°) must come within
    0.25° of a limit, whatever the fast planner picks -> exit 0 with an amber warning; with
    --strict-margin exit 1, reason joint_limit."""
    from pathlib import Path

    from cellsvc.cli import main

    csv = tmp_path / "spin.csv"
    csv.write_text("x,y,z,a,b,c\n" + "".join(
        f"{i:.3f},0,0,{-349.75 + 699.5 * i / 139:.4f},0,180\n" for i in range(140)))
    cell = Path(__file__).resolve().parents[2] / "examples" / "cells" / "kr8_pen.yaml"
    args = ["plan", str(cell), "--poses", str(csv), "--convention", "kuka", "--planner", "fast",
            "--timing", "time_optimal", "--no-map", "-q"]
    assert main([*args, "-o", str(tmp_path / "a")]) == 0
    err = capsys.readouterr().err
    assert "cellsvc: warning: low joint margin: A6 comes within 0.25°" in err, err
    assert main([*args, "--strict-margin", "-o", str(tmp_path / "b")]) == 1
    err = capsys.readouterr().err
    assert "plan failed at pose 0: joint_limit: A6" in err and "strict_margin" in err, err

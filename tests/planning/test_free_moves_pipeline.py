"""Issue 22 through the job pipeline: the report lists the free moves, a cell without a
free path fails naming the move and the pair and writes no program (the written programs
are replayed as in test_free_moves.py)."""

from __future__ import annotations

from tests.planning import freemove_cells as fc
from tests.planning.test_free_moves import SAFETY, _direct_collides, _moves, _run, _written_clear


def test_sphere_on_home_move_is_avoided_in_the_written_krl() -> None:
    cell, path = fc.home_sphere_cell()
    _, out = _run(cell, path, ["kuka_krl"])
    assert out.ok, out.summary.get("failure")
    mv = _moves(out)["home -> start"]
    assert not mv["direct"] and mv["knots"] >= 3
    _direct_collides(cell, path, cell.home, out.plan.q[0])
    assert _written_clear(out, "kuka_krl", cell, path) >= SAFETY
    pc = out.summary["program_clearance"]
    assert pc["min_clearance_mm"] >= 2.0 and pc["free_moves"][0]["move"] == "home -> start"
    html = out.files["FM_report.html"].decode()
    assert "Free moves" in html and "detour" in html
    # per-sample clearance for the viewer, the detour marked on its segment
    from cellsvc.planning import build_setup
    from cellsvc.viewer import scene_data

    scene = scene_data(build_setup(cell, path, "drawing"), out.plan, out.trajectory)
    tr = scene["trajectory"]
    assert len(tr["clearance_m"]) == len(tr["t"]) and min(tr["clearance_m"]) >= SAFETY
    assert tr["segments"][0]["detour"] is True


def test_no_free_path_fails_naming_move_and_pair_and_writes_no_program() -> None:
    cell, path = fc.closed_cell()
    # the planner may only use the front solutions (A1 <= 0): home is behind the wall
    _, out = _run(cell, path, ["kuka_krl"],
                  planner_options={"q_max": [0.0, 10.0, 10.0, 10.0, 10.0, 10.0]})
    assert not out.ok
    f = out.summary["failure"]
    assert f["reason"] == "collision" and f["constraint"] == "free_move"
    assert f["details"]["move"] == "home -> start"
    assert f["details"]["pair"] is not None and "wall" in f["details"]["pair"]
    assert "home -> start" in f["message"] and "wall" in f["message"]
    assert not any(n.endswith((".src", ".dat")) for n in out.files)
    assert "FM_report.html" in out.files

"""`cellsvc plan` from files (no server): the example cell + a generated STL part + the
example star SVG → KRL + report, exit 0; the same part out of reach → exit 1 with the pose
and the reason on one line. The example cell files (YAML and JSON) are the same cell."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import yaml

from cellsvc.cli import main
from cellsvc.geometry import generate
from cellsvc.model import Cell

EX = Path(__file__).resolve().parents[2] / "examples"


@pytest.fixture(scope="module")
def part(tmp_path_factory: pytest.TempPathFactory) -> Path:
    p = tmp_path_factory.mktemp("part") / "blob.stl"
    p.write_bytes(generate.blob().copy().apply_scale(1000.0).export(file_type="stl"))
    return p


def test_example_cell_files_agree() -> None:
    y = yaml.safe_load((EX / "cells" / "kr8_pen.yaml").read_text())
    j = json.loads((EX / "cells" / "kr8_pen.json").read_text())
    assert j["body"] == y
    cell = Cell.model_validate(y)
    assert cell.tool.name == "pen" and abs(cell.tool.tcp[0, 3] - 0.15) < 1e-12


def test_plan_from_files_writes_krl_and_report(part: Path, tmp_path: Path,
                                               capsys: pytest.CaptureFixture[str]) -> None:
    from postprocessors import parse

    out = tmp_path / "out"
    rc = main(["plan", str(EX / "cells" / "kr8_pen.yaml"), "--workpiece", str(part),
               "--units", "mm", "--pattern", str(EX / "patterns" / "star.svg"),
               "--process", "drawing", "--target", "kuka_krl", "--name", "STAR", "--no-map",
               "-o", str(out)])
    cap = capsys.readouterr()
    assert rc == 0, cap.err
    assert {p.name for p in out.iterdir()} == {"STAR.src", "STAR.dat", "STAR_report.html",
                                               "STAR_plan.json"}
    assert "100%" in cap.err  # the progress bar ran to the end
    prog = parse("kuka_krl", {n: (out / n).read_text() for n in ("STAR.src", "STAR.dat")})
    plan = json.loads((out / "STAR_plan.json").read_text())
    assert len(prog.points) >= plan["summary"]["poses"] > 20
    assert plan["summary"]["plan_hash"][:12] in cap.out


def test_plan_of_an_unreachable_part_fails_with_pose_and_reason(
        part: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    cell = yaml.safe_load((EX / "cells" / "kr8_pen.yaml").read_text())
    cell["workpiece_pose"][0][3] = 4.0  # 4 m in front of a 1.6 m robot
    f = tmp_path / "far.json"
    f.write_text(json.dumps(cell))
    rc = main(["plan", str(f), "--workpiece", str(part), "--pattern",
               str(EX / "patterns" / "star.svg"), "--no-map", "-q", "-o",
               str(tmp_path / "o")])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 1
    assert len(err) == 1 and err[0].startswith("cellsvc: plan failed at pose 0: "), err
    assert ": reach: " in err[0] and "distance_from_base" in err[0], err
    assert (tmp_path / "o" / "PART_1_report.html").is_file()  # the report is still written


def test_plan_bad_input_is_one_line_exit_2(tmp_path: Path,
                                           capsys: pytest.CaptureFixture[str]) -> None:
    f = tmp_path / "cell.yaml"
    f.write_text("robot: no_such_robot\n")
    rc = main(["plan", str(f), "--poses", str(tmp_path / "missing.csv"), "-q"])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and err[0].startswith("cellsvc: error: "), err

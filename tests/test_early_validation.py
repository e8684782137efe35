"""Late errors made early (issue 13): unknown robots and wrong joint-vector lengths when a
Cell is created, implausible mesh sizes, limit errors naming quantity / axis / unit, and an
over-distorted projection refused naming the metric and the bound."""

from __future__ import annotations

import numpy as np
import pytest

from cellsvc.errors import Infeasible, InvalidInput
from cellsvc.geometry import generate, load_mesh, project
from cellsvc.model import Cell


def test_unknown_robot_is_refused_at_cell_creation() -> None:
    with pytest.raises(InvalidInput) as e:
        Cell(robot="kuka_kr10_r1100")
    assert e.value.field == "robot" and "kuka_kr8_r1620" in e.value.message
    with pytest.raises(InvalidInput) as e:
        Cell.model_validate({"robot": {"kind": "builtin", "name": "kr16"}})
    assert e.value.field == "robot.name"
    Cell(robot="my_robot.urdf")  # a file is resolved later (when the model is built)


@pytest.mark.parametrize("field, over", [
    ("home", {"home": [0.0] * 7}),
    ("limits.v_max", {"limits": {"v_max": [1.0] * 5}}),
    ("limits.a_max", {"limits": {"a_max": [1.0] * 7}}),
])
def test_joint_vector_lengths_are_checked(field: str, over: dict) -> None:
    with pytest.raises(InvalidInput) as e:
        Cell.model_validate({"robot": "kuka_kr8_r1620", **over})
    assert e.value.field == field and "6 axes" in e.value.message
    Cell.model_validate({"robot": "kuka_lbr_iiwa14_r820", "home": [0.0] * 7})


def test_home_in_degrees_names_home_axis_and_unit() -> None:
    from cellsvc.timing import time_parametrize

    cell = Cell(robot="kuka_kr8_r1620", home=[0.0, -90.0, 90.0, 0.0, 45.0, 0.0])  # degrees!
    q = np.deg2rad([[0, -90, 90, 0, 45, 0], [10, -90, 90, 0, 45, 0]])
    with pytest.raises(InvalidInput) as e:
        time_parametrize(q, cell=cell)
    msg = e.value.message
    assert e.value.field == "home" and "A2" in msg and "rad" in msg and "degrees" in msg
    bad = q.copy()
    bad[1, 2] = 4.0  # A3 beyond its limit at waypoint 1
    with pytest.raises(InvalidInput) as e:
        time_parametrize(bad, cell=Cell(robot="kuka_kr8_r1620"))
    assert "waypoint 1" in e.value.message and "A3" in e.value.message
    assert e.value.details["axis"] == "A3" and e.value.details["pose_index"] == 1


def test_mesh_in_mm_declared_as_m_needs_confirmation() -> None:
    stl = generate.blob().copy().apply_scale(1000.0).export(file_type="stl")  # mm
    with pytest.raises(InvalidInput) as e:
        load_mesh(stl, units="m", file_type="stl")
    assert e.value.field == "units" and "mm" in e.value.details["plausible_units"]
    m = load_mesh(stl, units="m", file_type="stl", force=True)
    assert m.extents.max() > 100 and m.metadata["cellsvc_report"]["warnings"]
    assert load_mesh(stl, units="mm", file_type="stl").extents.max() < 1.0


def test_over_distorted_pattern_is_refused() -> None:
    sph = load_mesh(generate.sphere(0.1, 4), units="m")
    # two 1 cm strokes 14 cm (80 deg of arc) from the anchor: LSCM shrinks them to ~0.7
    line = [np.array([[-0.14, 0.0], [-0.13, 0.0]]), np.array([[0.13, 0.0], [0.14, 0.0]])]
    with pytest.raises(Infeasible) as e:
        project(sph, line, method="lscm", anchor=(0, 0, 0.1))
    d = e.value.details
    assert d["metric"] == "length_ratio" and d["bound"] == [0.8, 1.25]
    assert not 0.8 <= d["value"] <= 1.25 and "length_ratio" in e.value.message
    p = project(sph, line, method="lscm", anchor=(0, 0, 0.1),
                distortion_limits={"length_ratio": (0.5, 2.0)})
    assert min(s["length_ratio"] for s in p.report["segments"]) < 0.8
    small = [np.column_stack([np.linspace(-0.03, 0.03, 30), np.zeros(30)])]
    assert len(project(sph, small, method="lscm", anchor=(0, 0, 0.1))) > 10

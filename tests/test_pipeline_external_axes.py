"""The pipeline with external axes (issue 26): planner_options.external_axes chooses the
track positions, the plan contract checks robot + track between the poses, the KRL and CSV
programs carry E1; a cell with axes but no choice holds them at their reference."""

from __future__ import annotations

import numpy as np
import pytest

from cellsvc.errors import InvalidInput
from cellsvc.model import ManufacturingPath
from cellsvc.pipeline import PipelineSpec, run_pipeline
from postprocessors import parse
from tests.planning.test_external_axes import TRACK, _edge, _trim_cell


def test_pipeline_plans_the_track_and_writes_e1() -> None:
    spec = PipelineSpec(cell=_trim_cell([TRACK]), path=ManufacturingPath.from_poses(
        _edge(n=201)), process="trimming", planner="fast", targets=["kuka_krl", "csv"],
        planner_options={"external_axes": {"mode": "follow", "offsets": [[0.0]]}},
        feasibility_map=False)
    out = run_pipeline(spec)
    assert out.ok, out.summary.get("failure")
    assert out.summary["fidelity"]["plan"]["ok"]
    use = out.summary["external_axes"][0]
    assert use["controller_name"] == "E1" and use["max"] - use["min"] > 2.0
    krl = {k: v.decode() for k, v in out.files.items() if k.endswith((".src", ".dat"))}
    pp = parse("kuka_krl", krl)
    assert pp.axes[-1] == "E1" and np.ptp(pp.points[:, 6]) > 2000.0  # mm
    csv = next(v.decode() for k, v in out.files.items() if k.endswith(".csv"))
    header = next(line for line in csv.splitlines() if not line.startswith("#"))
    assert "E1" in header


def test_axes_without_a_choice_stand_at_their_reference() -> None:
    # a 0.8 m piece the robot reaches with the track at 0 (its reference)
    spec = PipelineSpec(cell=_trim_cell([{**TRACK, "limits": [-0.5, 1.5]}]),
                        path=ManufacturingPath.from_poses(_edge(L=0.8, n=101)),
                        process="trimming", planner="fast", feasibility_map=False)
    out = run_pipeline(spec)
    assert out.ok, out.summary.get("failure")
    krl = {k: v.decode() for k, v in out.files.items() if k.endswith((".src", ".dat"))}
    pp = parse("kuka_krl", krl)
    assert np.all(pp.points[:, 6] == 0.0)


def test_bad_axis_options_are_refused_naming_the_field() -> None:
    path = ManufacturingPath.from_poses(_edge(n=21))
    spec = PipelineSpec(cell=_trim_cell([TRACK]), path=path, planner="graph",
                        planner_options={"external_axes": {"mode": "follow"}})
    with pytest.raises(InvalidInput) as e:
        run_pipeline(spec)
    assert e.value.field == "planner"
    spec = PipelineSpec(cell=_trim_cell([TRACK]), path=path, planner="fast",
                        planner_options={"external_axes": {"mode": "sideways"}})
    with pytest.raises(InvalidInput) as e:
        run_pipeline(spec)
    assert e.value.field == "planner_options.external_axes.mode"

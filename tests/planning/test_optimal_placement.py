"""Base placement (5.39) on top of the optimal planner."""

from __future__ import annotations

import numpy as np
import pytest

from cellsvc.errors import InvalidInput
from cellsvc.placement.optimal_base import optimize_base_optimal
from cellsvc.scenarios.spraying import spraying_scenario


def test_grid_base_placement_picks_the_lowest_chi_cost() -> None:
    scn = spraying_scenario(n_poses=25)
    kw = dict(bounds=([-0.08], [0.08]), dims=("x",), chi=("position",), method="grid",
              grid=3, max_starts=1, **scn.options)
    out = optimize_base_optimal(scn.cell, scn.path, scn.process, **kw)
    assert len(out.evaluations) == 3
    costs = [e["cost"] for e in out.evaluations]
    assert out.result is not None and out.result.ok
    assert out.cost == min(costs)
    assert -0.08 - 1e-12 <= out.position[0] <= 0.08 + 1e-12
    assert out.base[0, 3] == pytest.approx(out.position[0])
    # The chi cost is the (5.37) sum of the z-position term only.
    assert out.result.report["chi"] == ["position"]
    # Moving the base moves the nozzle/TCP relation: costs differ between candidates.
    assert max(costs) > min(costs)
    again = optimize_base_optimal(scn.cell, scn.path, scn.process, **kw)
    assert np.array_equal(again.position, out.position) and again.cost == out.cost


def test_bad_bounds_are_invalid_input() -> None:
    scn = spraying_scenario(n_poses=5)
    with pytest.raises(InvalidInput) as e:
        optimize_base_optimal(scn.cell, scn.path, scn.process, bounds=([0.1], [0.0]),
                              dims=("x",))
    assert e.value.field == "bounds"


def test_candidates_in_processes_give_the_same_placement() -> None:
    scn = spraying_scenario(n_poses=20)
    kw = dict(bounds=([-0.08], [0.08]), dims=("x",), chi=("position",), budget=4,
              max_starts=1, **scn.options)
    one = optimize_base_optimal(scn.cell, scn.path, scn.process, parallel=1, **kw)
    two = optimize_base_optimal(scn.cell, scn.path, scn.process, parallel=2, **kw)
    assert [e["position"] for e in one.evaluations] == [e["position"] for e in two.evaluations]
    assert [e["cost"] for e in one.evaluations] == [e["cost"] for e in two.evaluations]
    assert np.array_equal(one.position, two.position) and one.cost == two.cost
    with pytest.raises(InvalidInput) as e:
        optimize_base_optimal(scn.cell, scn.path, scn.process, parallel=0, **kw)
    assert e.value.field == "parallel"

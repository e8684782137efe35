"""Robot base placement with the optimal planner (thesis 5.4, (5.39)).

p_W_B* = argmin f_c^a(Q*(p_W_B)) over the box [p_min, p_max], where f_c^a is the (5.37)
cost of the best path over the cost groups ``chi`` (e.g. ``("orientation_eps",)`` for the
drawing process, ``("position",)`` for spraying, as in the thesis). Paths that fail get a
finite penalty that decreases with the number of poses reached, so the outer optimiser is
pulled towards feasibility. The outer optimiser is the surrogate optimiser of
:mod:`cellsvc.placement.surrogate` (deterministic for a seed) or a plain grid.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from cellsvc.errors import InvalidInput
from cellsvc.model import Cell, ManufacturingPath, ProcessSpec
from cellsvc.planning.optimal.planner import plan_optimal
from cellsvc.planning.result import PlanResult

FloatArray = NDArray[np.float64]
AXIS = {"x": 0, "y": 1, "z": 2}
FAIL_PENALTY = 1e3


@dataclass
class BasePlacementResult:
    base: FloatArray                  # H_W_B at the optimum
    position: FloatArray              # the optimised coordinates (``dims``)
    cost: float                       # (5.37) over chi at the optimum (inf: none feasible)
    result: PlanResult | None         # the plan at the optimum
    evaluations: list[dict[str, Any]] = field(default_factory=list)
    method: str = "surrogate"


def _with_base(cell: Cell, dims: tuple[str, ...], x: FloatArray) -> Cell:
    H = np.array(cell.base, dtype=float)
    for d, v in zip(dims, x, strict=True):
        H[AXIS[d], 3] = float(v)
    return cell.model_copy(update={"base": H})


def optimize_base_optimal(
    cell: Cell,
    path: ManufacturingPath,
    process: ProcessSpec | str,
    *,
    bounds: Any,
    dims: tuple[str, ...] = ("x", "y"),
    chi: tuple[str, ...] | None = None,
    method: str = "surrogate",
    budget: int = 16,
    grid: int = 3,
    seed: int = 0,
    **plan_options: Any,
) -> BasePlacementResult:
    """Optimise the base position p_W_B (coordinates ``dims`` of ``cell.base``) by (5.39).

    bounds: (p_min, p_max), each of len(dims) (m). ``plan_options`` go to
    :func:`plan_optimal` (e.g. ``max_starts``, ``workers``); ``chi`` selects the cost groups
    of (5.37) used as the placement objective.
    """
    if not dims or any(d not in AXIS for d in dims) or len(set(dims)) != len(dims):
        raise InvalidInput(f"dims must be distinct axes from {tuple(AXIS)}", field="dims")
    try:
        lo = np.asarray(bounds[0], dtype=float).reshape(len(dims))
        hi = np.asarray(bounds[1], dtype=float).reshape(len(dims))
    except (TypeError, ValueError, IndexError):
        raise InvalidInput(f"bounds must be (p_min, p_max) with {len(dims)} values each",
                           field="bounds") from None
    if not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi)) and np.all(hi > lo)):
        raise InvalidInput("bounds need finite p_min < p_max", field="bounds")
    if method not in ("surrogate", "grid"):
        raise InvalidInput("method must be 'surrogate' or 'grid'", field="method")
    N = len(path)
    evals: list[dict[str, Any]] = []
    cache: dict[bytes, PlanResult] = {}

    def objective(x: FloatArray) -> float:
        x = np.asarray(x, dtype=float)
        res = plan_optimal(_with_base(cell, dims, x), path, process, chi=chi, **plan_options)
        cache[x.tobytes()] = res
        if res.ok:
            val = float(res.report["cost"])
        else:
            reached = max((s["reached"] for s in res.starts), default=0)
            val = FAIL_PENALTY * (1.0 + (N - reached) / N)
        evals.append({"position": x.tolist(), "ok": res.ok, "cost": val})
        return val

    if method == "grid":
        axes = [np.linspace(lo[i], hi[i], max(grid, 1)) for i in range(len(dims))]
        pts = [np.array(p) for p in itertools.product(*axes)]
        vals = [objective(p) for p in pts]
        k = int(np.argmin(vals))                   # first minimum: deterministic ties
        best_x, best_v = pts[k], vals[k]
    else:
        from cellsvc.placement.surrogate import surrogate_optimize

        out = surrogate_optimize(objective, lo, hi, budget=budget, seed=seed,
                                 batch_size=1)
        best_x, best_v = np.asarray(out.x, dtype=float), float(out.fun)
    res = cache.get(best_x.tobytes())
    if res is None:
        objective(best_x)
        res = cache[best_x.tobytes()]
    ok = res.ok
    return BasePlacementResult(
        base=np.asarray(_with_base(cell, dims, best_x).base), position=best_x,
        cost=best_v if ok else float("inf"), result=res, evaluations=evals, method=method)

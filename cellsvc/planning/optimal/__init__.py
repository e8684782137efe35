"""Optimisation-based path planner with process properties and collision avoidance
(thesis Chapter 5). Entry point: :func:`plan_optimal` (``plan(..., planner="optimal")``).

Modules: :mod:`.terms` (cost terms/constraints (5.12)-(5.36)), :mod:`.solver` (dense SQP),
:mod:`.problem` (ProcessSpec -> terms), :mod:`.planner` (starts, series, best path),
:mod:`.placement` (base placement (5.39)), :mod:`.kin` (augmented kinematics).
"""

from cellsvc.planning.optimal.planner import (
    DEFAULTS,
    deviations,
    plan_optimal,
    plan_optimal_setup,
)

__all__ = ["DEFAULTS", "deviations", "optimize_base_optimal", "plan_optimal",
           "plan_optimal_setup"]


def __getattr__(name: str):  # lazy: placement pulls in more of the product
    if name == "optimize_base_optimal":
        from cellsvc.planning.optimal.placement import optimize_base_optimal

        return optimize_base_optimal
    raise AttributeError(name)

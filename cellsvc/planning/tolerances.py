"""Sampling of process tolerances: the one sampler the graph and the optimal planner use.

An axis (x, y, z, rx, ry, rz of T relative to M) is exact, a window [min, max] or free.
:func:`axis_samples` returns the sampled deviations of one axis; each planner chooses its
grid (the graph: steps in rad/m and the nominal value always included; the optimal planner's
starts (5.1)-(5.5): a fixed number of window intervals, free rotations on a turn grid).
"""

from __future__ import annotations

from typing import Any

import numpy as np


def axis_samples(tol: Any, *, window_n: int, free: np.ndarray | None = None,
                 nominal: bool = False) -> np.ndarray:
    """Sampled deviations of one axis tolerance ``tol`` (``AxisTolerance``).

    exact -> [0]; free -> ``free`` ([0] when None); window -> ``window_n`` equally spaced
    values over [min, max] ([0] when window_n <= 0), with 0 added when ``nominal`` (sorted,
    unique).
    """
    if tol.mode == "exact":
        return np.zeros(1)
    if tol.mode == "free":
        return np.zeros(1) if free is None else free
    if window_n <= 0:
        return np.zeros(1)
    vals = np.linspace(tol.min, tol.max, int(window_n))
    if nominal:
        return np.unique(np.concatenate([vals, [0.0]]))
    return vals

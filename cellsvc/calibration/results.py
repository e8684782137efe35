"""Typed results of the calibration functions: the frame (H, SI), residuals per measurement
(m), a verdict naming the worst measurement, and the conditioning of the problem.

Everything is SI inside; :meth:`CalibrationResult.to_dict` adds the KUKA spelling of the
frame (X, Y, Z mm, A, B, C deg) for the edges (API, CLI, report).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from cellsvc.units import matrix_to_kuka_frame

FloatArray = NDArray[np.float64]

# Default quality thresholds on the worst residual (m): beyond them the verdict names the
# measurement. KUKA's own TCP/BASE dialogs show the error in mm; 0.5 mm is a usual limit
# for a pointed reference tip (our choice, not KUKA data).
DEFAULT_THRESHOLD = 5e-4
# Relative smallest singular value below which a direction counts as unconstrained.
DEGENERATE_RATIO = 1e-3


@dataclass
class Conditioning:
    """How well the measurements constrain the unknowns: singular values of the (scaled)
    least-squares Jacobian, their ratio, the rank, and the weakly determined directions."""

    singular_values: list[float]
    condition_number: float
    rank: int
    n_unknowns: int
    degenerate: bool
    weak_directions: list[str] = field(default_factory=list)
    note: str = ""

    def to_dict(self) -> dict[str, Any]:
        # JSON has no infinity: an exactly singular problem has no condition number (None)
        cond = self.condition_number if np.isfinite(self.condition_number) else None
        return {"singular_values": self.singular_values,
                "condition_number": cond, "rank": self.rank,
                "n_unknowns": self.n_unknowns, "degenerate": self.degenerate,
                "weak_directions": self.weak_directions, "note": self.note}


@dataclass
class Verdict:
    ok: bool
    worst: int | None          # index of the measurement (row) with the largest residual
    worst_residual: float      # m
    threshold: float           # m
    message: str

    def to_dict(self) -> dict[str, Any]:
        return {"ok": self.ok, "worst": self.worst, "worst_residual_mm": self.worst_residual * 1e3,
                "threshold_mm": self.threshold * 1e3, "message": self.message}


@dataclass
class CalibrationResult:
    """One calibration: ``kind`` in tcp | tcp_abc | base | base_lsq | registration.

    ``H`` is the frame in SI: H_E_T (tcp), H_B_Base (base), H_W_P (registration).
    ``residuals`` (n,) in m, one per measurement row; ``extra`` holds kind-specific
    figures (e.g. the touched reference point of the 4-point method)."""

    kind: str
    H: FloatArray
    residuals: FloatArray
    verdict: Verdict
    conditioning: Conditioning
    frame_name: str
    extra: dict[str, Any] = field(default_factory=dict)

    @property
    def rms(self) -> float:
        r = np.asarray(self.residuals, float)
        return float(np.sqrt(np.mean(r ** 2))) if r.size else 0.0

    def to_dict(self) -> dict[str, Any]:
        x, y, z, a, b, c = matrix_to_kuka_frame(self.H)
        return {"kind": self.kind, "frame_name": self.frame_name,
                "H": np.asarray(self.H, float).tolist(),
                "kuka": {"X": x, "Y": y, "Z": z, "A": a, "B": b, "C": c},
                "residuals_mm": (np.asarray(self.residuals, float) * 1e3).tolist(),
                "rms_mm": self.rms * 1e3, "verdict": self.verdict.to_dict(),
                "conditioning": self.conditioning.to_dict(), "extra": self.extra}


def verdict(residuals: FloatArray, threshold: float, what: str, labels: list[str] | None = None
            ) -> Verdict:
    """OK when the worst residual is within ``threshold``; otherwise name the row."""
    r = np.asarray(residuals, float)
    if r.size == 0:
        return Verdict(True, None, 0.0, threshold, f"{what}: no redundancy, no residual")
    k = int(np.argmax(r))
    name = labels[k] if labels else f"row {k + 1}"
    ok = bool(r[k] <= threshold)
    msg = (f"{what}: worst residual {r[k] * 1e3:.3f} mm at {name}"
           + ("" if ok else f" exceeds {threshold * 1e3:.3f} mm: re-measure {name}"))
    return Verdict(ok, k, float(r[k]), float(threshold), msg)


def conditioning(J: FloatArray, names: list[str], ratio: float = DEGENERATE_RATIO,
                 note: str = "") -> Conditioning:
    """Conditioning of a least-squares Jacobian ``J`` (m, n) whose columns are ``names``
    (already scaled to comparable units). A direction is weak when its singular value is
    below ``ratio`` times the largest; it is named by the columns it is made of."""
    J = np.asarray(J, float)
    n = J.shape[1]
    if J.shape[0] == 0:
        return Conditioning([0.0] * n, float("inf"), 0, n, True, list(names), note)
    _, s, Vt = np.linalg.svd(J, full_matrices=False)
    s_full = np.zeros(n)
    s_full[:len(s)] = s
    smax = float(s_full.max()) if n else 0.0
    weak_idx = [i for i in range(n) if s_full[i] <= ratio * smax]
    rank = n - len(weak_idx)
    weak: list[str] = []
    for i in weak_idx:
        if i < Vt.shape[0]:
            v = np.abs(Vt[i])
            comps = [names[j] for j in np.argsort(-v) if v[j] > 0.3]
            weak.append(" + ".join(comps) if comps else names[int(np.argmax(v))])
        else:
            weak.append("(not measured)")
    cond = float(smax / s_full.min()) if s_full.min() > 0 else float("inf")
    return Conditioning([float(x) for x in s_full], cond, rank, n, bool(weak_idx), weak, note)

"""Surrogate-based global optimiser (Regis & Shoemaker style, like MATLAB surrogateopt).

Loop: Latin-hypercube start design -> cubic RBF surrogate with linear tail
(scipy.interpolate.RBFInterpolator) -> candidates (DYCORS-like perturbations of the best
point with an adaptive step, plus uniform samples) -> each batch point picked by the merit
w * scaled surrogate value + (1 - w) * scaled distance score, w cycling through a pattern
(exploit <-> explore) -> batch evaluated -> step adapted on success / failure counters.

Evaluations go through an ``Evaluator`` (``evaluate(batch) -> values``): serial, a local
process pool, or the service's queue-backed evaluator (child jobs). Batches are formed
deterministically from the seed and the batch size only, so the result does not depend on
how many workers evaluate them.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field
from typing import Any, Protocol, runtime_checkable

import numpy as np
from scipy.interpolate import RBFInterpolator
from scipy.stats import qmc

from cellsvc.errors import InvalidInput


@runtime_checkable
class Evaluator(Protocol):
    def evaluate(self, batch: list[np.ndarray]) -> list[float]: ...


class SerialEvaluator:
    def __init__(self, fn: Callable[[np.ndarray], float]) -> None:
        self.fn = fn

    def evaluate(self, batch: list[np.ndarray]) -> list[float]:
        # An objective that evaluates batches itself (PlacementObjective) gets the batch.
        many = getattr(self.fn, "evaluate", None)
        if callable(many):
            return [float(v) for v in many(batch)]
        return [float(self.fn(x)) for x in batch]


def _call(fn: Callable[[np.ndarray], float], x: np.ndarray) -> float:
    return float(fn(x))


class ProcessPoolEvaluator:
    """Evaluates a batch across local processes; order of results = order of the batch."""

    def __init__(self, fn: Callable[[np.ndarray], float], workers: int) -> None:
        if workers < 1:
            raise InvalidInput("workers must be >= 1", field="workers")
        self.fn = fn
        self.workers = workers
        self._pool: ProcessPoolExecutor | None = None

    def __enter__(self) -> ProcessPoolEvaluator:
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()

    def close(self) -> None:
        if self._pool is not None:
            self._pool.shutdown(wait=True, cancel_futures=True)
            self._pool = None

    def evaluate(self, batch: list[np.ndarray]) -> list[float]:
        if self._pool is None:
            self._pool = ProcessPoolExecutor(max_workers=self.workers)
        futs = [self._pool.submit(_call, self.fn, x) for x in batch]
        return [f.result() for f in futs]


def make_evaluator(fn: Any, workers: int = 1, evaluator: Evaluator | None = None) -> Evaluator:
    if evaluator is not None:
        # A factory (e.g. the queue's child-job evaluator) binds itself to this objective,
        # so one factory can serve the several objectives of a commissioning run.
        if hasattr(evaluator, "for_objective"):
            evaluator = evaluator.for_objective(fn)
        if not isinstance(evaluator, Evaluator):
            raise InvalidInput("evaluator must have evaluate(batch) -> list[float]",
                               field="evaluator")
        return evaluator
    if workers <= 1:
        return SerialEvaluator(fn)
    return ProcessPoolEvaluator(fn, workers)


@dataclass
class OptimizeResult:
    x: np.ndarray
    fun: float  # best value in the caller's sense (maximum when maximize=True)
    n_evals: int
    evals_to_best: int  # 1-based index of the evaluation that first reached ``fun``
    X: np.ndarray  # (n_evals, d) all evaluated points, in order
    y: np.ndarray  # (n_evals,) their values (caller's sense)
    history_best: np.ndarray  # (n_evals,) running best
    stopped: str = "budget"
    info: dict[str, Any] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        return {"x": self.x.tolist(), "fun": self.fun, "n_evals": self.n_evals,
                "evals_to_best": self.evals_to_best, "stopped": self.stopped,
                "history_best": self.history_best.tolist(), **self.info}


def surrogate_optimize(
    evaluator: Evaluator | Callable[[np.ndarray], float],
    lb: Sequence[float],
    ub: Sequence[float],
    *,
    budget: int = 100,
    seed: int = 0,
    batch_size: int = 4,
    n_init: int | None = None,
    x0: Sequence[np.ndarray] | None = None,
    maximize: bool = False,
    target: float | None = None,
    n_candidates: int | None = None,
) -> OptimizeResult:
    """Global optimisation of an expensive black box over the box [lb, ub].

    target: stop as soon as a value at least as good is found (caller's sense).
    """
    lb_a = np.asarray(lb, dtype=float)
    ub_a = np.asarray(ub, dtype=float)
    if lb_a.shape != ub_a.shape or lb_a.ndim != 1 or not np.all(ub_a > lb_a):
        raise InvalidInput("bounds need lb < ub, same length", field="bounds")
    if budget < 2:
        raise InvalidInput("budget must be >= 2 evaluations", field="budget")
    if batch_size < 1:
        raise InvalidInput("batch_size must be >= 1", field="batch_size")
    ev: Evaluator = evaluator if isinstance(evaluator, Evaluator) else SerialEvaluator(evaluator)
    d = len(lb_a)
    rng = np.random.default_rng(seed)
    sign = -1.0 if maximize else 1.0
    span = ub_a - lb_a

    def to_x(u: np.ndarray) -> np.ndarray:
        return lb_a + u * span

    n0 = n_init if n_init is not None else max(2 * (d + 1), batch_size)
    n0 = int(min(max(n0, 2), budget))
    U0 = [np.clip((np.asarray(x, dtype=float) - lb_a) / span, 0, 1) for x in (x0 or [])]
    lhs = qmc.LatinHypercube(d=d, seed=rng).random(max(n0 - len(U0), 0))
    init = [*U0, *lhs][:n0] if len(U0) < n0 else U0[:budget]

    U: list[np.ndarray] = []
    F: list[float] = []  # minimisation values (sign applied)
    stopped = "budget"

    def run(batch: list[np.ndarray]) -> bool:
        vals = ev.evaluate([to_x(u) for u in batch])
        for u, v in zip(batch, vals, strict=True):
            U.append(u)
            F.append(sign * float(v) if np.isfinite(v) else np.inf)
        return target is not None and min(F) <= sign * target

    done = False
    for i in range(0, len(init), batch_size):
        if run([np.asarray(u) for u in init[i:i + batch_size]]):
            done, stopped = True, "target"
            break

    sigma_init, sigma_min = 0.2, 0.2 * 0.5**6
    sigma = sigma_init
    succ = fail = 0
    tol_succ, tol_fail = 3, max(int(np.ceil(max(d, 5) / batch_size)), 2)
    weights = (0.3, 0.5, 0.8, 0.95)
    wi = 0
    n_cand = n_candidates or min(500 * d, 3000)
    while not done and len(U) < budget:
        Ua, Fa = np.array(U), np.array(F)
        best_i = int(np.argmin(Fa))
        best = Fa[best_i]
        s_fit = _fit(Ua, Fa)
        k = min(batch_size, budget - len(U))
        cand = _candidates(rng, Ua[best_i], sigma, n_cand)
        chosen, wi = _select(cand, s_fit(cand), Ua, k, weights, wi)
        if not chosen:
            chosen = [rng.random(d)]
        if run(chosen):
            stopped = "target"
            break
        improved = min(F[-len(chosen):]) < best - 1e-6 * max(1.0, abs(best))
        if improved:
            succ, fail = succ + 1, 0
        else:
            succ, fail = 0, fail + 1
        if succ >= tol_succ:
            sigma, succ = min(2 * sigma, sigma_init), 0
        if fail >= tol_fail:
            sigma, fail = sigma / 2, 0
            if sigma < sigma_min:  # converged locally: restart the step, keep the data
                sigma = sigma_init

    Fa = np.array(F)
    y = sign * Fa
    best_i = int(np.argmin(Fa))
    run_best = sign * np.minimum.accumulate(Fa)
    return OptimizeResult(x=to_x(np.array(U[best_i])), fun=float(y[best_i]), n_evals=len(F),
                          evals_to_best=best_i + 1, X=np.array([to_x(u) for u in U]), y=y,
                          history_best=run_best, stopped=stopped,
                          info={"seed": seed, "batch_size": batch_size, "n_init": n0})


def _candidates(rng: np.random.Generator, best: np.ndarray, sigma: float, n_cand: int
                ) -> np.ndarray:
    """Candidates in the unit box: the best point perturbed (each coordinate with
    probability p, at least one, reflected into the box), and as many uniform ones."""
    d = len(best)
    p = min(1.0, 20.0 / d)
    n_loc = n_cand // 2
    mask = rng.random((n_loc, d)) < p
    mask[np.arange(n_loc), rng.integers(0, d, n_loc)] = True
    local = best + mask * rng.normal(0.0, sigma, (n_loc, d))
    local = np.abs(local)
    local = np.where(local > 1, 2 - local, local).clip(0, 1)  # reflect into the box
    return np.vstack([local, rng.random((n_cand - n_loc, d))])


def _select(cand: np.ndarray, s: np.ndarray, pts: np.ndarray, k: int,
            weights: tuple[float, ...], wi: int) -> tuple[list[np.ndarray], int]:
    """Up to k candidates by the merit w * surrogate + (1 - w) * (closeness to the known
    points), cycling the weights; returns them and the next weight index."""
    chosen: list[np.ndarray] = []
    for _ in range(k):
        dist = np.min(np.linalg.norm(cand[:, None, :] - pts[None], axis=2), axis=1)
        w = weights[wi % len(weights)]
        wi += 1
        vs = (s - s.min()) / (np.ptp(s) or 1.0)
        vd = (dist.max() - dist) / (np.ptp(dist) or 1.0)
        merit = w * vs + (1 - w) * vd
        merit[dist < 1e-9] = np.inf
        j = int(np.argmin(merit))
        if not np.isfinite(merit[j]):
            break
        chosen.append(cand[j].copy())
        pts = np.vstack([pts, cand[j]])
    return chosen, wi


def _fit(U: np.ndarray, F: np.ndarray) -> Callable[[np.ndarray], np.ndarray]:
    """Cubic RBF with linear tail on capped values (large values capped at the median, as
    Regis-Shoemaker do, so failed regions do not dominate the fit)."""
    f = F.copy()
    finite = np.isfinite(f)
    if not finite.any():
        return lambda X: np.zeros(len(X))
    med = np.median(f[finite])
    f = np.where(finite, np.minimum(f, med + (med - f[finite].min())), med)
    # Duplicate points break the interpolation; keep the first of each.
    _, uniq = np.unique(U.round(12), axis=0, return_index=True)
    uniq = np.sort(uniq)
    if len(uniq) < U.shape[1] + 2:
        return lambda X: np.zeros(len(X))
    try:
        rbf = RBFInterpolator(U[uniq], f[uniq], kernel="cubic", degree=1, smoothing=1e-10)
    except np.linalg.LinAlgError:
        return lambda X: np.zeros(len(X))
    return rbf

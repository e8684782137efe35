"""The optimal planner's two engines (issue 17): the compiled per-pose evaluation
(numba kernel, ``engine="compiled"``) against today's numpy implementation
(``engine="reference"``): same values to 1e-12, same paths, independent of ``workers``."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from cellsvc.model.process import AxisTolerance
from cellsvc.planning.optimal import kernel
from cellsvc.planning.optimal.planner import Context, _options, run_start
from cellsvc.planning.optimal.problem import PoseProblem, TermSet, build_terms
from cellsvc.planning.optimal.solver import (
    Evaluation,
    SQPOptions,
    _bfgs,
    _lagrangian_grad_change,
    _pd_or_gn,
    solve_sqp,
)
from cellsvc.planning.optimal.terms import PoseTarget, TiltCone
from cellsvc.planning.setup import PlanningSetup
from cellsvc.scenarios.drawing import drawing_scenario
from cellsvc.scenarios.spraying import spraying_scenario

W = AxisTolerance.window
E = AxisTolerance.exact
FREE = AxisTolerance.free

# Tolerance configurations (axes x y z rx ry rz) and build_terms options.
CONFIGS: dict[str, tuple[dict[str, AxisTolerance], dict[str, Any]]] = {
    "exact": ({a: E() for a in ("x", "y", "z", "rx", "ry", "rz")}, {}),
    "window": ({"x": W(-0.01, 0.01, 2.0), "y": E(), "z": W(-0.002, 0.003, 0.0),
                "rx": W(-0.2, 0.1, 1.0), "ry": W(-0.3, 0.3, 0.0), "rz": FREE()}, {}),
    "quaternion window": ({"x": E(), "y": W(-0.01, 0.02, 1.0), "z": E(),
                           "rx": W(-0.2, 0.2, 3.0), "ry": W(-0.1, 0.3, 0.5), "rz": E()},
                          {"orientation_window": "quaternion"}),
    "tilt cone": ({"x": E(), "y": E(), "z": E(), "rx": FREE(), "ry": FREE(), "rz": FREE()},
                  {"tilt_cone": 0.2}),
    "eta weight": ({"x": E(), "y": E(), "z": W(-0.01, 0.01, 1.0), "rx": W(-0.3, 0.3, 1.0),
                    "ry": W(-0.3, 0.3, 1.0), "rz": FREE()}, {"eta_weight": 80.0}),
}


def _scenario(name: str, n: int = 40) -> Any:
    return (drawing_scenario if name == "drawing" else spraying_scenario)(n_poses=n)


def _ctx(scn: Any, **opts: Any) -> Context:
    o = _options({**scn.options, **opts})
    return Context(PlanningSetup.build(scn.cell, scn.path, scn.process), o)


def _assert_same(a: Any, b: Any) -> None:
    np.testing.assert_allclose(a.f, b.f, rtol=1e-12, atol=1e-14)
    for x, y in ((a.g, b.g), (a.H, b.H), (a.c_eq, b.c_eq), (a.J_eq, b.J_eq),
                 (a.c_in, b.c_in), (a.J_in, b.J_in)):
        assert x.shape == y.shape
        np.testing.assert_allclose(x, y, rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("scenario", ["drawing", "spraying"])
@pytest.mark.parametrize("config", list(CONFIGS))
def test_engines_evaluate_the_same(scenario: str, config: str) -> None:
    """f, g, H, constraints and Jacobians of both engines at random points (flange
    mounting: drawing; stationary tool: spraying), collision terms off."""
    scn = _scenario(scenario, 40)
    ctx = _ctx(scn, collision=False)
    tol, extra = CONFIGS[config]
    spec = scn.process.model_copy(update={"tilt_cone": extra.get("tilt_cone")})
    ts = build_terms(tol, spec, ctx.q_min, ctx.q_max, collision=False,
                     eta_weight=extra.get("eta_weight", 0.0),
                     orientation_window=extra.get("orientation_window", "rpy"),
                     continuity_scale=np.linspace(1.0, 2.0, ctx.n))
    rng = np.random.default_rng(5)
    q0 = run_start(ctx, 0, _first_start(ctx)).q
    assert len(q0) == 40
    for k in range(1, 40, 8):
        target = PoseTarget(ctx.path.poses[k], q0[k - 1], k)
        probs = [PoseProblem(ts, target, ctx.kin, None, ctx.q_min, ctx.q_max, 0.06,
                             engine=e) for e in ("reference", "compiled")]
        for _ in range(4):
            x = q0[k] + rng.uniform(-0.2, 0.2, ctx.n)
            a, b = probs[0].evaluate(x), probs[1].evaluate(x)
            _assert_same(a, b)
            assert probs[0].cost_by_group(a.payload).keys() == \
                probs[1].cost_by_group(b.payload).keys()
            for g, v in probs[0].cost_by_group(a.payload).items():
                np.testing.assert_allclose(probs[1].cost_by_group(b.payload)[g], v,
                                           rtol=1e-12, atol=1e-15)


@pytest.mark.parametrize("variant", ["fused", "weighted", "tilt cone"])
def test_engines_evaluate_the_same_with_collision_terms(variant: str) -> None:
    """Collision terms (5.28)/(5.29): the compiled engine's fused kernel on the checker's
    arrays (per-obstacle soft weights too), or, beside another general term (tilt cone),
    the general residual code appended to the kernel's rows: the reference's values."""
    scn = _scenario("drawing", 40)
    opts: dict[str, Any] = {}
    if variant == "weighted":
        opts["collision_weights"] = {"box": 0.5, "table": 3.0}
    ctx = _ctx(scn, **opts)
    assert ctx.checker is not None
    Q = run_start(ctx, 0, _first_start(ctx)).q
    rng = np.random.default_rng(3)
    seen = soft = 0
    for k in range(1, len(Q), 3):
        pr = ctx.problem(k, Q[k - 1], None)
        terms = pr.terms
        if variant == "tilt cone":
            terms = TermSet(pr.terms.costs, pr.terms.eqs,
                            [*pr.terms.ineqs[:-1], TiltCone(name="tilt cone", cone=1.2),
                             pr.terms.ineqs[-1]], uses_collision=True)
        pc = PoseProblem(terms, pr.target, ctx.kin, ctx.checker, pr.lb, pr.ub,
                         pr.margin, engine="compiled")
        fused = pc.evaluate == pc.evaluate_fused_collision
        assert fused == (variant != "tilt cone")
        pr = PoseProblem(terms, pr.target, ctx.kin, ctx.checker, pr.lb, pr.ub,
                         pr.margin, engine="reference")
        x = Q[k] + rng.uniform(-0.3, 0.3, ctx.n)
        a, b = pr.evaluate(x), pc.evaluate(x)
        _assert_same(a, b)
        seen += len(a.payload.pairs)
        ra, rb = pr.cost_by_group(a.payload), pc.cost_by_group(b.payload)
        assert ra.keys() == rb.keys()
        soft += "collision" in ra
        for g in ra:
            np.testing.assert_allclose(rb[g], ra[g], rtol=1e-12, atol=1e-15)
    assert seen > 0 and soft > 0  # near pairs, some within the soft activation distance


def _first_start(ctx: Context) -> np.ndarray:
    from cellsvc.planning.optimal.planner import starting_configurations

    st, _ = starting_configurations(ctx)
    return st[0]


@pytest.mark.parametrize("collision", [False, True])
@pytest.mark.parametrize("scenario", ["drawing", "spraying"])
def test_engines_plan_the_same_series(scenario: str, collision: bool) -> None:
    """40 poses from one start: the same path (1e-9) and cost with both engines, with
    and without the collision terms."""
    scn = _scenario(scenario, 40)
    out = {}
    for eng in ("reference", "compiled"):
        ctx = _ctx(scn, collision=collision, engine=eng)
        out[eng] = run_start(ctx, 0, _first_start(ctx))
    a, b = out["reference"], out["compiled"]
    assert a.ok and b.ok and len(a.q) == len(b.q) == 40
    np.testing.assert_allclose(b.q, a.q, rtol=0, atol=1e-9)
    np.testing.assert_allclose(b.cost, a.cost, rtol=1e-9)
    np.testing.assert_array_equal(b.iterations, a.iterations)


@pytest.mark.parametrize("engine", ["compiled", "reference"])
def test_planning_is_independent_of_workers(engine: str) -> None:
    """workers=2: forked workers inherit the context (compiled) or build their own
    (reference); the plan is the one of workers=1 either way."""
    from cellsvc.planning.optimal import plan_optimal

    scn = _scenario("drawing", 64)
    res = [plan_optimal(scn.cell, scn.path, scn.process, max_starts=3, workers=w,
                        engine=engine, **scn.options) for w in (1, 2)]
    assert res[0].ok and res[1].ok
    np.testing.assert_array_equal(res[0].q, res[1].q)
    assert res[0].report["cost"] == res[1].report["cost"]
    assert [s["cost"] for s in res[0].starts] == [s["cost"] for s in res[1].starts]


def test_compiled_sqp_helpers_match_numpy() -> None:
    """kernel.bfgs_pd / pd_or_gn / qp_bounds against solver._bfgs + _pd_or_gn and the
    bound vectors of solver._qp (the reference)."""
    rng = np.random.default_rng(11)
    n = 7
    reg = 1e-9
    for trial in range(200):
        A = rng.normal(size=(n, n))
        B = A @ A.T + 0.1 * np.eye(n)
        Jo, Jn = rng.normal(size=(4, n)), rng.normal(size=(4, n))
        Ho, Hn = Jo.T @ Jo, Jn.T @ Jn
        if trial % 3 == 0:
            Hn = Hn - 2.0 * np.eye(n)        # not PD: the Gauss-Newton fallback
        s = rng.normal(size=n)
        y = rng.normal(size=n) if trial % 2 else B @ s + 0.01 * rng.normal(size=n)
        ref = _bfgs(B, s, y)
        ref = _pd_or_gn(Hn + (ref - Ho), Hn, reg * np.eye(n))
        got = np.empty((n, n))
        kernel.bfgs_pd(B, s, y, Ho, Hn, reg, got)
        np.testing.assert_allclose(got, ref, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(kernel.pd_or_gn(Hn, Ho, reg),
                                   _pd_or_gn(Hn, Ho, reg * np.eye(n)), rtol=0, atol=0)
        ev_o = Evaluation(0.0, rng.normal(size=n), Ho, np.zeros(2), Jo[:2], np.zeros(2),
                          Jo[2:])
        ev_n = Evaluation(0.0, rng.normal(size=n), Hn, np.zeros(2), Jn[:2], np.zeros(2),
                          Jn[2:])
        lam = rng.normal(size=4)
        y_k = np.empty(n)
        kernel.grad_change(ev_o.g, ev_n.g, ev_o.A(), ev_n.A(), lam, y_k)
        np.testing.assert_allclose(y_k, _lagrangian_grad_change(ev_o, ev_n, lam),
                                   rtol=1e-12, atol=1e-12)
        x, ce, ci = rng.normal(size=n), rng.normal(size=trial % 3), rng.normal(size=4)
        lb, ub = -np.abs(rng.normal(size=n)), np.abs(rng.normal(size=n))
        bu, bl = np.empty(n + ce.size + 4), np.empty(n + ce.size + 4)
        kernel.qp_bounds(x, lb, ub, 0.3, ce, ci, bu, bl)
        lo, hi = np.maximum(lb - x, -0.3), np.minimum(ub - x, 0.3)
        np.testing.assert_array_equal(bu, np.concatenate((hi, -ce, -ci)))
        np.testing.assert_array_equal(bl, np.concatenate((lo, -ce, np.full(4, -1e30))))


def test_sqp_result_engines_agree_on_one_problem() -> None:
    scn = _scenario("spraying", 8)
    ctx = _ctx(scn, collision=False)
    q0 = _first_start(ctx)
    pr = ctx.problem(0, q0, 1.0)
    pc = PoseProblem(pr.terms, pr.target, ctx.kin, None, pr.lb, pr.ub, pr.margin,
                     engine="compiled")
    pr = PoseProblem(pr.terms, pr.target, ctx.kin, None, pr.lb, pr.ub, pr.margin,
                     engine="reference")
    a, b = solve_sqp(pr, q0, ctx.sqp), solve_sqp(pc, q0, ctx.sqp)
    assert a.ok and b.ok and a.iterations == b.iterations
    np.testing.assert_allclose(b.x, a.x, atol=1e-10)


@pytest.mark.parametrize("scenario", ["drawing", "spraying"])
def test_engines_rank_and_filter_the_same_starts(scenario: str) -> None:
    """starting_configurations: batched margins + compiled (3.64) filter give the same
    starts (bit for bit) and counts as the reference loop."""
    from cellsvc.kinematics import min_distance_filter
    from cellsvc.planning.optimal.planner import starting_configurations

    scn = _scenario(scenario, 8)
    out = {}
    for eng in ("reference", "compiled"):
        for collision in (False, None):
            out[eng, collision] = starting_configurations(
                _ctx(scn, engine=eng, collision=collision, max_starts=40))
    for collision in (False, None):
        a, b = out["reference", collision], out["compiled", collision]
        assert a[1] == b[1] and a[1]["filtered"] > 5
        np.testing.assert_array_equal(a[0], b[0])
    rng = np.random.default_rng(2)
    Q = rng.uniform(-1, 1, (300, 7))
    for d in (0.0, 0.3, 0.9, 2.5):
        np.testing.assert_array_equal(Q[kernel.min_distance_keep(Q, d)],
                                      min_distance_filter(Q, d))


def test_daqp_leaves_the_shared_sense_flags_unchanged() -> None:
    """The compiled SQP shares one DAQP ``sense`` array per problem shape across solves
    (solver._sense); DAQP must not write its active set into it."""
    import daqp

    from cellsvc.planning.optimal.solver import _sense

    sense = _sense(2, 1, 1)
    before = sense.copy()
    H, f = np.eye(2), np.array([1.0, 1.0])
    A = np.array([[1.0, 0.0], [1.0, 1.0]])
    bu, bl = np.array([10.0, 10.0, 0.5, -2.0]), np.array([-10.0, -10.0, 0.5, -1e30])
    x, _, flag, info = daqp.solve(H, f, A, bu, bl, sense)
    assert flag == 1 and info["lam"][3] > 0          # the inequality row is active
    np.testing.assert_allclose(x, [0.5, -2.5])
    np.testing.assert_array_equal(sense, before)


@pytest.mark.parametrize("scenario", ["drawing", "spraying"])
def test_fused_sqp_takes_the_python_loops_steps(scenario: str, monkeypatch: Any) -> None:
    """The compiled SQP state machine (sqp_kernel) against solve_sqp's Python loop on the
    same compiled evaluation, from far starts and with a small trust box, so that the
    line search backtracks, the second-order correction and the elastic QP run: the same
    status, iterations, evaluations, iterates and quasi-Newton correction."""
    from cellsvc.planning.optimal import solver

    calls = {"_elastic_qp": 0, "_soc": 0}

    def counting(name: str) -> Any:
        fn = getattr(solver, name)

        def counted(*a: Any) -> Any:
            calls[name] += 1
            return fn(*a)
        return counted

    for name in calls:  # the Python loop's helpers; the state machine has its own _soc
        monkeypatch.setattr(solver, name, counting(name))
    scn = _scenario(scenario, 40)
    ctx = _ctx(scn)
    assert ctx.checker is not None
    Q = run_start(ctx, 0, _first_start(ctx)).q
    rng = np.random.default_rng(11)
    n_el = {True: 0, False: 0}
    statuses = set()
    for trust in (0.3, 0.02):
        o = SQPOptions(max_iter=25, trust=trust, constraint_tol=ctx.sqp.constraint_tol)
        for k in range(1, 40, 3):
            x0 = Q[k] + rng.uniform(-0.6, 0.6, ctx.n)
            out = {}
            for fused in (True, False):
                prob = ctx.problem(k, Q[k - 1], None)
                assert prob.fused_inputs(o) is not None
                if not fused:
                    prob.fused_inputs = lambda o: None  # type: ignore[method-assign]
                before = calls["_elastic_qp"]
                out[fused] = solver.solve_sqp(prob, x0, o)
                n_el[fused] += calls["_elastic_qp"] - before
            a, b = out[True], out[False]
            assert (a.status, a.ok, a.iterations, a.evaluations) == \
                (b.status, b.ok, b.iterations, b.evaluations)
            np.testing.assert_allclose(a.x, b.x, rtol=0, atol=1e-9)
            np.testing.assert_allclose(a.B, b.B, rtol=1e-7, atol=1e-7)
            np.testing.assert_allclose(a.history, b.history, rtol=1e-9, atol=1e-12)
            np.testing.assert_allclose(a.ev.f, b.ev.f, rtol=1e-9, atol=1e-12)
            assert a.ev.c_in.shape == b.ev.c_in.shape
            statuses.add(a.status)
    assert n_el[True] == n_el[False] > 0      # the elastic QP ran, as often in both
    assert calls["_soc"] > 0                  # second-order corrections were tried
    assert "converged" in statuses


@pytest.mark.parametrize("scenario", ["drawing", "spraying"])
def test_tcp_kinematics_without_joint_jacobians(scenario: str) -> None:
    """TcpKinematics.joint_jacobians=False (no collision checker: one pinocchio call for
    the TCP frame) gives the TCP pose and Jacobian of the full pass."""
    from cellsvc.planning.optimal.kin import TcpKinematics

    scn = _scenario(scenario, 4)
    setup = PlanningSetup.build(scn.cell, scn.path, scn.process)
    full, light = (TcpKinematics(setup.robot, setup.kin) for _ in range(2))
    light.joint_jacobians = False
    rng = np.random.default_rng(2)
    for _ in range(20):
        q = rng.uniform(setup.q_min, setup.q_max)
        for k in (full, light):
            k.update(q + 0.1)   # a previous point, so nothing stale passes
        Ha, Ja = full.tcp(q)
        Hb, Jb = light.tcp(q)
        np.testing.assert_allclose(Hb, Ha, rtol=0, atol=1e-12)
        np.testing.assert_allclose(Jb, Ja, rtol=0, atol=1e-12)


def test_kernel_calls_daqp_as_daqp_solve_does() -> None:
    """The fused SQP's kernel calls DAQP 0.11's C function itself (solver._direct_daqp):
    the same exit flag, solution and multipliers, bit for bit, as daqp.solve on random
    QPs with and without equality rows, with no rows at all, and with inconsistent
    inequalities; the workspace's sense flags are left as they were."""
    import daqp

    from cellsvc.planning.optimal import solver
    from cellsvc.planning.optimal import sqp_kernel as sk

    fn, _ = solver._direct_daqp()
    assert fn, "DAQP 0.11 is the pinned dependency; its direct call must be available"
    rng = np.random.default_rng(7)
    n, R = 6, 9
    seen = set()
    for me in (0, 2):
        ws = solver._Workspace((n, R, 4, 3, 40, me))
        flags = ws.sense_flags.copy()
        lo = int(ws.ib0[sk.I_LAY + sk.L_QX])
        ll = int(ws.ib0[sk.I_LAY + sk.L_QLAM])
        for trial in range(150):
            m = me if trial % 10 == 0 else int(rng.integers(me, R + 1))
            M = rng.normal(size=(n, n))
            ws.Hq[:] = M @ M.T + 0.1 * np.eye(n)
            ws.gq[:] = rng.normal(size=n)
            ws.Aq[:m] = rng.normal(size=(m, n))
            ws.bu[:n], ws.bl[:n] = 0.3, -0.3
            ws.bu[n:n + m] = rng.normal(scale=0.5, size=m)
            if trial % 7 == 3 and m >= me + 2:  # a.x <= -5 and a.x >= 5: infeasible
                ws.Aq[m - 1] = -ws.Aq[m - 2]
                ws.bu[n + m - 2:n + m] = -5.0
            ws.bl[n:n + me] = ws.bu[n:n + me]
            ws.bl[n + me:n + m] = -1e30
            x, _, flag, info = daqp.solve(ws.Hq, ws.gq, ws.Aq[:m], ws.bu[:n + m],
                                          ws.bl[:n + m], solver._sense(n, me, m - me))
            ws.ib[:] = ws.ib0
            assert sk.daqp_direct(ws.fb, ws.ib, m) == flag
            seen.add(int(flag))
            if flag >= 1:
                np.testing.assert_array_equal(ws.fb[lo:lo + n], x)
                np.testing.assert_array_equal(ws.fb[ll:ll + n + m], info["lam"])
            np.testing.assert_array_equal(ws.sense_flags, flags)
    assert 1 in seen and any(f < 1 for f in seen)   # solved and infeasible cases both ran

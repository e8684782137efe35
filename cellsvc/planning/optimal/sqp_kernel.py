"""The SQP of :mod:`.solver` as a compiled state machine (engine ``"compiled"``).

``solve_sqp``'s compiled loop spent most of a pose solve in Python between small calls:
building Evaluation objects, slicing, the line search's bookkeeping. Here the whole
iteration (the fused evaluation of the affine and collision terms, the step box, the QP,
the step's scalars, the merit line search with its second-order correction, the damped
BFGS update and the stopping tests) runs in two kernels, :func:`sqp_eval` (takes an
evaluation) and :func:`sqp_answer` (takes a QP's answer). They stop only for what they
cannot do themselves, and say so by their return code:

- ``ACT_EVAL``: pinocchio's forward pass (and the collision narrow phase) at ``x_req``; the
  next call passes their outputs;
- ``ACT_QP``: DAQP on the QP in the ``H_q``/``g_q``/``A_q``/``bu``/``bl`` buffers; the next
  call passes its solution, multipliers and exit flag. With DAQP 0.11 the kernel calls
  DAQP's C function itself (:func:`_daqp`, set up by ``solver._Workspace``) and this
  request never comes;
- ``ACT_ELASTIC``: the elastic QP (:func:`.solver._elastic_qp`, rare); the next call passes
  its step;
- ``ACT_DONE``.

The arithmetic is :func:`.solver.solve_sqp`'s, operation for operation where it matters for
the path (the same kernels for evaluation, bounds, step scalars and BFGS; DAQP gets the same
numbers and settings), so both give the same iterates (tests/planning/test_optimal_engine.py).

All state lives in two flat buffers per problem size (``fbuf`` float64, ``ibuf`` int64;
layouts below; reused by a thread's solves), so a call passes a few arrays instead of
dozens of objects.
"""

from __future__ import annotations

import numpy as np
from llvmlite import ir
from numba.core import types
from numba.extending import intrinsic
from numpy.typing import NDArray

from cellsvc.jit import njit
from cellsvc.planning.optimal.kernel import (
    bfgs_pd,
    evaluate_affine_collision,
    grad_change,
    pd_or_gn,
    post_qp,
    qp_bounds,
)

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]

# Return codes of sqp_eval / sqp_answer.
ACT_DONE, ACT_EVAL, ACT_QP, ACT_ELASTIC = 0, 1, 2, 3
# Status codes (ibuf[I_STATUS]) in the order of solver.SQPResult's strings.
STATUS = ("max_iter", "converged", "stalled")
STALLED = 2

# ibuf: state integers, then the sizes and per-slot integers.
I_PHASE, I_IT, I_BT, I_NEV, I_STATUS, I_CUR, I_TRIAL, I_SOC = range(8)
I_ELASTIC, I_HASXN, I_NHIST, I_B0, I_MQ = range(8, 13)
I_N, I_R, I_MC, I_P, I_MI = range(13, 18)   # n, max rows, cost rows, pairs, max_iter
I_MODE = 18                                  # 0: flange tool, 1: stationary tool
I_SLOT = 20                                  # per slot s: m (near pairs), ns (soft rows)
I_LAY = 26                                   # the N_LAY offsets of layout()
# DAQP called from the kernel (0.11's C API; see solver._direct_daqp): its function
# address, then its DAQPProblem (80 bytes), DAQPSettings (136) and DAQPResult (64) in
# ibuf's own memory, 8 bytes per entry. 0 at I_QPFN: DAQP is called from Python.
I_QPFN = 42
I_QPA = 43                                   # address of the A_q region
I_QPBASE = 44                                # address of ibuf itself
I_QPPROB = 45
I_QPSET = I_QPPROB + 10
I_QPRES = I_QPSET + 17
IBUF_SIZE = I_QPRES + 8
# Phases: what the next call's inputs are.
PH_INIT_EVAL, PH_QP, PH_ELASTIC, PH_LS_EVAL, PH_SOC_EVAL = range(5)

# Scalars at the head of fbuf.
F_MU, F_TRUST, F_ALPHA, F_D, F_MERIT0, F_STEP, F_GP, F_PHP, F_VIOL1 = range(9)
F_HEAD = 12

# opts (float64): the SQPOptions, then the collision term parameters.
O_MAXIT, O_CTOL, O_STEPTOL, O_COSTTOL, O_TRUST, O_REG, O_MU0, O_ARMIJO, O_MAXBT, \
    O_RHO, O_SOFT, O_ACT, O_MIND = range(13)
OPTS_SIZE = 13

# pose (float64): offsets of the affine rows, R_MP (9), p_PM (3), lb (n), ub (n).
# Constants of a tolerance configuration, packed so a call passes two arrays:
# cf (float64): K (2 x 4 x 4), opts (OPTS_SIZE), scale (k rows), soft weights (P);
# ci (int64): k, P, njoints, nv, meta (12), fi (k), pair links (P x 2), self flags (P),
# joint support columns (njoints x nv).
CI_HEAD = 4


@intrinsic
def _c_call3(typingctx, fn, a, b, c):  # type: ignore[no-untyped-def]
    """Call the C function at address ``fn`` as ``void fn(void*, void*, void*)`` with
    three addresses (int64). An intrinsic, so the kernel stays cacheable: the address is
    an argument, not a constant baked into the code."""
    sig = types.void(types.int64, types.int64, types.int64, types.int64)

    def codegen(context, builder, signature, args):  # type: ignore[no-untyped-def]
        vp = ir.IntType(8).as_pointer()
        fnty = ir.FunctionType(ir.VoidType(), [vp, vp, vp])
        f = builder.inttoptr(args[0], fnty.as_pointer())
        builder.call(f, [builder.inttoptr(x, vp) for x in args[1:]])
        return context.get_dummy_value()

    return sig, codegen


@njit
def _daqp(fb: FloatArray, ib: IntArray, lay: IntArray, m: int) -> int:
    """daqp_quadprog on the QP buffers, as daqp.solve sets it up (n + m constraints, the
    first n simple bounds; no A when m == 0); returns the exit flag, x and the
    multipliers in the L_QX / L_QLAM regions."""
    n = ib[I_N]
    ib[I_QPPROB] = n | ((n + m) << 32)          # int n, int m
    ib[I_QPPROB + 1] = n                        # int ms (and padding)
    ib[I_QPPROB + 4] = 0 if m == 0 else ib[I_QPA]         # double* A
    for k in range(2, 8):                       # result: fval .. setup_time zeroed
        ib[I_QPRES + k] = 0
    base = ib[I_QPBASE]
    # daqp_quadprog(DAQPResult*, DAQPProblem*, DAQPSettings*)
    _c_call3(ib[I_QPFN], base + 8 * I_QPRES, base + 8 * I_QPPROB, base + 8 * I_QPSET)
    flag = ib[I_QPRES + 4] & 0xFFFFFFFF         # int exitflag (low half, two's complement)
    if flag >= 0x80000000:
        flag -= 0x100000000
    return flag


@njit
def daqp_direct(fb: FloatArray, ib: IntArray, m: int) -> int:
    """:func:`_daqp` on a workspace's QP buffers (``m`` rows), for the test that checks it
    against daqp.solve."""
    return _daqp(fb, ib, ib[I_LAY:I_LAY + N_LAY], m)


@njit
def _consts(cf: FloatArray, ci: IntArray) -> tuple[
        FloatArray, FloatArray, FloatArray, FloatArray, IntArray, IntArray, IntArray,
        IntArray, IntArray]:
    """Views of the packed constants: K, opts, scale, w_soft, meta, fi, plink, self flags,
    support."""
    k, P, nj, nv = ci[0], ci[1], ci[2], ci[3]
    K = cf[:32].reshape((2, 4, 4))
    opts = cf[32:32 + OPTS_SIZE]
    a = 32 + OPTS_SIZE
    scale = cf[a:a + k]
    w_soft = cf[a + k:a + k + P]
    b = CI_HEAD
    meta = ci[b:b + 12]
    b += 12
    fi = ci[b:b + k]
    b += k
    plink = ci[b:b + 2 * P].reshape((P, 2))
    b += 2 * P
    selfp = ci[b:b + P]
    b += P
    support = ci[b:b + nj * nv].reshape((nj, nv))
    return K, opts, scale, w_soft, meta, fi, plink, selfp, support


@njit
def slot_size(n: int, R: int, mc: int, P: int) -> int:
    """One evaluation: x, f, vmax, v1, g, H, c (R), A (R x n), Rc (mc), Rs (P)."""
    return 3 * n + 3 + n * n + R + R * n + mc + P


@njit
def layout(n: int, R: int, mc: int, P: int, MI: int) -> IntArray:
    """Offsets in fbuf: slots 0..2, B, p, lam, xn_full, x_req, H_q, g_q, A_q, bu, bl, hist,
    B_out, DAQP's x and multipliers, and the total size."""
    S = slot_size(n, R, mc, P)
    o = np.empty(N_LAY, dtype=np.int64)
    k = F_HEAD
    o[0] = k                     # slot 0 (slots s at o[0] + s * S)
    k += 3 * S
    sizes = (n * n, n, R, n, n, n * n, n, R * n, n + R, n + R, MI + 2, n * n, n, n + R)
    for i in range(N_LAY - 2):
        o[1 + i] = k
        k += sizes[i]
    o[N_LAY - 1] = k
    return o


L_SLOTS, L_B, L_P, L_LAM, L_XNF, L_XREQ, L_HQ, L_GQ, L_AQ, L_BU, L_BL, L_HIST, L_BOUT, \
    L_QX, L_QLAM, L_SIZE = range(16)
N_LAY = 16


@njit
def _sv(fb: FloatArray, ib: IntArray, lay: IntArray, s: int) -> tuple[
        FloatArray, FloatArray, FloatArray, FloatArray, FloatArray, FloatArray, FloatArray,
        FloatArray]:
    """Views of slot s: x, head (f, vmax, v1), g, H, c, A, Rc, Rs."""
    n, R, mc, P = ib[I_N], ib[I_R], ib[I_MC], ib[I_P]
    return slot_views(fb, lay[L_SLOTS] + s * slot_size(n, R, mc, P), n, R, mc, P)


@njit
def slot_views(fb: FloatArray, o: int, n: int, R: int, mc: int, P: int) -> tuple[
        FloatArray, FloatArray, FloatArray, FloatArray, FloatArray, FloatArray, FloatArray,
        FloatArray]:
    """Views of the slot at offset ``o`` of ``fb`` (the layout of :func:`slot_size`):
    x, head (f, vmax, v1), g, H, c, A, Rc, Rs."""
    x = fb[o:o + n]
    o += n
    hd = fb[o:o + 3]
    o += 3
    g = fb[o:o + n]
    o += n
    H = fb[o:o + n * n].reshape((n, n))
    o += n * n
    c = fb[o:o + R]
    o += R
    A = fb[o:o + R * n].reshape((R, n))
    o += R * n
    Rc = fb[o:o + mc]
    o += mc
    Rs = fb[o:o + P]
    return x, hd, g, H, c, A, Rc, Rs


@njit
def _rows(meta: IntArray, ib: IntArray, s: int) -> tuple[int, int]:
    """(m_eq, m_in) of the evaluation in slot s."""
    return meta[9], meta[10] + ib[I_SLOT + 2 * s]


@njit
def _evaluate(fb: FloatArray, ib: IntArray, lay: IntArray, s: int, mode: int,
              Rraw: FloatArray, traw: FloatArray, Jraw: FloatArray, K: FloatArray,
              pose: FloatArray,
              meta: IntArray, fi: IntArray, scale: FloatArray, Jw: FloatArray,
              support: NDArray[np.bool_], plink: IntArray, status: NDArray[np.int8],
              wit: FloatArray, d: FloatArray, self_pair: NDArray[np.bool_],
              w_soft: FloatArray, opts: FloatArray) -> None:
    """PoseProblem.evaluate_fused_collision at x_req into slot s."""
    n = ib[I_N]
    km = meta[9] + meta[10]
    x, hd, g, H, c, A, Rc, Rs = _sv(fb, ib, lay, s)
    xr = fb[lay[L_XREQ]:lay[L_XREQ] + n]
    for i in range(n):
        x[i] = xr[i]
    off = pose[:km + meta[8]]
    b = km + meta[8]
    R_MP = pose[b:b + 9].reshape((3, 3))
    p_PM = pose[b + 9:b + 12]
    P = d.size
    f, vmax, v1, m, ns = evaluate_affine_collision(
        mode, Rraw, traw, Jraw, K, R_MP, p_PM, x, meta, fi, scale, off, g, H, Rc, c, A, Jw,
        support, plink, status, wit, d, self_pair, w_soft, opts[O_SOFT] > 0.0,
        opts[O_ACT], opts[O_MIND], np.empty(P, dtype=np.int64), np.empty((P, n)), Rs)
    hd[0] = f
    hd[1] = vmax
    hd[2] = v1
    ib[I_SLOT + 2 * s] = m
    ib[I_SLOT + 2 * s + 1] = ns
    ib[I_NEV] += 1


@njit
def _request(fb: FloatArray, ib: IntArray, lay: IntArray, x: FloatArray, phase: int
             ) -> int:
    """Ask for an evaluation at x; ``phase`` says which slot it fills (PH_INIT_EVAL: the
    current one, PH_LS_EVAL: the trial slot, PH_SOC_EVAL: the correction's)."""
    n = ib[I_N]
    o = lay[L_XREQ]
    for i in range(n):
        fb[o + i] = x[i]
    ib[I_PHASE] = phase
    return ACT_EVAL


@njit
def _converged_qp(fb: FloatArray, ib: IntArray, opts: FloatArray, f: float, vmax: float
                  ) -> bool:
    return vmax <= opts[O_CTOL] and ib[I_ELASTIC] == 0 and (
        fb[F_STEP] <= opts[O_STEPTOL]
        or -(fb[F_GP] + 0.5 * fb[F_PHP]) <= opts[O_COSTTOL] * (1.0 + abs(f)))


@njit
def _start_iteration(fb: FloatArray, ib: IntArray, lay: IntArray, meta: IntArray,
                     lb: FloatArray, ub: FloatArray, opts: FloatArray) -> int:
    """Top of solve_sqp's loop: the next iteration's QP (or the end of max_iter)."""
    if ib[I_IT] >= ib[I_MI]:
        return _finish(fb, ib, lay, 0)
    ib[I_IT] += 1
    n = ib[I_N]
    cur = ib[I_CUR]
    x, _hd, g, _H, c, A, _Rc, _Rs = _sv(fb, ib, lay, cur)
    me, mi = _rows(meta, ib, cur)
    m = me + mi
    B = fb[lay[L_B]:lay[L_B] + n * n]
    fb[lay[L_HQ]:lay[L_HQ] + n * n] = B
    fb[lay[L_GQ]:lay[L_GQ] + n] = g
    fb[lay[L_AQ]:lay[L_AQ] + m * n] = A[:m].reshape(m * n)
    bu = fb[lay[L_BU]:lay[L_BU] + n + m]
    bl = fb[lay[L_BL]:lay[L_BL] + n + m]
    qp_bounds(x, lb, ub, fb[F_TRUST], c[:me], c[me:m], bu, bl)
    ib[I_MQ] = m
    ib[I_PHASE] = PH_QP
    if ib[I_QPFN] == 0:
        return ACT_QP
    flag = _daqp(fb, ib, lay, m)
    return _answer(fb, ib, lay, meta, opts, lb, ub, fb[lay[L_QX]:lay[L_QX] + n],
                   fb[lay[L_QLAM]:lay[L_QLAM] + n + m], flag)


@njit
def _finish(fb: FloatArray, ib: IntArray, lay: IntArray, status: int) -> int:
    n = ib[I_N]
    ib[I_STATUS] = status
    _x, _hd, _g, H, _c, _A, _Rc, _Rs = _sv(fb, ib, lay, ib[I_CUR])
    B = fb[lay[L_B]:lay[L_B] + n * n]
    Hf = H.reshape(n * n)
    o = lay[L_BOUT]
    for i in range(n * n):
        fb[o + i] = B[i] - Hf[i]
    return ACT_DONE


@njit
def _try_point(fb: FloatArray, ib: IntArray, lay: IntArray, lb: FloatArray,
               ub: FloatArray) -> int:
    """One trial of the line search: x + alpha p (the full step's clipped point first)."""
    n = ib[I_N]
    x = _sv(fb, ib, lay, ib[I_CUR])[0]
    p = fb[lay[L_P]:lay[L_P] + n]
    alpha = fb[F_ALPHA]
    xn = np.empty(n)
    if ib[I_BT] == 0 and ib[I_HASXN] == 1:
        xn[:] = fb[lay[L_XNF]:lay[L_XNF] + n]
    else:
        for i in range(n):
            v = x[i] + p[i] if alpha == 1.0 else x[i] + alpha * p[i]
            xn[i] = min(max(v, lb[i]), ub[i])
    return _request(fb, ib, lay, xn, PH_LS_EVAL)


@njit
def _line_search_start(fb: FloatArray, ib: IntArray, lay: IntArray, meta: IntArray,
                       lb: FloatArray, ub: FloatArray) -> int:
    """Merit f + mu |viol|_1 and its directional derivative D along p."""
    n = ib[I_N]
    cur = ib[I_CUR]
    _x, hd, _g, _H, c, A, _Rc, _Rs = _sv(fb, ib, lay, cur)
    f, viol1 = hd[0], hd[2]
    mu = fb[F_MU]
    gp = fb[F_GP]
    merit0 = f + mu * viol1
    if ib[I_ELASTIC] == 1:
        p = fb[lay[L_P]:lay[L_P] + n]
        me, mi = _rows(meta, ib, cur)
        lin = 0.0
        if me:
            s = 0.0
            for r in range(me):
                v = c[r]
                for j in range(n):
                    v += A[r, j] * p[j]
                s += abs(v)
            lin += s
        if mi:
            s = 0.0
            for r in range(me, me + mi):
                v = c[r]
                for j in range(n):
                    v += A[r, j] * p[j]
                s += max(v, 0.0)
            lin += s
        gain = viol1 - lin
        if gain > 1e-14:
            mu = max(mu, 2.0 * gp / gain)
            merit0 = f + mu * viol1
        D = gp + mu * (lin - viol1)
    else:
        D = gp - mu * viol1
    fb[F_MU] = mu
    fb[F_MERIT0] = merit0
    fb[F_D] = min(D, -1e-16)
    fb[F_VIOL1] = viol1
    fb[F_ALPHA] = 1.0
    ib[I_BT] = 0
    return _try_point(fb, ib, lay, lb, ub)


@njit
def _soc(fb: FloatArray, ib: IntArray, lay: IntArray, meta: IntArray, s: int,
         lb: FloatArray, ub: FloatArray, out: FloatArray) -> bool:
    """solver._soc at the point of slot s: the minimum-norm correction onto the
    equalities and violated inequalities there; False when there is none."""
    n = ib[I_N]
    x, _hd, _g, _H, c, A, _Rc, _Rs = _sv(fb, ib, lay, s)
    me, mi = _rows(meta, ib, s)
    rows = np.empty(me + mi, dtype=np.int64)
    k = 0
    for r in range(me):
        rows[k] = r
        k += 1
    for r in range(me, me + mi):
        if c[r] > 0:
            rows[k] = r
            k += 1
    if k == 0:
        return False
    Ma = np.empty((k, n))
    b = np.empty(k)
    for i in range(k):
        Ma[i] = A[rows[i]]
        b[i] = -c[rows[i]]
    M = Ma @ Ma.T
    for i in range(k):
        M[i, i] += 1e-12
    try:
        z = np.linalg.solve(M, b)
    except Exception:
        return False
    dx = Ma.T @ z
    for i in range(n):
        out[i] = min(max(x[i] + dx[i], lb[i]), ub[i])
    return True


@njit
def _accept(fb: FloatArray, ib: IntArray, lay: IntArray, meta: IntArray, s: int,
            lb: FloatArray, ub: FloatArray, opts: FloatArray) -> int:
    """Take the point of slot s: BFGS update of B, the stopping test, the next
    iteration."""
    n = ib[I_N]
    cur = ib[I_CUR]
    x, hd, g, H, _c, A, _Rc, _Rs = _sv(fb, ib, lay, cur)
    xn, hdn, gn, Hn, _cn, An, _Rcn, _Rsn = _sv(fb, ib, lay, s)
    me, mi = _rows(meta, ib, cur)
    me_n, mi_n = _rows(meta, ib, s)
    x_old_f = hd[0]
    lam = fb[lay[L_LAM]:lay[L_LAM] + me + mi]
    y = np.empty(n)
    elastic = ib[I_ELASTIC] == 1
    if not elastic and me + mi > 0 and me_n == me and mi_n == mi:
        grad_change(g, gn, A[:me + mi], An[:me + mi], lam, y)
    else:
        # solver._lagrangian_grad_change with rows whose count changed left out.
        for i in range(n):
            y[i] = gn[i] - g[i]
        if not elastic and me + mi > 0:
            if me_n == me and me:
                y += (An[:me] - A[:me]).T @ lam[:me]
            if mi_n == mi and mi:
                y += (An[me:me + mi] - A[me:me + mi]).T @ lam[me:me + mi]
    B = fb[lay[L_B]:lay[L_B] + n * n].reshape((n, n))
    Bn = np.empty((n, n))
    bfgs_pd(B, xn - x, y, H, Hn, opts[O_REG], Bn)
    B[:, :] = Bn
    # The accepted slot becomes the current one; the old one is free for trials.
    if s == ib[I_TRIAL]:
        ib[I_TRIAL] = cur
    else:
        ib[I_SOC] = cur
    ib[I_CUR] = s
    fb[lay[L_HIST] + ib[I_NHIST]] = hdn[0]
    ib[I_NHIST] += 1
    f = hdn[0]
    if hdn[1] <= opts[O_CTOL] and (
            fb[F_ALPHA] * fb[F_STEP] <= opts[O_STEPTOL]
            or abs(x_old_f - f) <= opts[O_COSTTOL] * (1.0 + abs(f))):
        return _finish(fb, ib, lay, 1)
    return _start_iteration(fb, ib, lay, meta, lb, ub, opts)


@njit
def _backtrack(fb: FloatArray, ib: IntArray, lay: IntArray, meta: IntArray,
               lb: FloatArray, ub: FloatArray, opts: FloatArray) -> int:
    fb[F_ALPHA] *= 0.5
    ib[I_BT] += 1
    if ib[I_BT] < int(opts[O_MAXBT]):
        return _try_point(fb, ib, lay, lb, ub)
    # No decrease: the smallest step anyway if it improves feasibility, else stalled.
    trial = ib[I_TRIAL]
    hdn = _sv(fb, ib, lay, trial)[1]
    if hdn[2] < fb[F_VIOL1] * (1 - 1e-6):
        return _accept(fb, ib, lay, meta, trial, lb, ub, opts)
    return _finish(fb, ib, lay, 2)


@njit
def _bounds(ib: IntArray, meta: IntArray, pose: FloatArray) -> tuple[FloatArray, FloatArray]:
    n = ib[I_N]
    b = meta[8] + meta[9] + meta[10] + 12
    return pose[b:b + n], pose[b + n:b + 2 * n]


@njit
def sqp_eval(fb: FloatArray, ib: IntArray, cf: FloatArray, ci: IntArray, pose: FloatArray,
             Rraw: FloatArray, traw: FloatArray, Jraw: FloatArray, Jw: FloatArray,
             d: FloatArray, status: NDArray[np.int8], wit: FloatArray) -> int:
    """Take the evaluation asked for (the kinematics at x_req: Rraw, traw, Jraw as
    TcpKinematics.kernel_inputs and the world joint Jacobians Jw; the narrow phase's d,
    status, wit) and advance to the next request."""
    lay = ib[I_LAY:I_LAY + N_LAY]
    K, opts, scale, w_soft, meta, fi, plink, selfp, support = _consts(cf, ci)
    lb, ub = _bounds(ib, meta, pose)
    n = ib[I_N]
    ph = ib[I_PHASE]
    s = ib[I_CUR] if ph == PH_INIT_EVAL else ib[I_TRIAL] if ph == PH_LS_EVAL else \
        ib[I_SOC]
    _evaluate(fb, ib, lay, s, ib[I_MODE], Rraw, traw, Jraw, K, pose, meta, fi, scale, Jw,
              support, plink, status, wit, d, selfp, w_soft, opts)
    _x, hd, _g, H, _c, _A, _Rc, _Rs = _sv(fb, ib, lay, s)
    if ph == PH_INIT_EVAL:
        fb[lay[L_HIST]] = hd[0]
        ib[I_NHIST] = 1
        B = fb[lay[L_B]:lay[L_B] + n * n].reshape((n, n))
        M = H + B if ib[I_B0] == 1 else H.copy()
        B[:, :] = pd_or_gn(M, H, opts[O_REG])
        return _start_iteration(fb, ib, lay, meta, lb, ub, opts)
    f1 = hd[0] + fb[F_MU] * hd[2]
    if ph == PH_LS_EVAL:
        if f1 <= fb[F_MERIT0] + opts[O_ARMIJO] * fb[F_ALPHA] * fb[F_D]:
            return _accept(fb, ib, lay, meta, s, lb, ub, opts)
        if ib[I_BT] == 0 and hd[2] > 0:
            xs = np.empty(n)
            if _soc(fb, ib, lay, meta, s, lb, ub, xs):
                return _request(fb, ib, lay, xs, PH_SOC_EVAL)
        return _backtrack(fb, ib, lay, meta, lb, ub, opts)
    # PH_SOC_EVAL: the second-order correction's point (alpha is still 1)
    if f1 <= fb[F_MERIT0] + opts[O_ARMIJO] * fb[F_D]:
        return _accept(fb, ib, lay, meta, s, lb, ub, opts)
    return _backtrack(fb, ib, lay, meta, lb, ub, opts)


@njit
def sqp_eval_free(fb: FloatArray, ib: IntArray, cf: FloatArray, ci: IntArray,
                  pose: FloatArray, Rraw: FloatArray, traw: FloatArray, Jraw: FloatArray
                  ) -> int:
    """:func:`sqp_eval` of a problem without collision pairs (fewer arguments to pass)."""
    return sqp_eval(fb, ib, cf, ci, pose, Rraw, traw, Jraw, np.zeros((0, 6)).T, np.zeros(0),
                    np.zeros(0, dtype=np.int8), np.zeros((0, 9)))


@njit
def sqp_answer(fb: FloatArray, ib: IntArray, cf: FloatArray, ci: IntArray,
               pose: FloatArray, u: FloatArray, lam_in: FloatArray, flag: int) -> int:
    """Take the QP's answer (PH_QP: DAQP's x ``u``, its multipliers ``lam_in``, bounds
    first, and exit ``flag``; PH_ELASTIC: the elastic step ``u``) and advance to the next
    request."""
    lay = ib[I_LAY:I_LAY + N_LAY]
    meta = ci[CI_HEAD:CI_HEAD + 12]
    opts = cf[32:32 + OPTS_SIZE]
    lb, ub = _bounds(ib, meta, pose)
    return _answer(fb, ib, lay, meta, opts, lb, ub, u, lam_in, flag)


@njit
def _answer(fb: FloatArray, ib: IntArray, lay: IntArray, meta: IntArray,
            opts: FloatArray, lb: FloatArray, ub: FloatArray, u: FloatArray,
            lam_in: FloatArray, flag: int) -> int:
    n = ib[I_N]
    ph = ib[I_PHASE]
    cur = ib[I_CUR]
    x, hd, g, _H, _c, _A, _Rc, _Rs = _sv(fb, ib, lay, cur)
    p = fb[lay[L_P]:lay[L_P] + n]
    if ph == PH_QP and flag >= 1:
        ib[I_ELASTIC] = 0
        m = ib[I_MQ]
        for i in range(n):
            p[i] = u[i]
        lam = fb[lay[L_LAM]:lay[L_LAM] + m]
        for i in range(m):
            lam[i] = lam_in[n + i]
        Hq = fb[lay[L_HQ]:lay[L_HQ] + n * n].reshape((n, n))
        xnf = fb[lay[L_XNF]:lay[L_XNF] + n]
        lam_max, step, gp, pHp = post_qp(p, lam, g, Hq, x, lb, ub, xnf)
        ib[I_HASXN] = 1
        if m:
            fb[F_MU] = max(fb[F_MU], 1.5 * lam_max)
        fb[F_STEP], fb[F_GP], fb[F_PHP] = step, gp, pHp
        if _converged_qp(fb, ib, opts, hd[0], hd[1]):
            return _finish(fb, ib, lay, 1)
        return _line_search_start(fb, ib, lay, meta, lb, ub)
    if ph == PH_QP:                 # DAQP found the linearisation inconsistent
        ib[I_PHASE] = PH_ELASTIC
        return ACT_ELASTIC
    # PH_ELASTIC: u is the elastic QP's step
    ib[I_ELASTIC] = 1
    ib[I_HASXN] = 0
    step = 0.0
    gp = 0.0
    for i in range(n):
        p[i] = u[i]
        step = max(step, abs(u[i]))
        gp += g[i] * u[i]
    fb[F_STEP], fb[F_GP] = step, gp
    return _line_search_start(fb, ib, lay, meta, lb, ub)


@njit
def pack_constants(K: FloatArray, opts: FloatArray, scale: FloatArray, w_soft: FloatArray,
                   meta: IntArray, fi: IntArray, plink: IntArray,
                   selfp: NDArray[np.bool_], support: NDArray[np.bool_]
                   ) -> tuple[FloatArray, IntArray]:
    """(cf, ci) in the layout of :func:`_consts`."""
    k, P = fi.size, selfp.size
    nj, nv = support.shape
    cf = np.empty(32 + OPTS_SIZE + k + P)
    cf[:32] = K.reshape(32)
    cf[32:32 + OPTS_SIZE] = opts
    a = 32 + OPTS_SIZE
    cf[a:a + k] = scale
    cf[a + k:a + k + P] = w_soft
    ci = np.empty(CI_HEAD + 12 + k + 3 * P + nj * nv, dtype=np.int64)
    ci[0], ci[1], ci[2], ci[3] = k, P, nj, nv
    b = CI_HEAD
    ci[b:b + 12] = meta
    b += 12
    ci[b:b + k] = fi
    b += k
    for r in range(P):
        ci[b + 2 * r] = plink[r, 0]
        ci[b + 2 * r + 1] = plink[r, 1]
    b += 2 * P
    for r in range(P):
        ci[b + r] = 1 if selfp[r] else 0
    b += P
    for i in range(nj):
        for j in range(nv):
            ci[b + i * nv + j] = 1 if support[i, j] else 0
    return cf, ci


_WARM = False


def warm_up() -> None:
    """Compile (or load from numba's cache) the kernels of this module and of
    :mod:`.kernel` for the argument types the planner passes, without running them; after
    the first call it returns at once (see :func:`.kernel.warm_up`)."""
    global _WARM
    from cellsvc.planning.optimal import kernel

    kernel.warm_up()
    if _WARM:
        return
    from numba import typeof

    f1, i1 = np.zeros(2), np.zeros(2, dtype=np.int64)
    f2 = np.zeros((2, 2))
    jw = np.asfortranarray(np.zeros((6, 2)))       # pinocchio's data.J is column-major
    rf = np.asfortranarray(np.eye(3))               # and so are its rotation views
    b1, b2 = np.zeros(2, dtype=np.bool_), np.zeros((2, 2), dtype=np.bool_)
    for fn, args in (
            (sqp_eval, (f1, i1, f1, i1, f1, rf, f1, f2, jw, f1, np.zeros(2, dtype=np.int8),
                        f2)),
            (sqp_eval_free, (f1, i1, f1, i1, f1, rf, f1, f2)),
            (daqp_direct, (f1, i1, 0)),
            (sqp_answer, (f1, i1, f1, i1, f1, f1, f1, 0)),
            (pack_constants, (np.zeros((2, 4, 4)), f1, f1, f1, i1, i1,
                              np.zeros((2, 2), dtype=np.int64), b1, b2)),
            (layout, (2, 2, 2, 2, 2)), (slot_size, (2, 2, 2, 2)),
            (slot_views, (f1, 0, 2, 2, 2, 2))):
        fn.compile(tuple(typeof(a) for a in args))   # type: ignore[attr-defined]
    _WARM = True

"""Numpy twin of the C runtime in ``runtime_c/``: the same operations in the same order and
precision, so tests can compare the generated C with it at a tight tolerance and the generator
can measure offline what a fixed budget buys.
"""

from __future__ import annotations

from dataclasses import replace
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    from .tables import SolverTables


def clip(v: np.ndarray, lo: np.ndarray | float, hi: np.ndarray | float) -> np.ndarray:
    """Projection onto the box exactly as the C code does it (NaN passes through)."""
    return np.where(v < lo, lo, np.where(v > hi, hi, v))


def matvec(a: np.ndarray, x: np.ndarray) -> np.ndarray:
    """``a @ x`` summed left to right per row, as the C loops do (bit-for-bit twin).

    ``x`` may carry a trailing batch axis: ``a`` (m, n), ``x`` (n,) or (n, k).
    """
    acc = a[:, 0, None] * x[0] if x.ndim == 2 else a[:, 0] * x[0]
    for j in range(1, a.shape[1]):
        acc = acc + (a[:, j, None] * x[j] if x.ndim == 2 else a[:, j] * x[j])
    return acc


def fgm(
    hs: np.ndarray,
    c: np.ndarray,
    lo: np.ndarray | float,
    hi: np.ndarray | float,
    beta: float,
    iterations: int,
    u0: np.ndarray,
) -> np.ndarray:
    """Numpy twin of ``fj_box_fgm`` in ``runtime_c/``: same operations, same order, same dtype.

    Parameters
    ----------
    hs : (M, M) iteration matrix ``I - 2H/L`` in the target dtype.
    c : (M,) or (M, k) scaled gradient offset ``G/L``.
    lo, hi : box bounds (scalars or broadcastable to ``c``).
    beta : momentum.
    iterations : fixed budget.
    u0 : start point (clipped before the first iteration).
    """
    dtype = hs.dtype
    beta_t = dtype.type(beta)
    z = clip(u0.astype(dtype), lo, hi)
    zp = z.copy()
    for _ in range(iterations):
        y = z + beta_t * (z - zp)
        zp = z
        z = clip(matvec(hs, y) - c, lo, hi)
    return z


def affine(ax: np.ndarray, ar: np.ndarray, x: np.ndarray, xd: np.ndarray, natural: bool) -> np.ndarray:
    """``ax x + ar x_d`` (or ``ax (x - x_d)`` for MNR) with the C code's operation order.

    ``x`` and ``xd`` are (2,) or (2, k) in the target precision; returns (M,) or (M, k).
    """
    col = (lambda a: a[:, None]) if x.ndim == 2 else (lambda a: a)
    if natural:
        e0 = x[0] - xd[0]
        e1 = x[1] - xd[1]
        return col(ax[:, 0]) * e0 + col(ax[:, 1]) * e1
    return col(ax[:, 0]) * x[0] + col(ax[:, 1]) * x[1] + col(ar[:, 0]) * xd[0] + col(ar[:, 1]) * xd[1]


def input_bounds(
    dtype: np.dtype | type,
    tau_m_min: float,
    tau_m_max: float,
    a_q_hat: Any,
    tau_f_hat: Any = 0.0,
    tau_d: Any = None,
) -> tuple[Any, Any]:
    """The box of the QP for U as ``fj_mpc_step`` forms it in the target precision (SPEC eq. (5):
    tau_m = u - a): ``a = f(a_q_hat) + f(tau_f_hat)``, ``lo = f(tau_m_min) + a``,
    ``hi = f(tau_m_max) + a``, with ``f`` the cast to ``dtype`` and each sum rounded there.

    The only place the Python side forms these bounds; ``tau_f_hat`` is the observer's estimate
    (0 without an observer, still added as the C adds it). Scalars or arrays of any shape.
    ``tau_d`` given (an offset-free joint, SPEC section 12): the box of ``U~ = U - tau_d 1``, the
    shift ``a = (f(a_q_hat) + f(tau_f_hat)) - f(tau_d)`` (:func:`shift`).
    """
    dt = np.dtype(dtype)
    f = dt.type
    with np.errstate(all="ignore"):
        a = shift(dt, a_q_hat, tau_f_hat, tau_d)
        return f(tau_m_min) + a, f(tau_m_max) + a


def shift(dtype: np.dtype | type, a_q_hat: Any, tau_f_hat: Any = 0.0, tau_d: Any = None) -> Any:
    """The shift c of the box, ``tau_m = u_0 - c`` (SPEC section 10), as ``fj_mpc_step`` forms it:
    ``f(a_q_hat) + f(tau_f_hat)``, minus ``f(tau_d)`` for an offset-free joint (``tau_d`` given)."""
    dt = np.dtype(dtype)
    with np.errstate(all="ignore"):
        a = np.asarray(a_q_hat).astype(dt) + np.asarray(tau_f_hat).astype(dt)
        if tau_d is not None:
            a = a - np.asarray(tau_d).astype(dt)
        return a[()] if a.ndim == 0 else a


def row_state(t: SolverTables, x: np.ndarray, xd: np.ndarray) -> np.ndarray:
    """What the state-row code reads of the state: ``x`` itself, or ``(tau, tau', tau_d)`` where
    the rows have a tau_d coefficient (``sc_td``, an offset-free joint), as ``fj_mpc_solve`` forms it."""
    if t.sc_td is None:
        return x
    return np.array([x[0], x[1], xd[0]], dtype=t.dtype)


def state_offset(t: SolverTables, x: Any, k: int) -> Any:
    """The state part of state row ``k``'s normalised prediction, ``fx . x`` (``+ td tau_d`` with
    ``sc_td``, x then from :func:`row_state`), summed as ``fj_sc_offset`` does."""
    assert t.sc_data is not None
    data = t.sc_data
    off = data[k, 0] * x[0] + data[k, 1] * x[1]
    if t.sc_td is not None:
        off = off + t.sc_td[k] * x[2]
    return off


def explicit_theta(t: SolverTables, x: np.ndarray, xd: np.ndarray, c: Any) -> list[Any]:
    """The parameter of the explicit law as the C code forms it (SPEC section 10; with state
    rows the state itself, for MNR too)."""
    if t.natural and not t.sc_count:
        return [x[0] - xd[0], x[1] - xd[1], c]
    out = [x[0], x[1], xd[0]]
    if t.xp_dim == 5:
        out.append(xd[1])
    return out + [c]


def explicit_law(t: SolverTables, theta: list[Any]) -> tuple[Any, int]:
    """Twin of ``fj_xp_eval``: walk the tree, evaluate the leaf's law (sums left to right).
    The leaf's law is its gradient (stored once, named by the law's index bytes) and its offset.
    Returns (v_0 before the clamp, law index)."""
    assert t.xp_planes is not None and t.xp_nodes is not None
    d = t.xp_dim
    nxt = t.xp_root
    flip = False
    if t.xp_half is not None:  # symmetric limits: mirror theta into the half the tree covers
        acc = t.xp_half[0] * theta[0]
        for i in range(1, d):
            acc = acc + t.xp_half[i] * theta[i]
        if acc > 0:
            flip = True
            theta = [-v for v in theta]
    n_nodes = t.xp_node_count
    bits = t.xp_child_bits
    mask = (1 << bits) - 1
    one, zero = t.dtype.type(1), t.dtype.type(0)
    for _ in range(t.xp_depth):
        if nxt >= n_nodes:
            break
        word = t.xp_node(nxt)  # 32 bits, or 64 with two words per node
        plane_no = word >> (2 * bits)
        p = t.xp_planes[plane_no]
        acc = p[0] * theta[0]
        for i in range(1, d):
            acc = acc + p[i] * theta[i]
        thr = zero if plane_no < t.xp_zero_planes else one
        nxt = (word >> bits) & mask if acc <= thr else word & mask
    law = nxt - n_nodes if nxt >= n_nodes else 0
    k, k0 = t.xp_law(law)
    acc = k[0] * theta[0]
    for i in range(1, d):
        acc = acc + k[i] * theta[i]
    v = acc + k0
    return (-v if flip else v), int(law)


def solve(
    t: SolverTables,
    x: np.ndarray,
    xd: np.ndarray,
    lo: np.ndarray | float,
    hi: np.ndarray | float,
    u0: np.ndarray,
    statuses: list[int] | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Numpy twin of ``fj_mpc_solve`` (fast path, then the fixed-budget FGM) for one or many QPs.

    Returns the move vectors (M,) or (M, k) and the iterations used per QP (0 on the fast path).
    With state rows, ``statuses`` (a list) receives the status of each QP.
    """
    dt = t.dtype
    x = np.asarray(x, dt)
    xd = np.asarray(xd, dt)
    lo_t = np.asarray(lo, dt)
    hi_t = np.asarray(hi, dt)
    unc = affine(t.ux, t.ur, x, xd, t.natural)
    inside = np.all((unc >= lo_t) & (unc <= hi_t), axis=0)
    if t.method == "explicit":  # solve_qp: the active set, then the law for the first move
        t_das = replace(t, method="active_set")
        out, used = solve(t_das, x, xd, lo_t, hi_t, u0, statuses)
        assert t.xp_limits is not None
        lo_m, hi_m = t.xp_limits
        if out.ndim == 1:
            return _explicit_first(t, x, xd, lo_t, hi_t, lo_m, hi_m, out), used
        lo_b = np.broadcast_to(lo_t, out.shape[1:])
        hi_b = np.broadcast_to(hi_t, out.shape[1:])
        for col in range(out.shape[1]):
            out[:, col] = _explicit_first(
                t, x[:, col], xd[:, col], lo_b[col], hi_b[col], lo_m, hi_m, out[:, col]
            )
        return out, used
    if t.method == "active_set" and t.sc_count:
        return _solve_state(t, x, xd, lo_t, hi_t, unc, inside, statuses)
    if t.method == "active_set":
        out = np.array(unc, copy=True)
        gv = affine(t.gx, t.gr, x, xd, t.natural)
        if out.ndim == 1:
            changes = 0
            if not inside:
                out, changes = box_das(t, lo_t, hi_t, out, gv)
            return out, np.asarray(changes)
        used = np.zeros(out.shape[1:], dtype=int)
        lo_b = np.broadcast_to(lo_t, out.shape[1:])
        hi_b = np.broadcast_to(hi_t, out.shape[1:])
        for k in np.flatnonzero(~inside):
            out[:, k], used[k] = box_das(t, lo_b[k], hi_b[k], out[:, k], gv[:, k])
        return out, used
    c = affine(t.gx, t.gr, x, xd, t.natural)
    z = fgm(t.hs, c, lo_t, hi_t, float(t.beta), t.iterations, np.asarray(u0, dt))
    out = np.where(inside, unc, z)
    used = np.where(inside, 0, t.iterations)
    return out, used


def solve_cold(
    t: SolverTables, x: np.ndarray, xd: np.ndarray, lo: Any, hi: Any
) -> tuple[np.ndarray, np.ndarray]:
    """Twin of ``fj_mpc_solve_cold`` on valid bounds (one QP): ``lo``, ``hi`` bound the absolute
    input and the moves are absolute. For an offset-free joint (SPEC section 12) the QP is solved
    in ``U~ = U - tau_d 1``: bounds ``lo - tau_d``, ``hi - tau_d``, tau_d added to every move."""
    dt = t.dtype
    x = np.asarray(x, dt)
    xd = np.asarray(xd, dt)
    lo_t, hi_t = dt.type(lo), dt.type(hi)
    with np.errstate(all="ignore"):
        if t.offset_free:
            lo_t, hi_t = lo_t - xd[0], hi_t - xd[0]
        u, used = solve(t, x, xd, lo_t, hi_t, np.zeros(t.hs.shape[0], dt))
        if t.offset_free:  # back to absolute moves, each put back onto a bound it rounded past
            v = u + xd[0]
            u = np.where(np.isfinite(v), clip(v, dt.type(lo), dt.type(hi)), v)
    if not np.all(np.isfinite(u)):
        u = np.zeros_like(u)
    return u, used


def state_pred(t: SolverTables, x: Any, u: Any, k: int) -> Any:
    """``fj_sc_pred``: the normalised prediction of state row ``k`` at the moves ``u``,
    rows[k] . u + fx . x, summed as the C code does."""
    assert t.sc_rows is not None and t.sc_data is not None
    rows = t.sc_rows
    acc = rows[k, 0] * u[0]
    for b in range(1, t.hs.shape[0]):
        acc = acc + rows[k, b] * u[b]
    return acc + state_offset(t, x, k)


def state_rows_met(t: SolverTables, x: np.ndarray, lo: Any, hi: Any, u: np.ndarray) -> bool:
    """The fast path's test of the state rows at ``u`` (``fj_sc_slack`` of every row >= -tol)."""
    assert t.sc_data is not None and t.tol is not None
    data = t.sc_data
    with np.errstate(all="ignore"):
        for k in range(t.sc_count):
            acc = state_pred(t, x, u, k)
            if not (data[k, 3] - acc >= -t.tol and acc - data[k, 2] >= -t.tol):
                return False
    return True


def _solve_state(t: SolverTables, x, xd, lo_t, hi_t, unc, inside, statuses):
    """``fj_mpc_solve`` with state rows, one QP per column; ``statuses`` receives each status."""
    out = np.array(unc, copy=True)
    batch = out.ndim == 2
    count = out.shape[1] if batch else 1
    used = np.zeros(count, dtype=int)
    lo_b = np.broadcast_to(lo_t, (count,))
    hi_b = np.broadcast_to(hi_t, (count,))
    ins = np.broadcast_to(inside, (count,))
    for n in range(count):
        xc = x[:, n] if batch else x
        xdc = xd[:, n] if batch else xd
        xr = row_state(t, xc, xdc)
        uc = out[:, n] if batch else out
        status = STATUS_UNCONSTRAINED
        if not (ins[n] and state_rows_met(t, xr, lo_b[n], hi_b[n], uc)):
            gc = affine(t.gx, t.gr, xc, xdc, t.natural)
            sol, used[n], relaxed = state_das(t, lo_b[n], hi_b[n], uc, xr, gc)
            if batch:
                out[:, n] = sol
            else:
                out = sol
            status = STATUS_STATE_BOUND_RELAXED if relaxed else STATUS_CONSTRAINED
        if statuses is not None:
            statuses.append(status)
    return out, (used if batch else np.asarray(used[0]))


def _explicit_first(t: SolverTables, x: Any, xd: Any, lo: Any, hi: Any, lo_m: Any, hi_m: Any, u: np.ndarray):
    """``fj_mpc_solve_cold`` for the explicit kind: with bounds of the configured width the
    first move comes from the law (c = lo - tau_m_min), else it stays the active set's."""
    with np.errstate(all="ignore"):
        c = lo - lo_m
        if c + hi_m == hi:
            v, _ = explicit_law(t, explicit_theta(t, x, xd, c))
            u = u.copy()
            u[0] = clip(np.array(v), lo_m, hi_m)[()] + c
    return u


def _lower_mirrored(a: np.ndarray) -> np.ndarray:
    """The lower triangle of ``a`` mirrored onto the upper (the C code computes only that)."""
    return np.tril(a) + np.tril(a, -1).T


def _das_pick(
    t: SolverTables, uf: np.ndarray, minv: np.ndarray, lo: Any, hi: Any, tol: Any
) -> tuple[int, Any]:
    """``fj_das_pick``: the free move (position in F, -1: none) whose bound the box active set adds
    next and its side (+1 upper, -1 lower): the largest dual gain violation^2 / minv_pp (the first
    of equal ones) with ``t.selection``, else the largest violation, from the largest and the
    smallest free move (the upper bound wins a tie)."""
    f = t.dtype.type
    zero = f(0)
    nf = len(uf)
    kp = -1
    s = zero
    if t.selection:
        over = uf - hi
        under = lo - uf
        viol = np.where(over > under, over, under)
        score = (viol * viol) / np.diagonal(minv)[:nf]
        best = zero
        for cand in np.flatnonzero(viol > tol):
            if kp < 0 or score[cand] > best:
                best, kp = score[cand], int(cand)
                s = f(1) if over[cand] > under[cand] else f(-1)
    elif nf:
        kmax = kmin = 0
        for a in range(1, nf):
            if uf[a] > uf[kmax]:
                kmax = a
            if uf[a] < uf[kmin]:
                kmin = a
        over_m = uf[kmax] - hi
        under_m = lo - uf[kmin]
        if over_m > tol and not under_m > over_m:
            kp, s = kmax, f(1)
        elif under_m > tol:
            kp, s = kmin, f(-1)
    return kp, s


def box_das(
    t: SolverTables,
    lo: Any,
    hi: Any,
    u_star: np.ndarray,
    g: np.ndarray,
    trace: list[tuple[str, int, int]] | None = None,
) -> tuple[np.ndarray, int]:
    """Twin of ``fj_box_das``: the dual active-set method on the free set, from the
    unconstrained optimum ``u_star`` with gradient offset ``g``, with the C code's operations in
    its order and precision (element-wise steps vectorised, sums left to right).

    Returns (moves, changes). With ``trace``, each change appends ``("add" | "drop", |F|, |A|)``
    (sizes before the change), which is what its cost depends on.
    """
    assert t.hinv is not None and t.tol is not None
    dt = t.dtype
    f = dt.type
    m = t.hinv.shape[0]
    am = t.hs
    zero = f(0)
    lo = f(lo)
    hi = f(hi)
    tol = f(t.tol)
    u = np.array(u_star, dtype=dt)
    g = np.asarray(g, dtype=dt)
    minv = np.array(t.hinv, dtype=dt)
    fidx = list(range(m))
    aidx: list[int] = []
    from_hinv = True  # minv is still the table (2H)^-1: no bound has been added yet
    lam = np.zeros(m, dt)
    sgn = np.zeros(m, dt)
    changes = 0
    refined = False
    failed = False

    def refine() -> None:  # uf -= minv (A u + G)_F
        nf = len(fidx)
        if nf:
            fi = np.array(fidx, dtype=int)
            acc = g[fi]
            for b in range(m):
                acc = acc + am[fi, b] * u[b]
            u[fi] = u[fi] - matvec(minv[:nf, :nf], acc)

    with np.errstate(all="ignore"):
        while True:  # passes: the search, then (with t.refine) a refinement and a new look
            start = changes
            searching = True
            while searching and changes < t.iterations:
                kp, s = _das_pick(t, u[np.array(fidx, dtype=int)], minv, lo, hi, tol)
                if kp < 0:
                    break
                lam_p = zero
                while changes < t.iterations:
                    nf = len(fidx)
                    fi = np.array(fidx, dtype=int)
                    p = fidx[kp]
                    bound = hi if s > zero else lo
                    d = minv[kp, :nf].copy()
                    dpp = d[kp]
                    if not dpp > zero:
                        searching = False
                        failed = True
                        break
                    t_full = (s * (u[p] - bound)) / dpp
                    ai = np.array(aidx, dtype=int)
                    rates = np.zeros(0, dt)
                    blocking: int = -1
                    t_block = zero
                    if ai.size:
                        acc = am[ai, fi[0]] * d[0]
                        for a in range(1, nf):
                            acc = acc + am[ai, fi[a]] * d[a]
                        rates = (sgn[ai] * s) * acc
                        for cand in np.flatnonzero(rates < zero):
                            ratio = lam[ai[cand]] / -rates[cand]
                            if blocking < 0 or ratio < t_block:
                                t_block, blocking = ratio, int(cand)
                    full = blocking < 0 or t_full <= t_block
                    step = t_full if full else t_block
                    u[fi] = u[fi] - (s * step) * d
                    if ai.size:
                        lam[ai] = lam[ai] + step * rates
                    lam_p = lam_p + step
                    changes += 1
                    if trace is not None:
                        trace.append(("add" if full else "drop", nf, len(aidx)))
                    if full:
                        keep = np.array([a for a in range(nf) if a != kp], dtype=int)
                        if from_hinv and t.hinv1 is not None:  # the first change: from the table
                            minv[: nf - 1, : nf - 1] = _lower_mirrored(t.hinv1[kp, : nf - 1, : nf - 1])
                        else:
                            c = d[keep] / dpp
                            block = minv[np.ix_(keep, keep)] - c[:, None] * d[keep][None, :]
                            minv[: nf - 1, : nf - 1] = _lower_mirrored(block)
                        del fidx[kp]
                        from_hinv = False
                        aidx.append(p)
                        sgn[p] = s
                        lam[p] = lam_p
                        u[p] = bound
                        break
                    q = aidx[blocking]
                    w = am[q, fi]
                    y = matvec(minv[:nf, :nf], w) if nf else np.zeros(0, dt)
                    sig = am[q, q]
                    for a in range(nf):
                        sig = sig - w[a] * y[a]
                    if not sig > zero:
                        searching = False
                        failed = True
                        break
                    c = y / sig
                    minv[:nf, :nf] = _lower_mirrored(minv[:nf, :nf] + c[:, None] * y[None, :])
                    minv[:nf, nf] = -c
                    minv[nf, :nf] = -c
                    minv[nf, nf] = f(1) / sig
                    fidx.append(q)
                    aidx[blocking] = aidx[-1]
                    aidx.pop()
                    sgn[q] = zero
                    lam[q] = zero
            if not t.refine or failed or (changes == start and refined):
                break
            refine()
            refined = True
            if changes >= t.iterations:
                break
    return clip(u, lo, hi), changes


def _sc_normal(t: SolverTables, phase: int, c: int, i: int) -> Any:
    """``fj_sc_normal``: component ``i`` of the normal of constraint ``c`` (form n . x >= d)."""
    assert t.sc_rows is not None and t.sc_data is not None
    f = t.dtype.type
    m = t.hs.shape[0]
    if c < 2 * m:
        if c >> 1 == i:
            return f(-1) if (c & 1) == 0 else f(1)
        return f(0)
    if c == 2 * m:
        return f(1) if i == m else f(0)
    k = (c - 2 * m - 1) >> 1
    if i < m:
        e = t.sc_rows[k, i]
        return -e if ((c - 2 * m - 1) & 1) == 0 else e
    return t.sc_data[k, 4] if phase == 2 else f(0)


def _sc_hess(t: SolverTables, a: int, b: int) -> Any:
    """``fj_sc_hess``: entry (a, b) of the Hessian of the moves and sigma."""
    m = t.hs.shape[0]
    if a < m and b < m:
        return t.hs[a, b]
    if a == m and b == m:
        return t.dtype.type(t.sc_rho2)
    return t.dtype.type(0)


def _sc_symv(mi: list[list[Any]], nf: int, v: list[Any], zero: Any) -> list[Any]:
    """``fj_sc_symv``: M v from the lower triangle of M, each sum from zero, left to right."""
    out = []
    for a in range(nf):
        acc = zero
        for b in range(a + 1):
            acc = acc + mi[a][b] * v[b]
        for b in range(a + 1, nf):
            acc = acc + mi[b][a] * v[b]
        out.append(acc)
    return out


def _sc_kmv(sm: list[list[Any]], k: int, v: list[Any], zero: Any) -> list[Any]:
    """``fj_sc_kmv``: S v for the k x k matrix S, each sum from zero, left to right."""
    out = []
    for a in range(k):
        acc = zero
        for b in range(k):
            acc = acc + sm[a][b] * v[b]
        out.append(acc)
    return out


class _StateDas:
    """The working set of :func:`state_das` and its phases, one method each as in the C code
    (``fj_sc_work`` and the ``fj_sc_*`` functions of fj_das_rows.inc)."""

    def __init__(self, t: SolverTables, lo: Any, hi: Any, x: np.ndarray, g: np.ndarray, log: Any):
        assert t.hinv is not None and t.tol is not None and t.sc_rows is not None and t.sc_data is not None
        self.t = t
        self.f = t.dtype.type
        self.zero = self.f(0)
        self.one = self.f(1)
        self.m = t.hinv.shape[0]
        self.nr = t.sc_rows.shape[0]
        self.lo = self.f(lo)
        self.hi = self.f(hi)
        self.tol = self.f(t.tol)
        self.rtol = self.f(t.sc_rtol)
        self.rows = t.sc_rows
        self.data = t.sc_data
        self.x = x
        self.g = g
        self.log = log
        self.off = [state_offset(t, x, k) for k in range(self.nr)]
        self.phase = 1
        self.xs: list[Any] = []
        self.mi: list[list[Any]] = []
        self.wm: list[list[Any]] = []
        self.sm: list[list[Any]] = []
        self.fidx: list[int] = []
        self.bcon: list[int] = []
        self.lb: list[Any] = []
        self.rcon: list[int] = []
        self.lr: list[Any] = []
        self.active: set[int] = set()

    def row_infeasible(self) -> bool:
        """``fj_sc_row_infeasible`` over the rows: one row alone out of reach of the box."""
        m, rows, lo, hi, zero = self.m, self.rows, self.lo, self.hi, self.zero
        self.log(("pre", m, 0, self.nr))
        for k in range(self.nr):
            vmin = rows[k, 0] * lo if rows[k, 0] >= zero else rows[k, 0] * hi
            vmax = rows[k, 0] * hi if rows[k, 0] >= zero else rows[k, 0] * lo
            for b in range(1, m):
                vmin = vmin + (rows[k, b] * lo if rows[k, b] >= zero else rows[k, b] * hi)
                vmax = vmax + (rows[k, b] * hi if rows[k, b] >= zero else rows[k, b] * lo)
            vmin = vmin + self.off[k]
            vmax = vmax + self.off[k]
            if self.data[k, 3] - vmin < -self.tol or vmax - self.data[k, 2] < -self.tol:
                return True
        return False

    def start(self, u_star: np.ndarray) -> None:
        """``fj_sc_start``: an empty working set from ``u_star``; sigma joins in phase 2."""
        t, m, f, zero = self.t, self.m, self.f, self.zero
        assert t.hinv is not None
        n = m if self.phase == 1 else m + 1
        self.log(("init", n, 0, 0))
        self.xs = [f(v) for v in u_star] + ([-(t.sc_weight / t.sc_rho2)] if self.phase == 2 else [])
        self.mi = [[zero] * (m + 1) for _ in range(m + 1)]
        for a in range(n):
            for b in range(a + 1):
                self.mi[a][b] = f(t.hinv[a, b]) if a < m else zero
        if self.phase == 2:
            self.mi[m][m] = f(t.sc_inv_rho2)
        self.wm = [[zero] * (m + 1) for _ in range(m + 1)]
        self.sm = [[zero] * (m + 1) for _ in range(m + 1)]
        self.fidx = list(range(n))
        self.bcon, self.lb, self.rcon, self.lr = [], [], [], []
        self.active = set()

    def slack(self, c: int) -> Any:
        """``fj_sc_slack``: the slack of constraint ``c`` at the iterate."""
        m, xs, data = self.m, self.xs, self.data
        if c < 2 * m:
            return (self.hi - xs[c >> 1]) if (c & 1) == 0 else (xs[c >> 1] - self.lo)
        if c == 2 * m:
            return xs[m]
        k = (c - 2 * m - 1) >> 1
        acc = state_pred(self.t, self.x, xs, k)
        s = (data[k, 3] - acc) if ((c - 2 * m - 1) & 1) == 0 else (acc - data[k, 2])
        if self.phase == 2:
            s = s + data[k, 4] * xs[m]
        return s

    def pick(self) -> tuple[int, int]:
        """``fj_sc_pick``: (constraint, position in F of a bound's variable), -1 when all hold."""
        m, xs, data = self.m, self.xs, self.data
        best = -self.tol
        p = kp = -1
        nf = len(self.fidx)
        self.log(("bscan", nf, len(self.bcon), len(self.rcon)))
        for a in range(nf):  # the bounds of the free variables (and sigma >= 0) first
            i = self.fidx[a]
            if i < m:
                su = self.hi - xs[i]
                sl = xs[i] - self.lo
                if su < best:
                    best, p, kp = su, 2 * i, a
                if sl < best:
                    best, p, kp = sl, 2 * i + 1, a
            elif xs[m] < best:
                best, p, kp = xs[m], 2 * m, a
        if p < 0:  # the box holds: each row's prediction, both sides
            evaluated = 0
            for j in range(self.nr):
                cu = 2 * m + 1 + 2 * j
                if cu in self.active or cu + 1 in self.active:
                    continue
                evaluated += 1
                acc = state_pred(self.t, self.x, xs, j)
                su = data[j, 3] - acc
                sl = acc - data[j, 2]
                if self.phase == 2:
                    su = su + data[j, 4] * xs[m]
                    sl = sl + data[j, 4] * xs[m]
                if su < best:
                    best, p = su, cu
                if sl < best:
                    best, p = sl, cu + 1
            self.log(("rscan", m if self.phase == 1 else m + 1, evaluated, 0))
        return p, kp

    def direction(self, p: int, kp: int) -> tuple[list[Any], list[Any], list[Any], list[Any], Any, Any]:
        """``fj_sc_direction``: (nv, q, rr, z, delta, qn) of the step towards ``p``."""
        t, m, f, zero, phase = self.t, self.m, self.f, self.zero, self.phase
        mi, wm, fidx = self.mi, self.wm, self.fidx
        assert t.hinv is not None
        nf, nb, k = len(fidx), len(self.bcon), len(self.rcon)
        if p <= 2 * m:
            i = fidx[kp]
            sg = _sc_normal(t, phase, p, i)
            nv = [zero] * nf
            q = [sg * (mi[kp][a] if kp >= a else mi[a][kp]) for a in range(nf)]
            nv[kp] = sg
            tv = [sg * wm[kp][j] for j in range(k)]
            qn = f(t.hinv[i, i]) if i < m else f(t.sc_inv_rho2)
            self.log(("dir_bound", nf, nb, k))
        else:
            kr = (p - 2 * m - 1) >> 1
            nv = [_sc_normal(t, phase, p, fidx[a]) for a in range(nf)]
            q = _sc_symv(mi, nf, nv, zero)
            tv = []
            for j in range(k):
                acc = zero
                for a in range(nf):
                    acc = acc + wm[a][j] * nv[a]
                tv.append(acc)
            qn = self.data[kr, 5] if phase == 1 else self.data[kr, 6]
            self.log(("dir_row", nf, nb, k))
        rr = _sc_kmv(self.sm, k, tv, zero)
        z = []
        delta = zero
        for a in range(nf):
            acc = q[a]
            for j in range(k):
                acc = acc - wm[a][j] * rr[j]
            z.append(acc)
            delta = delta + nv[a] * acc
        return nv, q, rr, z, delta, qn

    def blocking(self, p: int, z: list[Any], rr: list[Any]) -> tuple[list[Any], int, Any]:
        """``fj_sc_blocking``: (the bounds' rates, the first constraint to give way, its step)."""
        t, m, zero, fidx = self.t, self.m, self.zero, self.fidx
        nf, nb, k = len(fidx), len(self.bcon), len(self.rcon)
        t1 = zero
        blk = -1
        rb = []
        for b in range(nb):
            c = self.bcon[b]
            i = c >> 1 if c < 2 * m else m
            acc = _sc_normal(t, self.phase, p, i) if p > 2 * m else zero
            if i < m:
                for a in range(nf):
                    if fidx[a] < m:
                        acc = acc - t.hs[i, fidx[a]] * z[a]
            for j in range(k):
                acc = acc - _sc_normal(t, self.phase, self.rcon[j], i) * rr[j]
            rb.append(-acc if (c < 2 * m and (c & 1) == 0) else acc)
            if rb[b] > zero:
                ratio = self.lb[b] / rb[b]
                if blk < 0 or ratio < t1:
                    t1, blk = ratio, b
        for j in range(k):
            if rr[j] > zero:
                ratio = self.lr[j] / rr[j]
                if blk < 0 or ratio < t1:
                    t1, blk = ratio, nb + j
        return rb, blk, t1

    def _rank1(self, rr: list[Any], delta: Any) -> list[Any]:
        """``fj_sc_rank1``: S^-1 += rr (rr / delta)'; returns rr / delta."""
        k = len(rr)
        qd = [rr[j] / delta for j in range(k)]
        for a in range(k):
            for b in range(k):
                self.sm[a][b] = self.sm[a][b] + rr[a] * qd[b]
        return qd

    def bound_joins(self, p: int, kp: int, rr: list[Any], delta: Any, lam_p: Any) -> None:
        """``fj_sc_bound_joins``: variable ``fidx[kp]`` reaches its bound and leaves F."""
        m, mi, wm, fidx = self.m, self.mi, self.wm, self.fidx
        nf, k = len(fidx), len(self.rcon)
        self.log(("add_bound", nf, len(self.bcon), k))
        i = fidx[kp]
        self._rank1(rr, delta)
        w = [(mi[kp][a] if kp >= a else mi[a][kp]) for a in range(nf)]
        d = w[kp]
        c_ = [w[a] / d for a in range(nf)]
        wk = [wm[kp][j] for j in range(k)]
        ar = 0
        for a in range(nf):
            if a == kp:
                continue
            br = 0
            for b in range(a + 1):
                if b != kp:
                    mi[ar][br] = mi[a][b] - c_[a] * w[b]
                    br += 1
            for j in range(k):
                wm[ar][j] = wm[a][j] - c_[a] * wk[j]
            ar += 1
        del fidx[kp]
        if p < 2 * m:
            self.xs[i] = self.hi if (p & 1) == 0 else self.lo
        else:
            self.xs[m] = self.zero
        self.bcon.append(p)
        self.lb.append(lam_p)
        self.active.add(p)

    def row_joins(self, p: int, q: list[Any], rr: list[Any], delta: Any, lam_p: Any) -> None:
        """``fj_sc_row_joins``: row ``p`` joins; its column of W is q, S^-1 is bordered."""
        nf, k = len(self.fidx), len(self.rcon)
        self.log(("add_row", nf, len(self.bcon), k))
        for a in range(nf):
            self.wm[a][k] = q[a]
        qd = self._rank1(rr, delta)
        for a in range(k):
            self.sm[a][k] = -qd[a]
            self.sm[k][a] = -qd[a]
        self.sm[k][k] = self.one / delta
        self.rcon.append(p)
        self.lr.append(lam_p)
        self.active.add(p)

    def bound_leaves(self, blk: int) -> bool:
        """``fj_sc_bound_leaves``: active bound ``blk`` gives way, its variable joins F
        (bordering); False (nothing changed) when the bordered A_FF is numerically singular."""
        t, m, zero, one = self.t, self.m, self.zero, self.one
        mi, wm, sm, fidx = self.mi, self.wm, self.sm, self.fidx
        nf, k = len(fidx), len(self.rcon)
        self.log(("drop_bound", nf, len(self.bcon), k))
        c = self.bcon[blk]
        iq = c >> 1 if c < 2 * m else m
        sig = _sc_hess(t, iq, iq)
        w = [_sc_hess(t, iq, fidx[a]) for a in range(nf)]
        y = _sc_symv(mi, nf, w, zero)
        for a in range(nf):
            sig = sig - w[a] * y[a]
        if not sig > zero:
            return False
        v = []
        for j in range(k):
            acc = -_sc_normal(t, self.phase, self.rcon[j], iq)
            for a in range(nf):
                acc = acc + w[a] * wm[a][j]
            v.append(acc / sig)
        if k:  # S gains sig v v': Sherman-Morrison on S^-1
            den = one
            sv = _sc_kmv(sm, k, v, zero)
            for j in range(k):
                den = den + sig * (v[j] * sv[j])
            cs = [(sig * sv[a]) / den for a in range(k)]
            for a in range(k):
                for b in range(k):
                    sm[a][b] = sm[a][b] - cs[a] * sv[b]
        cb = []
        for a in range(nf):
            cb.append(y[a] / sig)
            for b in range(a + 1):
                mi[a][b] = mi[a][b] + cb[a] * y[b]
            for j in range(k):
                wm[a][j] = wm[a][j] + y[a] * v[j]
        for a in range(nf):
            mi[nf][a] = -cb[a]
        mi[nf][nf] = one / sig
        for j in range(k):
            wm[nf][j] = -v[j]
        fidx.append(iq)
        self.active.discard(c)
        self.bcon[blk] = self.bcon[-1]
        self.lb[blk] = self.lb[-1]
        self.bcon.pop()
        self.lb.pop()
        return True

    def row_leaves(self, jr: int) -> None:
        """``fj_sc_row_leaves``: active row ``jr`` gives way; the last column of W takes its place."""
        sm, wm = self.sm, self.wm
        nf, k = len(self.fidx), len(self.rcon)
        self.log(("drop_row", nf, len(self.bcon), k))
        last = k - 1
        sjj = sm[jr][jr]
        self.active.discard(self.rcon[jr])
        col = [sm[a][jr] for a in range(k)]
        for a in range(k):
            if a != jr:
                for b in range(k):
                    if b != jr:
                        sm[a][b] = sm[a][b] - col[a] * (col[b] / sjj)
        for b in range(k):
            sm[jr][b] = sm[last][b]
        for a in range(k):
            sm[a][jr] = sm[a][last]
        sm[jr][jr] = sm[last][last]
        for a in range(nf):
            wm[a][jr] = wm[a][last]
        self.rcon[jr] = self.rcon[-1]
        self.lr[jr] = self.lr[-1]
        self.rcon.pop()
        self.lr.pop()

    def refine(self) -> None:
        """``fj_sc_refine``: one step of iterative refinement from G: r = (A x + g)_F, s the rows'
        slacks, mu = S^-1 (W' r - s), x_F += W mu - Minv r."""
        t, m, zero, xs, wm, fidx = self.t, self.m, self.zero, self.xs, self.wm, self.fidx
        nf, k = len(fidx), len(self.rcon)
        self.log(("refine", nf, len(self.bcon), k))
        r = []
        for a in range(nf):
            i = fidx[a]
            acc = self.g[i]
            for b in range(m):
                acc = acc + t.hs[i, b] * xs[b]
            r.append(acc)
        tv = []
        for j in range(k):
            acc = zero
            for a in range(nf):
                acc = acc + wm[a][j] * r[a]
            tv.append(acc - self.slack(self.rcon[j]))
        mu = _sc_kmv(self.sm, k, tv, zero)
        mr = _sc_symv(self.mi, nf, r, zero)
        for a in range(nf):
            acc = zero
            for j in range(k):
                acc = acc + wm[a][j] * mu[j]
            xs[fidx[a]] = xs[fidx[a]] + (acc - mr[a])

    def search(self, changes: int) -> tuple[int, bool, bool]:
        """One phase's search from :meth:`start`: (changes so far, infeasible, failed)."""
        t, m, zero = self.t, self.m, self.zero
        infeasible = failed = False
        while changes < t.iterations:
            lam_p = zero
            added = False
            p, kp = self.pick()
            if p < 0:
                break
            while changes < t.iterations:
                nf, nb, k = len(self.fidx), len(self.bcon), len(self.rcon)
                _, q, rr, z, delta, qn = self.direction(p, kp)
                rb, blk, t1 = self.blocking(p, z, rr)
                full = k < nf and delta > self.rtol * qn
                if not full and blk < 0:
                    infeasible = True
                    break
                step = t1
                add = False
                if full:
                    t2 = -self.slack(p) / delta
                    if blk < 0 or t2 <= t1:
                        step, add = t2, True
                changes += 1
                if full:
                    for a in range(nf):
                        self.xs[self.fidx[a]] = self.xs[self.fidx[a]] + step * z[a]
                for b in range(nb):
                    self.lb[b] = self.lb[b] - step * rb[b]
                for j in range(k):
                    self.lr[j] = self.lr[j] - step * rr[j]
                lam_p = lam_p + step
                if add and p <= 2 * m:
                    self.bound_joins(p, kp, rr, delta, lam_p)
                    added = True
                    break
                if add:
                    self.row_joins(p, q, rr, delta, lam_p)
                    added = True
                    break
                if blk < nb:
                    if not self.bound_leaves(blk):
                        failed = True
                        break
                else:
                    self.row_leaves(blk - nb)
            if infeasible or failed or not added:
                break
        return changes, infeasible, failed


def state_das(
    t: SolverTables,
    lo: Any,
    hi: Any,
    u_star: np.ndarray,
    x: np.ndarray,
    g: np.ndarray,
    trace: list[tuple[str, int, int, int]] | None = None,
) -> tuple[np.ndarray, int, bool]:
    """Twin of ``fj_state_das``: the dual active-set method of Goldfarb and Idnani on the box and
    the state rows, in the C code's operations, order and precision (every sum left to right).

    The working set is held as the box solver holds it (the free variables F and the inverse
    Minv of A_FF, bordered and downdated) plus the active rows: W = Minv E_F' and the inverse of
    the small Schur complement S = E_F W, each updated by rank one per change. A violated bound of a
    free variable is taken before any row. Phase 1 solves the hard problem from the
    unconstrained optimum ``u_star``. When a violated constraint cannot be added (its normal lies
    in the span of the working set and no multiplier can give way) the hard problem is
    infeasible, and phase 2 solves the relaxation with the shared slack sigma (SPEC section 11)
    from scratch, with the changes left. Once phase 1 ends, one step of iterative refinement from
    the gradient ``g`` = G puts the free variables back on the working set's optimum. The phases
    are the methods of :class:`_StateDas`, as they are functions in the C code.

    Returns (moves, changes, relaxed). With ``trace``, every piece of work appends ``(kind, nf,
    nb, k)`` (kind one of :data:`fjgen.solvers.cost.STATE_PIECES`; nf the free variables, nb the
    active bounds, k the active rows, for rscan the rows evaluated, for pre the rows), which is
    what its cost depends on (:func:`fjgen.solvers.cost.state_tick_cost`).
    """
    log = trace.append if trace is not None else (lambda item: None)
    sd = _StateDas(t, lo, hi, x, g, log)
    changes = 0
    with np.errstate(all="ignore"):
        if sd.row_infeasible():
            sd.phase = 2
        while True:
            sd.start(u_star)
            changes, infeasible, failed = sd.search(changes)
            if infeasible and sd.phase == 1:
                sd.phase = 2
                continue
            if not infeasible and not failed and (sd.bcon or sd.rcon) and sd.phase == 1:
                sd.refine()
            break
    u = np.array(sd.xs[: sd.m], t.dtype)
    relaxed = sd.phase == 2 and bool(sd.xs[sd.m] > sd.zero)
    return clip(u, sd.lo, sd.hi), changes, relaxed


STATUS_UNCONSTRAINED = 0
STATUS_CONSTRAINED = 1
STATUS_BAD_INPUT = 2
STATUS_NUMERIC = 3
STATUS_BAD_ARGUMENT = 4
#: A state bound could not be met with the motor limits: the relaxation of SPEC section 11 ran.
STATUS_STATE_BOUND_RELAXED = 5


class DobTwin:
    """Twin of the runtime's momentum observer (``fj_dob_update``): tau_f_hat follows
    tau_f = B theta'' + tau - tau_m through a first-order low-pass of bandwidth ``gain``."""

    def __init__(self, gain: float, dt: float, motor_inertia: float, dtype: np.dtype):
        self.dt_ = dtype
        self.gain = dtype.type(gain)
        self.dt = dtype.type(dt)
        self.b = dtype.type(motor_inertia)
        self.state = np.zeros(6, dtype)

    def reset(self) -> None:
        self.state[:] = 0

    def update(self, theta_dot: float) -> Any:
        s = self.state
        momentum = self.b * self.dt_.type(theta_dot)
        if s[0] == 0:
            s[0], s[1], s[2], s[3] = 1, momentum, 0, 0
        else:
            s[2] = s[2] + self.dt * ((s[4] - s[5]) + s[3])
            s[3] = self.gain * ((momentum - s[1]) - s[2])
        return s[3]

    def commit(self, tau_m: Any, tau: Any) -> None:
        self.state[4] = tau_m
        self.state[5] = tau


class StepTwin:
    """Twin of ``fj_mpc_step`` for one joint, warm-start (and observer) state included."""

    def __init__(
        self,
        t: SolverTables,
        tau_m_min: float,
        tau_m_max: float,
        uses_tau_d_dot: bool,
        warm_start: bool,
        observer: DobTwin | None = None,
        hold_ticks: int = 0,
        ramp_ticks: int = 0,
    ):
        self.t = t
        dt = t.dtype
        self.lo_m = dt.type(tau_m_min)
        self.hi_m = dt.type(tau_m_max)
        self.uses_tau_d_dot = uses_tau_d_dot
        self.warm_start = warm_start
        self.u_warm = np.zeros(t.hs.shape[0], dt)
        self.observer = observer
        self.tau_f_hat: Any = dt.type(0)
        self.hold_ticks = hold_ticks
        self.ramp_ticks = ramp_ticks
        self.tau_hold: Any = dt.type(0)  #: fallback policy: last valid tau_m
        self.bad_ticks = 0  #: fallback policy: consecutive bad ticks

    def reset(self) -> None:
        self.u_warm[:] = 0
        if self.observer is not None:
            self.observer.reset()
        self.tau_hold = self.t.dtype.type(0)
        self.bad_ticks = 0

    def fallback(self, result: tuple[Any, Any, int, int]) -> tuple[Any, Any, int, int]:
        """``fj_mpc_fallback``: on a bad tick the k-th consecutive one gets the last valid tau_m
        for k <= hold, times (hold + ramp - k) / ramp up to hold + ramp, then 0, clamped into the
        limits; a valid tick records its tau_m."""
        dt = self.t.dtype
        end = self.hold_ticks + self.ramp_ticks
        if not STATUS_BAD_INPUT <= result[3] <= STATUS_BAD_ARGUMENT:  # a valid tick (5: relaxed too)
            self.tau_hold = result[0]
            self.bad_ticks = 0
            return result
        k = self.bad_ticks + 1 if self.bad_ticks <= end else end + 1
        tau = dt.type(0)
        if k <= self.hold_ticks:
            tau = self.tau_hold
        elif k <= end:
            tau = self.tau_hold * (dt.type(end - k) / dt.type(self.ramp_ticks))
        self.bad_ticks = k
        if not np.isfinite(tau):
            tau = dt.type(0)
        return clip(np.array(tau), self.lo_m, self.hi_m)[()], result[1], result[2], result[3]

    def step(
        self,
        tau: float,
        tau_dot: float,
        tau_d: float,
        tau_d_dot: float,
        a_q_hat: float,
        theta_dot: float = 0.0,
    ) -> tuple[Any, Any, int, int]:
        """Return ``(tau_m, u, iterations, status)`` exactly as the C code would."""
        dt = self.t.dtype
        zero = dt.type(0)
        x = np.array([tau, tau_dot], dt)
        xd = np.array([tau_d, tau_d_dot if self.uses_tau_d_dot else 0.0], dt)
        a = dt.type(a_q_hat)
        tau_f_hat = zero
        with np.errstate(all="ignore"):
            finite = bool(np.all(np.isfinite(x)) and np.all(np.isfinite(xd)) and np.isfinite(a))
            if self.observer is not None:
                finite = finite and bool(np.isfinite(dt.type(theta_dot)))
            if not finite:
                self.u_warm[:] = 0
                result: tuple[Any, Any, int, int] = (self._fallback(), zero, 0, STATUS_BAD_INPUT)
            else:
                if self.observer is not None:
                    tau_f_hat = self.observer.update(theta_dot)
                result = self._valid(x, xd, a, tau_f_hat)
            if self.observer is not None:
                if STATUS_BAD_INPUT <= result[3] <= STATUS_BAD_ARGUMENT or not np.isfinite(tau_f_hat):
                    self.observer.reset()
                    tau_f_hat = zero
                else:
                    self.observer.commit(result[0], x[0])
            result = self.fallback(result)
        self.tau_f_hat = tau_f_hat
        return result

    def _fallback(self) -> Any:
        return clip(np.array(self.t.dtype.type(0)), self.lo_m, self.hi_m)[()]

    def _valid(
        self, x: np.ndarray, xd: np.ndarray, a_q_hat: Any, tau_f_hat: Any
    ) -> tuple[Any, Any, int, int]:
        """``fj_mpc_step_valid``: bounds, warm start, solve, output guard. An offset-free joint
        (SPEC section 12) solves for ``U~ = U - tau_d 1``: the shift is ``a - tau_d`` and ``u``
        reports ``u~_0 + tau_d``; the warm start stays in ``U~``."""
        a = a_q_hat + tau_f_hat
        tau_d = xd[0] if self.t.offset_free else None
        if tau_d is not None:
            a = a - tau_d
        if self.t.method == "explicit":
            v, law = explicit_law(self.t, explicit_theta(self.t, x, xd, a))
            if not np.isfinite(v):
                return self._fallback(), self.t.dtype.type(0), 0, STATUS_NUMERIC
            tau_m = clip(np.array(v), self.lo_m, self.hi_m)[()]
            if law == self.t.xp_free_law and tau_m == v:
                status = STATUS_UNCONSTRAINED
            elif law >= self.t.xp_relaxed_law:
                status = STATUS_STATE_BOUND_RELAXED
            else:
                status = STATUS_CONSTRAINED
            u_abs = tau_m + a
            return tau_m, (u_abs if tau_d is None else u_abs + tau_d), 0, status
        lo, hi = input_bounds(self.t.dtype, self.lo_m, self.hi_m, a_q_hat, tau_f_hat, tau_d)
        u0 = matvec(self.t.shift, self.u_warm) if self.warm_start else np.zeros_like(self.u_warm)
        statuses: list[int] = []
        u, used = solve(self.t, x, xd, lo, hi, u0, statuses)
        tau_m = u[0] - a
        if not (np.all(np.isfinite(u)) and np.isfinite(tau_m)):
            self.u_warm[:] = 0
            return self._fallback(), self.t.dtype.type(0), int(used), STATUS_NUMERIC
        if self.warm_start:
            self.u_warm[:] = u
        status = statuses[0] if statuses else (STATUS_UNCONSTRAINED if used == 0 else STATUS_CONSTRAINED)
        u_abs = u[0] if tau_d is None else u[0] + tau_d
        return clip(np.array(tau_m), self.lo_m, self.hi_m)[()], u_abs, int(used), status

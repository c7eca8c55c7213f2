"""The exact reference: box-constrained QPs solved in double precision and KKT-checked, for the
offline analysis, the explicit law's partition, the report and the tests."""

from __future__ import annotations

import math

import numpy as np


def solve_box_qp(h: np.ndarray, g: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """Exact solution of ``min U' H U + G' U`` s.t. ``lo <= U <= hi``, in double precision.

    The dual active-set method of Goldfarb and Idnani, specialised to bounds: start at the
    unconstrained optimum, add the most violated bound, drop bounds whose multiplier would turn
    negative; it terminates finitely. The final active set is then polished by one exact reduced
    solve and the KKT conditions are checked, so a wrong answer raises instead of passing silently.
    (scipy's BVLS was tried first and returns non-optimal points on the paper's ill-conditioned
    weights.)
    """
    m = h.shape[0]
    lo = np.broadcast_to(np.asarray(lo, float), (m,))
    hi = np.broadcast_to(np.asarray(hi, float), (m,))
    a = 2.0 * h
    ainv = np.linalg.inv(a)
    u = -ainv @ g
    sign = np.zeros(m, dtype=int)  # +1 at upper bound, -1 at lower bound, 0 free
    lam = np.zeros(m)
    scale = max(1.0, float(np.max(np.abs(np.concatenate([lo, hi])))))
    tol = 1e-12 * scale
    for _ in range(50 * m + 50):
        free = sign == 0
        viol = np.where(free, np.maximum(u - hi, lo - u), -np.inf)
        p = int(np.argmax(viol))
        if viol[p] <= tol:
            break
        s = 1 if u[p] > hi[p] else -1
        bound = hi[p] if s > 0 else lo[p]
        lam_p = 0.0
        while True:
            act = np.flatnonzero(sign)
            w = np.linalg.solve(ainv[np.ix_(act, act)], ainv[act, p]) if act.size else np.zeros(0)
            z = ainv[:, p] - ainv[:, act] @ w
            r = s * sign[act] * w
            ratios = np.where(r > 0, lam[act] / np.where(r > 0, r, 1.0), np.inf)
            k = int(np.argmin(ratios)) if act.size else -1
            t1 = ratios[k] if act.size else np.inf
            t2 = s * (u[p] - bound) / z[p]
            t = min(t1, t2)
            u = u - t * s * z
            lam[act] -= t * r
            lam_p += t
            if t2 <= t1:
                sign[p] = s
                lam[p] = lam_p
                u[p] = bound
                break
            sign[act[k]] = 0
            lam[act[k]] = 0.0
    else:
        raise RuntimeError("box QP reference: active-set method did not terminate")
    # polish on the final active set and verify optimality
    at_lo, at_hi = sign < 0, sign > 0
    u = np.where(at_lo, lo, np.where(at_hi, hi, u))
    free = sign == 0
    if free.any():
        rhs = -(g[free] + a[np.ix_(free, ~free)] @ u[~free])
        u[free] = np.linalg.solve(a[np.ix_(free, free)], rhs)
    grad = a @ u + g
    gscale = max(1.0, float(np.max(np.abs(g))))
    ok = (
        np.all(u[free] >= lo[free] - 1e-9 * scale)
        and np.all(u[free] <= hi[free] + 1e-9 * scale)
        and np.all(grad[at_hi] <= 1e-9 * gscale)
        and np.all(grad[at_lo] >= -1e-9 * gscale)
    )
    if not ok:
        raise RuntimeError("box QP reference: KKT conditions not met")
    return np.clip(u, lo, hi)


#: The hard problem counts as feasible when the least widening ``sigma_min`` of the scaled rows
#: that the input box allows is at most this times the size of the rows' terms (see
#: :func:`solve_soft_qp`).
FEASIBILITY_TOL = 1e-9
_SOFT_SOLVERS = ("qpoases", "daqp")


def solve_soft_qp(
    h: np.ndarray,
    g: np.ndarray,
    lo: np.ndarray | float,
    hi: np.ndarray | float,
    rows: np.ndarray,
    rhs: np.ndarray,
    scales: np.ndarray,
    weight: float,
    rho: float,
    *,
    solver: str = "qpoases",
) -> tuple[np.ndarray, float]:
    """Exact solution of the box QP with soft general rows (SPEC section 11), in double precision.

    With ``E = rows``, ``e = rhs`` and ``s = scales``: if ``{U : lo <= U <= hi, E U <= e}`` is not
    empty, the answer is the hard one, ``argmin U' H U + G' U`` over that set, with
    ``sigma = 0``. Otherwise it is ``argmin U' H U + G' U + w sigma + rho sigma^2`` over
    ``lo <= U <= hi``, ``sigma >= 0``, ``E U - s sigma <= e``: one slack shared by every row,
    each row widened by sigma times its scale.

    Feasibility is decided first, by the linear programme ``sigma_min = min sigma`` subject to
    the same constraints (HiGHS dual simplex), on the rows divided by their scales: the hard
    problem is feasible when ``sigma_min <= FEASIBILITY_TOL * c``, with ``c`` the largest of 1,
    ``|e_i| / s_i`` and ``sum_j |E_ij| max(|lo_j|, |hi_j|) / s_i``. In that case the hard QP is
    solved with each row widened by ``s_i sigma_min`` (zero, or within that tolerance), so a
    solver is never handed a problem it may call infeasible by rounding (should it still, the rows
    are widened once more by the tolerance itself).

    The QP itself is solved by qpOASES (through casadi, the slack an explicit variable) or, with
    ``solver="daqp"``, by DAQP; the answer is then checked against the KKT conditions with
    multipliers of our own (a non-negative least-squares fit on the constraints active at it),
    so a wrong answer raises ``RuntimeError`` instead of passing silently, as in
    :func:`solve_box_qp`. Tested for ``w`` from 1e-2 to 1e10 with ``rho`` from 1e-4 to 1e-2
    times ``w`` (qpOASES gives up near ``w / rho = 1e13``).

    Returns
    -------
    U : (M,) ndarray
    sigma : float
        ``0.0`` exactly when the hard problem is feasible, else the slack (> 0).
    """
    h = np.asarray(h, float)
    m = h.shape[0] if h.ndim == 2 else -1
    if h.ndim != 2 or h.shape != (m, m):
        raise ValueError(f"soft QP reference: H must be a square matrix, got shape {h.shape}")
    g = np.asarray(g, float)
    if g.shape != (m,):
        raise ValueError(f"soft QP reference: G must have shape ({m},), got {g.shape}")
    lo = np.broadcast_to(np.asarray(lo, float), (m,))
    hi = np.broadcast_to(np.asarray(hi, float), (m,))
    e_mat = np.asarray(rows, float)
    if e_mat.size == 0:
        e_mat = np.zeros((0, m))
    if e_mat.ndim != 2 or e_mat.shape[1] != m:
        raise ValueError(f"soft QP reference: rows must be an (r, {m}) matrix, got shape {e_mat.shape}")
    r = e_mat.shape[0]
    e = np.asarray(rhs, float).reshape(-1)
    s = np.asarray(scales, float).reshape(-1)
    if e.shape != (r,) or s.shape != (r,):
        raise ValueError(
            f"soft QP reference: rhs and scales must have shape ({r},) like the rows, "
            f"got {e.shape} and {s.shape}"
        )
    finite = all(np.all(np.isfinite(a)) for a in (h, g, lo, hi, e_mat, e, s))
    if not finite:
        raise ValueError("soft QP reference: H, G, lo, hi, rows, rhs and scales must be finite")
    if not np.all(lo <= hi):
        raise ValueError("soft QP reference: lo must be <= hi in every move")
    if not np.all(s > 0.0):
        raise ValueError(f"soft QP reference: every scale must be > 0, got min {float(np.min(s))!r}")
    if not (math.isfinite(weight) and weight > 0.0):
        raise ValueError(f"soft QP reference: weight must be a finite number > 0, got {weight!r}")
    if not (math.isfinite(rho) and rho > 0.0):
        raise ValueError(f"soft QP reference: rho must be a finite number > 0, got {rho!r}")
    if solver not in _SOFT_SOLVERS:
        raise ValueError(
            f"soft QP reference: solver must be one of {', '.join(_SOFT_SOLVERS)}, got {solver!r}"
        )

    # rows divided by their scales: E_s U - sigma <= e_s
    e_s = e_mat / s[:, None]
    b_s = e / s
    reach = np.maximum(np.abs(lo), np.abs(hi))
    size = max(1.0, float(np.max(np.abs(b_s), initial=0.0)), float(np.max(np.abs(e_s) @ reach, initial=0.0)))
    sigma_min = _least_widening(e_s, b_s, lo, hi)
    h2 = 2.0 * h
    if sigma_min <= FEASIBILITY_TOL * size:
        b_hard = b_s + sigma_min if sigma_min > 0.0 else b_s
        try:
            u = _solve_qp(h2, g, lo, hi, e_s, b_hard, solver)
        except RuntimeError:
            # on the edge of feasibility a solver's own tolerance may still call the set empty:
            # widen once more by the feasibility tolerance itself
            b_hard = b_hard + FEASIBILITY_TOL * size
            u = _solve_qp(h2, g, lo, hi, e_s, b_hard, solver)
        _check_kkt(h2, g, lo, hi, e_s, b_hard, u, "hard")
        return np.clip(u, lo, hi), 0.0
    # The soft problem in z = (U, c sigma): the slack is scaled so that its curvature 2 rho / c^2
    # is the largest of 2H (a large weight, as the auto one, otherwise makes qpOASES fail its
    # first homotopy step), and bounded above by a widening that meets every row (any larger one
    # only costs more).
    c = math.sqrt(2.0 * rho / float(np.max(np.diag(h2))))
    q2 = np.zeros((m + 1, m + 1))
    q2[:m, :m] = h2
    q2[m, m] = 2.0 * rho / (c * c)
    q = np.append(g, weight / c)
    a_soft = np.hstack([e_s, -np.full((r, 1), 1.0 / c)])
    enough = float(np.max(np.abs(e_s) @ reach - b_s)) + 1.0
    z_lo = np.append(lo, 0.0)
    cap = c * max(enough, 2.0 * sigma_min)
    z_hi = np.append(hi, cap)
    z = _solve_qp(q2, q, z_lo, z_hi, a_soft, b_s, solver)
    _check_kkt(q2, q, z_lo, z_hi, a_soft, b_s, z, "soft")
    if not z[m] < cap * (1.0 - 1e-9):  # cannot happen at an optimum (see above)
        raise RuntimeError(f"soft QP reference: the slack {z[m] / c:.6g} reached its cap {cap / c:.6g}")
    sigma = float(z[m]) / c
    if not sigma >= sigma_min * (1.0 - 1e-6) - FEASIBILITY_TOL * size:
        raise RuntimeError(
            f"soft QP reference: slack {sigma:.6g} below the least widening {sigma_min:.6g} of the LP"
        )
    return np.clip(z[:m], lo, hi), max(sigma, sigma_min)


def _least_widening(e_s: np.ndarray, b_s: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> float:
    """``min sigma`` s.t. ``lo <= U <= hi``, ``sigma >= 0``, ``E_s U - sigma <= b_s`` (an LP)."""
    r, m = e_s.shape
    if r == 0:
        return 0.0
    from scipy.optimize import linprog

    c = np.zeros(m + 1)
    c[m] = 1.0
    res = linprog(
        c,
        A_ub=np.hstack([e_s, -np.ones((r, 1))]),
        b_ub=b_s,
        bounds=[*zip(lo, hi, strict=True), (0.0, None)],
        method="highs-ds",
        options={"primal_feasibility_tolerance": 1e-10, "dual_feasibility_tolerance": 1e-10},
    )
    if res.status != 0:
        raise RuntimeError(f"soft QP reference: feasibility LP failed ({res.message})")
    return max(0.0, float(res.x[m]))


def _solve_qp(
    q2: np.ndarray,
    q: np.ndarray,
    lo: np.ndarray,
    hi: np.ndarray,
    a: np.ndarray,
    b: np.ndarray,
    solver: str,
) -> np.ndarray:
    """``argmin 1/2 z' Q2 z + q' z`` s.t. ``lo <= z <= hi``, ``A z <= b`` (a feasible problem)."""
    n = q.size
    if solver == "daqp":
        import daqp

        big = 1e30  # DAQP's "no bound"
        upper = np.concatenate([np.minimum(hi, big), b])
        lower = np.concatenate([np.maximum(lo, -big), np.full(b.size, -big)])
        x, _, flag, _ = daqp.solve(
            np.ascontiguousarray(q2),
            np.ascontiguousarray(q),
            np.ascontiguousarray(a),
            upper,
            lower,
            np.zeros(n + b.size, dtype=np.int32),
            primal_tol=1e-12,
        )
        if flag != 1:
            raise RuntimeError(f"soft QP reference: DAQP failed (exit flag {flag})")
        return np.asarray(x, float)
    import casadi

    # the objective scaled to entries of order one (the same minimiser): qpOASES's homotopy can
    # fail to start ("initial QP infeasible") on testbed-sized data (G up to 1e6)
    f = 1.0 / max(1.0, float(np.max(np.abs(q2))), float(np.max(np.abs(q))))
    q2, q = q2 * f, q * f
    qp = casadi.conic(
        "soft",
        "qpoases",
        {"h": casadi.Sparsity.dense(n, n), "a": casadi.Sparsity.dense(b.size, n)},
        {
            "printLevel": "none",
            "terminationTolerance": 1e-14,
            "nWSR": 100 * (n + b.size),
            "error_on_fail": False,
        },
    )
    out = qp(
        h=casadi.DM(q2),
        g=casadi.DM(q),
        a=casadi.DM(a),
        lba=casadi.DM(np.full(b.size, -np.inf)),
        uba=casadi.DM(b),
        lbx=casadi.DM(lo),
        ubx=casadi.DM(hi),
    )
    stats = qp.stats()
    if not stats.get("success", False):
        raise RuntimeError(f"soft QP reference: qpOASES failed ({stats.get('return_status')})")
    return np.asarray(out["x"], float).ravel()


def _check_kkt(
    q2: np.ndarray,
    q: np.ndarray,
    lo: np.ndarray,
    hi: np.ndarray,
    a: np.ndarray,
    b: np.ndarray,
    z: np.ndarray,
    what: str,
) -> None:
    """Raise ``RuntimeError`` unless ``z`` is optimal for ``min 1/2 z' Q2 z + q' z`` s.t.
    ``lo <= z <= hi``, ``A z <= b``, up to rounding.

    The multipliers are our own, not the solver's: the constraints within ``1e-8`` (relative)
    of their bound count as active, and a non-negative least-squares fit of ``-(Q2 z + q)`` by
    their outward normals must leave a residual below ``1e-7`` of the gradient's size, component by
    component.
    """
    from scipy.optimize import nnls

    n = z.size
    finite_lo = np.where(np.isfinite(lo), lo, 0.0)
    finite_hi = np.where(np.isfinite(hi), hi, 0.0)  # the slack has no upper bound
    bscale = np.maximum(1.0, np.maximum(np.abs(finite_lo), np.abs(finite_hi)))
    rscale = np.maximum(1.0, np.abs(a) @ np.abs(z) + np.abs(b))
    slack = b - a @ z
    feasible = (
        np.all(z >= lo - 1e-9 * bscale)
        and np.all(z <= hi + 1e-9 * bscale)
        and np.all(slack >= -1e-9 * rscale)
    )
    if not feasible:
        raise RuntimeError(f"soft QP reference: KKT conditions not met ({what} problem: infeasible answer)")
    grad = q2 @ z + q
    normals = [np.eye(n)[j] for j in np.flatnonzero(z >= hi - 1e-8 * bscale)]
    normals += [-np.eye(n)[j] for j in np.flatnonzero(z <= lo + 1e-8 * bscale)]
    normals += [a[i] for i in np.flatnonzero(slack <= 1e-8 * rscale)]
    # each component of the gradient against its own size (the slack's, with a large weight, is
    # many orders above the moves')
    gsize = np.maximum(1.0, np.maximum(np.abs(q), np.abs(q2) @ np.abs(z)))
    if normals:
        lam, _ = nnls(np.array(normals).T / gsize[:, None], -grad / gsize)
        residual = float(np.max(np.abs(grad + np.array(normals).T @ lam) / gsize))
    else:
        residual = float(np.max(np.abs(grad) / gsize))
    if not residual <= 1e-7:
        raise RuntimeError(
            f"soft QP reference: KKT conditions not met ({what} problem: stationarity residual "
            f"{residual:.3g} of the gradient's size)"
        )

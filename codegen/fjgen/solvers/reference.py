"""The exact reference: box-constrained QPs solved in double precision and KKT-checked, for the
offline analysis, the explicit law's partition, the report and the tests."""

from __future__ import annotations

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

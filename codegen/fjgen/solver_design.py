"""Stage 4: offline design of the fixed-budget box-QP solver, and its numpy twin.

The generated C runs the accelerated projected gradient method (Nesterov's constant-momentum
scheme for strongly convex problems) on ``min U' H U + G' U`` over a box, for a fixed number of
iterations, after an exact fast path: when the unconstrained optimum lies inside the box it *is*
the solution (SPEC section 5). This module computes the solver's constants (step size, momentum,
iteration matrix, warm-start shift), solves the box QP exactly (:func:`solve_box_qp`) and
measures what the iteration budget buys (:func:`first_move_accuracy`) with the numpy twin of the
C code (:mod:`fjgen.twin`).
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from . import twin


@dataclass(frozen=True)
class FgmParameters:
    """Constants of the projected fast gradient method on ``f(U) = U' H U + G' U``.

    ``L = lambda_max(2H)``, ``mu = lambda_min(2H)`` (SPEC section 6); step ``1/L``; momentum
    ``beta = (sqrt(L) - sqrt(mu)) / (sqrt(L) + sqrt(mu))``. The C update is
    ``z+ = clip(H_s y - G/L)`` with ``H_s = I - 2H/L``.
    """

    eigenvalues: np.ndarray  #: eigenvalues of H, ascending
    lipschitz: float  #: L
    strong_convexity: float  #: mu
    step_size: float  #: 1/L
    momentum: float  #: beta
    iteration_matrix: np.ndarray  #: H_s = I - 2H/L

    @property
    def condition_number(self) -> float:
        return float(self.eigenvalues[-1] / self.eigenvalues[0])

    @property
    def contraction_bound(self) -> float:
        """Per-iteration rate ``1 - sqrt(mu/L)`` of the accelerated method's function-value bound."""
        return 1.0 - float(np.sqrt(self.strong_convexity / self.lipschitz))


def fgm_parameters(h: np.ndarray) -> FgmParameters:
    """Step size and momentum from the spectrum of H (SPEC section 6)."""
    eig = np.linalg.eigvalsh(h)
    big = 2.0 * float(eig[-1])
    small = 2.0 * float(eig[0])
    beta = (np.sqrt(big) - np.sqrt(small)) / (np.sqrt(big) + np.sqrt(small))
    hs = np.eye(h.shape[0]) - (2.0 / big) * h
    return FgmParameters(eig, big, small, 1.0 / big, float(beta), 0.5 * (hs + hs.T))


def shift_matrix(blocking: tuple[int, ...], prediction_dt: float, control_period: float) -> np.ndarray:
    """Warm start: the previous move vector advanced by one control period.

    The previous solution is a piecewise-constant input over the horizon; shifted by the control
    period ``t_s`` (and held at its last value past the end) each new move takes the average of
    the shifted input over its own interval. With ``t_s = T`` and ``M = N`` this is the classic
    shift by one move. Returns ``S`` (M x M) with ``U_warm = S U_prev``.
    """
    edges = np.concatenate(([0.0], np.cumsum(blocking))) * prediction_dt
    m = len(blocking)
    s = np.zeros((m, m))
    for i in range(m):
        a, b = edges[i] + control_period, edges[i + 1] + control_period
        for j in range(m):
            lo, hi = edges[j], edges[j + 1]
            if j == m - 1:
                hi = max(hi, b)
            overlap = min(b, hi) - max(a, lo)
            if overlap > 0.0:
                s[i, j] = overlap / (b - a)
    return s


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


@dataclass(frozen=True)
class AccuracyReport:
    """What the fixed budget buys: first-move error against the exact QP solution."""

    samples: int
    constrained_samples: int
    worst_first_move_error: float
    p95_first_move_error: float
    method: str


@dataclass(frozen=True)
class SolverTables:
    """Everything the C solver of one joint reads, already in the target precision.

    ``gx``, ``gr`` are the gradient maps, scaled by ``1/L`` for the fast gradient method (so the
    C code forms ``G/L`` directly) and unscaled for the active set; ``ux``, ``ur`` the
    unconstrained move maps of eq. (22); ``hs`` the iteration matrix ``I - 2H/L`` (fast gradient)
    or the QP Hessian ``2H`` (active set); ``shift`` the warm-start map. With ``natural`` (MNR)
    the C code forms ``e = x - x_d`` first and uses only ``gx`` and ``ux`` (``G_r = -G_x``),
    which keeps the float data path exact at ``x = x_d``.
    """

    gx: np.ndarray  #: (M, 2)
    gr: np.ndarray  #: (M, 2)
    ux: np.ndarray  #: (M, 2)
    ur: np.ndarray  #: (M, 2)
    hs: np.ndarray  #: (M, M)
    shift: np.ndarray  #: (M, M)
    beta: np.floating
    natural: bool
    iterations: int
    method: str = "fast_gradient"  #: or "active_set"
    hinv: np.ndarray | None = None  #: (M, M) (2H)^-1, active set only
    tol: np.floating | None = None  #: active set: bound violation treated as zero [Nm]
    selection: int = 1  #: active set: add the largest violation (0) or the largest dual gain (1)
    hinv1: np.ndarray | None = None  #: active set: (M, M, M), block k the inverse with move k bound
    refine: bool = True  #: active set: refine the free moves once from the gradient at the end

    @property
    def scratch_len(self) -> int:
        """Reals of scratch the C solve needs (FJ_SCRATCH_LEN / FJ_SCRATCH_LEN_AS)."""
        m = self.hs.shape[0]
        return 4 * m if self.method == "fast_gradient" else 8 * m + m * m

    @property
    def dtype(self) -> np.dtype:
        return self.hs.dtype


def make_tables(
    params: FgmParameters,
    g_x: np.ndarray,
    g_r: np.ndarray,
    u_x: np.ndarray,
    u_r: np.ndarray,
    shift: np.ndarray,
    natural: bool,
    iterations: int,
    dtype: type,
    method: str = "fast_gradient",
    h: np.ndarray | None = None,
    torque_span: float = 1.0,
    selection: int = 1,
    first_table: bool = False,
    refine: bool = True,
) -> SolverTables:
    """Cast the solver data to the target precision (the values the C tables hold).

    For the active set, ``h`` gives ``(2H)^-1`` and ``torque_span`` (the largest motor torque)
    scales the violation tolerance: 64 units in the last place of the torque range.
    ``first_table`` adds the inverses after the first change (:func:`first_change_inverses`).
    """
    dt = np.dtype(dtype)
    hinv = tol = hinv1 = None
    gscale = 1.0 / params.lipschitz
    hs = params.iteration_matrix
    if method == "active_set":
        assert h is not None
        hinv = np.linalg.inv(2.0 * h)
        hinv = (0.5 * (hinv + hinv.T)).astype(dt)
        tol = dt.type(64 * np.finfo(dt).eps * torque_span)
        gscale = 1.0
        hs = 2.0 * h
        if first_table:
            hinv1 = first_change_inverses(h).astype(dt)
    return SolverTables(
        gx=(g_x * gscale).astype(dt),
        gr=(g_r * gscale).astype(dt),
        ux=u_x.astype(dt),
        ur=u_r.astype(dt),
        hs=hs.astype(dt),
        shift=shift.astype(dt),
        beta=dt.type(params.momentum),
        natural=natural,
        iterations=iterations,
        method=method,
        hinv=hinv,
        tol=tol,
        selection=selection,
        hinv1=hinv1,
        refine=refine if method == "active_set" else True,
    )


def first_change_inverses(h: np.ndarray) -> np.ndarray:
    """Block k: the inverse of 2H without row and column k (free moves in their order, padded
    with zeros to M x M), the matrix the first change of the active set leaves when move k goes
    to its bound. Computed in double by direct inversion, so the first change adds no rounding."""
    a = 2.0 * h
    m = a.shape[0]
    out = np.zeros((m, m, m))
    for k in range(m):
        keep = [i for i in range(m) if i != k]
        inv = np.linalg.inv(a[np.ix_(keep, keep)])
        out[k, : m - 1, : m - 1] = 0.5 * (inv + inv.T)
    return out


def random_qps(
    tau_m_min: float, tau_m_max: float, natural_w2: float, samples: int, seed: int, spread: float = 1.5
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Random QP data ``(x, x_d, a_q_hat)``, shapes (k, 2), (k, 2), (k,): ``tau, tau_d`` uniform
    in ``spread`` times the motor range, ``tau', tau_d'`` the same times ``sqrt(K/B)``,
    ``a_q_hat`` in 0.3 times the range. Interior (fast path) and saturated instances both occur."""
    rng = np.random.default_rng(seed)
    span = max(abs(tau_m_min), abs(tau_m_max))
    scale = np.array([spread * span, spread * span * np.sqrt(natural_w2)])
    x = rng.uniform(-1.0, 1.0, (samples, 2)) * scale
    xd = rng.uniform(-1.0, 1.0, (samples, 2)) * scale
    a = rng.uniform(-0.3, 0.3, samples) * span
    return x, xd, a


def first_move_accuracy(
    h: np.ndarray,
    g_x: np.ndarray,
    g_r: np.ndarray,
    tables: SolverTables,
    tau_m_min: float,
    tau_m_max: float,
    natural_w2: float,
    samples: int = 400,
    seed: int = 1,
) -> AccuracyReport:
    """Worst first-move error of the cold-started fixed-budget solver over random QP instances.

    Instances draw ``tau, tau_d`` uniformly in 1.5x the motor range, ``tau', tau_d'`` in the same
    range times the natural frequency ``sqrt(K/B)``, and ``a_q_hat`` in 0.3x the range, so both
    interior (fast path, exact) and saturated instances occur. The solver is the twin of the C
    code in the target precision, data path included; the reference is :func:`solve_box_qp` on
    the double-precision QP.

    """
    x, xd, a = random_qps(tau_m_min, tau_m_max, natural_w2, samples, seed)
    lo = tau_m_min + a
    hi = tau_m_max + a
    m = h.shape[0]
    approx, used = twin.solve(tables, x.T, xd.T, lo, hi, np.zeros((m, samples)))
    g = x @ g_x.T + xd @ g_r.T
    errors = np.zeros(samples)
    constrained = np.flatnonzero(used > 0)
    for k in constrained:
        exact = solve_box_qp(h, g[k], np.full(m, lo[k]), np.full(m, hi[k]))
        errors[k] = abs(float(approx[0, k]) - exact[0])
    return AccuracyReport(
        samples=samples,
        constrained_samples=int(constrained.size),
        worst_first_move_error=float(errors.max()),
        p95_first_move_error=float(np.percentile(errors[constrained], 95)) if constrained.size else 0.0,
        method=(
            f"{samples} random QPs (seed {seed}): tau, tau_d uniform in +-1.5 max|tau_m|, their "
            f"derivatives scaled by sqrt(K/B), a_q_hat in +-0.3 max|tau_m|; cold start; "
            f"{tables.dtype.name} twin of the C solver against the exact box-QP solution "
            "(dual active set, KKT-checked)"
        ),
    )


def multiply_adds(
    moves: int, iterations: int, natural: bool, warm_start: bool, method: str = "fast_gradient"
) -> dict[str, int]:
    """Multiply-adds of one joint's tick in the C runtime, by path (counts of the loops; for the
    active set an upper bound per change, with every move active).

    ``fast``: the tick when the unconstrained optimum is inside the bounds; ``worst``: a tick with
    an active bound that uses the whole budget.
    """
    affine = (2 if natural else 4) * moves
    if method == "active_set":
        # a change: multiplier rates |A||F|, the step |F|, then a downdate (|F|-1)^2 or a
        # bordering 2|F|^2 + |F|; at most 2 m^2 + 2 m. Then the gradient and one refinement, 2 m^2.
        per_iteration = 2 * moves * moves + 2 * moves
        fast = affine
        worst = 2 * fast + 2 * moves * moves + iterations * per_iteration
        return {"fast": fast, "per_iteration": per_iteration, "worst": worst}
    shift = moves * moves if warm_start else 0
    per_iteration = moves * moves + moves
    fast = shift + affine
    return {"fast": fast, "per_iteration": per_iteration, "worst": fast + affine + iterations * per_iteration}


#: Worst-case first-move error the generator aims for, by precision [Nm] (issue: solver accuracy).
ACCURACY_TARGET = {"float": 1e-2, "double": 1e-4}

# Cortex-M4F instruction estimates of the runtime's pieces (arm-none-eabi-gcc -O2, calibrated on
# QEMU -icount counts of the generated code; BENCHMARKS.md compares them with measurements).
_M4_STEP = 1250  # a constrained tick outside the solver: checks, both affine maps, clamp
_M4_FGM_ITER = (9, 14)  # per multiply-add, per move
_M4_DAS = {"select": 19, "row": 19, "elem": 11, "change": 125, "vector": 8}


def das_change_cost(kind: str, nf: int, na: int, selection: int) -> int:
    """Estimated Cortex-M4F instructions of one active-set change with ``nf`` free and ``na``
    active moves before it (the loops of ``fj_box_das``)."""
    c = _M4_DAS
    cost = c["change"] + c["vector"] * (nf + na) + na * (c["row"] + c["elem"] * nf)
    if kind == "add":
        cost += (c["select"] + (4 if selection else 0)) * nf
        cost += (nf - 1) * c["row"] + c["elem"] * (nf * (nf - 1)) // 2
    else:
        cost += nf * c["row"] + c["elem"] * (nf * nf + (nf * (nf + 1)) // 2)
    return cost


def das_tick_cost(
    trace: list[tuple[str, int, int]],
    moves: int,
    selection: int,
    first_table: bool = False,
    refine: bool = True,
) -> int:
    """Estimated instructions of a constrained tick whose changes are ``trace``, with the final
    refinement on the remaining free set (``refine``); ``first_table``: the first change reads
    its inverse from the table instead of downdating."""
    nf = trace[-1][1] - (1 if trace[-1][0] == "add" else -1) if trace else moves
    cost = _M4_STEP + sum(das_change_cost(k, f, a, selection) for k, f, a in trace)
    if refine:
        cost += nf * (_M4_DAS["row"] + _M4_DAS["elem"] * moves) + nf * (_M4_DAS["row"] + _M4_DAS["elem"] * nf)
    if first_table and trace and trace[0][0] == "add":
        f0 = trace[0][1]
        cost -= (f0 - 1) * _M4_DAS["row"] + _M4_DAS["elem"] * (f0 * (f0 - 1)) // 2
    return cost


def das_bound(moves: int, budget: int, selection: int) -> int:
    """Instructions a constrained tick cannot exceed at ``budget`` changes (each change at its
    most expensive split of the moves into free and active)."""
    worst = max(
        das_change_cost(kind, nf, moves - nf, selection)
        for kind in ("add", "drop")
        for nf in range(1, moves + 1)
    )
    refine = moves * (2 * _M4_DAS["row"] + 2 * _M4_DAS["elem"] * moves)
    return _M4_STEP + budget * worst + refine


def fgm_tick_cost(moves: int, iterations: int) -> int:
    """Estimated instructions of a constrained fast-gradient tick."""
    return _M4_STEP + iterations * (_M4_FGM_ITER[0] * moves * moves + _M4_FGM_ITER[1] * moves)


@dataclass(frozen=True)
class SolverChoice:
    """The solver kind and budget of one joint, and the offline search behind them."""

    method: str  #: "fast_gradient" or "active_set"
    iterations: int  #: the budget (iterations or active-set changes)
    selection: int  #: active set: 0 largest violation, 1 largest dual gain
    chosen_by: str  #: "config" (given) or "analysis"
    worst_changes: int  #: active set: most changes any analysed instance needed (0 for FGM)
    worst_tick_estimate: int  #: estimated M4 instructions of the costliest analysed tick
    bound_estimate: int  #: estimated M4 instructions no tick exceeds at the budget
    searched: str  #: how the instances were drawn
    notes: tuple[str, ...] = ()  #: the options weighed, one line each


def _analysis_set(tau_m_min: float, tau_m_max: float, w2: float) -> tuple[np.ndarray, ...]:
    """The generator's instances: 400 as :func:`first_move_accuracy` draws them, 200 with four
    times the spread (deep saturation, huge unconstrained moves)."""
    x1, xd1, a1 = random_qps(tau_m_min, tau_m_max, w2, 400, 1)
    x2, xd2, a2 = random_qps(tau_m_min, tau_m_max, w2, 200, 2, spread=6.0)
    return np.vstack([x1, x2]), np.vstack([xd1, xd2]), np.concatenate([a1, a2])


ANALYSIS_SET = (
    "400 random QPs as for the accuracy figure plus 200 with 6x the spread (seeds 1, 2); "
    "cold start, twin of the C solver in the target precision"
)


def das_survey(
    tables: SolverTables, tau_m_min: float, tau_m_max: float, w2: float, cap: int
) -> tuple[int, int, int]:
    """Run the active-set twin with budget ``cap`` on the analysis set: (most changes, costliest
    tick estimate, instances that hit the cap)."""
    x, xd, a = _analysis_set(tau_m_min, tau_m_max, w2)
    dt = tables.dtype
    xt, xdt = x.astype(dt), xd.astype(dt)
    lo = dt.type(tau_m_min) + a.astype(dt)
    hi = dt.type(tau_m_max) + a.astype(dt)
    unc = twin.affine(tables.ux, tables.ur, xt.T, xdt.T, tables.natural)
    g = twin.affine(tables.gx, tables.gr, xt.T, xdt.T, tables.natural)
    inside = np.all((unc >= lo) & (unc <= hi), axis=0)
    capped = replace(tables, iterations=cap)
    most = worst = hits = 0
    m = tables.hs.shape[0]
    for k in np.flatnonzero(~inside):
        trace: list[tuple[str, int, int]] = []
        _, changes = twin.box_das(capped, lo[k], hi[k], unc[:, k], g[:, k], trace)
        most = max(most, changes)
        hits += changes >= cap
        cost = das_tick_cost(trace, m, tables.selection, tables.hinv1 is not None, tables.refine)
        worst = max(worst, cost)
    return most, worst, hits

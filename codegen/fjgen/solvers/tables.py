"""What the C runtime reads for each solver kind: the constants of the fast gradient method, the
warm-start shift, the active set's inverses, cast to the target precision in :class:`SolverTables`.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Any

import numpy as np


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
    # the explicit law (method "explicit"); the active-set fields above then serve only solve_qp
    xp_planes: np.ndarray | None = None  #: (planes, d + 1): plane k is xp_planes[k, :d] . theta <= [k, d]
    xp_nodes: np.ndarray | None = None  #: (nodes, 3) int: plane, child if true, child if false
    xp_laws: np.ndarray | None = None  #: (laws, d + 1): v_0 = xp_laws[l, :d] . theta + xp_laws[l, d]
    xp_root: int = 0  #: first node, or -(law + 1) when one law covers everything
    xp_depth: int = 0  #: most comparisons on any path (the loop bound of the C walk)
    xp_free_law: int = -1  #: the law of the unconstrained region (status UNCONSTRAINED), -1: none
    xp_limits: tuple[Any, Any] | None = None  #: (tau_m_min, tau_m_max) in the target precision
    xp_half: np.ndarray | None = None  #: (d,): theta with xp_half . theta > 0 is mirrored first

    @property
    def scratch_len(self) -> int:
        """Reals of scratch the C solve needs (FJ_SCRATCH_LEN / FJ_SCRATCH_LEN_AS)."""
        m = self.hs.shape[0]
        return 4 * m if self.method == "fast_gradient" else 8 * m + m * m

    @property
    def xp_dim(self) -> int:
        """Length d of the explicit law's parameter theta (0 without the law)."""
        return 0 if self.xp_planes is None else int(self.xp_planes.shape[1] - 1)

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


def explicit_tables(
    das: SolverTables, tree: Any, laws: np.ndarray, free_law: int, tau_m_min: float, tau_m_max: float
) -> SolverTables:
    """The active-set tables ``das`` (for solve_qp's other bounds) with the explicit law added:
    only the planes and laws the tree uses, renumbered, in the target precision."""
    dt = das.dtype
    used_laws = sorted(
        {int(-c - 1) for c in tree.children.reshape(-1) if c < 0}
        | ({int(-tree.root - 1)} if tree.root < 0 else set())
    )
    law_index = {old: new for new, old in enumerate(used_laws)}
    planes: list[tuple[float, ...]] = []
    plane_index: dict[tuple[float, ...], int] = {}
    nodes = np.zeros((len(tree.nodes), 3), dtype=np.int64)

    def child(c: int) -> int:
        return int(c) if c >= 0 else -(law_index[int(-c - 1)] + 1)

    for k, row in enumerate(tree.nodes):
        key = tuple(float(v) for v in row.astype(dt))
        if key not in plane_index:
            plane_index[key] = len(planes)
            planes.append(key)
        nodes[k] = (plane_index[key], child(tree.children[k, 0]), child(tree.children[k, 1]))
    d = laws.shape[1] - 1
    return replace(
        das,
        method="explicit",
        xp_planes=np.array(planes, dtype=dt).reshape(-1, d + 1),
        xp_nodes=nodes,
        xp_laws=laws[used_laws].astype(dt),
        xp_root=child(tree.root),
        xp_depth=int(tree.depth_max),
        xp_free_law=law_index.get(free_law, -1),
        xp_limits=(dt.type(tau_m_min), dt.type(tau_m_max)),
        xp_half=None if tree.half is None else np.asarray(tree.half, dtype=dt),
    )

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
    #: (planes, d): plane k is xp_planes[k] . theta <= 0 (k < xp_zero_planes) or <= 1
    xp_planes: np.ndarray | None = None
    #: (nodes * xp_node_words,) uint32: node k is the word w = plane << 2 b | child if true << b |
    #: child if false, b = xp_child_bits; with two words per node w is 64 bits, high word first
    xp_nodes: np.ndarray | None = None
    xp_node_words: int = 1  #: 32-bit words per node: 1, or 2 where plane and codes need more bits
    #: (gradients, d): the distinct law gradients; law l is v_0 = xp_grads[xp_law_grad[l]] . theta
    #: + xp_offsets[l] (a gradient depends on the free moves only, an offset also on the active bounds)
    xp_grads: np.ndarray | None = None
    xp_offsets: np.ndarray | None = None  #: (laws,): the offset k_0 of each law
    #: (laws * xp_grad_bytes,) uint8: the index of each law's gradient, one byte, or two (low byte first)
    xp_law_grad: np.ndarray | None = None
    xp_grad_bytes: int = 1  #: bytes of one gradient index in xp_law_grad (1 or 2)
    #: code of the first node; a code c >= len(xp_nodes) is the leaf of law c - len(xp_nodes)
    xp_root: int = 0
    #: planes [0, xp_zero_planes) pass through the origin (threshold 0), the others have threshold 1
    xp_zero_planes: int = 0
    xp_child_bits: int = 1  #: width b of a child code in a node word
    xp_depth: int = 0  #: most comparisons on any path (the loop bound of the C walk)
    xp_free_law: int = -1  #: the law of the unconstrained region (status UNCONSTRAINED), -1: none
    #: laws [xp_relaxed_law, laws) are the relaxation's (state rows; status STATE_BOUND_RELAXED)
    xp_relaxed_law: int = 0
    xp_limits: tuple[Any, Any] | None = None  #: (tau_m_min, tau_m_max) in the target precision
    xp_half: np.ndarray | None = None  #: (d,): theta with xp_half . theta > 0 is mirrored first
    # state rows (SPEC section 11; active set only): row k bounds the prediction sc_rows[k] . U +
    # sc_data[k, :2] . x to [sc_data[k, 2], sc_data[k, 3]], all divided by the row's norm
    sc_rows: np.ndarray | None = None  #: (rows, M), unit norm
    #: (rows, 7): fx (2), lo, hi, scale of the slack, n' A^-1 n in phase 1 and in phase 2
    sc_data: np.ndarray | None = None
    sc_weight: Any = 0.0  #: weight w of the shared slack sigma
    sc_rho2: Any = 1.0  #: 2 rho, the Hessian entry of sigma
    sc_inv_rho2: Any = 1.0  #: 1 / (2 rho)
    sc_rtol: Any = 0.0  #: H n . n below sc_rtol n' A^-1 n counts as zero (a dependent row)
    #: offset-free joint (SPEC section 12): the moves are ``U~ = U - tau_d 1``, the step's shift
    #: ``c - tau_d``; ``gr``/``ur`` (MCR) already hold the maps in those coordinates
    offset_free: bool = False
    #: offset-free state rows: (rows,) the tau_d coefficient of each normalised prediction,
    #: ``(F_u P 1)_j`` over the row's norm (None otherwise)
    sc_td: np.ndarray | None = None

    @property
    def scratch_len(self) -> int:
        """Reals of scratch the C solve needs, what :attr:`scratch_macro` of fj_mpc.h gives.

        Fast gradient ``4 M``; box active set (also the explicit law's solve_qp) ``4 M + M^2 + 4 M``
        (minv, uf, w, y, lam); with ``s`` state rows ``4 M + 3 (M+1)^2 + 8 (M+1) + 2 M + 1 + 2 s``
        (Minv, W, S^-1; xs, z, q, nv, rr, rb, lb, lr; one flag per constraint), the carve of
        fj_state_das.
        """
        m = self.hs.shape[0]
        if self.sc_count:
            return 4 * m + 3 * (m + 1) ** 2 + 8 * (m + 1) + 2 * m + 1 + 2 * self.sc_count
        return 4 * m if self.method == "fast_gradient" else 8 * m + m * m

    @property
    def scratch_macro(self) -> str:
        """The runtime macro (fj_mpc.h) that sizes this joint's scratch, with its arguments."""
        m = self.hs.shape[0]
        if self.sc_count:
            return f"FJ_SCRATCH_LEN_SC({m}, {self.sc_count})"
        return f"FJ_SCRATCH_LEN({m})" if self.method == "fast_gradient" else f"FJ_SCRATCH_LEN_AS({m})"

    @property
    def sc_count(self) -> int:
        """Number of state rows (0: none)."""
        return 0 if self.sc_rows is None else int(self.sc_rows.shape[0])

    @property
    def xp_dim(self) -> int:
        """Length d of the explicit law's parameter theta (0 without the law)."""
        return 0 if self.xp_planes is None else int(self.xp_planes.shape[1])

    @property
    def xp_node_count(self) -> int:
        """Number of nodes of the explicit law's tree (0 without the law)."""
        return 0 if self.xp_nodes is None else len(self.xp_nodes) // self.xp_node_words

    def xp_node(self, node: int) -> int:
        """The word of node ``node`` (64 bits with two words per node), as the C walk reads it."""
        assert self.xp_nodes is not None
        w = self.xp_node_words
        return sum(int(self.xp_nodes[node * w + i]) << (32 * (w - 1 - i)) for i in range(w))

    @property
    def xp_law_count(self) -> int:
        """Number of first-move laws of the explicit law (0 without the law)."""
        return 0 if self.xp_offsets is None else int(self.xp_offsets.shape[0])

    def xp_law(self, law: int) -> tuple[np.ndarray, Any]:
        """Gradient (d,) and offset of law ``law``, as the C walk reads them."""
        assert self.xp_grads is not None and self.xp_offsets is not None and self.xp_law_grad is not None
        w = self.xp_grad_bytes
        g = sum(int(self.xp_law_grad[law * w + i]) << (8 * i) for i in range(w))
        return self.xp_grads[g], self.xp_offsets[law]

    @property
    def dtype(self) -> np.dtype:
        return self.hs.dtype


def law_gradients(laws: np.ndarray) -> tuple[np.ndarray, np.ndarray, int]:
    """The laws ``v_0 = k . theta + k_0`` (rows ``(k, k_0)``, already in the target precision) with
    each distinct gradient ``k`` stored once: returns the gradients (in order of first use), the
    index bytes of each law's gradient (``uint8``; two bytes per law, low byte first, past 256
    gradients) and the bytes per index. Gradients are merged only where they are equal bit for bit,
    so every law keeps exactly the coefficients it had. The law of the active set ``A`` is
    ``V_F = -(2 H_FF)^-1 (F_F theta + 2 H_FA b_A)`` (SPEC section 10): its gradient depends on the
    free set only, its offset on the active bounds, so the laws of one free set share it."""
    d = laws.shape[1] - 1
    grads: list[np.ndarray] = []
    seen: dict[bytes, int] = {}
    index = np.zeros(len(laws), dtype=np.int64)
    for i, row in enumerate(laws):
        key = np.ascontiguousarray(row[:d]).tobytes()
        if key not in seen:
            seen[key] = len(grads)
            grads.append(row[:d])
        index[i] = seen[key]
    if len(grads) > 1 << 16:
        raise ValueError(f"explicit law: {len(grads)} distinct law gradients do not fit a 16-bit index")
    width = 1 if len(grads) <= 1 << 8 else 2
    idx_bytes = np.zeros(len(laws) * width, dtype=np.uint8)
    for i in range(width):
        idx_bytes[i::width] = (index >> (8 * i)) & 0xFF
    return np.array(grads, dtype=laws.dtype).reshape(-1, d), idx_bytes, width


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
    offset_free: bool = False,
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
        offset_free=offset_free,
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


#: Bits of a node of the explicit law's tree in its compact format, one 32-bit word; a tree whose
#: plane index and two child codes need more takes two words per node. (Tests lower it to run the
#: two-word format on a small tree.)
NODE_WORD_BITS = 32


def explicit_tables(
    das: SolverTables,
    tree: Any,
    laws: np.ndarray,
    free_law: int,
    tau_m_min: float,
    tau_m_max: float,
    relaxed_law: int | None = None,
) -> SolverTables:
    """The active-set tables ``das`` (for solve_qp's other bounds) with the explicit law added:
    only the planes and laws the tree uses, renumbered, in the target precision.

    Each plane a . theta <= b is stored as d reals: a / b against the threshold 1 (the children
    swapped where b < 0, since dividing by b flips the comparison), or, where b = 0, a / max|a|
    against 0; planes of threshold 0 come first. A node is one 32-bit word: its plane above two
    child codes of ``b`` bits each; a code below the node count is a node, the others leaves.
    Where plane and codes need more than :data:`NODE_WORD_BITS` bits the word has 64, stored as
    two 32-bit words (at least 2^20 nodes and laws with up to 2^24 planes).
    Each law is its offset and the index of its gradient, the distinct gradients stored once
    (:func:`law_gradients`).
    ``relaxed_law``: laws from this index on are the relaxation's (state rows); they keep their
    place after the others in the renumbering."""
    dt = das.dtype
    used_laws = sorted(
        {int(-c - 1) for c in tree.children.reshape(-1) if c < 0}
        | ({int(-tree.root - 1)} if tree.root < 0 else set())
    )
    law_index = {old: new for new, old in enumerate(used_laws)}
    n_nodes = len(tree.nodes)

    def child(c: int) -> int:
        return int(c) if c >= 0 else n_nodes + law_index[int(-c - 1)]

    keyed: list[tuple[int, tuple[float, ...]]] = []  # per node: (threshold, stored plane)
    swap = np.zeros(n_nodes, bool)
    for k, row in enumerate(tree.nodes):
        a, b = row[:-1], float(row[-1])
        if b == 0.0:
            q, thr = a / np.abs(a).max(), 0
        else:
            q, thr, swap[k] = a / b, 1, b < 0.0
        keyed.append((thr, tuple(float(v) for v in q.astype(dt))))
    order = sorted(set(keyed))  # threshold 0 first, then 1; deterministic
    plane_index = {key: i for i, key in enumerate(order)}
    bits = max(1, int(n_nodes + len(used_laws) - 1).bit_length())
    pbits = max(1, int(len(order) - 1).bit_length())
    if pbits + 2 * bits > 2 * NODE_WORD_BITS:
        raise ValueError(
            f"explicit law: {len(order)} planes and {n_nodes + len(used_laws)} node codes "
            f"do not fit a {2 * NODE_WORD_BITS}-bit node"
        )
    per_node = 1 if pbits + 2 * bits <= NODE_WORD_BITS else 2
    words = np.zeros(n_nodes * per_node, dtype=np.uint32)
    for k in range(n_nodes):
        t, f = child(tree.children[k, 0]), child(tree.children[k, 1])
        if swap[k]:
            t, f = f, t
        word = (plane_index[keyed[k]] << (2 * bits)) | (t << bits) | f
        for i in range(per_node):  # the high word first
            words[k * per_node + i] = (word >> (32 * (per_node - 1 - i))) & 0xFFFFFFFF
    d = laws.shape[1] - 1
    cast = laws[used_laws].astype(dt)
    grads, grad_index, grad_bytes = law_gradients(cast)
    return replace(
        das,
        method="explicit",
        xp_planes=np.array([key[1] for key in order], dtype=dt).reshape(-1, d),
        xp_nodes=words,
        xp_node_words=per_node,
        xp_grads=grads,
        xp_offsets=cast[:, d].copy(),
        xp_law_grad=grad_index,
        xp_grad_bytes=grad_bytes,
        xp_root=child(tree.root),
        xp_zero_planes=sum(1 for key in order if key[0] == 0),
        xp_child_bits=bits,
        xp_depth=int(tree.depth_max),
        xp_free_law=law_index.get(free_law, -1),
        xp_relaxed_law=sum(1 for k in used_laws if relaxed_law is None or k < relaxed_law),
        xp_limits=(dt.type(tau_m_min), dt.type(tau_m_max)),
        xp_half=None if tree.half is None else np.asarray(tree.half, dtype=dt),
    )


#: Weight of the relaxation when ``weight: auto``: a slack of one full half-width costs this many
#: times the largest cost change one move across the whole input range can make.
AUTO_WEIGHT_FACTOR = 100.0
#: rho of the relaxation, relative to w: at sigma = 1 the quadratic term adds 0.1 % of w.
RHO_OF_WEIGHT = 1e-3


def state_row_tables(
    tables: SolverTables,
    f_x: np.ndarray,
    f_u: np.ndarray,
    p: np.ndarray,
    h: np.ndarray,
    tau: tuple[float, float] | None,
    tau_dot: tuple[float, float] | None,
    steps: tuple[int, ...],
    weight: float | None,
    input_span: float,
) -> SolverTables:
    """``tables`` (active set) with the state rows of SPEC section 11 added.

    One row per bounded quantity and step j (predicted tau is row 2 (j - 1) of ``F_x x + F_u P U``,
    tau' the next), divided by the norm of its move coefficients so every constraint normal has
    unit length. The slack's scale is the bound's half-width. For an offset-free joint
    (``tables.offset_free``) the moves are ``U~ = U - tau_d 1``, so each prediction gains
    ``tau_d (F_u P 1)_j``: ``sc_td`` holds that coefficient over the row's norm. ``weight`` None:
    AUTO_WEIGHT_FACTOR times lambda_max(2H) times the square of ``input_span`` (tau_m_max - tau_m_min).
    """
    dt = tables.dtype
    fup = f_u @ p
    a = 2.0 * h
    ainv = np.linalg.inv(a)
    if weight is None:
        weight = AUTO_WEIGHT_FACTOR * float(np.max(np.linalg.eigvalsh(a))) * input_span**2
    rho2 = 2.0 * RHO_OF_WEIGHT * weight
    rows, data, td = [], [], []
    for j in steps:
        for comp, bound in ((0, tau), (1, tau_dot)):
            if bound is None:
                continue
            r = 2 * (j - 1) + comp
            e = fup[r]
            nrm = float(np.linalg.norm(e))
            en = e / nrm
            half = 0.5 * (bound[1] - bound[0])
            q1 = float(en @ ainv @ en)
            scale = half / nrm
            rows.append(en)
            td.append(float(e.sum()) / nrm)
            data.append([f_x[r, 0] / nrm, f_x[r, 1] / nrm, bound[0] / nrm, bound[1] / nrm, scale, q1,
                         q1 + scale * scale / rho2])
    eps = float(np.finfo(dt).eps)
    return replace(
        tables,
        sc_rows=np.array(rows).astype(dt),
        sc_data=np.array(data).astype(dt),
        sc_td=np.array(td).astype(dt) if tables.offset_free else None,
        sc_weight=dt.type(weight),
        sc_rho2=dt.type(rho2),
        sc_inv_rho2=dt.type(1.0 / rho2),
        sc_rtol=dt.type(1e3 * eps),
    )

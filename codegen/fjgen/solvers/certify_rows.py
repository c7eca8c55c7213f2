"""The certificate of the state-row active set: the worst number of changes and the costliest tick
of ``fj_state_das`` over every input of the step, relaxation included, proven by symbolic
execution of the method as :mod:`fjgen.solvers.certify` does for the box (issue 22).

The parameter is the explicit law's with state rows
(:func:`fjgen.solvers.explicit_rows.problems`, SPEC sections 10 and 11): ``theta = (tau, tau',
tau_d[, tau_d'], c)``, in the shifted moves ``V = U - c 1`` a fixed box, a gradient ``G(theta)``
and row offsets ``f_k(theta)`` both linear in theta; the relaxation adds the slack sigma with
the cost ``w sigma + rho2 sigma^2 / 2`` and widens each row by sigma times its scale (SPEC
section 11). The shift changes no decision (every slack the C compares is the same in U and in
V). The method (:func:`fjgen.solvers.twin.state_das`, the bit-exact twin of fj_das_rows.inc) is
the dual method of Goldfarb and Idnani; with a given working set and a given history, the
iterate, the multipliers and every step length are affine in theta, and the direction, the
multipliers' rates, ``delta`` and the tests on them (``full``, a rate's sign, the singular
bordering) are constants of the working set. So each decision is a set of linear inequalities in
theta (``s_c`` a constraint's slack, affine; ``tol`` the C's tolerance):

- the check before phase 1 (``fj_sc_row_infeasible``): row k alone is out of reach of the box
  when ``hi_k - vmin_k < -tol`` or ``vmax_k - lo_k < -tol`` (vmin, vmax affine); the union of
  these half-spaces is split into the disjoint pieces "condition j holds, none before it" (all
  lead to phase 2), its complement is one piece (phase 1);
- pick a bound of a free variable (sigma >= 0 among them in phase 2): ``s_c < -tol`` and
  ``s_c <= s_c'`` for every other free bound; pick a row side (neither side of the row active):
  every free bound ``s_b >= -tol``, ``s_c < -tol`` and ``s_c <= s_c'`` for every other inactive
  row side; stop: every such slack ``>= -tol``. These are exact: a competitor above ``-tol`` is
  never the C's choice, and ``s_c < -tol`` makes ``s_c <= s_c'`` hold against it anyway;
- a step: with ``full`` (``k < |F|`` and ``delta > rtol qn``, constants) the full step
  ``-s_p / delta`` is at most every blocking ratio ``lambda_b / rate_b`` (rates > 0, constants),
  or blocker b has the smallest ratio (and below the full step); without ``full`` the smallest
  ratio gives way; with neither a full step nor a blocker the hard problem is infeasible and the
  relaxation starts from scratch (phase 2), with the changes so far kept.

Comparisons of ratios are linear because each ratio's denominator is a constant of the working
set (no comparison of two affine quotients occurs). Strict and non-strict inequalities are not
told apart (their difference, and the ties the C breaks by scan order, lie on sets of zero
volume); a piece is kept when it holds a ball of radius :data:`fjgen.solvers.certify.EPS`. The
working-set quantities are computed afresh in double by dense linear algebra (the C updates them
by rank one); a rate within :data:`_RATE_TOL` of zero, which exact arithmetic may have as 0 and
the C as a rounding residue, is not taken as blocking. The pieces are explored level by level
with the LPs of :class:`fjgen.solvers.certify._Explorer` (Chebyshev balls, batched); each leaf
has one trace of the twin's pieces of work, priced by :func:`fjgen.solvers.cost.state_tick_cost`.
The trace is that of an unbounded budget: at a budget of the certified worst count the C skips
at most the last, empty, scan, so the price is an upper bound of the tick at that budget (and of
a tick the fast path answers, priced as the empty search it stands for).

The relaxation starts from scratch: its decisions do not depend on what phase 1 did, only its
count and its trace add to phase 1's. So phase 1 (with the check) is explored over theta-space,
its leaves ending there ("hard") or handing over ("handoff"), and the relaxation once over all of
theta-space ("relaxed"); the worst count and the dearest tick of the tick that runs both are the
largest sums over the pairs (handoff, relaxed) whose regions meet, found by testing pairs in
decreasing sum (an LP each) until no untested sum exceeds the best met one, which is exact.
(Exploring the relaxation below each handoff region instead repeats its partition per region.)
An odd problem (``lo = -hi``, each row's bounds symmetric) is explored on ``phi_0 >= 0`` only,
every region recorded with its mirror image (the method at ``-phi`` takes the same trace with
upper and lower sides exchanged). Where HiGHS fails on LPs side by side they are solved in
halves, down to one alone (with presolve, the interior point method, and last within
``|phi_i| <= 1e12``); a failure beyond that stops the certificate (the budget stays sampled).
Work is counted in LPs and regions (:data:`MAX_LPS`, :data:`MAX_REGIONS`), never seconds, and
the certificate is not tried above :data:`MAX_CONSTRAINTS` constraints of the relaxation.
"""

from __future__ import annotations

import hashlib
import heapq
from collections.abc import Callable
from dataclasses import dataclass, field, replace

import numpy as np
import scipy.optimize

from . import certify as box
from . import explicit_rows as xr
from .cost import _M4_STEP, state_tick_cost
from .tables import SolverTables

#: The generator's work limits (the caller then keeps the sampled budget, labelled sampled).
#: Measured (seed 1; the testbed, 80 Nm on the first prediction step, N = 10, float): M = 1
#: needs 237 LPs (60 regions, at most 6 changes), M = 2 1,554 LPs (682 regions, 11 changes),
#: M = 3 48,613 LPs (15,230 regions, 18 changes, about 35 s of one core); M = 5 is not
#: complete after 296,000 LPs (57,606 regions found). The testbed with the bound on all ten
#: steps (M = 10, 10 rows) spends about 1 ms an LP and finds fewer than 100 regions in its first
#: 3,000. A larger limit (``max_lps``, ``max_constraints``) buys M = 3.
MAX_LPS = 3_000
MAX_REGIONS = 100_000
#: The certificate is not tried where the relaxation has more constraints (2 M + 1 + 2 rows)
#: than this: the smallest such testbed problem measured (M = 3, one row: 9) needs 43,789 LPs,
#: beyond :data:`MAX_LPS`, and the testbed with ten rows (41) would spend the limit, about 2.7 s
#: of a design, to find fewer than 100 regions.
MAX_CONSTRAINTS = 7
#: The last attempt at an LP HiGHS fails on bounds phi to this box (scaled units): a piece that
#: lies entirely beyond 1e12 natural scales (1e14 Nm for the testbed) is not looked for there.
_FAR = 1e12
#: A rate of a multiplier at most this times the largest rate of the step is taken as zero.
_RATE_TOL = 1e-12
#: More changes than this per variable and constraint counts as a failure of the certificate.
_MAX_DEPTH_PER_CONSTRAINT = 4
#: Pairs of regions tested side by side for a common ball.
_PAIR_BATCH = 200
_CHANGES = ("add_bound", "add_row", "drop_bound", "drop_row")


def changes_of(trace: tuple[tuple[str, int, int, int], ...]) -> int:
    """The changes (of ``fj_state_das``'s budget) of a trace: the additions and the drops."""
    return sum(1 for item in trace if item[0] in _CHANGES)


@dataclass(frozen=True)
class RowLeaf:
    """One sequence region ``a @ phi + b <= 0`` (unit rows), its trace as the twin logs it, its
    price and a point inside with margin EPS."""

    a: np.ndarray | None
    b: np.ndarray | None
    trace: tuple[tuple[str, int, int, int], ...]
    cost: int  #: estimated Cortex-M4F instructions of the tick (cost.state_tick_cost)
    point: np.ndarray
    #: "hard" (phase 1 ends), "handoff" (phase 1 finds the hard problem infeasible; the trace so far)
    #: or "relaxed" (phase 2, from its start)
    kind: str
    mirrored: bool = False  #: the mirror image (-phi) of a region found (an odd problem)

    @property
    def changes(self) -> int:
        return changes_of(self.trace)


@dataclass(frozen=True)
class RowCertificate:
    """Worst case of the state-row active set over every parameter (complete) or over the pieces
    found within the work limits (not complete)."""

    complete: bool
    hard_regions: int  #: regions of phase 1 that end there
    handoff_regions: int  #: regions of phase 1 (or of the check) after which the relaxation runs
    relaxed_regions: int  #: regions of the relaxation from its start (over all of theta-space)
    worst_changes: int  #: most changes of any region, both phases
    worst_tick: int  #: costliest tick of any region (model estimate, without the margin)
    witness: np.ndarray  #: theta at the Chebyshev centre of the costliest region
    witness_trace: tuple[tuple[str, int, int, int], ...]
    lps: int
    nodes: int  #: pieces examined
    names: tuple[str, ...]
    scale: np.ndarray = field(repr=False)
    lift: np.ndarray = field(repr=False)  #: (d, r): theta / scale = lift phi
    leaves: tuple[RowLeaf, ...] = field(default=(), repr=False)
    why: str = ""
    moves: int = 0  #: M
    rows: int = 0  #: state rows (bounded predictions)

    def theta(self, phi: np.ndarray) -> np.ndarray:
        """theta (rows) of points ``phi`` (rows)."""
        return (np.atleast_2d(phi) @ self.lift.T) * self.scale

    def phi(self, theta: np.ndarray) -> np.ndarray:
        """The reduced coordinates of ``theta`` (rows)."""
        return (np.atleast_2d(theta) / self.scale) @ self.lift

    def as_dict(self) -> dict[str, object]:
        """What report.json says of the certificate."""
        return {
            "complete": self.complete,
            "sequence_regions": self.regions,
            "hard_regions": self.hard_regions,
            "handoff_regions": self.handoff_regions,
            "relaxed_regions": self.relaxed_regions,
            "worst_changes": self.worst_changes,
            "m4_instructions_worst_tick_estimate": self.worst_tick,
            "witness_theta": [float(v) for v in self.witness],
            "parameter": list(self.names),
            "lps": self.lps,
            "pieces": self.nodes,
            "limits": {"lps": MAX_LPS, "regions": MAX_REGIONS, "ball_radius": box.EPS},
            "stopped_by": self.why or None,
            "moves": self.moves,
            "state_rows": self.rows,
        }

    @property
    def regions(self) -> int:
        """Leaves of both explorations."""
        return self.hard_regions + self.handoff_regions + self.relaxed_regions

    @property
    def summary(self) -> str:
        """One line for the report."""
        if not self.complete and self.why.startswith("not tried"):
            return f"certificate {self.why}"
        if not self.complete:
            return (
                f"certificate not complete ({self.why}) after {self.lps} LPs and {self.regions} regions "
                f"({self.moves} moves, {self.rows} state row{'' if self.rows == 1 else 's'}, "
                f"{len(self.lift.T)} parameter dimensions)"
            )
        return (
            f"certified for every input: {self.hard_regions + self.handoff_regions} sequence regions of "
            f"the hard problem ({self.handoff_regions} handing over to the relaxation) and "
            f"{self.relaxed_regions} of the relaxation, at most {self.worst_changes} changes, {self.lps} LPs"
        )


class _Node:
    """A piece of phi-space and the method's state on it (iterate and multipliers affine in phi).

    stage: "pre" (the check), "pick" or "step" (towards constraint ``p``)."""

    __slots__ = ("a", "b", "pts", "core", "stage", "phase", "x", "fidx", "bcon", "lb", "rcon", "lr",
                 "p", "kp", "lam_p", "trace", "memo")

    def __init__(self, a: np.ndarray, b: np.ndarray, pts: np.ndarray) -> None:
        self.a, self.b, self.pts = a, b, pts
        self.core = np.zeros(0, dtype=int)
        self.stage = "pre"
        self.phase = 1
        self.x = np.zeros((0, 0))
        self.fidx: list[int] = []
        self.bcon: list[int] = []
        self.lb: list[np.ndarray] = []
        self.rcon: list[int] = []
        self.lr: list[np.ndarray] = []
        self.p = self.kp = -1
        self.lam_p = np.zeros(0)
        self.trace: list[tuple[str, int, int, int]] = []
        self.memo: tuple | None = None

    def copy(self, a: np.ndarray, b: np.ndarray, pts: np.ndarray) -> _Node:
        n = _Node(a, b, pts)
        n.stage, n.phase, n.x = self.stage, self.phase, self.x.copy()
        n.fidx, n.bcon, n.rcon = list(self.fidx), list(self.bcon), list(self.rcon)
        n.lb, n.lr = [v.copy() for v in self.lb], [v.copy() for v in self.lr]
        n.p, n.kp, n.lam_p = self.p, self.kp, self.lam_p.copy()
        n.trace = list(self.trace)
        return n


class _Explorer(box._Explorer):
    """The box certificate's geometry (LPs, seeds, the level-by-level split) with the state-row
    method's decisions."""

    def __init__(
        self, hard: xr.RowProblem, soft: xr.RowProblem, t: SolverTables, max_lps: int, max_regions: int,
        seed: int,
    ) -> None:
        assert t.tol is not None and t.sc_data is not None
        basis = xr.reduced_basis(hard)
        self.lift = basis
        self.r = r = basis.shape[1]
        self.m = m = hard.moves
        self.lo, self.hi = hard.lo, hard.hi
        self.tol = float(t.tol)
        self.rtol = float(t.sc_rtol)
        self.max_lps, self.max_regions = max_lps, max_regions
        self.lps = self.nodes = 0
        self.rng = np.random.default_rng(seed)
        self.why = ""
        self.found: list[RowLeaf] = []  # the leaves of the exploration under way
        to_phi = hard.scale[:, None] * basis  # theta = to_phi @ phi
        rows = [k for kind, k in hard.kinds if kind == xr.ROW_HI]
        self.nr = nr = len(rows)
        hi_i = [i for i, (kind, _) in enumerate(hard.kinds) if kind == xr.ROW_HI]
        self.e = hard.c[hi_i]  # (nr, m) unit move coefficients
        self.row_hi = hard.d0[hi_i]
        self.row_lo = -hard.d0[[i + 1 for i in hi_i]]
        self.off = np.zeros((nr, r + 1))  # f_k(phi): the state part of row k's prediction
        self.off[:, :r] = -hard.dmap[hi_i] @ to_phi
        self.rscale = -soft.c[hi_i, m]  # each row's widening per unit of sigma
        self.w = {1: hard.w, 2: soft.w}
        self.winv = {k: np.linalg.inv(v) for k, v in self.w.items()}
        self.start_x = {}
        for ph, prob in ((1, hard), (2, soft)):
            g = np.column_stack([prob.gmap @ to_phi, prob.g0])
            self.start_x[ph] = -self.winv[ph] @ g
        self.max_depth = _MAX_DEPTH_PER_CONSTRAINT * (2 * m + 1 + 2 * nr)
        self.rows_of_cost = int(t.sc_count)
        #: an odd problem (lo = -hi, each row's bounds symmetric): the method at -phi mirrors the
        #: method at phi (upper and lower sides exchanged, the same trace), so only phi_0 >= 0 is
        #: explored and every region found is recorded with its mirror image
        self.symmetric = xr.symmetric(hard)

    def balls(self, blocks: list[tuple[np.ndarray, np.ndarray]]) -> list[tuple[np.ndarray, float] | None]:
        """:meth:`fjgen.solvers.certify._Explorer.balls`; where HiGHS fails on the LPs side by
        side (it does now and then on these), each half of them side by side, down to each LP
        alone (:meth:`ball`). The LPs of a failed attempt count too."""
        try:
            return super().balls(blocks)
        except box._Stop as stop:
            if "LP failed" not in str(stop):
                raise
        if len(blocks) == 1:
            return [self.ball(*blocks[0])]
        half = len(blocks) // 2
        return self.balls(blocks[:half]) + self.balls(blocks[half:])

    def ball(self, a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, float] | None:
        """The Chebyshev ball of one piece (as :meth:`balls`), by the simplex, then the
        simplex with presolve, then the interior point method."""
        if self.lps + 1 > self.max_lps:
            raise box._Stop(f"the limit of {self.max_lps} LPs")
        self.lps += 1
        r = self.r
        cost = np.zeros(r + 1)
        cost[r] = -1.0
        mat = np.column_stack([a, np.ones(len(a))])
        res = None
        attempts: tuple[tuple[str, dict, float | None], ...] = (
            ("highs-ds", {"presolve": False}, None), ("highs-ds", {}, None), ("highs-ipm", {}, None),
            ("highs-ds", {}, _FAR),
        )
        for method, options, far in attempts:  # last: the same ball within |phi_i| <= _FAR
            bounds = [(None if far is None else -far, far)] * r + [(None, 1.0)]
            res = scipy.optimize.linprog(
                cost, A_ub=mat, b_ub=-b, bounds=bounds, method=method, options=options
            )
            if res.status == 0:
                break
        if res is None or res.status != 0:
            raise box._Stop(f"an LP failed ({res.message if res is not None else ''})")
        return (res.x[:r], float(res.x[r])) if res.x[r] > box.EPS else None

    # -- constraints: c < 2m a move's bound (even upper), 2m sigma >= 0, then each row's two sides
    def normal(self, c: int, phase: int) -> np.ndarray:
        """The normal of constraint ``c`` in the form n . z >= d (``fj_sc_normal``)."""
        m = self.m
        n = np.zeros(m + (phase == 2))
        if c < 2 * m:
            n[c >> 1] = -1.0 if (c & 1) == 0 else 1.0
        elif c == 2 * m:
            n[m] = 1.0
        else:
            k = (c - 2 * m - 1) >> 1
            n[:m] = -self.e[k] if ((c - 2 * m - 1) & 1) == 0 else self.e[k]
            if phase == 2:
                n[m] = self.rscale[k]
        return n

    def slack(self, c: int, node: _Node) -> np.ndarray:
        """The slack of constraint ``c`` at the iterate (``fj_sc_slack``), affine in phi."""
        s = self.normal(c, node.phase) @ node.x
        m = self.m
        if c < 2 * m:
            s[-1] += self.hi if (c & 1) == 0 else -self.lo
        elif c > 2 * m:
            k = (c - 2 * m - 1) >> 1
            s = s + (-self.off[k] if ((c - 2 * m - 1) & 1) == 0 else self.off[k])
            s[-1] += self.row_hi[k] if ((c - 2 * m - 1) & 1) == 0 else -self.row_lo[k]
        return s

    # -- the decisions ----------------------------------------------------------------------------
    def options(self, node: _Node) -> list[tuple[object, np.ndarray | None]]:  # type: ignore[override]
        if node.stage == "pre":
            return self.pre_options()
        if node.stage == "pick":
            return self.pick_options(node)
        return self.step_options(node)

    def pre_options(self) -> list[tuple[object, np.ndarray | None]]:
        """``fj_sc_row_infeasible``: affine ``f > 0`` for each row side out of reach of the box."""
        conds = []
        for k in range(self.nr):
            e = self.e[k]
            vmin = self.off[k].copy()
            vmin[-1] += float(np.sum(np.minimum(e * self.lo, e * self.hi)))
            vmax = self.off[k].copy()
            vmax[-1] += float(np.sum(np.maximum(e * self.lo, e * self.hi)))
            up = vmin.copy()
            up[-1] -= self.row_hi[k] + self.tol
            dn = -vmax
            dn[-1] += self.row_lo[k] - self.tol
            conds += [up, dn]
        out: list[tuple[object, np.ndarray | None]] = []
        for j in range(len(conds)):
            out.append((("relax", j), np.array([-conds[j]] + conds[:j])))
        out.append((("hard", -1), np.array(conds) if conds else None))
        return out

    def candidates(self, node: _Node) -> tuple[list[tuple[int, int]], list[int]]:
        """The free bounds (constraint, position in F) and the inactive row sides the pick scans."""
        m = self.m
        bounds = []
        for a, i in enumerate(node.fidx):
            if i < m:
                bounds += [(2 * i, a), (2 * i + 1, a)]
            else:
                bounds.append((2 * m, a))
        active = set(node.rcon)
        rows = []
        for j in range(self.nr):
            cu = 2 * m + 1 + 2 * j
            if cu not in active and cu + 1 not in active:
                rows += [cu, cu + 1]
        return bounds, rows

    def pick_options(self, node: _Node) -> list[tuple[object, np.ndarray | None]]:
        bounds, rows = self.candidates(node)
        sb = [self.slack(c, node) for c, _ in bounds]
        sr = [self.slack(c, node) for c in rows]
        tol = np.zeros(self.r + 1)
        tol[-1] = self.tol
        out: list[tuple[object, np.ndarray | None]] = []
        for j, (c, a) in enumerate(bounds):
            aff = [sb[j] + tol] + [sb[j] - sb[o] for o in range(len(bounds)) if o != j]
            out.append(((c, a), np.array(aff)))
        held = [-tol - s for s in sb]
        for j, c in enumerate(rows):
            aff = held + [sr[j] + tol] + [sr[j] - sr[o] for o in range(len(rows)) if o != j]
            out.append(((c, -1), np.array(aff)))
        every = held + [-tol - s for s in sr]
        out.append((None, np.array(every) if every else None))
        return out

    def direction_data(self, node: _Node) -> tuple:
        """Of the step towards ``node.p``: z, rr, delta, full, the bounds' rates, the blockers and
        their ratios (affine), all but the ratios constants of the working set."""
        if node.memo is not None:
            return node.memo
        ph, f = node.phase, node.fidx
        w = self.w[ph]
        minv = np.linalg.inv(w[np.ix_(f, f)]) if f else np.zeros((0, 0))
        np_full = self.normal(node.p, ph)
        nv = np_full[f]
        q = minv @ nv
        k = len(node.rcon)
        normals = np.array([self.normal(c, ph) for c in node.rcon]).reshape(k, len(np_full))
        e_f = normals[:, f]
        if k:
            s = e_f @ minv @ e_f.T
            rr = np.linalg.solve(s, e_f @ q)
            z = q - minv @ (e_f.T @ rr)
        else:
            rr = np.zeros(0)
            z = q
        delta = float(nv @ z)
        qn = float(np_full @ self.winv[ph] @ np_full)
        full = k < len(f) and delta > self.rtol * qn
        rb = []
        for c in node.bcon:
            i = c >> 1 if c < 2 * self.m else self.m
            acc = np_full[i] - (w[i, f] @ z if f else 0.0) - (normals[:, i] @ rr if k else 0.0)
            rb.append(-acc if (c < 2 * self.m and (c & 1) == 0) else acc)
        rb_a = np.array(rb)
        big = max([1e-300] + [abs(v) for v in rb] + [abs(v) for v in rr])
        block = [(b, node.lb[b] / rb_a[b]) for b in range(len(rb)) if rb_a[b] > _RATE_TOL * big]
        block += [(len(rb) + j, node.lr[j] / rr[j]) for j in range(k) if rr[j] > _RATE_TOL * big]
        node.memo = (z, rr, delta, full, rb_a, block, minv)
        return node.memo

    def step_options(self, node: _Node) -> list[tuple[object, np.ndarray | None]]:
        if changes_of(tuple(node.trace)) >= self.max_depth:
            raise box._Stop(f"a sequence longer than {self.max_depth} changes")
        _, _, delta, full, _, block, _ = self.direction_data(node)
        if not block:
            return [("add" if full else "infeasible", None)]
        out: list[tuple[object, np.ndarray | None]] = []
        t2 = -self.slack(node.p, node) / delta if full else None
        if t2 is not None:
            out.append(("add", np.array([t2 - ratio for _, ratio in block])))
        for c, ratio in block:
            aff = [ratio - other for o, other in block if o != c]
            if t2 is not None:
                aff.append(ratio - t2)
            out.append((c, np.array(aff) if aff else None))
        return out

    # -- the state after a decision ---------------------------------------------------------------
    def sizes(self, node: _Node) -> tuple[int, int, int]:
        return len(node.fidx), len(node.bcon), len(node.rcon)

    def start(self, node: _Node, phase: int) -> None:
        """``fj_sc_start``: an empty working set from the unconstrained optimum."""
        node.phase = phase
        n = self.m + (phase == 2)
        node.trace.append(("init", n, 0, 0))
        node.x = self.start_x[phase].copy()
        node.fidx = list(range(n))
        node.bcon, node.lb, node.rcon, node.lr = [], [], [], []
        node.stage = "pick"

    def child(self, node: _Node, choice: object, a, b, pts) -> _Node | None:  # type: ignore[override]
        ch = node.copy(a, b, pts)
        if node.stage == "pre":
            assert isinstance(choice, tuple)
            ch.trace.append(("pre", self.m, 0, self.nr))
            if choice[0] == "relax":
                self.record(ch, "handoff")
                return None
            self.start(ch, 1)
            return ch
        if node.stage == "pick":
            ch.trace.append(("bscan", *self.sizes(ch)))
            if choice is None or choice[1] < 0:  # type: ignore[index]
                _, rows = self.candidates(ch)
                ch.trace.append(("rscan", self.m + (ch.phase == 2), len(rows) // 2, 0))
            if choice is None:  # every constraint holds: the phase ends
                if ch.phase == 1 and (ch.bcon or ch.rcon):
                    ch.trace.append(("refine", *self.sizes(ch)))
                self.record(ch, "hard" if ch.phase == 1 else "relaxed")
                return None
            assert isinstance(choice, tuple)
            ch.p, ch.kp = choice
            ch.lam_p = np.zeros(self.r + 1)
            ch.stage = "step"
            return ch
        return self.step(node, ch, choice)

    def step(self, node: _Node, ch: _Node, choice: object) -> _Node | None:
        z, rr, delta, full, rb, block, minv = self.direction_data(node)
        nf, nb, k = self.sizes(ch)
        ch.trace.append(("dir_bound" if ch.p <= 2 * self.m else "dir_row", nf, nb, k))
        if choice == "infeasible":
            self.record(ch, "handoff" if ch.phase == 1 else "relaxed")
            return None
        ratios = dict(block)
        step = -self.slack(ch.p, ch) / delta if choice == "add" else ratios[int(choice)]  # type: ignore[call-overload]
        if full:
            ch.x[ch.fidx] += np.outer(z, step)
        for j in range(nb):
            ch.lb[j] = ch.lb[j] - rb[j] * step
        for j in range(k):
            ch.lr[j] = ch.lr[j] - rr[j] * step
        ch.lam_p = ch.lam_p + step
        m = self.m
        if choice == "add":
            ch.stage = "pick"
            if ch.p <= 2 * m:
                ch.trace.append(("add_bound", nf, nb, k))
                i = ch.fidx.pop(ch.kp)
                ch.x[i] = 0.0
                ch.x[i, -1] = (self.hi if (ch.p & 1) == 0 else self.lo) if ch.p < 2 * m else 0.0
                ch.bcon.append(ch.p)
                ch.lb.append(ch.lam_p)
            else:
                ch.trace.append(("add_row", nf, nb, k))
                ch.rcon.append(ch.p)
                ch.lr.append(ch.lam_p)
            return ch
        blk = int(choice)  # type: ignore[call-overload]
        if blk < nb:
            ch.trace.append(("drop_bound", nf, nb, k))
            c = ch.bcon[blk]
            iq = c >> 1 if c < 2 * m else m
            w = self.w[ch.phase]
            wq = w[iq, ch.fidx]
            if not w[iq, iq] - wq @ minv @ wq > 0.0:  # never in exact arithmetic (W is positive definite)
                self.record(ch, "hard" if ch.phase == 1 else "relaxed")
                return None
            ch.fidx.append(iq)
            ch.bcon[blk], ch.lb[blk] = ch.bcon[-1], ch.lb[-1]
            ch.bcon.pop()
            ch.lb.pop()
        else:
            ch.trace.append(("drop_row", nf, nb, k))
            jr = blk - nb
            ch.rcon[jr], ch.lr[jr] = ch.rcon[-1], ch.lr[-1]
            ch.rcon.pop()
            ch.lr.pop()
        return ch

    def record(self, node: _Node, kind: str) -> None:
        """Record a leaf: ``kind`` "hard" (phase 1 ends), "handoff" (phase 2 follows, the trace so
        far) or "relaxed" (a leaf of phase 2 from its start)."""
        trace = tuple(node.trace)
        cost = state_tick_cost(list(trace), self.m, self.rows_of_cost)
        self.found.append(RowLeaf(node.a, node.b, trace, cost, node.pts[0], kind))
        if self.symmetric:
            a = None if node.a is None else -node.a
            self.found.append(RowLeaf(a, node.b, trace, cost, -node.pts[0], kind, True))
        if len(self.found) > self.max_regions:
            raise box._Stop(f"the limit of {self.max_regions} regions")

    def root_node(self, samples: int, phase: int) -> _Node:
        """All of phi-space, with random points of every magnitude (1e-3 to 1e3 of the scale):
        before the check (phase 1) or at the start of the relaxation (phase 2)."""
        mag = 10.0 ** self.rng.uniform(-3.0, 3.0, (samples, 1))
        d = self.rng.normal(size=(samples, self.r))
        pts = d / np.linalg.norm(d, axis=1)[:, None] * mag
        node = _Node(np.zeros((0, self.r)), np.zeros(0), pts)
        if self.symmetric:  # the half phi_0 >= 0 (its mirror image is recorded with each region)
            half = np.zeros((1, self.r))
            half[0, 0] = -1.0
            node = _Node(half, np.zeros(1), pts[pts[:, 0] > box.EPS])
            node.core = np.arange(1)
        if phase == 2:
            self.start(node, 2)
        return node

    def explore(self, root: _Node, progress: Callable[[str], None] | None, what: str) -> None:
        frontier: list[_Node] = [root]
        while frontier:
            frontier = self.level(frontier)  # type: ignore[arg-type,assignment]
            if progress is not None:
                progress(
                    f"state-row active set: certificate ({what}), {len(self.found)} regions, {self.lps} LPs"
                )

    def worst_pair(
        self, first: list[RowLeaf], second: list[RowLeaf], value: Callable[[RowLeaf], int],
        join: Callable[[RowLeaf, RowLeaf], int],
    ) -> tuple[int, tuple[RowLeaf, RowLeaf, np.ndarray] | None]:
        """The largest ``join(f, s)`` over the pairs whose regions meet (a ball of radius EPS in
        both), ``join <= value(f) + value(s)``: pairs in decreasing ``value`` sum, each an LP, until
        no sum left exceeds the best found. Returns (best, (f, s, a point of both)); (-1, None)
        where no pair meets."""
        if not first or not second:
            return -1, None
        v1 = [value(f) for f in first]
        v2 = [value(s) for s in second]
        o1 = sorted(range(len(v1)), key=lambda i: -v1[i])
        o2 = sorted(range(len(v2)), key=lambda j: -v2[j])
        heap = [(-(v1[o1[0]] + v2[o2[0]]), 0, 0)]  # pairs by rank, in decreasing sum
        best, where = -1, None
        while heap and -heap[0][0] > best:
            pairs: list[tuple[int, int]] = []
            while heap and len(pairs) < _PAIR_BATCH and -heap[0][0] > best:
                _, i, j = heapq.heappop(heap)
                pairs.append((o1[i], o2[j]))
                if j == 0 and i + 1 < len(o1):
                    heapq.heappush(heap, (-(v1[o1[i + 1]] + v2[o2[0]]), i + 1, 0))
                if j + 1 < len(o2):
                    heapq.heappush(heap, (-(v1[o1[i]] + v2[o2[j + 1]]), i, j + 1))
            blocks = [_meet(first[i], second[j]) for i, j in pairs]
            for (i, j), ball in zip(pairs, self.balls(blocks), strict=True):
                if ball is None:
                    continue
                got = join(first[i], second[j])
                if got > best:
                    best, where = got, (first[i], second[j], ball[0])
        return best, where

def _meet(f: RowLeaf, s: RowLeaf) -> tuple[np.ndarray, np.ndarray]:
    """The rows of the intersection of two regions."""
    assert f.a is not None and f.b is not None and s.a is not None and s.b is not None
    return np.vstack([f.a, s.a]), np.concatenate([f.b, s.b])


_CACHE = box._Memo()
_CACHE_SIZE = 16


def certify(
    hard: xr.RowProblem,
    soft: xr.RowProblem,
    tables: SolverTables,
    max_lps: int = MAX_LPS,
    max_regions: int = MAX_REGIONS,
    samples: int = 2000,
    seed: int = 1,
    keep_rows: bool = False,
    progress: Callable[[str], None] | None = None,
    max_constraints: int = MAX_CONSTRAINTS,
) -> RowCertificate:
    """Partition theta-space by the state-row active set's trace (module docstring) and price
    every trace.

    Parameters
    ----------
    hard, soft : the joint's hard problem and relaxation (:func:`fjgen.solvers.explicit_rows.problems`,
        in double, from the rows as the C reads them).
    tables : the tables of the state-row active set (its ``tol``, ``sc_rtol`` and row count).
    max_lps, max_regions : the work limits.
    samples, seed : random points of the root that prove pieces nonempty without an LP.
    keep_rows : keep every region's inequalities in the answer (tests; the memo keeps them anyway).
    progress : told the regions and LPs so far after each level.
    max_constraints : above this many constraints of the relaxation the certificate is not tried
        (an incomplete certificate without regions that says so).
    """
    count = 2 * hard.moves + 1 + 2 * int(tables.sc_count)
    if count > max_constraints:
        return RowCertificate(
            complete=False, hard_regions=0, handoff_regions=0, relaxed_regions=0, worst_changes=0,
            worst_tick=0, witness=np.zeros(0), witness_trace=(), lps=0, nodes=0, names=hard.names,
            scale=hard.scale, lift=xr.reduced_basis(hard), moves=hard.moves, rows=int(tables.sc_count),
            why=(
                f"not tried: the relaxation has {count} constraints ({hard.moves} moves, {tables.sc_count} "
                f"state row{'' if tables.sc_count == 1 else 's'}), more than the {max_constraints} the "
                f"generator certifies (its limit is {max_lps:,} LPs)"
            ),
        )
    key = hashlib.sha256(
        b"".join(
            np.ascontiguousarray(v, float).tobytes()
            for p in (hard, soft)
            for v in (p.w, p.gmap, p.g0, p.c, p.d0, p.dmap, p.scale)
        )
        + repr((hard.lo, hard.hi, float(tables.tol or 0.0), float(tables.sc_rtol), tables.sc_count, max_lps,
                max_regions, samples, seed)).encode()
    ).hexdigest()
    if key not in _CACHE:
        if len(_CACHE) >= _CACHE_SIZE:
            _CACHE.clear()
        _CACHE[key] = _certify(hard, soft, tables, max_lps, max_regions, samples, seed, progress)
    cert: RowCertificate = _CACHE[key]
    if keep_rows:
        return cert
    return replace(cert, leaves=tuple(replace(lf, a=None, b=None) for lf in cert.leaves))


def _certify(
    hard: xr.RowProblem,
    soft: xr.RowProblem,
    tables: SolverTables,
    max_lps: int,
    max_regions: int,
    samples: int,
    seed: int,
    progress: Callable[[str], None] | None,
) -> RowCertificate:
    """:func:`certify` computed afresh: phase 1 (with the check) over theta-space, the relaxation
    from its start over theta-space, then the worst count and price of the pairs (a phase-1 region
    that hands over, a region of the relaxation) whose regions meet."""
    ex = _Explorer(hard, soft, tables, max_lps, max_regions, seed)
    complete, why = True, ""
    first: list[RowLeaf] = []
    second: list[RowLeaf] = []
    worst_changes = worst_tick = -1
    witness: tuple[tuple[str, int, int, int], ...] = ()
    centre = np.zeros(ex.r)
    stage = "hard problem"
    try:
        ex.explore(ex.root_node(samples, 1), progress, "hard problem")
        first = list(ex.found)
        ex.found = []
        stage = "relaxation"
        ex.explore(ex.root_node(samples, 2), progress, "relaxation")
        second = list(ex.found)
        ex.found = first + second
        stage = "pairs"
        ended = [lf for lf in first if lf.kind == "hard"]
        # pairs up to the mirror image: (f, s) meet where (-f, -s) do
        handoff = [lf for lf in first if lf.kind == "handoff" and not lf.mirrored]
        if ended:
            worst_changes = max(lf.changes for lf in ended)
            top = max(ended, key=lambda lf: (lf.cost, lf.changes))
            worst_tick, witness, centre = top.cost, top.trace, top.point
        m, rows = ex.m, ex.rows_of_cost
        pc, _ = ex.worst_pair(handoff, second, lambda lf: lf.changes, lambda f, s: f.changes + s.changes)
        worst_changes = max(worst_changes, pc)

        def joined(f: RowLeaf, s: RowLeaf) -> int:
            return state_tick_cost(list(f.trace + s.trace), m, rows)

        pt, where = ex.worst_pair(handoff, second, lambda lf: lf.cost - _M4_STEP, joined)
        if where is not None and pt > worst_tick:
            worst_tick, witness, centre = pt, where[0].trace + where[1].trace, where[2]
    except box._Stop as stop:
        complete, why = False, str(stop)
        if stage == "relaxation":  # the regions found so far
            ex.found = first + ex.found
        if ex.found:
            dearest = max(ex.found, key=lambda lf: (lf.cost, lf.changes))
            worst_changes = max(lf.changes for lf in ex.found)
            worst_tick, witness, centre = dearest.cost, dearest.trace, dearest.point
    if worst_tick < 0:
        raise RuntimeError(f"the certification found no region ({why or 'the parameter space is empty'})")
    leaves = tuple(ex.found)
    kinds = [lf.kind for lf in leaves]
    return RowCertificate(
        complete=complete,
        hard_regions=kinds.count("hard"),
        handoff_regions=kinds.count("handoff"),
        relaxed_regions=kinds.count("relaxed"),
        worst_changes=worst_changes,
        worst_tick=worst_tick,
        witness=(centre @ ex.lift.T) * hard.scale,
        witness_trace=witness,
        lps=ex.lps,
        nodes=ex.nodes,
        names=hard.names,
        scale=hard.scale,
        lift=ex.lift,
        leaves=leaves,
        why=why,
        moves=ex.m,
        rows=ex.nr,
    )

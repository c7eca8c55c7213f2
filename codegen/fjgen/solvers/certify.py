"""The certificate of the box-only active set: the worst number of changes and the costliest tick
of ``fj_box_das`` over every input of the step, proven by symbolic execution of the method.

The active set is cold started at the unconstrained optimum and makes, in exact arithmetic, the
same sequence of decisions as the C code (:func:`fjgen.solvers.twin.box_das` is its bit-exact
twin): pick a free move that violates its bound (rule 0: the largest violation, the largest free
move's excess first when it is not below the smallest move's shortfall; rule 1: the largest dual
gain ``v_p^2 / (A_FF^-1)_pp``), then take steps towards that bound, each of which either reaches
it (an "add") or is blocked by a multiplier of an active bound that reaches zero first (a
"drop"); stop when no free move violates its bound by more than the tolerance. The first change
read from a table (``hinv1``) and the closing refinement change no decision in exact arithmetic;
they change the price (:func:`fjgen.solvers.cost.das_tick_cost`).

The parameter is the explicit law's (:class:`fjgen.solvers.explicit.Parameter`, SPEC section
10): in the shifted moves ``V = U - c 1`` the box is fixed and the gradient is ``F theta``, so
with a given free set, active set, and decision history the iterate, the multipliers, the step
lengths and every violation are affine in theta, and each decision of the method is a set of
linear inequalities in theta:

- rule 0, add move p at its upper bound: ``v_p >= v_q`` for every free q, ``v_p - hi > tol``,
  ``v_p - hi >= lo - v_q`` (the same with the roles of the bounds exchanged for the lower bound);
- rule 1, add move p with sign s: ``s (v_p - b_s) > tol`` and ``(v_q - hi) / sqrt(h_q)``,
  ``(lo - v_q) / sqrt(h_q)`` at most ``s (v_p - b_s) / sqrt(h_p)`` for every free q (the C
  compares ``v^2 / h`` of positive violations; for positive values that is the comparison of
  ``v / sqrt(h)``, so linear). A competitor whose violation is positive but below the
  tolerance is not compared by the C; the set where that changes the choice lies within the
  tolerance of the stop region (a sliver narrower than :data:`EPS` where the tolerance is that
  small) and is not explored;
- stop: ``v_q - hi <= tol`` and ``lo - v_q <= tol`` for every free q;
- a step: the full step ``s (v_p - b) / (A_FF^-1)_pp`` is at most every blocking ratio
  ``lambda_q / -rate_q`` (the rates are constants of the sets), or blocking bound q has the
  smallest ratio, below the full step.

Starting from all of theta-space (in the explicit law's scaled coordinates ``phi``, the row space
of the gradient map), a region is split by the possible next decisions, each piece kept when it
holds a ball of radius :data:`EPS` (a Chebyshev ball found by an LP, or a known point with that
margin), until every piece stops (Cimini and Bemporad's exact complexity certification, here
for the dual active set the runtime runs). The leaves partition theta-space up to sets of width
below :data:`EPS` (ties of the method's comparisons, which the C breaks by order, and the sliver
above); each leaf has one change sequence, which prices the tick. Work is counted in LPs and
pieces, never seconds (:data:`MAX_LPS`, :data:`MAX_REGIONS`), so the answer does not depend on
the machine's load.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field, replace

import numpy as np
import scipy.optimize
import scipy.sparse

from .cost import das_tick_cost
from .explicit import Parameter

#: The certification stops past this many LPs (each a Chebyshev ball of at most a few hundred
#: rows in at most five variables) or this many sequence regions; the caller then keeps the sampled
#: budget, labelled as sampled. Measured (seed 1): the testbed with five moves (testbed_explicit)
#: needs about 2,800 LPs for 1,875 regions with rule 0 and 2,000 for 1,361 with rule 1; the
#: testbed with ten moves, rule 0, 49,000 LPs for 15,470 regions (at most 20 changes); paper_sim
#: (ten moves, rule 1) 251,000 LPs for 69,145 regions (at most 30 changes), about two minutes.
#: The generator's limit keeps the certificate of a joint within a few seconds of one core
#: (about 2.5 s at the limit), since a joint whose certificate does not close spends all of it:
#: at 20,000 LPs six of arm7's seven joints with ``method: active_set`` spent 73 s together and
#: none closed. Five moves close within it; the testbed at ten moves is certified by
#: tests/bench/certify.py with :data:`BENCH_MAX_LPS`.
MAX_LPS = 5_000
BENCH_MAX_LPS = 300_000
MAX_REGIONS = 100_000
#: A piece is explored when it holds a ball of this radius in phi (theta over its natural scale,
#: the torque range for torques): 1e-9 of the torque range.
EPS = 1e-9
#: Sample points per unit ball the exploration keeps in each piece to prove it nonempty without an LP.
_SEEDS = 12
#: LPs are solved side by side, up to this many rows in one call.
_BATCH_ROWS = 5000
#: HiGHS's presolve fails on some of these side-by-side LPs ("Not Set"); the simplex alone does not.
_LP_OPTIONS = {"presolve": False}
#: A sequence longer than this many changes per move counts as a failure of the certificate
#: (the method terminates in exact arithmetic; this guards against a cycle from rounding).
_MAX_DEPTH_PER_MOVE = 20


@dataclass(frozen=True)
class Leaf:
    """One sequence region: ``a @ phi + b <= 0`` (unit rows), its change sequence and price.
    The rows are kept where :func:`certify` is asked to (``keep_rows``) and for the costliest region."""

    a: np.ndarray | None  #: (rows, r)
    b: np.ndarray | None  #: (rows,)
    trace: tuple[tuple[str, int, int], ...]  #: the changes as the twin records them: (kind, |F|, |A|)
    cost: int  #: estimated Cortex-M4F instructions of the tick (cost.das_tick_cost)
    point: np.ndarray  #: (r,) a point inside with margin EPS

    @property
    def changes(self) -> int:
        return len(self.trace)


@dataclass(frozen=True)
class Certificate:
    """Worst case of the active set over every parameter (complete) or as far as the limits let
    the exploration go (not complete: the figures are then only those of the pieces found)."""

    complete: bool  #: every piece stopped within the work limits
    regions: int  #: sequence regions (leaves)
    worst_changes: int  #: most changes of any region
    worst_tick: int  #: costliest tick of any region (model estimate, without the margin)
    #: theta (the explicit law's parameter) at the Chebyshev centre of the costliest region
    witness: np.ndarray
    witness_trace: tuple[tuple[str, int, int], ...]  #: that region's change sequence
    lps: int  #: LPs solved
    nodes: int  #: pieces examined (inner nodes and leaves of the decision tree)
    selection: int
    first_table: bool
    refine: bool
    names: tuple[str, ...]  #: what each entry of theta is
    scale: np.ndarray = field(repr=False)  #: (d,) theta / scale = lift phi
    lift: np.ndarray = field(repr=False)  #: (d, r)
    leaves: tuple[Leaf, ...] = field(default=(), repr=False)
    why: str = ""  #: why the exploration stopped early ("" when complete)
    #: the costliest region's inequalities ``a @ phi + b <= 0``, (a, b)
    witness_region: tuple[np.ndarray, np.ndarray] | None = field(default=None, repr=False)

    def theta(self, phi: np.ndarray) -> np.ndarray:
        """theta (rows) of points ``phi`` (rows) of the scaled coordinates."""
        return (np.atleast_2d(phi) @ self.lift.T) * self.scale

    def phi(self, theta: np.ndarray) -> np.ndarray:
        """The scaled coordinates of ``theta`` (rows), projected onto the row space."""
        return (np.atleast_2d(theta) / self.scale) @ self.lift

    @property
    def summary(self) -> str:
        """One line for the report."""
        if not self.complete:
            return f"certificate not complete ({self.why}) after {self.lps} LPs and {self.regions} regions"
        return (
            f"certified for every input: {self.regions} sequence regions, at most {self.worst_changes} "
            f"changes, {self.lps} LPs"
        )


class _Node:
    """A piece of theta-space and the method's state on it (everything affine in phi)."""

    __slots__ = ("a", "b", "pts", "u", "lam", "sgn", "free", "act", "minv", "inner", "trace", "core")

    def __init__(self, a, b, pts, u, lam, sgn, free, act, minv, inner, trace):
        self.a, self.b, self.pts = a, b, pts
        self.u, self.lam, self.sgn = u, lam, sgn
        self.free, self.act, self.minv = free, act, minv
        self.inner = inner  # None (select) or (kp, s, lam_p)
        self.trace = trace
        self.core = np.zeros(0, dtype=int)  # the rows the LPs of the pieces below start from


def _rows(aff: np.ndarray) -> tuple[np.ndarray, np.ndarray, bool]:
    """Affine functions ``aff`` (k, r+1), each ``<= 0``, as unit rows ``a phi + b <= 0``; rows with
    no gradient are dropped when they hold everywhere. Returns (a, b, feasible)."""
    g = aff[:, :-1]
    norm = np.linalg.norm(g, axis=1)
    scale = np.abs(aff).max(axis=1) + 1e-300
    flat = norm <= 1e-13 * scale
    if np.any(aff[flat, -1] > 0.0):
        return g[:0], aff[:0, -1], False
    keep = ~flat
    return g[keep] / norm[keep, None], aff[keep, -1] / norm[keep], True


class _Explorer:
    def __init__(
        self, par: Parameter, selection: int, tol: float, max_lps: int, max_regions: int, seed: int
    ) -> None:
        gs = par.gmap * par.scale
        _, s, vt = np.linalg.svd(gs, full_matrices=False)
        r = int(np.sum(s > 1e-12 * s[0]))
        self.lift = vt[:r].T
        self.r = r
        gphi = gs @ self.lift  # (M, r): the gradient of the shifted QP is gphi phi
        self.am = 2.0 * par.h
        self.m = par.h.shape[0]
        self.lo, self.hi = par.lo, par.hi
        self.tol = tol
        self.selection = selection
        self.max_lps, self.max_regions = max_lps, max_regions
        self.lps = 0
        self.nodes = 0
        self.leaves: list[tuple[np.ndarray | None, np.ndarray | None, tuple, np.ndarray, int]] = []
        self.rng = np.random.default_rng(seed)
        u0 = np.zeros((self.m, r + 1))
        u0[:, :r] = -np.linalg.solve(self.am, gphi)
        self.u0 = u0
        self.max_depth = _MAX_DEPTH_PER_MOVE * self.m
        self.why = ""
        self.symmetric = self.lo == -self.hi
        self.first_table = self.refine = False
        self.keep_rows = True
        #: the costliest region so far: ((cost, changes), a, b, trace, point)
        self.best: tuple | None = None

    # -- geometry ---------------------------------------------------------------------------------
    def seeds(self, centre: np.ndarray, radius: float) -> np.ndarray:
        """The centre and points of the ball of ``radius`` - EPS around it (margin EPS inside)."""
        d = self.rng.normal(size=(_SEEDS, self.r))
        d /= np.linalg.norm(d, axis=1)[:, None]
        rad = (radius - EPS) * self.rng.uniform(0.0, 1.0, (_SEEDS, 1)) ** (1.0 / self.r)
        return np.vstack([centre, centre + d * rad])

    def balls(self, blocks: list[tuple[np.ndarray, np.ndarray]]) -> list[tuple[np.ndarray, float] | None]:
        """Chebyshev balls of many pieces ``a phi + b <= 0`` (unit rows), in LPs of up to
        :data:`_BATCH_ROWS` rows: the pieces' LPs side by side, each radius ``t`` free below and
        at most 1 (so every block is feasible and the sum of the radii is maximised block by
        block). None where a piece holds no ball of radius EPS."""
        out: list[tuple[np.ndarray, float] | None] = []
        r = self.r
        k = 0
        while k < len(blocks):
            batch = [blocks[k]]
            rows = len(blocks[k][0])
            k += 1
            while k < len(blocks) and rows + len(blocks[k][0]) <= _BATCH_ROWS:
                batch.append(blocks[k])
                rows += len(blocks[k][0])
                k += 1
            if self.lps + len(batch) > self.max_lps:
                raise _Stop(f"the limit of {self.max_lps} LPs")
            self.lps += len(batch)
            n = len(batch)
            data, ri, ci, rhs = [], [], [], []
            row0 = 0
            for j, (a, b) in enumerate(batch):
                nr = len(a)
                cols = j * (r + 1) + np.arange(r + 1)
                blk = np.column_stack([a, np.ones(nr)])
                data.append(blk.ravel())
                ri.append(np.repeat(row0 + np.arange(nr), r + 1))
                ci.append(np.tile(cols, nr))
                rhs.append(-b)
                row0 += nr
            mat = scipy.sparse.csr_matrix(
                (np.concatenate(data), (np.concatenate(ri), np.concatenate(ci))), shape=(row0, n * (r + 1))
            )
            cost = np.zeros(n * (r + 1))
            cost[r :: r + 1] = -1.0
            bounds = ([(None, None)] * r + [(None, 1.0)]) * n
            res = scipy.optimize.linprog(
                cost, A_ub=mat, b_ub=np.concatenate(rhs), bounds=bounds, method="highs", options=_LP_OPTIONS
            )
            if res.status != 0:
                raise _Stop(f"an LP failed ({res.message})")
            x = res.x.reshape(n, r + 1)
            out.extend((x[j, :r], float(x[j, r])) if x[j, r] > EPS else None for j in range(n))
        return out

    # -- the method's decisions -------------------------------------------------------------------
    def stop_rows(self, uf: np.ndarray) -> np.ndarray:
        e = np.zeros(uf.shape[1])
        e[-1] = 1.0
        return np.vstack([uf - (self.hi + self.tol) * e, (self.lo - self.tol) * e - uf])

    def select(self, node: _Node) -> list[tuple[tuple | None, np.ndarray]]:
        """The candidates of a selection: (kp, s) or None (stop), with their inequalities."""
        uf = node.u[node.free]
        nf = len(node.free)
        e = np.zeros(uf.shape[1])
        e[-1] = 1.0
        over = uf - self.hi * e
        under = self.lo * e - uf
        out: list[tuple[tuple | None, np.ndarray]] = []
        others = [np.arange(nf) != k for k in range(nf)]
        for k in range(nf):
            o = others[k]
            if self.selection == 0:
                plus = np.vstack([uf[o] - uf[k], self.tol * e - over[k], under - over[k]])
                minus = np.vstack([uf[k] - uf[o], self.tol * e - under[k], over - under[k]])
            else:
                w = 1.0 / np.sqrt(np.diagonal(node.minv))
                plus = np.vstack(
                    [self.tol * e - over[k], (w[o, None] * over[o]) - w[k] * over[k],
                     (w[:, None] * under) - w[k] * over[k]]
                )
                minus = np.vstack(
                    [self.tol * e - under[k], (w[o, None] * under[o]) - w[k] * under[k],
                     (w[:, None] * over) - w[k] * under[k]]
                )
            out.append(((k, 1.0), plus))
            out.append(((k, -1.0), minus))
        out.append((None, self.stop_rows(uf)))
        return out

    def options(self, node: _Node) -> list[tuple[object, np.ndarray | None]]:
        """The next decisions at ``node`` with their inequalities (None: no new inequality, the
        only possible decision). Selection: (kp, s) or None (stop); step: -1 (the full step) or
        the position of the blocking bound in the active set."""
        if node.inner is None:
            out: list[tuple[object, np.ndarray | None]] = list(self.select(node))
            if self.symmetric and not node.trace and node.inner is None:
                # lo = -hi: phi -> -phi mirrors every sequence, so only upper bounds first
                out = [(c, aff) for c, aff in out if isinstance(c, tuple) and c[1] > 0] + [out[-1]]
            return out
        if len(node.trace) >= self.max_depth:
            raise _Stop(f"a sequence longer than {self.max_depth} changes")
        t_full, _, _, block, ratios = self.step_data(node)
        if not block:
            return [(-1, None)]
        opts: list[tuple[object, np.ndarray | None]] = [(-1, np.array([t_full - ratios[c] for c in block]))]
        for c in block:
            rows = [ratios[c] - t_full] + [ratios[c] - ratios[o] for o in block if o != c]
            opts.append((c, np.array(rows)))
        return opts

    def step_data(self, node: _Node) -> tuple[np.ndarray, np.ndarray, np.ndarray, list[int], dict]:
        """Of the step towards the bound of free position kp: the full step (affine), the
        direction (row kp of the inverse), the multipliers' rates, the blocking ones and their
        ratios (affine)."""
        assert node.inner is not None
        kp, s, _ = node.inner
        p = node.free[kp]
        bound = self.hi if s > 0 else self.lo
        d = node.minv[kp]
        dpp = d[kp]
        t_full = s * node.u[p] / dpp
        t_full[-1] -= s * bound / dpp
        act = node.act
        rates = (node.sgn[act] * s) * (self.am[np.ix_(act, node.free)] @ d) if act else np.zeros(0)
        block = [c for c in range(len(act)) if rates[c] < 0.0]
        ratios = {c: node.lam[act[c]] / -rates[c] for c in block}
        return t_full, d, rates, block, ratios

    def child(
        self, node: _Node, choice: object, a: np.ndarray, b: np.ndarray, pts: np.ndarray
    ) -> _Node | None:
        """The state after ``choice`` on the piece (a, b); None for a stop (a leaf, recorded)."""
        if node.inner is None:
            if choice is None:
                self.leaf(a, b, tuple(node.trace), pts[0])
                return None
            assert isinstance(choice, tuple)
            return self._copy(node, a, b, pts, inner=(choice[0], choice[1], np.zeros(self.r + 1)))
        kp, s, lam_p = node.inner
        free, act = node.free, node.act
        t_full, d, rates, _, ratios = self.step_data(node)
        c = int(choice)  # type: ignore[call-overload]
        step = t_full if c < 0 else ratios[c]
        ch = self._copy(node, a, b, pts, inner=None)
        ch.u[free] -= s * np.outer(d, step)
        if act:
            ch.lam[act] += np.outer(rates, step)
        lp = lam_p + step
        ch.trace = node.trace + [("add" if c < 0 else "drop", len(free), len(act))]
        if c < 0:  # the bound is reached: the move joins the active set
            p = free[kp]
            ch.free = [f for f in free if f != p]
            ch.act = act + [p]
            ch.sgn[p] = s
            ch.lam[p] = lp
            ch.u[p] = 0.0
            ch.u[p, -1] = self.hi if s > 0 else self.lo
        else:  # bound q leaves: it joins the free set at its end, the last active takes its place
            q = act[c]
            ch.free = free + [q]
            ch.act = act[:c] + [act[-1]] + act[c + 1 : -1] if c < len(act) - 1 else act[:-1]
            ch.sgn[q] = 0.0
            ch.lam[q] = 0.0
            ch.inner = (kp, s, lp)
        ch.minv = np.linalg.inv(self.am[np.ix_(ch.free, ch.free)]) if ch.free else np.zeros((0, 0))
        return ch

    def leaf(self, a: np.ndarray, b: np.ndarray, trace: tuple, point: np.ndarray) -> None:
        cost = das_tick_cost(list(trace), self.m, self.selection, self.first_table, self.refine)
        if self.best is None or (cost, len(trace)) > self.best[0]:
            self.best = ((cost, len(trace)), a, b, trace, point)
        rows = (a, b, -a) if self.keep_rows else (None, None, None)
        self.leaves.append((rows[0], rows[1], trace, point, cost))
        if self.symmetric and trace:
            self.leaves.append((rows[2], rows[1], trace, -point, cost))
        if len(self.leaves) > self.max_regions:
            raise _Stop(f"the limit of {self.max_regions} regions")

    def level(self, frontier: list[_Node]) -> list[_Node]:
        """Split every piece of ``frontier`` by its next decision (the LPs of a level in batches)."""
        accepted: list[tuple[_Node, object, np.ndarray, np.ndarray, np.ndarray, np.ndarray]] = []
        asked: list[tuple[_Node, object, np.ndarray, np.ndarray, np.ndarray]] = []
        for node in frontier:
            self.nodes += 1
            for choice, aff in self.options(node):
                if aff is None:
                    accepted.append((node, choice, node.a, node.b, node.pts, node.core))
                    continue
                a, b, ok = _rows(aff)
                if not ok:
                    continue
                aa, bb = np.vstack([node.a, a]), np.concatenate([node.b, b])
                core = np.concatenate([node.core, len(node.a) + np.arange(len(a))])
                inside = np.all(node.pts @ a.T + b <= -EPS, axis=1)
                if inside.any():
                    accepted.append((node, choice, aa, bb, node.pts[inside], core))
                else:
                    asked.append((node, choice, aa, bb, core))
        accepted.extend(self.decide(asked))
        out = []
        for node, choice, aa, bb, pts, core in accepted:
            ch = self.child(node, choice, aa, bb, pts)
            if ch is not None:
                ch.core = core
                out.append(ch)
        return out

    def decide(
        self, asked: list[tuple[_Node, object, np.ndarray, np.ndarray, np.ndarray]]
    ) -> list[tuple[_Node, object, np.ndarray, np.ndarray, np.ndarray, np.ndarray]]:
        """Which of the pieces ``asked`` hold a ball of radius EPS, by LPs on a subset of their
        rows (the core): a piece empty on the subset is empty; a centre whose distance to every
        row exceeds EPS proves a piece nonempty; otherwise the rows that cut the subset's ball
        join the subset and the LP is solved again (with every row at the latest once the
        subset stops growing). Returns the nonempty pieces with points inside and a core for
        the pieces below them (the rows near the centre)."""
        out = []
        pending = [(q, q[4]) for q in asked]
        while pending:
            balls = self.balls([(q[2][sub], q[3][sub]) for q, sub in pending])
            again = []
            for (q, sub), ball in zip(pending, balls, strict=True):
                if ball is None:
                    continue
                node, choice, aa, bb, _ = q
                centre, rad = ball
                dist = -(aa @ centre + bb)
                reach = float(dist.min())
                if reach > EPS:
                    keep = np.flatnonzero(dist <= 4.0 * reach + 1e-6)
                    out.append((node, choice, aa, bb, self.seeds(centre, reach), keep))
                    continue
                cut = np.setdiff1d(np.flatnonzero(dist < rad), sub)
                grown = np.union1d(sub, cut) if len(cut) else np.arange(len(aa))
                if len(grown) > len(sub):
                    again.append((q, grown))
            pending = again
        return out

    @staticmethod
    def _copy(node: _Node, a, b, pts, inner) -> _Node:
        return _Node(
            a, b, pts, node.u.copy(), node.lam.copy(), node.sgn.copy(), list(node.free), list(node.act),
            node.minv, inner, list(node.trace),
        )

    def root(self, samples: int) -> _Node:
        """All of phi-space, with random points of every magnitude (1e-3 to 1e3 of the natural
        scale) to prove pieces nonempty without an LP."""
        r = self.r
        mag = 10.0 ** self.rng.uniform(-3.0, 3.0, (samples, 1))
        d = self.rng.normal(size=(samples, r))
        pts = d / np.linalg.norm(d, axis=1)[:, None] * mag
        return _Node(
            np.zeros((0, r)), np.zeros(0), pts, self.u0.copy(), np.zeros((self.m, r + 1)),
            np.zeros(self.m), list(range(self.m)), [], np.linalg.inv(self.am), None, [],
        )


class _Stop(Exception):
    """A work limit was reached."""


class _Memo(dict):
    """Certificates of this process by their problem (configs that differ only in name, target or
    simulation settings share one); ``cache_clear`` forgets them, as functools caches do."""

    def cache_clear(self) -> None:
        self.clear()


_CACHE = _Memo()
_CACHE_SIZE = 32


def certify(
    par: Parameter,
    selection: int,
    tol: float,
    first_table: bool = False,
    refine: bool = True,
    max_lps: int = MAX_LPS,
    max_regions: int = MAX_REGIONS,
    samples: int = 2000,
    seed: int = 1,
    keep_rows: bool = False,
    progress: Callable[[str], None] | None = None,
) -> Certificate:
    """Partition the parameter space of ``par`` by the active set's change sequence (module
    docstring) and price every sequence.

    Parameters
    ----------
    par : the explicit law's parameter of the joint (box QP ``min V'HV + (F theta)'V`` on the
        fixed box ``[lo, hi]``, SPEC section 10).
    selection : 0 largest violation, 1 largest dual gain (as ``fj_box_das``).
    tol : the violation the C treats as zero (:attr:`fjgen.solvers.tables.SolverTables.tol`).
    first_table, refine : as the tables have them (they change the price only).
    max_lps, max_regions : the work limits.
    samples, seed : random points of the root that prove pieces nonempty without an LP.
    keep_rows : keep every region's inequalities in :attr:`Certificate.leaves` (tests; the
        costliest region's are kept anyway, for its witness).
    progress : told the regions and LPs so far after each change of the method.
    """
    import hashlib

    key = hashlib.sha256(
        b"".join(np.ascontiguousarray(v, float).tobytes() for v in (par.h, par.gmap, par.scale))
        + repr((par.lo, par.hi, selection, float(tol), first_table, refine, max_lps, max_regions, samples,
                seed, keep_rows)).encode()
    ).hexdigest()
    if key not in _CACHE:
        if len(_CACHE) >= _CACHE_SIZE:
            _CACHE.clear()
        _CACHE[key] = _certify(
            par, selection, tol, first_table, refine, max_lps, max_regions, samples, seed, keep_rows, progress
        )
    return _CACHE[key]


def _certify(
    par: Parameter,
    selection: int,
    tol: float,
    first_table: bool,
    refine: bool,
    max_lps: int,
    max_regions: int,
    samples: int,
    seed: int,
    keep_rows: bool,
    progress: Callable[[str], None] | None,
) -> Certificate:
    """:func:`certify` computed afresh."""
    ex = _Explorer(par, selection, float(tol), max_lps, max_regions, seed)
    ex.first_table, ex.refine, ex.keep_rows = first_table, refine, keep_rows
    frontier = [ex.root(samples)]
    complete, why = True, ""
    try:
        while frontier:
            frontier = ex.level(frontier)
            if progress is not None:
                progress(f"active set: certificate, {len(ex.leaves)} regions, {ex.lps} LPs so far")
    except _Stop as stop:
        complete, why = False, str(stop)
    if ex.best is None:
        raise RuntimeError(f"the certification found no region ({why or 'the parameter space is empty'})")
    leaves = tuple(Leaf(a, b, trace, cost, pt) for a, b, trace, pt, cost in ex.leaves)
    (worst_tick, _), wa, wb, wtrace, wpoint = ex.best
    ex.max_lps = ex.lps + 1  # the witness's LP is past the limit when the limit stopped the search
    ball = ex.balls([(wa, wb)])[0] if len(wa) else (wpoint, 1.0)
    centre = ball[0] if ball is not None else wpoint
    out = Certificate(
        complete=complete,
        regions=len(leaves),
        worst_changes=max(lf.changes for lf in leaves),
        worst_tick=worst_tick,
        witness=np.zeros(0),
        witness_trace=wtrace,
        lps=ex.lps,
        nodes=ex.nodes,
        selection=selection,
        first_table=first_table,
        refine=refine,
        names=par.names,
        scale=par.scale,
        lift=ex.lift,
        leaves=leaves,
        why=why,
        witness_region=(wa, wb),
    )
    return _with_witness(out, centre)


def _with_witness(cert: Certificate, centre: np.ndarray) -> Certificate:
    return replace(cert, witness=cert.theta(centre)[0])


def worst_price(
    cert: Certificate, moves: int, first_table: bool, refine: bool, budget: int | None = None
) -> tuple[int, Leaf]:
    """The costliest tick over every sequence region with the tables' options, each sequence
    cut at ``budget`` changes (the C stops there), and its region: (estimated instructions, leaf)."""
    best: tuple[int, Leaf] | None = None
    for leaf in cert.leaves:
        trace = list(leaf.trace if budget is None else leaf.trace[:budget])
        cost = das_tick_cost(trace, moves, cert.selection, first_table, refine)
        if best is None or cost > best[0]:
            best = (cost, leaf)
    assert best is not None
    return best


def as_dict(cert: Certificate) -> dict[str, object]:
    """What report.json says of a certificate (the state-row certificate says it itself)."""
    own = getattr(cert, "as_dict", None)
    if own is not None:
        return own()
    return {
        "complete": cert.complete,
        "sequence_regions": cert.regions,
        "worst_changes": cert.worst_changes,
        "m4_instructions_worst_tick_estimate": cert.worst_tick,
        "witness_theta": [float(v) for v in cert.witness],
        "parameter": list(cert.names),
        "lps": cert.lps,
        "pieces": cert.nodes,
        "limits": {"lps": MAX_LPS, "regions": MAX_REGIONS, "ball_radius": EPS},
        "stopped_by": cert.why or None,
    }

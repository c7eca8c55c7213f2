"""The explicit law (fjgen.solvers.explicit, SPEC section 10) against independent computations.

Partition tests run on testbed and paper_sim, tree tests on testbed only (one partition and one
tree per module: the tree takes about 15 s). Geometry is in the scaled coordinates ``phi`` of the
partition, where every row of a region is a unit normal, so ``a @ phi - b`` is a distance.

The checks are plain functions of (partition, tree, ...) returning what they measured, so that
they can be run by hand against deliberately broken copies of the objects.
"""

from __future__ import annotations

import dataclasses
import functools

import casadi
import numpy as np
import pytest
import scipy.optimize
import scipy.spatial
import yaml
from conftest import EXAMPLES

import fjgen
from fjgen.solvers import explicit
from fjgen.solvers.reference import solve_box_qp

#: Slack of a containment test, relative to ``1 + max|phi|`` (scaled coordinates).
SLACK = 1e-9
#: Outward step off a facet, and the distance within which a point may sit in two regions (both
#: relative to ``1 + max|phi|``).
STEP = 1e-6
NEAR = 1e-7
#: First moves against the exact QP solution [Nm]; against qpOASES; acceptable laws.
TOL_EXACT = 1e-8
TOL_QPOASES = 1e-8
TOL_ACCEPT = 1e-6
#: Random parameters per check.
N_RANDOM = 3000


@dataclasses.dataclass
class Case:
    name: str
    jd: object
    par: explicit.Parameter
    part: explicit.Partition


@functools.cache
def _case(name: str) -> Case:
    """One design and partition per example, shared by the fixtures."""
    example, _, joint = name.partition(":")  # "arm7:wrist_1": that joint of the example
    example, _, moves = example.partition("@")  # "testbed@1": the example with that many moves
    data = yaml.safe_load((EXAMPLES / f"{example}.yaml").read_text())
    if moves:
        data["mpc"]["moves"] = int(moves)
    joints = fjgen.design(fjgen.load_config(data)).joints
    jd = next(j for j in joints if j.config.name == joint) if joint else joints[0]
    c = jd.config
    par = explicit.parameter(
        jd.H, jd.G_x, jd.G_r, c.mpc.reference == "mnr", jd.uses_tau_d_dot, c.tau_m_min, c.tau_m_max,
        jd.natural_frequency,
    )
    return Case(name, jd, par, explicit.partition(par))


#: arm7:wrist_1 is MCR with a nearly degenerate gradient map: its partition is the whitened one;
#: testbed@1 has one move, so a one-dimensional parameter (its regions are intervals)
@pytest.fixture(scope="module", params=["testbed", "paper_sim", "arm7:wrist_1", "testbed@1"])
def case(request) -> Case:
    return _case(request.param)


@pytest.fixture(scope="module")
def testbed() -> Case:
    return _case("testbed")


@pytest.fixture(scope="module")
def tree(testbed: Case) -> explicit.Tree:
    return explicit.build_tree(testbed.part)


# -- independent helpers ----------------------------------------------------------------------


def wide_thetas(par: explicit.Parameter, n: int, seed: int) -> np.ndarray:
    """(n, d): every entry a random sign times a log-uniform magnitude in [1e-3, 1e3] of its
    natural scale (entries independent, so the directions are anisotropic too)."""
    rng = np.random.default_rng(seed)
    mag = 10.0 ** rng.uniform(-3.0, 3.0, (n, par.dim))
    return rng.choice([-1.0, 1.0], (n, par.dim)) * mag * par.scale


def to_theta(part: explicit.Partition, phi: np.ndarray) -> np.ndarray:
    """A theta whose phi is ``phi`` (rows): theta / scale = lift phi."""
    return (np.atleast_2d(phi) @ part.lift.T) * part.parameter.scale


def exact_first(par: explicit.Parameter, theta: np.ndarray) -> np.ndarray:
    """First move of the exact QP solution per row of theta."""
    m = par.h.shape[0]
    lo, hi = np.full(m, par.lo), np.full(m, par.hi)
    return np.array([solve_box_qp(par.h, par.gmap @ th, lo, hi)[0] for th in np.atleast_2d(theta)])


def violations(part: explicit.Partition, phi: np.ndarray) -> np.ndarray:
    """(points, regions): the largest ``a @ phi - b`` of each region at each point (<= 0 inside)."""
    a = np.vstack([r.a for r in part.regions])
    b = np.concatenate([r.b for r in part.regions])
    start = np.cumsum([0] + [len(r.b) for r in part.regions])[:-1]
    out = np.empty((len(phi), len(part.regions)))
    for k in range(0, len(phi), 500):
        v = phi[k : k + 500] @ a.T - b
        out[k : k + 500] = np.maximum.reduceat(v, start, axis=1)
    return out


def law_value(laws: np.ndarray, idx: np.ndarray, theta: np.ndarray) -> np.ndarray:
    lw = laws[idx]
    return np.einsum("ij,ij->i", lw[:, :-1], theta) + lw[:, -1]


def chebyshev(a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, float]:
    """Centre and radius (capped at 1) of the largest ball in ``a x <= b``, by linprog."""
    r = a.shape[1]
    norm = np.linalg.norm(a, axis=1)
    res = scipy.optimize.linprog(
        np.append(np.zeros(r), -1.0), A_ub=np.column_stack([a, norm]), b_ub=b,
        bounds=[(None, None)] * r + [(0.0, 1.0)], method="highs",
    )
    assert res.status == 0, res.message
    return res.x[:r], float(res.x[r])


# -- the checks -------------------------------------------------------------------------------


def check_facets_covered(part: explicit.Partition, seed: int = 1, per_facet: int = 3) -> dict:
    """1a: points on every facet, moved STEP outward, each lie in some region (slack SLACK)."""
    rng = np.random.default_rng(seed)
    pts = []
    for reg in part.regions:
        for i in np.flatnonzero(reg.facets):
            mag = 1.0 + np.abs(reg.verts).max(axis=1)
            fv = reg.verts[np.abs(reg.verts @ reg.a[i] - reg.b[i]) <= 1e-7 * mag]
            fr = reg.rays[np.abs(reg.rays @ reg.a[i]) <= 1e-7] if len(reg.rays) else reg.rays
            assert len(fv), f"facet {i} of region {reg.signs} has no vertex"
            for _ in range(per_facet):
                p = rng.dirichlet(np.ones(len(fv))) @ fv
                if len(fr):
                    p = p + rng.exponential(1.0, len(fr)) @ fr * (1.0 + np.abs(p).max())
                pts.append(p + STEP * (1.0 + np.abs(p).max()) * reg.a[i])
    phi = np.array(pts)
    viol = violations(part, phi).min(axis=1) / (1.0 + np.abs(phi).max(axis=1))
    return {"points": len(phi), "uncovered": int(np.sum(viol > SLACK)), "worst": float(viol.max())}


def check_unique_cover(part: explicit.Partition, thetas: np.ndarray) -> dict:
    """1b: each point lies in a region (slack SLACK) and strictly (margin NEAR) in at most one."""
    phi = part.to_phi(thetas)
    viol = violations(part, phi) / (1.0 + np.abs(phi).max(axis=1))[:, None]
    loose = (viol <= SLACK).sum(axis=1)
    strict = (viol <= -NEAR).sum(axis=1)
    return {
        "points": len(phi),
        "uncovered": int(np.sum(loose == 0)),
        "strict_in_two": int(np.sum(strict > 1)),
        "near_boundary": int(np.sum((loose > 1) | (strict == 0))),
        "region": np.argmin(viol, axis=1),
        "covered": loose > 0,
    }


def check_first_move_exact(part: explicit.Partition, thetas: np.ndarray) -> dict:
    """2: the law of the region holding theta against the exact first move."""
    cover = check_unique_cover(part, thetas)
    ok = cover["covered"]
    th = thetas[ok]
    v = law_value(part.laws, part.region_law[cover["region"][ok]], th)
    ex = exact_first(part.parameter, th)
    return {"worst": float(np.max(np.abs(v - ex))), "uncovered": int(np.sum(~ok)), "exact": ex, "theta": th}


def qpoases_first(par: explicit.Parameter, thetas: np.ndarray) -> np.ndarray:
    """First move by casadi's qpOASES (``min 1/2 V' (2H) V + g' V`` over the box); with one move
    the closed form instead, the unconstrained move clipped (casadi's qpOASES interface returns
    the unconstrained minimiser for a single variable)."""
    m = par.h.shape[0]
    if m == 1:
        return np.clip(-(thetas @ par.gmap.T)[:, 0] / (2.0 * par.h[0, 0]), par.lo, par.hi)
    h2 = casadi.DM(2.0 * par.h)
    solver = casadi.conic(
        "s", "qpoases", {"h": h2.sparsity(), "a": casadi.Sparsity(0, m)},
        {"printLevel": "none", "error_on_fail": True},
    )
    return np.array(
        [float(solver(h=h2, g=par.gmap @ th, lbx=par.lo, ubx=par.hi)["x"][0]) for th in thetas]
    )


def mirrored(tree: explicit.Tree, theta: np.ndarray) -> tuple[np.ndarray, float]:
    """With symmetric limits the tree covers only half . theta <= 0: (theta mirrored into it,
    the sign its first move gets back)."""
    if tree.half is not None and float(tree.half @ theta) > 0:
        return -np.asarray(theta), -1.0
    return np.asarray(theta), 1.0


def tree_value(part: explicit.Partition, tree: explicit.Tree, thetas: np.ndarray) -> np.ndarray:
    """The clamped first move the tree gives at each theta (mirroring included)."""
    par = part.parameter
    out = np.zeros(len(thetas))
    for i, th in enumerate(thetas):
        t2, sign = mirrored(tree, th)
        law, _ = walk(tree, t2)
        out[i] = sign * np.clip(part.laws[law, :-1] @ t2 + part.laws[law, -1], par.lo, par.hi)
    return out


def walk(tree: explicit.Tree, theta: np.ndarray) -> tuple[int, int]:
    """(law, comparisons) of the leaf that theta reaches (theta already in the tree's half)."""
    d = tree.nodes.shape[1] - 1
    node, steps = tree.root, 0
    while node >= 0:
        steps += 1
        assert steps <= len(tree.nodes), "the tree has a cycle"
        go = tree.nodes[node, :d] @ theta <= tree.nodes[node, d]
        node = int(tree.children[node, 0 if go else 1])
    return -node - 1, steps


def longest_path(tree: explicit.Tree) -> int:
    """Most comparisons from the root to any leaf, by an explicit stack over every path (equal
    subtrees are shared, so a node may be reached by several paths; a path longer than the node
    count would mean a cycle, which is checked, and so is that every node is reachable)."""
    if tree.root < 0:
        return 0
    seen = np.zeros(len(tree.nodes), bool)
    best, stack = 0, [(tree.root, 1)]
    while stack:
        node, depth = stack.pop()
        assert depth <= len(tree.nodes), "the tree has a cycle"
        seen[node] = True
        for child in tree.children[node]:
            if child < 0:
                best = max(best, depth)
            else:
                stack.append((int(child), depth + 1))
    assert seen.all(), "nodes unreachable from the root"
    return best


def _random_tree(rng: np.random.Generator, depth: int, planes: int, laws: int, d: int) -> explicit.Tree:
    """A full tree of random cuts from a small pool of planes and leaves from a few laws (so equal
    subtrees occur), built node by node as build_tree stores them."""
    pool = np.column_stack([rng.normal(size=(planes, d)), rng.normal(size=planes)])
    nodes: list[np.ndarray] = []
    children: list[list[int]] = []

    def make(level: int) -> int:
        if level == depth or (level > 2 and rng.random() < 0.2):
            return -int(rng.integers(0, laws)) - 1
        slot = len(nodes)
        nodes.append(pool[rng.integers(0, planes)])
        children.append([0, 0])
        children[slot][0] = make(level + 1)
        children[slot][1] = make(level + 1)
        return slot

    root = make(0)
    return explicit.Tree(np.array(nodes), np.array(children, int), root, depth, np.zeros(d), 0)


def test_shared_subtrees_walk_the_same():
    """share_subtrees: fewer nodes, and every theta reaches the leaf of the same law as in the
    tree it came from, in no more comparisons (random trees with repeated cuts)."""
    rng = np.random.default_rng(4)
    for _ in range(5):
        full = _random_tree(rng, 9, 4, 3, 3)
        nodes, kids, root = explicit.share_subtrees(full.nodes, full.children, full.root)
        shared = explicit.Tree(nodes, kids, root, full.depth_max, np.zeros(3), 0)
        assert 0 < len(nodes) < len(full.nodes)
        assert len({n.tobytes() + k.tobytes() for n, k in zip(nodes, kids, strict=True)}) == len(nodes)
        longest_path(shared)
        for th in rng.normal(size=(400, 3)) * 3.0:
            law_a, steps_a = walk(full, th)
            law_b, steps_b = walk(shared, th)
            assert law_a == law_b and steps_b <= steps_a


def check_tree(part: explicit.Partition, tree: explicit.Tree, thetas: np.ndarray) -> dict:
    """3: the tree's clamped leaf law against the clamped exact first move."""
    par = part.parameter
    laws = np.array([walk(tree, mirrored(tree, th)[0])[0] for th in thetas])
    v = tree_value(part, tree, thetas)
    ex = np.clip(exact_first(par, thetas), par.lo, par.hi)
    err = np.abs(v - ex)
    return {"worst": float(err.max()), "over": int(np.sum(err > TOL_EXACT)), "laws_reached": len(set(laws))}


def check_acceptable(
    part: explicit.Partition, accept: np.ndarray, seed: int = 3, per_region: int = 40
) -> dict:
    """4: every acceptable law, clamped, equals the region's own first move inside the region
    (vertices, random convex combinations plus ray multiples up to 1e3 of the region's size)."""
    par = part.parameter
    rng = np.random.default_rng(seed)
    worst, pairs, bad = 0.0, 0, 0
    for i, reg in enumerate(part.regions):
        nv, nr = len(reg.verts), len(reg.rays)
        w = rng.dirichlet(np.ones(nv) * 0.5, per_region)
        phi = np.vstack([reg.verts, w @ reg.verts])
        if nr:
            size = 1.0 + np.abs(reg.verts).max()
            mult = 10.0 ** rng.uniform(-3.0, 3.0, (len(phi), nr)) * rng.integers(0, 2, (len(phi), nr))
            phi = phi + (mult * size) @ reg.rays
        # the vertices themselves are exact to the exploration's 1e-9 * (1 + |phi|) * (1 + |b|)
        assert np.all(reg.a @ phi.T <= reg.b[:, None] + 1e-8 * (1.0 + np.abs(phi).max())), "sample outside"
        th = to_theta(part, phi)
        own = law_value(part.laws, np.full(len(th), part.region_law[i]), th)
        for j in np.flatnonzero(accept[i]):
            v = np.clip(law_value(part.laws, np.full(len(th), j), th), par.lo, par.hi)
            e = float(np.max(np.abs(v - own)))
            worst = max(worst, e)
            pairs += 1
            bad += e > TOL_ACCEPT
    return {"pairs": pairs, "worst": worst, "bad": bad}


def check_regions(part: explicit.Partition) -> dict:
    """5: distinct sign vectors, a Chebyshev ball of positive radius per region, and at its centre
    the exact solution's active set is the region's sign vector and its first move the region's
    law."""
    par = part.parameter
    signs = [r.signs for r in part.regions]
    radii, wrong_set, law_err = [], 0, 0.0
    m = par.h.shape[0]
    for i, reg in enumerate(part.regions):
        centre, rad = chebyshev(reg.a, reg.b)
        radii.append(rad)
        th = to_theta(part, centre)
        v = solve_box_qp(par.h, par.gmap @ th[0], np.full(m, par.lo), np.full(m, par.hi))
        # relative to the size of the law's terms: a centre far out (the wrist's whitened
        # coordinates reach 1e6 natural scales) loses digits to cancellation in double
        lw = part.laws[part.region_law[i]]
        terms = 1.0 + float(np.abs(lw[:-1] * th[0]).sum()) / max(abs(par.lo), abs(par.hi))
        law_err = max(law_err, abs(law_value(part.laws, part.region_law[i : i + 1], th)[0] - v[0]) / terms)
        tol = 1e-9 * max(abs(par.lo), abs(par.hi))
        act = tuple(int(1 if x >= par.hi - tol else (-1 if x <= par.lo + tol else 0)) for x in v)
        wrong_set += act != reg.signs
    return {
        "regions": len(signs),
        "distinct": len(set(signs)),
        "min_radius": float(min(radii)),
        "wrong_active_set": wrong_set,
        "law_err": float(law_err),
    }


#: Facets and vertex clusters smaller than this (scaled coordinates) may be merged or dropped by
#: the exploration's vertex enumeration (it merges vertices closer than 1e-7 relative).
SMALL = 1e-6


def check_hrep_vrep(part: explicit.Partition, box: float = 1e3) -> dict:
    """The exploration's own geometry against qhull: each region (all its rows) cut to the box
    |phi| <= box and intersected by scipy (HalfspaceIntersection from its Chebyshev centre). Its
    vertices off the box are the region's vertices (to SMALL), it reaches the box exactly when the
    region has rays, every row on which qhull finds a facet wider than SMALL in every direction is
    flagged (or repeats a flagged row), and every flagged row touches the region. (Thinner facets
    do occur: needles 1e-7 wide; they are counted as "thin", not asserted.)"""
    unmatched = missing = dropped = spurious = thin = merged = 0
    for reg in part.regions:
        r = reg.a.shape[1]
        # every vertex inside the box (whitened coordinates put some far out)
        box = max(box, 10.0 * float(np.abs(reg.verts).max(initial=0.0)))
        ba = np.vstack([reg.a, np.eye(r), -np.eye(r)])
        bb = np.concatenate([reg.b, np.full(2 * r, box)])
        if r == 1:  # an interval: its ends, from the rows directly (qhull needs two dimensions)
            neg, pos = ba[:, 0] < 0, ba[:, 0] > 0
            pts = np.array([[np.max(bb[neg] / ba[neg, 0])], [np.min(bb[pos] / ba[pos, 0])]])
        else:
            centre, _ = chebyshev(ba, bb)
            pts = scipy.spatial.HalfspaceIntersection(np.column_stack([ba, -bb]), centre).intersections
        size = 1.0 + np.abs(pts).max(axis=1)
        inner = pts[np.abs(pts).max(axis=1) < box * (1 - 1e-9)]
        for p in inner:
            gap = np.min(np.abs(reg.verts - p).max(axis=1), initial=np.inf)
            unmatched += gap > SMALL * (1 + np.abs(p).max())
        for q in reg.verts:
            gap = np.min(np.abs(inner - q).max(axis=1), initial=np.inf)
            if gap > SMALL * (1 + np.abs(q).max()):
                # qhull merges vertices of nearly degenerate regions (the wrist's, whose qhull
                # points then violate the region's rows by 1e-7): such a vertex still counts when
                # it satisfies every row and r independent rows are tight at it
                res = reg.a @ q - reg.b
                tight = reg.a[np.abs(res) <= 1e-9 * (1 + np.abs(q).max())]
                exact = res.max() <= 1e-12 * (1 + np.abs(q).max()) and len(tight) >= r
                exact = exact and np.linalg.svd(tight, compute_uv=False)[r - 1] > 1e-6
                missing += not exact
                merged += bool(exact)
        missing += (len(reg.rays) > 0) != (len(inner) < len(pts))
        if len(reg.rays):
            missing += int(np.sum(np.max(reg.rays @ reg.a.T, axis=1) > 1e-9))
        for i in range(len(reg.b)):
            on = pts[np.abs(pts @ reg.a[i] - reg.b[i]) <= 1e-9 * size]
            spurious += bool(reg.facets[i]) and not len(on)
            if len(on) < r:
                continue
            # the facet's extent in its narrowest of r - 1 directions
            # (a facet of an interval is a point: it counts as wide)
            width = np.inf if r == 1 else np.linalg.svd(on[1:] - on[0], compute_uv=False)[r - 2]
            flagged = reg.facets[i] or any(
                reg.facets[j]
                and np.allclose(reg.a[j], reg.a[i], atol=1e-10)
                and abs(reg.b[j] - reg.b[i]) < 1e-9
                for j in range(len(reg.b))
            )
            if not flagged:
                dropped += width > SMALL
                thin += 1e-10 < width <= SMALL
    return {
        "unmatched": unmatched, "missing": missing, "dropped": dropped, "spurious": spurious, "thin": thin,
        "merged_by_qhull": merged,
    }


# -- the tests --------------------------------------------------------------------------------


def test_facets_covered_from_outside(case: Case):
    """1a. Every facet of every region, crossed STEP outward, lands in some region."""
    out = check_facets_covered(case.part)
    assert out["points"] > 0
    assert out["uncovered"] == 0, out


def test_facets_and_vertices_match_qhull(case: Case):
    """The facet flags and vertices the completeness checks rely on, against qhull."""
    out = check_hrep_vrep(case.part)
    assert out["unmatched"] == 0 and out["missing"] == 0, out
    assert out["dropped"] == 0 and out["spurious"] == 0, out


def test_random_points_lie_in_exactly_one_region(case: Case):
    """1b. Wide-range random theta, and every region's Chebyshev centre: covered, and strictly
    inside at most one region; only few points are within NEAR of a boundary."""
    th = wide_thetas(case.par, N_RANDOM, seed=11)
    out = check_unique_cover(case.part, th)
    assert out["uncovered"] == 0 and out["strict_in_two"] == 0, out
    assert out["near_boundary"] <= 0.01 * N_RANDOM, out
    centres = np.array([chebyshev(r.a, r.b)[0] for r in case.part.regions])
    out = check_unique_cover(case.part, to_theta(case.part, centres))
    assert out["uncovered"] == 0 and out["strict_in_two"] == 0, out
    assert np.array_equal(out["region"], np.arange(len(case.part.regions)))


def test_first_move_law_is_exact(case: Case):
    """2. The region's first-move law at wide-range theta equals the exact QP's first move to
    TOL_EXACT, and that first move agrees with qpOASES to TOL_QPOASES."""
    th = wide_thetas(case.par, N_RANDOM, seed=12)
    out = check_first_move_exact(case.part, th)
    assert out["uncovered"] == 0
    assert out["worst"] <= TOL_EXACT, out["worst"]
    sub = slice(0, 1000)
    qp = qpoases_first(case.par, out["theta"][sub])
    assert np.max(np.abs(qp - out["exact"][sub])) <= TOL_QPOASES


def test_tree_locates_the_exact_clamped_move(testbed: Case, tree: explicit.Tree):
    """3. Walking the tree at wide-range theta, the leaf law clamped to the motor limits equals
    the exact first move clamped the same way, to TOL_EXACT."""
    out = check_tree(testbed.part, tree, wide_thetas(testbed.par, N_RANDOM, seed=13))
    assert out["over"] == 0, out


def test_tree_depth(testbed: Case, tree: explicit.Tree):
    """3. depth_max is the longest root-to-leaf path, and deepest_point walks that far."""
    assert tree.depth_max == longest_path(tree)
    law, steps = walk(tree, tree.deepest_point)
    assert 0 <= law < len(testbed.part.laws)
    assert steps == tree.depth_max


def _accept_out(testbed: Case) -> tuple[np.ndarray, dict]:
    accept = explicit.acceptable_laws(testbed.part)
    assert accept.shape == (len(testbed.part.regions), len(testbed.part.laws))
    assert accept[np.arange(len(testbed.part.regions)), testbed.part.region_law].all()
    out = check_acceptable(testbed.part, accept)
    assert out["pairs"] > len(testbed.part.regions), out  # more than the regions' own laws
    return accept, out


def test_acceptable_laws_within_their_documented_tolerance(testbed: Case):
    """4 (the module's contract). Each law acceptable_laws marks for a region, clamped, is the
    region's first move on points of the region: LAW_TOLERANCE is rounding level (1e-10 Nm on
    testbed), the evaluation at the points adds rounding of the same order, so 1e-8 Nm."""
    _, out = _accept_out(testbed)
    assert out["worst"] <= 1e-8, out  # LAW_TOLERANCE is rounding level; evaluation adds ~1e-10


def test_acceptable_laws_clamp_to_the_regions_move(testbed: Case):
    """4 (as specified). The same to TOL_ACCEPT = 1e-6 Nm. (It failed, worst 1.18e-4 Nm near the
    vertices of small regions, while LAW_TOLERANCE let laws within 2e-6 of the torque span stand
    in; the tolerance is now rounding level.)"""
    _, out = _accept_out(testbed)
    assert out["bad"] == 0, out


def test_tree_on_region_points(testbed: Case, tree: explicit.Tree):
    """3 on the points where laws differ most: every region's vertices and interior points near
    them (all on or next to boundaries). The clamped leaf law against the clamped exact first move,
    to the stated bound for points the tree sends to a neighbouring cell
    (explicit.boundary_error_bound, double; measured about 2e-6 Nm, bound about 1e-4 Nm)."""
    part, par = testbed.part, testbed.par
    rng = np.random.default_rng(14)
    phi = np.vstack(
        [np.vstack([r.verts, rng.dirichlet(np.full(len(r.verts), 0.3), 3) @ r.verts]) for r in part.regions]
    )
    th = to_theta(part, phi)
    v = tree_value(part, tree, th)
    ex = np.clip(exact_first(par, th), par.lo, par.hi)
    phi_norm = float(np.abs(phi).max())
    bound = explicit.boundary_error_bound(part, float(np.finfo(np.float64).eps), phi_norm)
    assert np.max(np.abs(v - ex)) <= bound, (np.max(np.abs(v - ex)), bound)


def test_whitened_coordinates_where_orthonormal_ones_do_not_close(case: Case):
    """The wrist's exploration closes only in whitened coordinates (the lift is then not the
    basis); the other two stay orthonormal. Either way phi = basis' (theta / scale) inverts lift."""
    part = case.part
    assert np.allclose(part.basis.T @ part.lift, np.eye(part.basis.shape[1]), atol=1e-9)
    orthonormal = np.allclose(part.basis, part.lift, atol=1e-12)
    assert orthonormal == (case.name != "arm7:wrist_1")


def test_regions_distinct_and_full_dimensional(case: Case):
    """5. Facets were crossed; the sign vectors are distinct; each region holds a ball of radius
    above 1e-7 (scaled coordinates, capped at 1); the exact active set at the ball's centre is the
    region's sign vector, and the region's law gives the exact first move there (TOL_EXACT)."""
    part = case.part
    assert part.facets_checked > 0
    assert part.seconds > 0
    out = check_regions(part)
    assert out["distinct"] == out["regions"] == len(part.region_law), out
    assert out["min_radius"] > 1e-7, out
    assert out["wrong_active_set"] == 0, out
    assert out["law_err"] <= TOL_EXACT, out


def test_laws_are_merged_distinct(case: Case):
    """Distinct law indices are distinct laws (relative 1e-9 of the natural scale), and every law
    belongs to some region (each region's law itself is checked by the tests above)."""
    part, par = case.part, case.par
    coef = np.append(1.0 / par.scale, 1.0) * max(abs(par.lo), abs(par.hi))
    diff = np.abs(part.laws[:, None, :] - part.laws[None, :, :]) / coef
    far = diff.max(axis=2) + np.eye(len(part.laws))
    assert far.min() > 1e-9
    assert set(part.region_law.tolist()) == set(range(len(part.laws)))

"""The state-row active set's certificate (fjgen.solvers.certify_rows) against the twin of the C.

The certificate is the symbolic execution of ``fj_state_das`` (the hard problem, then the
relaxation) over the whole parameter space; these tests run the numeric twin
(:func:`fjgen.solvers.twin.state_das`, bit-exact with fj_das_rows.inc) in double precision at
random parameters, at the Chebyshev centres of the regions (found here by scipy's LP) and near
their facets, and compare its trace and its priced tick with what the certificate claims. The
case is the testbed's gearbox rating on the first prediction step with two moves (the
certificate takes about 1,500 LPs there).
"""

from __future__ import annotations

import dataclasses
import functools

import numpy as np
import pytest
import scipy.optimize
import yaml
from conftest import example_dict

import fjgen
from fjgen.solvers import analysis, certify, certify_rows, twin
from fjgen.solvers.cost import certified, state_tick_cost
from fjgen.solvers.kinds import state_law_problems

CHANGES = ("add_bound", "add_row", "drop_bound", "drop_row")
#: Regions of the relaxation whose centres are replayed (every phase-1 region's is), random
#: parameters, and regions sampled for points near a facet.
RELAXED_CENTRES = 150
N_RANDOM = 400
FACET_REGIONS = 80


@dataclasses.dataclass
class Case:
    jd: object
    tables: object
    cert: certify_rows.RowCertificate


@functools.cache
def _case(tmp: str) -> Case:
    data = example_dict("testbed_gearbox_explicit")
    data["mpc"]["moves"] = 2
    data["precision"] = "double"
    data["solver"] = {"method": "active_set"}
    path = f"{tmp}/rows_m2.yaml"
    with open(path, "w") as fh:
        yaml.safe_dump(data, fh)
    jd = fjgen.design(fjgen.load_config(path)).joints[0]
    tables = dataclasses.replace(jd.tables, iterations=10_000)
    hard, soft = state_law_problems(jd.H, jd.G_x, jd.G_r, jd.F_x, jd.F_u, jd.P, jd.config, tables)
    cert = certify_rows.certify(hard, soft, tables, keep_rows=True)
    return Case(jd, tables, cert)


@pytest.fixture(scope="module")
def case(tmp_path_factory) -> Case:
    return _case(str(tmp_path_factory.mktemp("certrows")))


def run_twin(case: Case, theta: np.ndarray) -> list[tuple[str, int, int, int]]:
    """The twin's trace at ``theta`` (names of the certificate): the state, the reference and the
    shift c as the step forms them, an unbounded budget."""
    t = case.tables
    jc = case.jd.config
    v = dict(zip(case.cert.names, theta, strict=True))
    x = np.array([v["tau"], v["tau_dot"]])
    xd = np.array([v["tau_d"], v.get("tau_d_dot", 0.0)])
    lo, hi = twin.input_bounds(np.float64, jc.tau_m_min, jc.tau_m_max, v["c"])
    unc = twin.affine(t.ux, t.ur, x, xd, t.natural)
    g = twin.affine(t.gx, t.gr, x, xd, t.natural)
    trace: list[tuple[str, int, int, int]] = []
    twin.state_das(t, lo, hi, unc, twin.row_state(t, x, xd), g, trace)
    return trace


def changes(trace) -> int:
    return sum(1 for item in trace if item[0] in CHANGES)


def chebyshev(a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, float]:
    """The largest ball in ``a phi + b <= 0`` (radius at most 1), by scipy's LP."""
    r = a.shape[1]
    norm = np.linalg.norm(a, axis=1)
    res = scipy.optimize.linprog(
        np.append(np.zeros(r), -1.0), A_ub=np.column_stack([a, norm]), b_ub=-b,
        bounds=[(None, None)] * r + [(None, 1.0)], method="highs",
    )
    assert res.status == 0
    return res.x[:r], float(res.x[r])


def inside(leaf: certify_rows.RowLeaf, phi: np.ndarray) -> bool:
    assert leaf.a is not None and leaf.b is not None
    return bool(np.all(leaf.a @ phi + leaf.b <= 0.0))


def expected(case: Case, phi: np.ndarray) -> tuple:
    """The trace the certificate claims at ``phi``: the phase-1 region's, followed by the region of
    the relaxation's where the phase-1 region hands over."""
    first = [lf for lf in case.cert.leaves if lf.kind != "relaxed" and inside(lf, phi)]
    assert len(first) == 1, "the phase-1 regions partition the parameter space"
    if first[0].kind == "hard":
        return first[0].trace
    second = [lf for lf in case.cert.leaves if lf.kind == "relaxed" and inside(lf, phi)]
    assert len(second) == 1, "the regions of the relaxation partition the parameter space"
    return first[0].trace + second[0].trace


def test_complete_and_counted(case):
    cert = case.cert
    assert cert.complete and cert.why == ""
    assert cert.regions == len(cert.leaves) == cert.hard_regions + cert.handoff_regions + cert.relaxed_regions
    assert cert.handoff_regions > 0 and cert.relaxed_regions > 0
    # the worst count is a sum of a phase-1 region's and a region of the relaxation's (or a hard one's)
    hard = max(lf.changes for lf in cert.leaves if lf.kind == "hard")
    pairs = max(lf.changes for lf in cert.leaves if lf.kind == "handoff") + max(
        lf.changes for lf in cert.leaves if lf.kind == "relaxed"
    )
    assert hard <= cert.worst_changes <= max(hard, pairs)
    assert cert.worst_tick == state_tick_cost(list(cert.witness_trace), 2, case.tables.sc_count)


def test_centres_take_the_counted_sequence(case):
    """At each region's Chebyshev centre (of every phase-1 region, of a sample of the
    relaxation's where the relaxation runs there) the twin takes exactly the certificate's trace:
    the phase-1 region's, followed by that of the relaxation's region holding the point."""
    cert = case.cert
    relaxed = [i for i, lf in enumerate(cert.leaves) if lf.kind == "relaxed"]
    picked = [i for i, lf in enumerate(cert.leaves) if lf.kind != "relaxed"]
    rng = np.random.default_rng(2)
    picked += list(rng.choice(relaxed, min(len(relaxed), RELAXED_CENTRES), replace=False))
    checked = 0
    for i in picked:
        leaf = cert.leaves[i]
        assert leaf.a is not None and leaf.b is not None
        centre, rad = chebyshev(leaf.a, leaf.b)
        assert rad > certify.EPS
        if leaf.kind == "relaxed":
            first = [lf for lf in cert.leaves if lf.kind != "relaxed" and inside(lf, centre)]
            if first[0].kind == "hard":
                continue  # the relaxation does not run there
        trace = run_twin(case, cert.theta(centre)[0])
        assert tuple(trace) == expected(case, centre)
        assert changes(trace) <= cert.worst_changes
        assert state_tick_cost(trace, 2, case.tables.sc_count) <= cert.worst_tick
        checked += 1
    assert checked > cert.hard_regions + RELAXED_CENTRES // 4


def test_random_and_near_facets_within_the_bound(case):
    """Random parameters of every magnitude and points 1e-7 inside a facet of sampled regions:
    never more changes than certified, never a dearer tick; the twin's trace is the claimed one
    at the random points."""
    cert = case.cert
    rng = np.random.default_rng(5)
    d = len(cert.names)
    worst = (0, 0)
    for _ in range(N_RANDOM):
        theta = rng.normal(size=d) * cert.scale * 10.0 ** rng.uniform(-2.0, 3.0)
        trace = run_twin(case, theta)
        assert tuple(trace) == expected(case, cert.phi(theta)[0])
        worst = max(worst, (changes(trace), state_tick_cost(trace, 2, case.tables.sc_count)))
    picks = rng.choice(len(cert.leaves), FACET_REGIONS, replace=False)
    for i in picks:
        leaf = cert.leaves[i]
        assert leaf.a is not None and leaf.b is not None
        centre, _ = chebyshev(leaf.a, leaf.b)
        row = int(rng.integers(len(leaf.b)))
        gap = -(leaf.a[row] @ centre + leaf.b[row]) / np.linalg.norm(leaf.a[row])
        near = centre + (gap - 1e-7) * leaf.a[row] / np.linalg.norm(leaf.a[row])
        trace = run_twin(case, cert.theta(near)[0])
        worst = max(worst, (changes(trace), state_tick_cost(trace, 2, case.tables.sc_count)))
        assert changes(trace) <= cert.worst_changes
        assert state_tick_cost(trace, 2, case.tables.sc_count) <= cert.worst_tick
    assert worst[0] <= cert.worst_changes and worst[1] <= cert.worst_tick


def test_the_design_takes_the_certified_budget(case):
    """The hook: the budget is the certified worst count, the bound the certified tick with the
    model's margin, at least the price of every twin tick found above."""
    sol = case.jd.solver
    assert sol.certified and sol.certificate is not None and sol.certificate.complete
    assert sol.iterations == case.cert.worst_changes == case.jd.tables.iterations
    assert sol.bound_estimate == certified(case.cert.worst_tick)
    assert sol.worst_changes <= sol.iterations
    assert "every input" in sol.searched
    assert certify.as_dict(sol.certificate)["worst_changes"] == case.cert.worst_changes


def test_incomplete_keeps_the_sampled_budget(case):
    """A certificate stopped by its LP limit leaves the sampled budget, labelled sampled."""
    t = case.tables
    hard, soft = state_law_problems(
        case.jd.H, case.jd.G_x, case.jd.G_r, case.jd.F_x, case.jd.F_u, case.jd.P, case.jd.config, t
    )
    small = certify_rows.certify(hard, soft, t, max_lps=60)
    assert not small.complete and "60 LPs" in small.why and "not complete" in small.summary
    choice = dataclasses.replace(
        case.jd.solver, iterations=7, certified=False, certificate=None, searched="s"
    )
    out, tables = analysis._certify_state_rows(choice, t, 0, small, [])
    assert out.iterations == 7 and not out.certified and tables is t
    assert "budget is sampled" in out.searched and "60 LPs" in out.searched


def test_not_tried_above_the_size_limit(case):
    """Above the constraint limit no LP is spent; the hook keeps the sampled budget and says why."""
    t = case.tables
    hard, soft = state_law_problems(
        case.jd.H, case.jd.G_x, case.jd.G_r, case.jd.F_x, case.jd.F_u, case.jd.P, case.jd.config, t
    )
    assert 2 * 2 + 1 + 2 * t.sc_count <= certify_rows.MAX_CONSTRAINTS  # the case itself is tried
    none = certify_rows.certify(hard, soft, t, max_constraints=6)
    assert not none.complete and none.lps == 0 and none.regions == 0
    assert "not tried" in none.summary and "7 constraints (2 moves, 1 state row)" in none.summary
    choice = dataclasses.replace(case.jd.solver, iterations=9, certified=False, searched="s")
    out, _ = analysis._certify_state_rows(choice, t, 0, none, [])
    assert out.iterations == 9 and not out.certified
    assert "the certificate was not tried" in out.searched

"""The generated C, through cffi, against the numpy twin of the same algorithm and against the
exact QP solution; and the guarantees of the step (limits, fast path, MNR at x = x_d)."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import example_dict, with_precision

import fjgen
from fjgen.solvers import instances, twin

PRECISIONS = ("float", "double")


def _random_inputs(des, n, seed):
    """(n, joints, 5) ticks from the generator's instance draw, every third close to its
    reference (where the bounds are inactive)."""
    return instances.random_inputs(des, n, seed, near_every=3)[:, :5].transpose(0, 2, 1)


@pytest.mark.parametrize("method", ["fast_gradient", "active_set"])
@pytest.mark.parametrize("precision", PRECISIONS)
@pytest.mark.parametrize("name", ["paper_sim", "testbed", "arm7"])
def test_step_matches_twin(build, name, precision, method):
    """A sequence of ticks (warm start carried over) equals the numpy twin bit for bit, every
    joint: both evaluate the same operations in the same order and precision (the C is built
    without contraction into fused multiply-adds), so no tolerance is needed."""
    ctl = build(with_precision(example_dict(name), precision, method=method, iterations=40))
    des = ctl.design
    twins = [des.step_twin(j) for j in range(len(des.joints))]
    rng = np.random.default_rng(11)
    inputs = _random_inputs(des, 60, 11)  # (60, J, 5)
    # slow drift between ticks as well as jumps, so the warm start matters
    inputs[20:40] = inputs[20] + np.cumsum(rng.normal(scale=0.01, size=inputs[20:40].shape), axis=0)
    statuses = set()
    for row in inputs:
        res = ctl.step(*row.T)
        for j, tw in enumerate(twins):
            tau_m, u, iters, status = tw.step(*row[j])
            assert res.status[j] == status and res.iterations[j] == iters
            np.testing.assert_array_equal(res.tau_m[j], tau_m)
            np.testing.assert_array_equal(res.u[j], u)
            statuses.add(status)
    assert statuses >= {twin.STATUS_UNCONSTRAINED, twin.STATUS_CONSTRAINED}


@pytest.mark.parametrize("precision", PRECISIONS)
def test_solve_qp_matches_exact_with_enough_budget(build, precision):
    """With a budget large enough, the C solver reaches the exact QP solution (dual active-set reference).

    Testbed weights (condition number 415): 1500 iterations. Tolerance: 2.5e-3 Nm in float (what
    float32 arithmetic allows on moves of up to 100 Nm: on these instances the largest deviation is
    1.6e-3 Nm, and 3000 or 6000 iterations give 1.8e-3 and 2.2e-3, so it is not the budget),
    1e-7 Nm in double.
    """
    data = with_precision(example_dict("testbed"), precision, iterations=1500)
    ctl = build(data)
    jd = ctl.design.joints[0]
    tol = 2.5e-3 if precision == "float" else 1e-7
    constrained = 0
    for row in _random_inputs(ctl.design, 40, 5)[:, 0]:
        x, xd, a = row[:2], row[2:4], row[4]
        lo, hi = -100.0 + a, 100.0 + a
        u, iters, status = ctl.solve_qp_full(x, xd, lo, hi)
        exact = jd.solve_exact(
            x.astype(ctl.dtype),
            xd.astype(ctl.dtype),
            float(np.float32(lo)) if precision == "float" else lo,
            float(np.float32(hi)) if precision == "float" else hi,
        )
        np.testing.assert_allclose(u, exact, atol=tol)
        constrained += status == twin.STATUS_CONSTRAINED
    assert constrained > 20


@pytest.mark.slow
@pytest.mark.parametrize("precision", PRECISIONS)
@pytest.mark.parametrize("reference", ["mcr", "mnr"])
def test_fast_path_is_eq23(build, precision, reference):
    """Inside the bounds the first move is exactly u = -K_x x + K_c x_d (eq. 23)."""
    # MCR with the active set at a fixed budget: the fast path is the same code for every kind,
    # and auto's explicit law of the MCR testbed takes minutes to partition
    solver = {"method": "active_set", "iterations": 20} if reference == "mcr" else {}
    data = with_precision(example_dict("testbed"), precision, **solver)
    data["mpc"]["reference"] = reference
    data["name"] += f"_{reference}"
    ctl = build(data)
    jd = ctl.design.joints[0]
    rng = np.random.default_rng(2)
    rtol = 1e-5 if precision == "float" else 1e-12
    for _ in range(50):
        x = rng.uniform(-5, 5, 2) * [1, 20]
        xd = rng.uniform(-5, 5, 2) * [1, 20]
        res = ctl.step(x[0], x[1], xd[0], xd[1], 0.0)
        assert res.status[0] == twin.STATUS_UNCONSTRAINED and res.iterations[0] == 0
        expect = -jd.K_x @ x.astype(ctl.dtype) + jd.K_c @ xd.astype(ctl.dtype)
        np.testing.assert_allclose(res.u[0], expect, rtol=rtol, atol=rtol * 10)
        np.testing.assert_allclose(res.tau_m[0], expect, rtol=rtol, atol=rtol * 10)


@pytest.mark.parametrize("precision", PRECISIONS)
def test_mnr_at_reference_gives_zero(build, precision):
    """MNR with x = x_d: the unconstrained move is exactly 0, so tau_m = -a_q_hat (clamped)."""
    ctl = build(with_precision(example_dict("testbed"), precision))
    for tau, tau_dot, a in ((30.0, -400.0, 0.0), (-99.0, 2000.0, 12.5), (0.0, 0.0, -60.0)):
        res = ctl.step(tau, tau_dot, tau, tau_dot, a)
        assert res.u[0] == 0.0
        assert res.tau_m[0] == np.clip(-a, -100.0, 100.0)
        assert res.status[0] == twin.STATUS_UNCONSTRAINED


@pytest.mark.parametrize("precision", PRECISIONS)
def test_tau_m_within_limits_for_any_input(build, precision):
    """Random, huge, non-finite and denormal inputs: tau_m finite and within the motor limits."""
    ctl = build(with_precision(example_dict("arm7"), precision))
    des = ctl.design
    lo = np.array([j.config.tau_m_min for j in des.joints], ctl.dtype)
    hi = np.array([j.config.tau_m_max for j in des.joints], ctl.dtype)
    big = float(np.finfo(ctl.dtype).max)
    specials = [0.0, 1e-42, -1e-310, 1.0, -1e30, 1e30, big, -big, np.inf, -np.inf, np.nan]
    rng = np.random.default_rng(9)
    n = len(des.joints)
    for k in range(400):
        if k % 2:
            args = [rng.choice(specials, n) for _ in range(5)]
        else:
            args = [rng.normal(scale=10 ** rng.uniform(0, 6), size=n) for _ in range(5)]
        with np.errstate(all="ignore"):
            res = ctl.step(*args)
        assert np.all(np.isfinite(res.tau_m)), args
        assert np.all(res.tau_m >= lo) and np.all(res.tau_m <= hi), args


@pytest.mark.parametrize("precision", PRECISIONS)
def test_bad_input_recovers(build, precision):
    """A NaN tick gives the fallback and status BAD_INPUT; the next valid tick equals a fresh start."""
    ctl = build(with_precision(example_dict("testbed"), precision))
    good = (10.0, 50.0, 90.0, 0.0, 5.0)
    ctl.step(*good)
    res = ctl.step(np.nan, 0.0, 1.0, 0.0, 0.0)
    assert res.status[0] == twin.STATUS_BAD_INPUT and res.tau_m[0] == 0.0 and res.u[0] == 0.0
    after = ctl.step(*good)
    ctl.reset()
    fresh = ctl.step(*good)
    assert after.tau_m[0] == fresh.tau_m[0] and after.status[0] == fresh.status[0]


def test_solve_qp_rejects_bad_bounds(build):
    ctl = build(example_dict("testbed"))
    with pytest.raises(ValueError, match="u_min <= u_max"):
        ctl.solve_qp([0, 0], [1, 0], 10.0, -10.0)
    with pytest.raises(IndexError):
        ctl.solve_qp([0, 0], [1, 0], -10.0, 10.0, joint=3)


def test_workspace_size_matches_report(build):
    """report.json's workspace bytes equal sizeof(<name>_workspace) as the compiler lays it out."""
    ctl = build(example_dict("arm7"))
    from fjgen.emit import report_data

    assert ctl.workspace_bytes == report_data(ctl.design)["workspace_bytes"]


def test_multi_joint_step_is_per_joint(build):
    """One call steps all joints; each joint's result equals that joint alone."""
    data = example_dict("arm7")
    ctl = build(data)
    rng = np.random.default_rng(4)
    n = ctl.num_joints
    args = [rng.normal(scale=50, size=n) for _ in range(5)]
    together = ctl.step(*args)
    for j, jc in enumerate(data["joints"]):
        single = example_dict("arm7")
        single["name"] = f"arm7_only_{j}"
        single["joints"] = [jc]
        one = build(single)
        res = one.step(*[a[j] for a in args])
        assert res.tau_m[0] == together.tau_m[j]


def test_controller_dtype(build):
    assert build(example_dict("testbed")).step(1, 0, 2).tau_m.dtype == np.float32
    assert build(example_dict("paper_sim")).step(1, 0, 2).tau_m.dtype == np.float64
    assert fjgen.load_config(example_dict("paper_sim")).precision == "double"


@pytest.mark.parametrize(
    "name,precision,tol",
    [("testbed", "float", 2e-3), ("testbed", "double", 1e-9), ("paper_sim", "double", 1e-7)],
)
def test_active_set_solves_exactly(build, name, precision, tol):
    """The dual active-set kind reaches the exact QP solution (KKT-checked reference) from a cold
    start within its change budget; tolerance: float data and arithmetic, or double rounding."""
    ctl = build(with_precision(example_dict(name), precision, method="active_set", iterations=60))
    jd = ctl.design.joints[0]
    lim = jd.config.tau_m_max
    constrained = 0
    for row in _random_inputs(ctl.design, 60, 8)[:, 0]:
        x, xd = row[:2].astype(ctl.dtype), row[2:4].astype(ctl.dtype)
        lo, hi = float(ctl.dtype.type(-lim + row[4])), float(ctl.dtype.type(lim + row[4]))
        u, changes, status = ctl.solve_qp_full(x, xd, lo, hi)
        exact = jd.solve_exact(x, xd, lo, hi)
        assert abs(float(u[0]) - exact[0]) <= tol * lim, (u[0], exact[0])
        assert changes < 60
        constrained += status == twin.STATUS_CONSTRAINED
    assert constrained > 20


@pytest.mark.parametrize(
    "name,precision,target",
    [("testbed", "float", 1e-2), ("testbed", "double", 1e-4), ("paper_sim", "double", 1e-4)],
)
def test_active_set_meets_first_move_targets(name, precision, target):
    """The solver issue's first-move targets, over the generator's own random instance set."""
    data = with_precision(example_dict(name), precision, method="active_set", iterations=40)
    acc = fjgen.design(fjgen.load_config(data)).joints[0].accuracy
    assert acc.constrained_samples > 100
    assert acc.worst_first_move_error <= target


def _edge_disturbances(dtype, tau_m_min: float, tau_m_max: float) -> np.ndarray:
    """a_q_hat values where the rounding of the bound matters: signed zeros, the smallest
    subnormal, values that cancel a limit exactly or nearly, inexact decimals, huge values."""
    tiny = float(np.finfo(dtype).smallest_subnormal)
    eps = float(np.finfo(dtype).eps)
    vals = [0.0, -0.0, tiny, -tiny, 0.1, -0.1, 1.0 / 3.0, -2.0 / 3.0, 1e-7, -1e-7, 1e6 + 0.3, -7.7e6]
    for lim in (tau_m_min, tau_m_max):
        vals += [-lim, -lim * (1 + eps), -lim * (1 - eps), -lim + 1e-5, lim, 0.5 * lim + 1e-3]
    return np.array(vals)


@pytest.mark.parametrize(
    "name,precision",
    [("testbed", "float"), ("testbed", "double"), ("arm7", "float"), ("paper_sim", "double")],
)
def test_input_bounds_match_the_c_step_bit_for_bit(build, name, precision):
    """twin.input_bounds, the one Python form of the QP's box (lo = f(tau_m_min) + (f(a_q_hat) +
    f(tau_f_hat)), hi alike), equals the box the C step forms, bit for bit: a deeply saturated tick
    puts every move on one bound, so the step's u is that bound exactly (active set, fast
    gradient and explicit joints alike). Random and edge a_q_hat; with arm7's observer, tau_f_hat
    is nonzero from the second tick on and enters the bound too."""
    ctl = build(with_precision(example_dict(name), precision, method="auto"))
    des = ctl.design
    dt = des.dtype
    nj = len(des.joints)
    rng = np.random.default_rng(20261214)
    rand = instances.random_inputs(des, 120, 77)[:, 4, :]  # (120, J) a_q_hat as the analysis draws it
    logs = 10.0 ** rng.uniform(-8, 6, (120, nj)) * rng.choice([-1.0, 1.0], (120, nj))
    edges = [_edge_disturbances(dt, jd.config.tau_m_min, jd.config.tau_m_max) for jd in des.joints]
    n_edge = min(len(e) for e in edges)
    a_all = np.vstack([np.column_stack([e[:n_edge] for e in edges]), rand, logs])
    big = 1e12 if precision == "float" else 1e15  # far beyond every bound: all moves saturate
    differs = 0
    for k, a in enumerate(a_all):
        theta_dot = rng.normal(scale=5.0, size=nj)
        sides = {}
        for sign in (1.0, -1.0):
            # the torque far off, tau_d = 0: with mpc.offset_free the box is shifted by tau_d, which a
            # huge tau_d would swamp in float (the motor torque stays within its limits even so)
            res = ctl.step(sign * big * np.ones(nj), np.zeros(nj), np.zeros(nj), np.zeros(nj), a, theta_dot)
            assert np.all(res.status == twin.STATUS_CONSTRAINED), (k, res.status)
            sides[sign] = res
        for j, jd in enumerate(des.joints):
            c = jd.config
            u = {float(sides[s].u[j]) for s in sides}
            lo_hi = set()
            for s in sides:  # the observer's estimate of that tick (0 without one)
                lo, hi = twin.input_bounds(dt, c.tau_m_min, c.tau_m_max, a[j], sides[s].tau_f_hat[j])
                lo_hi |= {float(lo), float(hi)}
                assert dt.type(sides[s].u[j]) in (lo, hi), (k, j, sides[s].u[j], lo, hi)
            assert u <= lo_hi and len(u) == 2, (k, j, u, lo_hi)
            # other data paths are not what the C computes: without the observer's term, or (in
            # float) the bound rounded once, f(tau_m_min + a)
            if des.has_observer:
                wrong = twin.input_bounds(dt, c.tau_m_min, c.tau_m_max, a[j])
                differs += not {float(wrong[0]), float(wrong[1])} >= u
            elif precision == "float":
                differs += float(dt.type(c.tau_m_min + float(a[j]))) not in u
        ctl.reset()
    if des.has_observer or precision == "float":  # in double the two sums are one and the same
        assert differs > 0  # the check tells the data paths apart (testbed float: 13 of 264 differ)


def test_solve_qp_overflow_is_numeric_with_zero_moves(build):
    """``make fuzz`` found huge finite inputs for which solve_qp returned CONSTRAINED with NaN
    moves (arm7, joint 0): now NUMERIC with every move 0, as the step answers."""
    ctl = build(example_dict("arm7"))
    cases = [
        (
            (-(2.0**125), 0.0),
            (float.fromhex("0x1.4d38p-136"), float.fromhex("-0x1.4f4f4ep-48")),
            -200.0,
            200.0,
        ),
        (
            (float.fromhex("0x1.fcc0cp-72"), float.fromhex("0x1.565656p-41")),
            (float.fromhex("0x1.565656p-41"), float.fromhex("0x1.565656p-41")),
            float.fromhex("-0x1.565656p+127"),
            float.fromhex("-0x1.565656p+127"),
        ),
    ]
    numeric = 0
    for x, xd, lo, hi in cases:
        u, _, status = ctl.solve_qp_full(x, xd, lo, hi, 0)
        assert np.all(np.isfinite(u)), (x, xd, u)
        if status == twin.STATUS_NUMERIC:
            numeric += 1
            assert np.all(u == 0.0)
    assert numeric >= 1  # the first case overflows in the active set on every build

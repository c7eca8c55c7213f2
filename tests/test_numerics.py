"""Numerics of stages 2-3 against independent computations (scipy ODE integration, casadi)."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.integrate
from conftest import EXAMPLES, example_dict

import fjgen
from fjgen import qp
from fjgen.solvers import instances, reference, tables, twin


def _joint(name: str, **mpc):
    """The example's first joint with ``mpc`` settings changed, solved by a fast gradient with a
    fixed budget: these tests check the model, the condensed QP and the unconstrained law, which
    no solver analysis changes, and the analysis of an example (its explicit law, an MCR joint's
    in minutes) would make them the slowest of the fast lane."""
    data = example_dict(name)
    data["mpc"].update(mpc)
    data["solver"] = {"method": "fast_gradient", "iterations": 30}
    return fjgen.design(fjgen.load_config(data)).joints[0]


@pytest.mark.parametrize("name", ["paper_sim", "testbed"])
def test_zoh_matches_ode_integration(name):
    """A_d, B_d (eqs. 7-8) against integrating B K^-1 tau'' + tau = u over T with u held."""
    jd = _joint(name)
    b, k, t = jd.config.motor_inertia, jd.config.stiffness, jd.config.mpc.prediction_dt

    def rhs(_t, s, u):
        return [s[1], (k / b) * (u - s[0])]

    for x0, u in (([1.0, 0.0], 0.0), ([0.0, 1.0], 0.0), ([0.0, 0.0], 1.0)):
        sol = scipy.integrate.solve_ivp(rhs, (0, t), x0, args=(u,), rtol=1e-12, atol=1e-14, method="DOP853")
        xt = sol.y[:, -1]
        expect = jd.A_d @ np.array(x0) + jd.B_d[:, 0] * u
        np.testing.assert_allclose(xt, expect, rtol=1e-9, atol=1e-12)


def test_prediction_matches_simulation():
    """F_x x + F_u U equals stepping x+ = A_d x + B_d u for N steps."""
    jd = _joint("testbed")
    rng = np.random.default_rng(0)
    x = rng.normal(size=2)
    u = rng.normal(size=jd.config.mpc.horizon)
    traj, s = [], x.copy()
    for uk in u:
        s = jd.A_d @ s + jd.B_d[:, 0] * uk
        traj.append(s)
    np.testing.assert_allclose(jd.F_x @ x + jd.F_u @ u, np.concatenate(traj), rtol=1e-12, atol=1e-12)


def test_blocking_matrix():
    np.testing.assert_array_equal(qp.blocking_matrix((2, 2, 2)), np.kron(np.eye(3), np.ones((2, 1))))
    np.testing.assert_array_equal(qp.blocking_matrix((1,) * 4), np.eye(4))
    p = qp.blocking_matrix((1, 3))
    np.testing.assert_array_equal(p, [[1, 0], [0, 1], [0, 1], [0, 1]])


def test_table2_gains():
    """The paper's Table 2: K_tau = 3429.8, D_tau = 118.2 from Q_tau = 250, Q_tau_dot = 0.1, R = 1e-3.

    D_tau agrees to 0.02 %; K_tau comes out 3413.0, 0.5 % below the printed value (the paper does
    not say how it discretised; ZOH at T = 10 ms is what SPEC section 1 fixes).
    """
    g = _joint("testbed").gains
    assert g["D_tau_table2"] == pytest.approx(118.2, rel=2e-4)
    assert g["K_tau_table2"] == pytest.approx(3429.8, rel=6e-3)
    assert g["K_tau_equivalent"] == pytest.approx(g["K_tau_table2"] + 374.0 / 0.6, rel=1e-12)


def test_spectrum_matches_issue_figures():
    """Condition numbers quoted in the solver issue: 3.7e4 (paper_sim), 415 (testbed)."""
    assert _joint("paper_sim").fgm.condition_number == pytest.approx(3.7e4, rel=0.02)
    assert _joint("testbed").fgm.condition_number == pytest.approx(415, rel=0.01)


def test_reference_models():
    """MNR: K_c = K_x (pure error feedback). MCR with Q_tau_dot = 0: no use of tau_d'."""
    mnr = _joint("testbed", reference="mnr")
    np.testing.assert_allclose(mnr.K_c, mnr.K_x, rtol=1e-12)
    assert mnr.uses_tau_d_dot
    mcr = _joint("paper_sim", reference="mcr")
    assert mcr.K_c[1] == 0.0 and not mcr.uses_tau_d_dot
    np.testing.assert_array_equal(mcr.G_r[:, 1], 0.0)


def _casadi_qp(jd, reference: str):
    """The QP built symbolically in casadi from the continuous model, integrated by CVODES."""
    ca = pytest.importorskip("casadi")
    b, k = jd.config.motor_inertia, jd.config.stiffness
    mpc = jd.config.mpc
    x = ca.SX.sym("x", 2)
    u = ca.SX.sym("u")
    ode = ca.vertcat(x[1], (k / b) * (u - x[0]))
    step = ca.integrator(
        "F",
        "cvodes",
        {"x": x, "p": u, "ode": ode},
        0.0,
        mpc.prediction_dt,
        {"abstol": 1e-13, "reltol": 1e-13},
    )
    ubar = ca.MX.sym("U", len(mpc.blocking))
    x0 = ca.MX.sym("x0", 2)
    xd = ca.MX.sym("xd", 2)
    moves = [ubar[i] for i, n in enumerate(mpc.blocking) for _ in range(n)]
    cost = 0
    xk, rk = x0, xd
    for uk in moves:
        xk = step(x0=xk, p=uk)["xf"]
        if reference == "mnr":  # eq. (20): free motion of the torque model from x_d
            rk = step(x0=rk, p=0)["xf"]
        err = xk - rk
        cost += mpc.q_tau * err[0] ** 2 + mpc.q_tau_dot * err[1] ** 2 + mpc.r * uk**2
    return ca, ca.Function("qp", [ubar, x0, xd], [cost, ca.gradient(cost, ubar), ca.hessian(cost, ubar)[0]])


@pytest.mark.parametrize("name,reference", [("testbed", "mnr"), ("testbed", "mcr"), ("paper_sim", "mcr")])
def test_condensed_qp_against_casadi(name, reference):
    """H and G (eqs. 18-20) against casadi's derivatives of the symbolic cost."""
    jd = _joint(name, reference=reference)
    ca, f = _casadi_qp(jd, reference)
    m = jd.moves
    rng = np.random.default_rng(3)
    for _ in range(3):
        x0 = rng.normal(size=2) * [50, 500]
        xd = rng.normal(size=2) * [50, 500]
        _, grad0, hess = f(np.zeros(m), x0, xd)
        # cost = U'HU + G'U + const, so its Hessian is 2H and its gradient at U = 0 is G
        np.testing.assert_allclose(np.array(hess) / 2, jd.H, rtol=1e-7, atol=1e-9 * np.abs(jd.H).max())
        g = jd.G_x @ x0 + jd.G_r @ xd
        np.testing.assert_allclose(np.array(grad0).ravel(), g, rtol=1e-7, atol=1e-7 * np.abs(g).max())


@pytest.mark.parametrize("name", ["paper_sim", "testbed"])
def test_exact_box_qp_against_qpoases(name):
    """solve_box_qp (the reference of the tests and the report) against casadi's qpOASES.

    300 instances of the report's distribution, a quarter near the reference; tolerance 1e-6 of
    the motor range on every move. (On paper_sim scipy's BVLS fails this test.)
    """
    ca = pytest.importorskip("casadi")
    jd = _joint(name)
    m = jd.moves
    hsym = ca.DM(2 * jd.H)
    solver = ca.conic(
        "S",
        "qpoases",
        {"h": hsym.sparsity(), "a": ca.Sparsity(0, m)},
        {"printLevel": "none", "terminationTolerance": 1e-14},
    )
    lim = jd.config.tau_m_max
    active = 0
    for row in instances.random_inputs([jd.config], 300, 7, near_every=4)[:, :, 0]:
        x, xd, a = row[0:2], row[2:4], row[4]
        g = jd.G_x @ x + jd.G_r @ xd
        lo, hi = -lim + a, lim + a
        ours = reference.solve_box_qp(jd.H, g, np.full(m, lo), np.full(m, hi))
        ref = np.array(solver(h=hsym, g=g, lbx=lo, ubx=hi)["x"]).ravel()
        np.testing.assert_allclose(ours, ref, atol=1e-6 * lim)
        active += np.any(np.isclose(ours, lo) | np.isclose(ours, hi))
    assert active > 100  # the instances do exercise the bounds


def test_unconstrained_law_is_eq23():
    """U_x, U_r reproduce -1/2 H^-1 G, and K_x is the explicit first row of eq. (23)."""
    jd = _joint("testbed", reference="mcr")
    e1 = np.zeros(jd.moves)
    e1[0] = 1
    w = np.linalg.solve(jd.H, jd.P.T @ jd.F_u.T @ jd.Qbar)
    np.testing.assert_allclose(jd.K_x, e1 @ w @ jd.F_x, rtol=1e-10)
    np.testing.assert_allclose(
        jd.K_c, e1 @ w @ np.kron(np.ones((jd.config.mpc.horizon, 1)), np.eye(2)), rtol=1e-10
    )


def test_shift_matrix():
    """Shift by a full prediction step is the classic shift; by a fraction it interpolates."""
    s = tables.shift_matrix((1, 1, 1), 0.01, 0.01)
    np.testing.assert_allclose(s, [[0, 1, 0], [0, 0, 1], [0, 0, 1]])
    s = tables.shift_matrix((1, 1), 0.01, 0.0025)
    np.testing.assert_allclose(s, [[0.75, 0.25], [0, 1]])
    np.testing.assert_allclose(tables.shift_matrix((1, 2, 3), 0.004, 1 / 3000).sum(axis=1), 1.0)


def test_fgm_converges_to_exact():
    """The FGM twin (double) with a large budget reaches the exact box-QP solution."""
    jd = _joint("testbed")
    p = jd.fgm
    rng = np.random.default_rng(1)
    for _ in range(10):
        g = jd.G_x @ (rng.uniform(-1.5, 1.5, 2) * [100, 2500])
        lo, hi = -100.0, 100.0
        z = twin.fgm(p.iteration_matrix, g / p.lipschitz, lo, hi, p.momentum, 3000, np.zeros(jd.moves))
        exact = reference.solve_box_qp(jd.H, g, np.full(jd.moves, lo), np.full(jd.moves, hi))
        np.testing.assert_allclose(z, exact, atol=1e-6)


def test_cached_design_is_read_only():
    """A cached design is shared: its gains and arrays refuse writes (they would change what every
    later design() of the same config returns, the simulation's default FBL gains included)."""
    des = fjgen.design(fjgen.load_config(EXAMPLES / "testbed.yaml"))
    jd = des.joints[0]
    with pytest.raises(TypeError):
        jd.gains["K_tau_equivalent"] = 0.0  # type: ignore[index]
    with pytest.raises(ValueError):
        jd.H[0, 0] = 0.0
    with pytest.raises(ValueError):
        jd.tables.ux[0, 0] = 0.0

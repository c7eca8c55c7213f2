"""The offset-free variant (``mpc.offset_free``, SPEC section 12): static gain 1 whatever the
weights, the generated C bit for bit its twin for every solver kind, its first move against an
exact QP written here in absolute coordinates, and the contact scenario's held torque."""

from __future__ import annotations

import copy
from typing import Any

import numpy as np
import pytest
import scipy.linalg
from conftest import example_dict, missing_system_tool, with_precision

import fjgen
from fjgen.config import ConfigError
from fjgen.design import unconstrained_law
from fjgen.solvers import reference, twin

pytestmark = pytest.mark.slow

#: The three series-elastic joints of issue 20 (K/B = 8,000, 10,000, 20,000) and the testbed's weights.
SEA_JOINTS = ((0.15, 1200.0), (0.3, 3000.0), (0.5, 10000.0))


def _sea_config(motor_inertia: float, stiffness: float, ref: str, offset_free: bool) -> dict[str, Any]:
    return {
        "name": "sea",
        "precision": "double",
        "control_rate_hz": 4000,
        "mpc": {
            "reference": ref,
            "prediction_dt": 0.01,
            "horizon": 10,
            "moves": 10,
            "q_tau": 250.0,
            "q_tau_dot": 0.1,
            "r": 1e-3,
            "offset_free": offset_free,
        },
        "solver": {"method": "active_set"},
        "joints": [
            {
                "name": "j1",
                "motor_inertia": motor_inertia,
                "stiffness": stiffness,
                "link_inertia": 0.8,
                "tau_m_max": 40.0,
            }
        ],
    }


def _paper_joints(ref: str, offset_free: bool) -> list[fjgen.config.JointConfig]:
    out = []
    for name in ("paper_sim", "testbed"):
        data = example_dict(name)
        data["mpc"]["reference"] = ref
        data["mpc"]["offset_free"] = offset_free
        out.append(fjgen.load_config(data).joints[0])
    return out


def _all_joints(ref: str, offset_free: bool) -> list[fjgen.config.JointConfig]:
    sea = [fjgen.load_config(_sea_config(b, k, ref, offset_free)).joints[0] for b, k in SEA_JOINTS]
    return _paper_joints(ref, offset_free) + sea


def _static_gain(joint: fjgen.config.JointConfig, k_x: np.ndarray, k_c: np.ndarray) -> float:
    """tau / tau_d at rest of the torque model (ZOH, T) closed by u = -K_x x + K_c (tau_d, 0),
    built here from the model's matrices: x = (I - A_d + B_d K_x)^-1 B_d K_c x_d."""
    w2 = joint.stiffness / joint.motor_inertia
    a_c = np.array([[0.0, 1.0], [-w2, 0.0]])
    b_c = np.array([[0.0], [w2]])
    t = joint.mpc.prediction_dt
    aug = np.zeros((3, 3))
    aug[:2, :2], aug[:2, 2:] = a_c, b_c
    phi = scipy.linalg.expm(aug * t)
    a_d, b_d = phi[:2, :2], phi[:2, 2:]
    closed = np.eye(2) - a_d + b_d @ k_x.reshape(1, 2)
    x_ss = np.linalg.solve(closed, b_d[:, 0] * (k_c[0] * 1.0))
    return float(x_ss[0])


@pytest.mark.parametrize("ref", ["mnr", "mcr"])
def test_static_gain_is_one(ref):
    """Offset-free: tau / tau_d = 1 within 1e-6 at rest for the paper joints and the series-elastic
    joints, computed from A_d, B_d, K_x, K_c; the paper's formulation misses it (it flips the sign
    on the stiff joints for MNR)."""
    paper_gains = []
    for joint, paper in zip(_all_joints(ref, True), _all_joints(ref, False), strict=True):
        law = unconstrained_law(joint)
        assert abs(_static_gain(joint, law.K_x, law.K_c) - 1.0) <= 1e-6
        base = unconstrained_law(paper)
        np.testing.assert_array_equal(law.K_x, base.K_x)  # the feedback part is the paper's
        paper_gains.append(_static_gain(paper, base.K_x, base.K_c))
    if ref == "mnr":  # issue 20: the testbed holds 0.85, the series-elastic joints invert
        assert abs(paper_gains[1] - 0.85) < 0.01 and max(paper_gains[2:]) < 0.0, paper_gains


def test_mnr_tables_and_config():
    """MNR offset-free keeps the paper's tables (only the shift moves), the key is validated, and
    ``offset_free: false`` hashes as a config without the key."""
    data = example_dict("testbed")
    base = fjgen.load_config(data)
    on = copy.deepcopy(data)
    on["mpc"]["offset_free"] = True
    off = copy.deepcopy(data)
    off["mpc"]["offset_free"] = False
    assert fjgen.load_config(off).digest() == base.digest() != fjgen.load_config(on).digest()
    a, b = unconstrained_law(base.joints[0]), unconstrained_law(fjgen.load_config(on).joints[0])
    for name in ("H", "G_x", "G_r", "U_x", "U_r"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name))
    np.testing.assert_array_equal(b.K_c, a.K_x + [1.0, 0.0])
    bad = copy.deepcopy(data)
    bad["joints"][0]["mpc"] = {"offset_free": "yes"}
    with pytest.raises(ConfigError, match=r"joints\[0\]\.mpc\.offset_free: must be true or false, got 'yes'"):
        fjgen.load_config(bad)


# ---- the generated C against the twin and against an exact QP --------------------------------

#: Solver kinds; "state_rows" is the active set with a bounded prediction, "state_explicit" the
#: explicit law with it (MNR only: MCR's five-dimensional partition with rows takes minutes).
KINDS = ("fast_gradient", "active_set", "explicit", "state_rows")
CASES = [(k, r) for k in KINDS for r in ("mnr", "mcr")] + [("state_explicit", "mnr")]


def _kind_config(kind: str, ref: str, precision: str) -> dict[str, Any]:
    """An offset-free testbed variant of each solver kind (five moves where the law partitions)."""
    if kind in ("state_rows", "state_explicit"):
        data = example_dict("testbed_gearbox_explicit")  # one bounded step, five moves
        data["mpc"]["constraints"]["tau"] = [-60.0, 60.0]
        solver: dict[str, Any] = {"method": "active_set"}
        if kind == "state_explicit":  # double tables are twice the float ones
            solver = {"method": "explicit", "max_table_bytes": 65536}
    else:
        data = example_dict("testbed_explicit" if kind == "explicit" else "testbed")
        solver = {"method": kind}  # the fast gradient's budget chosen offline
    data["mpc"]["reference"] = ref
    data["mpc"]["offset_free"] = True
    data["name"] = f"of_{kind}_{ref}"
    return with_precision(data, precision, **solver)


def _ticks(jd, rng: np.random.Generator, n: int) -> np.ndarray:
    """Random ticks (tau, tau', tau_d, tau_d', a_q_hat) over 1.5 times the ranges, a third of them
    near rest at the reference (the fast path)."""
    lim = max(abs(jd.config.tau_m_min), abs(jd.config.tau_m_max))
    w = jd.natural_frequency
    out = rng.uniform(-1, 1, (n, 5)) * np.array([lim, lim * w, lim, lim * w, 0.3 * lim]) * 1.5
    near = out[::3]
    near[:, 0:2] = near[:, 2:4] * 0.5
    near[:, 2:4] = near[:, 0:2] + rng.normal(size=(len(near), 2)) * [1e-2 * lim, 1e-2 * lim * w]
    return out


@pytest.mark.parametrize("precision", ["float", "double"])
@pytest.mark.parametrize(("kind", "ref"), CASES)
def test_c_matches_twin(build, kind, ref, precision):
    """Every tick of the generated C (warm start carried) and every cold solve_qp equal the twin
    bit for bit, for each solver kind with offset_free on."""
    ctl = build(_kind_config(kind, ref, precision))
    jd = ctl.design.joints[0]
    want = {"state_rows": "active_set", "state_explicit": "explicit"}.get(kind, kind)
    assert jd.tables.method == want and jd.tables.offset_free
    assert (jd.tables.sc_td is not None) == kind.startswith("state")
    tw = ctl.design.step_twin(0)
    rng = np.random.default_rng(20)
    statuses = set()
    for row in _ticks(jd, rng, 300):
        res = ctl.step(*row)
        tau_m, u, iters, status = tw.step(*row)
        assert (res.status[0], res.iterations[0]) == (status, iters)
        np.testing.assert_array_equal(res.tau_m[0], tau_m)
        np.testing.assert_array_equal(res.u[0], u)
        statuses.add(status)
    assert {twin.STATUS_UNCONSTRAINED, twin.STATUS_CONSTRAINED} <= statuses
    dt = ctl.dtype
    for row in _ticks(jd, rng, 60):
        x, xd = row[0:2].astype(dt), row[2:4].astype(dt)
        if not jd.uses_tau_d_dot:
            xd[1] = 0
        lo, hi = twin.input_bounds(dt, jd.config.tau_m_min, jd.config.tau_m_max, row[4])
        moves, _, st = ctl.solve_qp_full(x, xd, float(lo), float(hi))
        expect, _ = twin.solve_cold(jd.tables, x, xd, lo, hi)
        assert st != twin.STATUS_BAD_ARGUMENT
        np.testing.assert_array_equal(moves, expect)


@pytest.mark.parametrize("kind", ["active_set", "explicit"])
def test_solve_qp_with_a_bad_tau_d_is_numeric(build, kind):
    """Found by make fuzz: good bounds with a tau_d that is NaN, infinite or shifts them past the
    float range give NUMERIC and every move 0 (as any other result that is not finite), not
    BAD_ARGUMENT, which the header keeps for bad bounds."""
    ctl = build(_kind_config(kind, "mnr", "float"))
    for tau_d in (np.nan, np.inf, -3.0e38):
        u, _, status = ctl.solve_qp_full([0.0, 0.0], [tau_d, 0.0], 3.0e38, 3.0e38)
        assert status == 3 and np.all(u == 0.0), (tau_d, status, u)
    u, _, status = ctl.solve_qp_full([0.0, 0.0], [np.nan, 0.0], 1.0, -1.0)
    assert status == 4  # bad bounds stay BAD_ARGUMENT
    u, _, status = ctl.solve_qp_full([0.0, 0.0], [10.0, 0.0], -50.0, 50.0)
    assert status in (0, 1) and np.isfinite(u).all()


def _exact_absolute(jd, x: np.ndarray, xd: np.ndarray, a_q_hat: float) -> float:
    """The first move of the offset-free QP written out in absolute coordinates, in double:
    ``sum (x_j - r_j)' Q (x_j - r_j) + R (u_{j-1} - tau_d)^2`` over the prediction, with MNR's
    reference ``r_j = x_ss + A_d^j (x_d - x_ss)`` and MCR's ``r_j = x_d``, the box of the motor
    limits, and state rows where configured (soft, the tables' weight)."""
    c = jd.config
    mpc = c.mpc
    n = mpc.horizon
    w2 = c.stiffness / c.motor_inertia
    aug = np.zeros((3, 3))
    aug[0, 1], aug[1, 0], aug[1, 2] = 1.0, -w2, w2
    phi = scipy.linalg.expm(aug * mpc.prediction_dt)
    a_d, b_d = phi[:2, :2], phi[:2, 2]
    p = np.zeros((n, len(mpc.blocking)))
    row = 0
    for i, length in enumerate(mpc.blocking):
        p[row : row + length, i] = 1.0
        row += length
    f_x = np.zeros((2 * n, 2))
    f_u = np.zeros((2 * n, n))
    power = np.eye(2)
    for j in range(n):
        power = a_d @ power
        f_x[2 * j : 2 * j + 2] = power
        for i in range(j + 1):
            f_u[2 * j : 2 * j + 2, i] = np.linalg.matrix_power(a_d, j - i) @ b_d
    x_ss = np.array([xd[0], 0.0])
    if mpc.reference == "mnr":
        rref = np.concatenate([x_ss + np.linalg.matrix_power(a_d, j + 1) @ (xd - x_ss) for j in range(n)])
    else:
        rref = np.tile(xd, n)
    qbar = np.diag(np.tile([mpc.q_tau, mpc.q_tau_dot], n))
    fup = f_u @ p
    # U' H U + G' U + const with X - Rref = F_x x + F_u P U - Rref and R (P U - tau_d 1)^2
    h = fup.T @ qbar @ fup + mpc.r * p.T @ p
    g = 2.0 * fup.T @ qbar @ (f_x @ x - rref) - 2.0 * mpc.r * xd[0] * p.T @ np.ones(n)
    m = p.shape[1]
    lo, hi = c.tau_m_min + a_q_hat, c.tau_m_max + a_q_hat
    if mpc.constraints is None:
        return float(reference.solve_box_qp(h, g, np.full(m, lo), np.full(m, hi))[0])
    sc = mpc.constraints
    rows, rhs, scales = [], [], []
    for j in sc.steps:
        r = 2 * (j - 1)
        pred = float(f_x[r] @ x)
        half = 0.5 * (sc.tau[1] - sc.tau[0])
        rows += [fup[r], -fup[r]]
        rhs += [sc.tau[1] - pred, pred - sc.tau[0]]
        scales += [half, half]
    t = jd.tables
    e, f, scale = np.array(rows), np.array(rhs), np.array(scales)
    sol = reference.solve_soft_qp(h, g, lo, hi, e, f, scale, float(t.sc_weight), float(t.sc_rho2) / 2)[0]
    return float(sol[0])


#: First-move tolerance against the exact QP [Nm]: the fast gradient's fixed budget (chosen offline
#: for a worst error near 1e-2 Nm on the analysis' instances, cold) is the loosest; the others are
#: exact up to rounding (float: the inputs and the tables rounded to single precision).
EXACT_TOL = {"fast_gradient": 0.05, "active_set": 1e-2, "explicit": 1e-2, "state_rows": 1e-2}
EXACT_TOL["state_explicit"] = EXACT_TOL["explicit"]


@pytest.mark.parametrize(("kind", "ref"), CASES)
def test_first_move_against_exact_qp(build, kind, ref):
    """The C's first move (a cold step, and solve_qp with the step's bounds on u) against the
    offset-free QP solved exactly in absolute coordinates; double within 1e-6 for the exact kinds."""
    for precision in ("float", "double"):
        ctl = build(_kind_config(kind, ref, precision))
        jd = ctl.design.joints[0]
        rng = np.random.default_rng(7)
        tol = EXACT_TOL[kind] if precision == "float" or kind == "fast_gradient" else 1e-6
        worst = 0.0
        for row in _ticks(jd, rng, 80):
            ctl.reset()
            xd = row[2:4].copy()
            if not jd.uses_tau_d_dot:
                xd[1] = 0.0
            res = ctl.step(*row)
            exact = _exact_absolute(jd, row[0:2], xd, float(row[4]))
            # solve_qp keeps its meaning: bounds on u itself, absolute moves
            lo = jd.config.tau_m_min + float(row[4])
            moves = ctl.solve_qp(row[0:2], xd, lo, lo + (jd.config.tau_m_max - jd.config.tau_m_min))
            worst = max(worst, abs(float(res.u[0]) - exact), abs(float(moves[0]) - exact))
        assert worst <= tol, (precision, worst)


# ---- closed loop -------------------------------------------------------------------------------


def test_contact_holds_the_reference(tmp_path):
    """The testbed's contact scenario (fjgen.sim.simulate, the generated C in float): offset-free
    MCR and MNR hold tau_d = base_torque (below the motor limit) within 2 % at the end of the rise
    and just before the release; the paper's MNR falls short there by more than 10 %, its static
    gain k_tau / (1 + k_tau)."""
    from fjgen.sim import simulate
    from fjgen.studies.offset_study import offset_free

    config = fjgen.load_config(example_dict("testbed"))
    contact = config.simulation.contact
    assert contact.base_torque < config.joints[0].tau_m_max

    def held(tr) -> tuple[float, float]:
        k_rise = int(np.searchsorted(tr.t, contact.rise_time))
        k_hold = int(np.searchsorted(tr.t, contact.release_time)) - 1
        for k in (k_rise, k_hold):
            assert tr.tau_d[k, 0] == pytest.approx(contact.base_torque, rel=1e-9)
        return tr.tau[k_rise, 0] / contact.base_torque, tr.tau[k_hold, 0] / contact.base_torque

    for ref in ("mcr", "mnr"):
        tr = simulate(offset_free(config), "contact", ref, workdir=tmp_path / ref)
        for ratio in held(tr):
            assert abs(ratio - 1.0) <= 0.02, (ref, ratio)
    paper = simulate(config, "contact", "mnr", workdir=tmp_path / "paper")
    k_tau = unconstrained_law(config.joints[0]).K_x[0]
    rise, hold = held(paper)
    assert hold < 0.9 and rise < 0.9
    assert hold == pytest.approx(k_tau / (1.0 + k_tau), abs=0.01)


@pytest.mark.qemu
def test_qemu_replay(tmp_path):
    """An offset-free state-row joint (MCR, float: rows with a tau_d coefficient) on the emulated
    Cortex-M4F replays the host's vectors (tests/test_firmware.py's harness)."""
    from test_firmware import fw

    missing = fw.missing_tools()
    if missing:
        missing_system_tool(f"not run: {', '.join(missing)} missing; install with: {fw.INSTALL_HINT}")
    cfg = fjgen.load_config(_kind_config("state_rows", "mcr", "float"))
    r = fw.build_and_run_target(cfg, tmp_path / "fw")
    assert r.passed, r.output
    assert r.selftest == 0
    for s in r.sets:
        assert s["max_dev"] <= s["tol"] and s["over"] == 0 and s["status_mismatch"] == 0

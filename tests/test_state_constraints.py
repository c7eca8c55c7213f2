"""State bounds (paper eq. 14, SPEC section 11) in the active-set kind: the generated C against its
numpy twin bit for bit (host and Cortex-M4F), and against an independent solver (qpOASES through
casadi, the shared slack written out as a variable) at the accuracy targets; the fast path, the
status and the guarantees under hostile inputs."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from conftest import example_dict

import fjgen
from fjgen.sim import simulate
from fjgen.solvers import instances, reference, twin

PRECISIONS = ("float", "double")
#: Worst first-move error against the independent solver [Nm] (issue 14).
TARGET = {"float": 1e-2, "double": 1e-4}
BOUND = 80.0  #: the gearbox rating of the issue's study [Nm]


def bounded(precision: str, tau=(-BOUND, BOUND), tau_dot=None, steps="all") -> dict:
    data = example_dict("testbed")
    data["precision"] = precision
    data["name"] = f"testbed_sc_{precision}{'_tau' if tau else ''}{'_rate' if tau_dot else ''}"
    sc: dict = {"steps": steps, "weight": "auto"}
    if tau is not None:
        sc["tau"] = list(tau)
    if tau_dot is not None:
        sc["tau_dot"] = list(tau_dot)
    data["mpc"]["constraints"] = sc
    return data


def draws(des, n: int, seed: int) -> np.ndarray:
    """(n, 6) ticks of joint 0: half from the generator's random draw (its own seed), half with
    tau, tau_d within 1.3 times the bound, where the rows are active or out of reach."""
    a = instances.random_inputs(des, n // 2, seed)[:, :, 0]
    b = instances.random_inputs(des, n - n // 2, seed + 1)[:, :, 0]
    rng = np.random.default_rng(seed)
    b[:, 0] = rng.uniform(-1.3, 1.3, len(b)) * BOUND
    b[:, 2] = rng.uniform(-1.3, 1.3, len(b)) * BOUND
    return np.concatenate([a, b])


def soft_problem(jd, x, lo, hi):
    """The rows E U <= e, their slack scales and the weights of the joint's bounds at state x,
    unnormalised, in double, from the design's prediction matrices (not from the C tables)."""
    sc = jd.config.mpc.constraints
    fup = jd.F_u @ jd.P
    rows, rhs, scales = [], [], []
    for j in sc.steps:
        for comp, bound in ((0, sc.tau), (1, sc.tau_dot)):
            if bound is None:
                continue
            r = 2 * (j - 1) + comp
            pred = jd.F_x[r] @ x
            half = 0.5 * (bound[1] - bound[0])
            rows += [fup[r], -fup[r]]
            rhs += [bound[1] - pred, pred - bound[0]]
            scales += [half, half]
    t = jd.tables
    return np.array(rows), np.array(rhs), np.array(scales), float(t.sc_weight), float(t.sc_rho2) / 2.0


def closed_loop_ticks(data: dict) -> np.ndarray:
    """The inputs of every tick of the contact scenario in closed loop with the bounded
    controller (the generated C), (ticks, 6)."""
    cfg = fjgen.load_config(data)
    rec: list[np.ndarray] = []
    simulate(cfg, "contact", "mpc", record=rec)
    return np.stack(rec)[:, :, 0]


@pytest.mark.parametrize("rate", [False, True])
@pytest.mark.parametrize("precision", PRECISIONS)
def test_step_matches_twin(build, precision, rate):
    """Ticks in sequence: tau_m, u, iterations and status of the C equal the twin's bit for bit,
    and all three outcomes occur (fast path, hard solution, relaxation)."""
    data = bounded(precision, tau_dot=(-4000.0, 4000.0) if rate else None)
    ctl = build(data)
    tw = ctl.design.step_twin(0)
    seen = set()
    for row in draws(ctl.design, 300, 21):
        res = ctl.step(*row[:5, None])
        tau_m, u, iters, status = tw.step(*row[:5])
        assert (res.status[0], res.iterations[0]) == (status, iters)
        np.testing.assert_array_equal(res.tau_m[0], tau_m)
        np.testing.assert_array_equal(res.u[0], u)
        seen.add(status)
    assert seen == {twin.STATUS_UNCONSTRAINED, twin.STATUS_CONSTRAINED, twin.STATUS_STATE_BOUND_RELAXED}


@pytest.mark.parametrize("precision", PRECISIONS)
def test_first_move_matches_independent_solver(build, precision):
    """Cold solves of random and closed-loop QPs: the first move of the generated C within the
    target of qpOASES on the same soft formulation (hard when feasible, else the shared slack
    with the same w and rho), and the status says RELAXED exactly when the independent solver
    needs a slack (a band of 1e-6 relative slack excepted, where either is right)."""
    data = bounded(precision)
    ctl = build(data)
    jd = ctl.design.joints[0]
    ticks = np.concatenate([draws(ctl.design, 300, 31), closed_loop_ticks(data)[::15]])
    worst = 0.0
    relaxed_seen = hard_seen = 0
    for row in ticks:
        tau, tau_dot, tau_d, tau_d_dot, a = row[:5]
        lo, hi = jd.config.tau_m_min + a, jd.config.tau_m_max + a
        lo_t, hi_t = twin.input_bounds(ctl.design.dtype, jd.config.tau_m_min, jd.config.tau_m_max, a)
        x = np.array([tau, tau_dot], ctl.design.dtype).astype(float)
        xd = np.array([tau_d, tau_d_dot if jd.uses_tau_d_dot else 0.0], ctl.design.dtype).astype(float)
        u, _, status = ctl.solve_qp_full(x, xd, float(lo_t), float(hi_t))
        g = jd.G_x @ x + jd.G_r @ xd
        rows, rhs, scales, w, rho = soft_problem(jd, x, float(lo_t), float(hi_t))
        m = jd.moves
        u_ref, sigma = reference.solve_soft_qp(
            jd.H, g, np.full(m, float(lo_t)), np.full(m, float(hi_t)), rows, rhs, scales, w, rho
        )
        worst = max(worst, abs(float(u[0]) - float(u_ref[0])))
        if sigma > 1e-6:
            assert status == twin.STATUS_STATE_BOUND_RELAXED, (row, sigma)
            relaxed_seen += 1
        elif sigma == 0.0:
            assert status in (twin.STATUS_UNCONSTRAINED, twin.STATUS_CONSTRAINED), (row, status)
            hard_seen += 1
        assert lo <= lo_t + 1e-3 and hi >= hi_t - 1e-3
    assert relaxed_seen > 20 and hard_seen > 100
    assert worst <= TARGET[precision], worst


def test_inactive_rows_give_the_box_solution(build):
    """Where the bounds are far from reach the bounded controller equals the box-only one bit for
    bit: the fast path and the solver see the same QP (state rows only add checks)."""
    plain = example_dict("testbed")
    plain.update(name="testbed_box_as", solver={"method": "active_set"})
    box = build(plain)
    sc = build(bounded("float", tau=(-1e4, 1e4)))
    for row in draws(sc.design, 200, 41):
        row = row.copy()
        row[0] *= 0.5
        a = sc.step(*row[:5, None])
        b = box.step(*row[:5, None])
        if b.status[0] == twin.STATUS_UNCONSTRAINED:
            assert a.status[0] == twin.STATUS_UNCONSTRAINED
            np.testing.assert_array_equal(a.tau_m, b.tau_m)


@pytest.mark.parametrize("precision", PRECISIONS)
def test_hostile_inputs_keep_the_torque_in_limits(build, precision):
    """NaN, infinities and huge finite inputs with state rows: the torque is finite and within
    the motor limits, the statuses are those of the box-only step."""
    ctl = build(bounded(precision, tau_dot=(-4000.0, 4000.0)))
    jd = ctl.design.joints[0]
    tw = ctl.design.step_twin(0)
    for v in (np.nan, np.inf, -np.inf, 1e30, -1e30, 1e-40, 3e38 if precision == "float" else 1e300):
        for k in range(5):
            row = np.array([10.0, 0.0, 20.0, 0.0, 0.0])
            row[k] = v
            res = ctl.step(*row[:, None])
            ref = tw.step(*row)
            assert np.isfinite(res.tau_m[0]) and jd.config.tau_m_min <= res.tau_m[0] <= jd.config.tau_m_max
            assert res.status[0] == ref[3]
            np.testing.assert_array_equal(res.tau_m[0], ref[0])


@pytest.mark.qemu
@pytest.mark.parametrize("case", ["tau_all", "tau_rate_3"])
def test_cortex_m4f_matches_twin_and_cost_model(tmp_path, case):
    """On the emulated Cortex-M4F the bounded testbed answers random and closed-loop ticks bit for
    bit as the host twin, and no tick's instruction count exceeds the cost model's estimate for it
    with the model's margin (cost.certified), nor the bound at the budget (report.md); instances
    the model was not fitted on (other seeds, a mixed case)."""
    from test_firmware import fw

    missing = fw.missing_tools()
    if missing:
        from conftest import missing_system_tool

        missing_system_tool(f"not run: {', '.join(missing)} missing; install with: {fw.INSTALL_HINT}")
    from fjgen.solvers import analysis
    from fjgen.solvers import cost as m4

    if case == "tau_all":
        data = bounded("float")
    else:
        data = bounded("float", tau_dot=(-2000.0, 2000.0), steps=[1, 4, 8])
    cfg = fjgen.load_config(data)
    des = fjgen.design(cfg)
    jd = des.joints[0]
    ticks = np.concatenate([draws(des, 150, 51), closed_loop_ticks(data)[::40]])
    r = fw.build_and_run_target(cfg, tmp_path / "sc", instances=ticks[:, :, None])
    assert r.passed, r.output[-2000:]
    assert r.instances is not None and r.instances["max_dev"] == 0.0
    assert r.selftest == 0
    counts = np.array(r.instances["counts"])
    _, _, est = analysis._state_run(jd.tables, jd.config, ticks)
    solved = est > 0
    assert solved.sum() > 50
    assert np.all(counts[solved] <= [m4.certified(int(e)) for e in est[solved]])
    assert counts.max() <= jd.solver.bound_estimate
    assert np.max(counts[solved] / est[solved]) > 0.75  # and not loose


def test_tune_keeps_the_horizon_of_a_bounded_joint(tmp_path):
    """fjgen tune on a bounded joint searches only its own horizon (the bounded steps refer to
    it) and writes a config that reads back with the same bounds."""
    import yaml

    from fjgen.tune import Target, tune_joint

    cfg = fjgen.load_config(bounded("float"))
    joint = cfg.joints[0]
    # gains the testbed's own horizon cannot reach: without bounds tune tries nine others
    far = Target(1e5, 50.0, "table2")
    free = tune_joint(replace(joint, mpc=replace(joint.mpc, constraints=None)), far, cfg.control_period)
    assert len(free.horizons_tried) > 1
    res = tune_joint(joint, far, cfg.control_period)
    assert res.horizons_tried == ((10, 10),)
    assert res.joint.mpc.constraints == joint.mpc.constraints
    path = tmp_path / "bounded.yaml"
    path.write_text(yaml.safe_dump(bounded("float")))
    out = tmp_path / "tuned.yaml"
    from fjgen.cli import main

    main(["tune", "--config", str(path), "--gains", "K_tau=3429.8,D_tau=118.2", "-o", str(out)])
    assert fjgen.load_config(out).joints[0].mpc.constraints == joint.mpc.constraints


def test_state_rows_are_a_kind_of_their_own(tmp_path):
    """fj_mpc_kinds.h compiles the state-row solver only where a joint has bounds: the committed
    testbed_gearbox says FJ_WITH_STATE_ROWS 1, the box-only examples 0 (their active set carries no
    state code), and the gearbox source refuses a kinds header that leaves the rows out."""
    import shutil
    import subprocess

    from conftest import ROOT, require_tool

    gen = ROOT / "generated"
    assert "#define FJ_WITH_STATE_ROWS 1" in (gen / "testbed_gearbox" / "fj_mpc_kinds.h").read_text()
    assert "#define FJ_WITH_STATE_ROWS 0" in (gen / "paper_sim" / "fj_mpc_kinds.h").read_text()
    src = tmp_path / "src"
    shutil.copytree(gen / "testbed_gearbox", src)
    kinds = (src / "fj_mpc_kinds.h").read_text().replace(
        "#define FJ_WITH_STATE_ROWS 1", "#define FJ_WITH_STATE_ROWS 0"
    )
    (src / "fj_mpc_kinds.h").write_text(kinds)
    cc = require_tool("gcc")
    out = subprocess.run(
        [cc, "-std=c99", "-O2", "-c", str(src / "testbed_gearbox.c"), "-o", str(tmp_path / "t.o")],
        capture_output=True,
        text=True,
    )
    assert out.returncode != 0 and "(FJ_WITH_STATE_ROWS)" in out.stderr


def test_many_active_rows_match_independent_solver():
    """The rank-one updates of the rows' Schur inverse (a row joins, a row gives way, a bound
    joins or leaves beside active rows) on the rate bound, where several rows hold at once: the
    twin in double (bit for bit the C, test_step_matches_twin) within 1e-4 Nm of qpOASES with the
    slack written out, with every kind of update seen beside at least one active row."""
    data = bounded("double", tau=None, tau_dot=(-300.0, 300.0))
    des = fjgen.design(fjgen.load_config(data))
    jd = des.joints[0]
    t = jd.tables
    seen: set[str] = set()
    worst = 0.0
    most_rows = 0
    for row in draws(des, 120, 61):
        x = row[0:2].astype(float)
        xd = np.array([row[2], row[3] if jd.uses_tau_d_dot else 0.0])
        lo, hi = twin.input_bounds(des.dtype, jd.config.tau_m_min, jd.config.tau_m_max, row[4])
        unc = twin.affine(t.ux, t.ur, x, xd, t.natural)
        if np.all((unc >= lo) & (unc <= hi)) and twin.state_rows_met(t, x, lo, hi, unc):
            continue
        g = twin.affine(t.gx, t.gr, x, xd, t.natural)
        trace: list = []
        u, _, _ = twin.state_das(replace(t, iterations=1000), lo, hi, unc, x, g, trace)
        seen |= {kind for kind, _, _, k in trace if k > 0}
        most_rows = max([most_rows] + [k for _, _, _, k in trace])
        rows, rhs, scales, w, rho = soft_problem(jd, x, float(lo), float(hi))
        m = jd.moves
        gv = jd.G_x @ x + jd.G_r @ xd
        box = (np.full(m, float(lo)), np.full(m, float(hi)))
        u_ref, _ = reference.solve_soft_qp(jd.H, gv, *box, rows, rhs, scales, w, rho)
        worst = max(worst, abs(float(u[0]) - float(u_ref[0])))
    assert {"add_row", "drop_row", "add_bound", "drop_bound"} <= seen, seen
    assert most_rows >= 3
    assert worst <= TARGET["double"], worst

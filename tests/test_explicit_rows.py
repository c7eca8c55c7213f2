"""The explicit law with state rows (fjgen.solvers.explicit_rows, issue 14) against independent
computations: the partition's cover of theta space and its laws against scipy's LP (feasibility)
and qpOASES (the soft formulation with the slack written out); the generated C against its numpy
twin bit for bit, on the host and on the Cortex-M4F, within the certified instruction count; and
the choice of kind (auto takes the law where the partition fits, falls back where it does not)."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import EXAMPLES, example_dict, with_precision
from test_state_constraints import BOUND, closed_loop_ticks, soft_problem

import fjgen
from fjgen.solvers import instances, reference, twin

NAME = "testbed_gearbox_explicit"
#: First-move error against the independent solver [Nm] (issue 14), and of the law itself in
#: double precision against it where no rounding of the C enters.
TARGET = {"float": 1e-2, "double": 1e-4}
TOL_LAW = 1e-6


def _data(precision: str = "float") -> dict:
    """The example in ``precision``; in double its tables need twice the flash, so the law is
    asked for with a cap to match (auto would take the active set)."""
    data = with_precision(example_dict(NAME), precision)
    if precision == "double":
        data["solver"] = {"method": "explicit", "max_table_bytes": 32768}
    return data


def _design(precision: str = "float"):
    return fjgen.design(fjgen.load_config(_data(precision)))


def draws(des, n: int, seed: int) -> np.ndarray:
    """(n, 6): half the generator's random draw, half with tau, tau_d within 1.6 times the bound
    and tau' up to the natural frequency times it, where the bound is active or out of reach."""
    a = instances.random_inputs(des, n // 2, seed)[:, :, 0]
    b = instances.random_inputs(des, n - n // 2, seed + 1)[:, :, 0]
    rng = np.random.default_rng(seed)
    w = des.joints[0].natural_frequency
    b[:, 0] = rng.uniform(-1.6, 1.6, len(b)) * BOUND
    b[:, 1] = rng.uniform(-1.0, 1.0, len(b)) * BOUND * w
    b[:, 2] = rng.uniform(-1.6, 1.6, len(b)) * BOUND
    return np.concatenate([a, b])


def reference_first(jd, row: np.ndarray) -> tuple[float, float]:
    """u_0 and sigma of the soft QP at one tick, in double, from the design's prediction
    matrices (qpOASES through casadi, the slack a variable; feasibility by HiGHS)."""
    tau, tau_dot, tau_d, tau_d_dot, a = (float(v) for v in row[:5])
    lo, hi = jd.config.tau_m_min + a, jd.config.tau_m_max + a
    x = np.array([tau, tau_dot])
    xd = np.array([tau_d, tau_d_dot if jd.uses_tau_d_dot else 0.0])
    g = jd.G_x @ (x - xd) if jd.config.mpc.reference == "mnr" else jd.G_x @ x + jd.G_r @ xd
    rows, rhs, scales, w, rho = soft_problem(jd, x, lo, hi)
    m = jd.moves
    u, sigma = reference.solve_soft_qp(jd.H, g, np.full(m, lo), np.full(m, hi), rows, rhs, scales, w, rho)
    return float(u[0]), sigma


def test_auto_takes_the_law_where_it_fits_and_falls_back_where_not():
    """One bounded step, five moves: auto takes the law (it fits the flash cap and is cheaper
    than the active set's bound). All ten steps (testbed_gearbox): auto does not partition and
    takes the active set, saying why."""
    des = _design()
    jd = des.joints[0]
    assert jd.solver.method == "explicit" and jd.tables.method == "explicit" and jd.tables.sc_count == 1
    cert = jd.solver.explicit
    assert cert.state_parts is not None and cert.state_parts[0] + cert.state_parts[1] == cert.regions
    assert cert.table_bytes <= des.config.solver.max_table_bytes
    assert cert.parameter == ("tau", "tau_dot", "tau_d", "tau_d_dot", "c")
    box = fjgen.design(fjgen.load_config(EXAMPLES / "testbed_gearbox.yaml")).joints[0]
    assert box.solver.method == "active_set"
    assert any("explicit law not used: 10 bounded predictions" in n for n in box.solver.notes)


def test_method_explicit_above_the_flash_cap_is_a_one_line_error():
    data = example_dict(NAME)
    data["solver"] = {"method": "explicit", "max_table_bytes": 4096}
    with pytest.raises(fjgen.ConfigError) as err:
        fjgen.design(fjgen.load_config(data))
    assert "above solver.max_table_bytes = 4096" in str(err.value) and "\n" not in str(err.value)


def _regions(lp):
    part = lp.part
    a = [r.a for r in part.regions]
    b = [r.b for r in part.regions]
    return part, a, b


def test_partition_covers_theta_and_its_laws_are_exact():
    """Random theta over wide ranges: a theta the independent LP finds feasible lies in exactly
    one hard region (to 1e-9 scaled), an infeasible one in exactly one relaxed piece, and the
    region's first-move law equals qpOASES's first move of the soft QP to TOL_LAW (points within
    1e-6 relative widening of the feasible set's boundary, where the law jumps, left out)."""
    des = _design("double")
    jd = des.joints[0]
    lp, _ = jd.state_law()
    part, a, b = _regions(lp)
    ticks = draws(des, 600, 41)
    checked = {True: 0, False: 0}
    worst = 0.0
    for row in ticks:
        theta = np.array([row[0], row[1], row[2], row[3], row[4]])
        phi = part.to_phi(theta)
        inside = np.array([np.max(ai @ phi - bi) for ai, bi in zip(a, b, strict=True)])
        mag = 1.0 + np.abs(phi).max()
        u_ref, sigma = reference_first(jd, row)
        if 0.0 < sigma <= 1e-6:
            continue
        hard = sigma == 0.0
        own = np.flatnonzero(inside <= 1e-9 * mag)
        own = own[lp.region_relaxed[own] != hard]
        assert len(own) >= 1, (row, sigma)
        strict = np.flatnonzero(inside < -1e-7 * mag)
        assert len(strict) <= 1 and set(strict) <= set(own), (row, strict, own)
        k = own[0]
        law = part.laws[part.region_law[k]]
        v = float(law[:-1] @ theta + law[-1])
        u = float(np.clip(v, jd.config.tau_m_min, jd.config.tau_m_max)) + row[4]
        worst = max(worst, abs(u - u_ref))
        checked[hard] += 1
    assert checked[True] > 100 and checked[False] > 50, checked
    assert worst <= TOL_LAW, worst


def test_feasible_set_facets_match_the_lp():
    """The facets of the feasible set the exploration collected: theta on their inner side is
    feasible by the independent LP, theta beyond any of them is not."""
    des = _design("double")
    jd = des.joints[0]
    lp, _ = jd.state_law()
    part = lp.part
    feas = lp.feasible
    agree = 0
    for row in draws(des, 400, 43):
        theta = row[:5].astype(float)
        phi = part.to_phi(theta)
        gap = feas[:, :-1] @ phi - feas[:, -1]
        if np.min(np.abs(gap)) <= 1e-6 * (1.0 + np.abs(phi).max()):
            continue
        _, sigma = reference_first(jd, row)
        assert (sigma == 0.0) == bool(np.all(gap < 0)), (row, sigma, gap)
        agree += 1
    assert agree > 300


@pytest.mark.parametrize("precision", ["float", "double"])
def test_step_matches_twin(build, precision):
    """Every tick equals the twin bit for bit (tau_m, u, iterations, status), and the law gives
    all three outcomes: unconstrained, constrained, relaxed."""
    ctl = build(_data(precision))
    tw = ctl.design.step_twin(0)
    rng = np.random.default_rng(5)
    rows = np.concatenate([draws(ctl.design, 400, 51), rng.normal(size=(40, 6)) * 1e3])
    seen = set()
    for row in rows:
        res = ctl.step(*row[:5, None])
        tau_m, u, iters, status = tw.step(*row[:5])
        assert (res.status[0], res.iterations[0]) == (status, iters)
        np.testing.assert_array_equal(res.tau_m[0], tau_m)
        np.testing.assert_array_equal(res.u[0], u)
        seen.add(status)
    assert seen == {twin.STATUS_UNCONSTRAINED, twin.STATUS_CONSTRAINED, twin.STATUS_STATE_BOUND_RELAXED}


@pytest.mark.parametrize("precision", ["float", "double"])
def test_first_move_matches_independent_solver(build, precision):
    """The generated step's first move within the target of qpOASES on the same soft
    formulation, on random and closed-loop ticks; the status says RELAXED exactly when the
    reference needs a slack (a band of 1e-6 excepted, where either is right)."""
    data = _data(precision)
    ctl = build(data)
    jd = ctl.design.joints[0]
    ticks = np.concatenate([draws(ctl.design, 300, 61), closed_loop_ticks(data)[::15]])
    worst = 0.0
    seen = {True: 0, False: 0}
    for row in ticks:
        cast = row.astype(ctl.design.dtype).astype(float)
        res = ctl.step(*cast[:5, None])
        u_ref, sigma = reference_first(jd, cast)
        worst = max(worst, abs(float(res.u[0]) - u_ref))
        if sigma > 1e-6:
            assert res.status[0] == twin.STATUS_STATE_BOUND_RELAXED, (row, sigma)
            seen[False] += 1
        elif sigma == 0.0:
            assert res.status[0] in (twin.STATUS_UNCONSTRAINED, twin.STATUS_CONSTRAINED), (row, res.status[0])
            seen[True] += 1
    assert seen[True] > 100 and seen[False] > 20, seen
    assert worst <= TARGET[precision], worst


def test_hostile_inputs_keep_the_torque_in_limits(build):
    ctl = build(_data("float"))
    for bad in (np.nan, np.inf, -np.inf):
        res = ctl.step([bad], [0.0], [0.0], [0.0], [0.0])
        assert res.status[0] == twin.STATUS_BAD_INPUT and res.tau_m[0] == 0.0
    for big in (1e30, -1e30, 3e38):
        res = ctl.step([big], [-big], [0.0], [big], [0.0])
        assert np.isfinite(res.tau_m[0]) and -100.0 <= res.tau_m[0] <= 100.0


@pytest.mark.qemu
def test_certificate_holds_on_qemu(tmp_path):
    """QEMU -icount counts on the deepest leaf's inputs, random and closed-loop ticks: never above
    the certified worst case, the deepest path within 20 % of it, tau_m bit for bit the host
    twin's."""
    from conftest import missing_system_tool

    from fjgen.target import INSTALL_HINT, build_and_run_target, missing_tools

    missing = missing_tools()
    if missing:
        missing_system_tool(f"not run: {', '.join(missing)} missing; install with: {INSTALL_HINT}")
    cfg = fjgen.load_config(EXAMPLES / f"{NAME}.yaml")
    des = fjgen.design(cfg)
    cert = des.joints[0].solver.explicit
    deep = np.zeros((2, 6, 1))
    deep[0, :5, 0] = cert.deepest_theta  # (tau, tau', tau_d, tau_d', c)
    deep[1] = -deep[0]
    sets = {
        "deepest": deep,
        "ticks": np.concatenate([draws(des, 200, 71), closed_loop_ticks(example_dict(NAME))[::60]])[
            :, :, None
        ],
    }
    most = {}
    for name, inputs in sets.items():
        r = build_and_run_target(cfg, tmp_path / name, instances=inputs)
        assert r.passed, r.output[-2000:]
        assert r.instances is not None and r.instances["max_dev"] == 0.0
        assert 0 < r.instances["instr_max"] <= cert.certified_m4_instructions, (name, r.instances)
        most[name] = r.instances["instr_max"]
    assert most["deepest"] >= 0.8 * cert.certified_m4_instructions


@pytest.mark.parametrize("precision", ["float", "double"])
def test_solve_qp_matches_twin(build, precision):
    """solve_qp of the explicit kind with state rows: the state-row active set for the moves,
    the law for the first one at the configured width; moves, iterations and status equal the
    twin's bit for bit, the relaxed status included."""
    ctl = build(_data(precision))
    jd = ctl.design.joints[0]
    dt = ctl.design.dtype
    seen = set()
    for k, row in enumerate(draws(ctl.design, 200, 81)):
        x, xd, a = row[0:2].astype(dt), row[2:4].astype(dt), dt.type(row[4])
        lo_t, hi_t = twin.input_bounds(dt, jd.config.tau_m_min, jd.config.tau_m_max, a)
        if k % 3 == 0:  # another width: the active set's first move stays
            hi_t = dt.type(hi_t - dt.type(20.0))
        u, iters, status = ctl.solve_qp_full(x, xd, float(lo_t), float(hi_t))
        statuses: list[int] = []
        tw, used = twin.solve(jd.tables, x, xd, lo_t, hi_t, np.zeros(jd.moves, dt), statuses)
        np.testing.assert_array_equal(u[: jd.moves], tw)
        assert (iters, status) == (int(used), statuses[0])
        seen.add(status)
    assert twin.STATUS_STATE_BOUND_RELAXED in seen and twin.STATUS_CONSTRAINED in seen

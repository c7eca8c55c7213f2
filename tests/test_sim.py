"""Closed-loop simulation: physics sanity of the plant, and the generated controller in the loop
against its numpy twin, against the exactly solved QP, and against the paper's stability claim."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest
from conftest import EXAMPLES, example_dict

import fjgen
from fjgen.sim import simulate
from fjgen.sim.metrics import metrics
from fjgen.sim.plant import Plant


def _plant(data, contact=False, **joint_plant):
    data["joints"][0]["plant"] = joint_plant
    cfg = fjgen.load_config(data)
    return Plant(cfg, cfg.simulation.contact if contact else None), cfg


def _zero_crossing_period(t, y):
    s = np.flatnonzero(np.diff(np.sign(y)) != 0)
    # linear interpolation of each crossing
    tc = t[s] - y[s] * (t[s + 1] - t[s]) / (y[s + 1] - y[s])
    return 2.0 * np.mean(np.diff(tc))


@pytest.mark.parametrize("integrator", ["exact", "rk4"])
def test_free_oscillation_frequency(integrator):
    """Two-mass system, no input: the torque oscillates at sqrt(K (1/m + 1/B))."""
    plant, cfg = _plant(example_dict("testbed"))
    assert plant.linear
    n, dt = 1, cfg.control_period
    x = np.array([0.0, 0.0, 0.01, 0.0])
    ts, taus = [], []
    for k in range(3000):
        ts.append(k * dt)
        taus.append(plant.joint_torque(x)[0])
        x = plant.step(x, np.zeros(n)) if integrator == "exact" else plant.rk4(x, np.zeros(n), dt, 2)
    omega = np.sqrt(374.0 * (1 / 1.0 + 1 / 0.6))
    period = _zero_crossing_period(np.array(ts), np.array(taus))
    assert period == pytest.approx(2 * np.pi / omega, rel=1e-4)


def test_exact_propagation_equals_rk4():
    plant, cfg = _plant(example_dict("testbed"))
    x = np.array([0.1, -0.5, 0.2, 3.0])
    u = np.array([17.0])
    np.testing.assert_allclose(
        plant.step(x, u), plant.rk4(x, u, cfg.control_period, 20), rtol=1e-10, atol=1e-12
    )


def test_energy_conserved_pendulum():
    """Gravity, no damping, no input: RK4 keeps the energy to 1e-7 over 2 s."""
    plant, cfg = _plant(example_dict("testbed"), gravity_torque=9.81)
    assert not plant.linear
    x = np.array([0.8, 0.0, 0.3, 0.0])
    e0 = plant.energy(x)
    for _ in range(6000):
        x = plant.step(x, np.zeros(1))
    assert plant.energy(x) == pytest.approx(e0, rel=1e-7)


def test_energy_conserved_two_link_arm():
    """The two-link arm's Coriolis terms are consistent with M(q): energy is conserved."""
    data = example_dict("arm7")
    data["joints"] = data["joints"][:2]
    data["simulation"] = {"link_model": "two_link", "link_lengths": [0.4, 0.35], "link_masses": [3.0, 2.0]}
    cfg = fjgen.load_config(data)
    plant = Plant(cfg)
    x = np.array([0.3, -0.4, 2.0, -3.0, 0.3, -0.4, 2.0, -3.0])
    x[4:6] += 0.001  # some spring energy too
    e0 = plant.energy(x)
    for _ in range(3000):
        x = plant.step(x, np.zeros(2))
    assert abs(x[2]) + abs(x[3]) > 0.1  # it did move
    assert plant.energy(x) == pytest.approx(e0, rel=1e-6)


def test_static_deflection_on_end_stop():
    """A constant motor torque against a stiff stop settles at theta - q = tau_m / K."""
    plant, cfg = _plant(example_dict("testbed"), contact=True, viscous_friction=20.0)
    x = np.zeros(4)
    for _ in range(9000):
        x = plant.step(x, np.array([50.0]))
    assert plant.joint_torque(x)[0] == pytest.approx(50.0, rel=1e-5)
    assert x[0] == pytest.approx(50.0 / 2e4, rel=1e-4)  # the stop deflects by tau / k_stop


@pytest.mark.parametrize("name,controller", [("paper_sim", "mnr"), ("testbed", "mcr"), ("testbed", "mnr")])
def test_generated_c_equals_numpy_twin_in_closed_loop(tmp_path, name, controller):
    cfg = fjgen.load_config(EXAMPLES / f"{name}.yaml")
    # the Python loop for both, so only the controller differs (the C loop: test_sim_fast.py)
    c = simulate(cfg, "step", controller, duration=0.3, workdir=tmp_path, engine="python")
    t = simulate(cfg, "step", controller, duration=0.3, backend="twin")
    np.testing.assert_array_equal(c.tau_m, t.tau_m)
    np.testing.assert_array_equal(c.q, t.q)
    assert np.any(c.status == 1) and np.any(c.status == 0)


@pytest.mark.parametrize(
    "name,controller,q_tol,tau_tol",
    [
        ("testbed", "mnr", 2e-6, 1e-2),
        ("testbed", "mcr", 2e-6, 1e-2),
        ("paper_sim", "mnr", 1e-13, 1e-10),
        ("paper_sim", "mcr", 1e-13, 1e-10),
    ],
)
def test_fixed_budget_close_to_exact_qp(tmp_path, name, controller, q_tol, tau_tol):
    """The fixed-budget controller's trajectory stays within a stated tolerance of the loop
    whose QP is solved exactly every tick: about ten times the largest difference measured over
    the whole step (testbed, float: 2.3e-7 rad and 1.1e-3 Nm; paper_sim, double: 1.0e-14 rad and
    8.4e-12 Nm), so a solver that stops short of the exact solution on the constrained ticks fails."""
    cfg = fjgen.load_config(EXAMPLES / f"{name}.yaml")
    c = simulate(cfg, "step", controller, workdir=tmp_path)
    e = simulate(cfg, "step", controller, backend="exact")
    assert np.abs(c.q - e.q).max() < q_tol
    assert np.abs(c.tau - e.tau).max() < tau_tol


@pytest.mark.parametrize("name", ["paper_sim", "testbed"])
@pytest.mark.parametrize("scenario", ["step", "contact"])
def test_motor_torque_within_limits(tmp_path, name, scenario):
    cfg = fjgen.load_config(EXAMPLES / f"{name}.yaml")
    for controller in ("mcr", "mnr", "fbl-sat"):
        tr = simulate(cfg, scenario, controller, duration=0.5, workdir=tmp_path)
        lim = cfg.joints[0].tau_m_max
        assert np.all(np.abs(tr.tau_m) <= lim) and np.all(np.isfinite(tr.tau_m))


def test_mpc_stable_where_saturated_fbl_is_not(tmp_path):
    """Section 4 of the paper: under saturation FBL loses stability, MCR and MNR do not."""
    cfg = fjgen.load_config(EXAMPLES / "paper_sim.yaml")
    runs = {
        c: simulate(cfg, "step", c, duration=1.5, workdir=tmp_path) for c in ("fbl", "fbl-sat", "mcr", "mnr")
    }
    for c in ("mcr", "mnr", "fbl"):
        tail = runs[c].q[-300:, 0]
        assert np.abs(tail - 1.0).max() < 0.05, c
    tail = runs["fbl-sat"].q[-300:, 0]
    assert np.abs(tail - 1.0).max() > 0.3  # oscillates or runs away
    assert abs(runs["fbl"].tau_m[0, 0]) == pytest.approx(1.333e5, rel=1e-3)  # the paper's 1.333e5 Nm
    m = {c: metrics(runs[c]) for c in ("mcr", "mnr")}
    assert m["mcr"]["torque_error_overshoot"] > 50.0 and m["mnr"]["torque_error_overshoot"] < 1.0


def test_cli_simulate_writes_csv(tmp_path):
    csv = tmp_path / "out.csv"
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "fjgen.cli",
            "simulate",
            "--config",
            str(EXAMPLES / "testbed.yaml"),
            "--controller",
            "mcr",
            "--duration",
            "0.05",
            "--csv",
            str(csv),
            "--workdir",
            str(tmp_path / "w"),
        ],
        capture_output=True,
        text=True,
    )
    assert proc.returncode == 0, proc.stderr
    lines = csv.read_text().splitlines()
    header = lines[0].split(",")
    assert header[:8] == ["t", "q", "q_dot", "theta", "tau", "tau_d", "tau_m", "e"]
    comments = [ln for ln in lines if ln.startswith("#")]
    # testbed has delay_ticks: 1, and the file says what that means for u and tau_m
    assert any("tau_m lags u by 1 tick" in ln for ln in comments), comments
    data = np.loadtxt(csv, delimiter=",", skiprows=1)
    assert data.shape == (150, len(header)) and len(lines) == 1 + len(comments) + 150
    np.testing.assert_allclose(data[:, 7], data[:, 4] - data[:, 5], atol=1e-6)
    assert "rise_time" in proc.stdout


@pytest.mark.parametrize("delay", [1, 0])
def test_tau_m_and_u_timing(tmp_path, delay):
    """What the CSV comments say: with delay_ticks 1 the tau_m of tick k is the clipped
    u - a_q_hat of tick k - 1 (the C's own float arithmetic, so exact); with 0, of tick k."""
    data = example_dict("testbed")
    data["simulation"]["delay_ticks"] = delay
    data["name"] += f"_d{delay}"
    cfg = fjgen.load_config(data)
    inputs: list[np.ndarray] = []
    tr = simulate(cfg, "step", "mnr", duration=0.05, workdir=tmp_path, record=inputs)
    assert tr.delay_ticks == delay
    f32 = np.float32
    a = np.array(inputs)[:, 4, 0].astype(f32)
    formed = np.clip(tr.u[:, 0].astype(f32) - a, f32(-100.0), f32(100.0)).astype(float)
    assert np.any(formed != formed[0])  # not a constant, so a shift shows
    if delay:
        assert tr.tau_m[0, 0] == 0.0
        np.testing.assert_array_equal(tr.tau_m[1:, 0], formed[:-1])
        assert not np.array_equal(tr.tau_m[:, 0], formed)
    else:
        np.testing.assert_array_equal(tr.tau_m[:, 0], formed)
    comment = " ".join(tr.csv_comments())
    assert ("lags u by 1 tick" in comment) == bool(delay)
    assert ("same tick" in comment) == (not delay)


def _friction_config(observer: bool):
    data = example_dict("testbed")
    data["joints"][0]["plant"] = {"viscous_friction": 3.0, "coulomb_friction": 8.0}
    data["simulation"]["delay_ticks"] = 0
    if observer:
        data["observer"] = {"bandwidth_hz": 30.0}
    return fjgen.load_config(data)


@pytest.mark.parametrize("controller", ["mnr", "fbl-sat"])
def test_observer_compensates_motor_friction(tmp_path, controller):
    """With viscous and Coulomb motor friction in the plant, the disturbance observer (in the
    generated C for MNR, its twin for FBL) cuts the late torque error and the position error."""
    runs = {
        obs: simulate(_friction_config(obs), "step", controller, workdir=tmp_path) for obs in (False, True)
    }
    late = runs[False].t > 0.3
    rms = {obs: float(np.sqrt(np.mean(tr.e[late, 0] ** 2))) for obs, tr in runs.items()}
    assert rms[True] < rms[False] / 5
    assert abs(runs[True].q[-1, 0] - 0.25) < abs(runs[False].q[-1, 0] - 0.25) / 10


def test_observer_c_equals_twin_in_closed_loop(tmp_path):
    cfg = _friction_config(True)
    c = simulate(cfg, "step", "mnr", duration=0.3, workdir=tmp_path, engine="python")
    t = simulate(cfg, "step", "mnr", duration=0.3, backend="twin")
    np.testing.assert_array_equal(c.tau_m, t.tau_m)


@pytest.mark.slow
def test_mpc_runs_each_joints_configured_reference(tmp_path):
    """arm7 has five MNR and two MCR joints. ``mpc`` (the default) runs the C exactly as fjgen
    generates it for the config: joint by joint bit-identical to the numpy twin of the joint's
    configured reference model (the joints are independent: link_model independent, one observer
    per joint). Forcing ``mnr`` for all joints keeps the MNR joints and changes the two MCR ones."""
    cfg = fjgen.load_config(EXAMPLES / "arm7.yaml")
    refs = [j.mpc.reference for j in cfg.joints]
    assert refs == ["mnr"] * 5 + ["mcr"] * 2 and cfg.simulation.link_model == "independent"
    c = simulate(cfg, "step", duration=0.1, workdir=tmp_path, engine="python")
    assert c.controller == "mpc"
    forced = {r: simulate(cfg, "step", r, duration=0.1, backend="twin") for r in ("mnr", "mcr")}
    for j, r in enumerate(refs):
        np.testing.assert_array_equal(c.tau_m[:, j], forced[r].tau_m[:, j], err_msg=cfg.joints[j].name)
        np.testing.assert_array_equal(c.q[:, j], forced[r].q[:, j], err_msg=cfg.joints[j].name)
    assert np.any(c.status[:, 5:] == 1)  # the MCR joints reach their bounds: the solver ran
    # --controller mnr: the same on the MNR joints, far from the configured MCR joints
    np.testing.assert_array_equal(forced["mnr"].tau_m[:, :5], c.tau_m[:, :5])
    assert np.abs(forced["mnr"].tau_m[:, 5:] - c.tau_m[:, 5:]).max(axis=0).min() > 1.0
    # and the old behaviour, joint 0's reference for all, is not what mpc runs
    assert not np.array_equal(forced[refs[0]].tau_m, c.tau_m)

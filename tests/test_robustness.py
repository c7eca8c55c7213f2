"""The robustness study (fjgen.studies.robustness): its linear closed loop against the simulated
trajectory, its stability verdicts against the eigenvalues of that loop on a 3 x 3 sweep, its
nominal cell against a direct run, and its argument errors."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml

from fjgen.sim import simulate
from fjgen.sim.metrics import metrics
from fjgen.studies import robustness as rb
from fjgen.tune import config_from_mapping, load_config

ROOT = Path(__file__).resolve().parents[1]
#: Step small enough that no bound is ever active (the first move of paper_sim is about 1.3e5 q_d Nm).
SMALL_STEP = 1e-4


def _raw(name: str) -> dict[str, Any]:
    """The example with a fixed solver, so its design takes seconds (``auto`` weighs every kind):
    the dual active set, at most 12 changes (what ``auto`` picks for paper_sim; while no bound
    is active the kind does not matter, the step takes the exact unconstrained fast path)."""
    raw = yaml.safe_load((ROOT / "examples" / f"{name}.yaml").read_text())
    raw["solver"] = {"method": "active_set", "iterations": 12}
    return raw


def _small_signal(name: str, b: float = 1.0, k: float = 1.0, q_d: float = SMALL_STEP) -> dict[str, Any]:
    """The example with a small step, ideal encoders and the true plant at (b, k) x nominal."""
    raw = _raw(name)
    joint = raw["joints"][0]
    joint["plant"] = {"motor_inertia": joint["motor_inertia"] * b, "stiffness": joint["stiffness"] * k}
    sim = raw["simulation"]
    sim["q_d"] = q_d
    sim.setdefault("sensors", {})
    sim["sensors"]["link_encoder_bits"] = 0
    sim["sensors"]["motor_encoder_bits"] = 0
    return raw


def _propagate(cfg: Any, reference: str, ticks: int) -> tuple[np.ndarray, np.ndarray]:
    """q and tau of the linear loop of ``cfg`` (its plant as it stands) over ``ticks``, from the
    state the simulation starts in."""
    a = rb.linear_loop(cfg, reference, 1.0, 1.0, "step")
    sim = cfg.simulation
    joint = cfg.joints[0]
    q_d = sim.q_d
    # deviation from the final rest q = theta = q_d: the link and motor start q_d behind it; the
    # filtered differences start with their last input equal to the first (output 0)
    start = {"q": -q_d, "th": -q_d, "v_q": -q_d, "v_th": -q_d}
    start["w_taud"] = sim.k_d * q_d  # tau_d of the first tick, -K_d (q - q_d)
    names = _state_names(cfg)
    s = np.array([start.get(n, 0.0) for n in names])
    q, tau = np.zeros(ticks), np.zeros(ticks)
    k_true = joint.plant.stiffness
    for i in range(ticks):
        q[i] = s[0] + q_d
        tau[i] = k_true * (s[2] - s[0])
        s = a @ s
    return q, tau


def _state_names(cfg: Any) -> list[str]:
    sim = cfg.simulation
    names = ["q", "qd", "th", "thd"]
    if sim.sensors.tau_dot_cutoff_hz > 0:
        names += ["y_q", "y_tau", "y_th", "v_q", "v_tau", "v_th"]
    if sim.derivatives == "numeric":
        names += ["z_taud", "z_qd", "w_taud", "w_qd"]
    if sim.delay_ticks:
        names += ["pending"]
    return names


@pytest.mark.parametrize(
    ("name", "tol"),
    [("paper_sim", 1e-9), ("testbed", 2e-4)],  # double; float (the C's real type, ~1e-7 per tick)
)
@pytest.mark.parametrize("reference", ["mcr", "mnr"])
def test_linear_loop_reproduces_the_simulation(name: str, tol: float, reference: str, tmp_path: Path) -> None:
    """The small-signal loop of the study is the simulated loop: with the bounds inactive, the
    generated C (each tick on its unconstrained fast path) in closed loop with the mismatched
    plant gives the q and tau that powers of ``linear_loop`` give, within ``tol`` of the peak.
    testbed: filtered differences, numeric derivatives and one tick of delay included."""
    b, k = 1.5, 0.7
    cfg = config_from_mapping(_small_signal(name, b, k))
    tr = simulate(cfg, "step", reference, duration=0.3, workdir=tmp_path)
    assert np.all(tr.status[:, 0] == 0), "a bound was active: the step is not small"
    q, tau = _propagate(cfg, reference, len(tr.t))
    assert np.max(np.abs(q - tr.q[:, 0])) <= tol * np.max(np.abs(tr.q[:, 0]))
    assert np.max(np.abs(tau - tr.tau[:, 0])) <= tol * np.max(np.abs(tr.tau[:, 0]))


def test_linear_loop_without_the_mismatch_does_not_reproduce_it(tmp_path: Path) -> None:
    """The comparison above can fail: the loop of the nominal plant misses the mismatched run."""
    cfg = config_from_mapping(_small_signal("paper_sim", 1.5, 0.7))
    tr = simulate(cfg, "step", "mnr", duration=0.3, workdir=tmp_path)
    _, tau = _propagate(config_from_mapping(_small_signal("paper_sim")), "mnr", len(tr.t))
    assert np.max(np.abs(tau - tr.tau[:, 0])) > 1e-2 * np.max(np.abs(tr.tau[:, 0]))


@pytest.fixture(scope="module")
def small_study(tmp_path_factory: pytest.TempPathFactory) -> tuple[list[rb.Cell], Path]:
    """The study's sweep, 3 x 3 plants from 1/10 to 10 x nominal, MCR and MNR, on paper_sim
    with a small step (18 runs, serial)."""
    pytest.importorskip("pyarrow")
    base = tmp_path_factory.mktemp("robust_cfg") / "paper_sim_small.yaml"
    raw = _raw("paper_sim")
    raw["simulation"]["q_d"] = SMALL_STEP
    base.write_text(yaml.safe_dump(raw))
    study = rb.Study("paper_sim", base, "step", 2.0)
    out = tmp_path_factory.mktemp("robust_out")
    cells, _ = rb.run_study(study, 3, 10.0, out, engine="serial", cache=str(out / "cache"), progress=False)
    return cells, base


def test_study_verdicts_agree_with_the_linear_loop(small_study: tuple[list[rb.Cell], Path]) -> None:
    """Away from the boundary (|decay rate| > BOUNDARY_MARGIN) the simulation's verdict is the
    sign of the linear loop's slowest decay rate, at every grid point; the grid has clear
    points of both kinds, so the comparison can fail either way."""
    cells, _ = small_study
    assert len(cells) == 18
    clear = [c for c in cells if c.clear]
    stable = [c for c in clear if c.linear_stable]
    unstable = [c for c in clear if not c.linear_stable]
    assert len(stable) >= 4 and len(unstable) >= 4
    wrong = [
        (c.controller, c.b_factor, c.k_factor, c.decay_rate, c.reason)
        for c in clear
        if c.stable != c.linear_stable
    ]
    assert not wrong
    total, agree, bad = rb.agreement(cells)
    assert (total, agree, bad) == (len(clear), len(clear), [])


def test_study_verdicts_against_a_mismatch_blind_check(small_study: tuple[list[rb.Cell], Path]) -> None:
    """The nominal loop's verdict (stable everywhere) disagrees with the simulation at the
    unstable grid points: the agreement above is not a tautology."""
    cells, base = small_study
    cfg = load_config(base)
    blind = {c.controller: rb.decay_rate(cfg, c.controller) for c in cells}
    assert all(rate < -rb.BOUNDARY_MARGIN for rate in blind.values())
    assert any(not c.stable for c in cells if c.clear)


def test_nominal_cell_equals_a_direct_run(small_study: tuple[list[rb.Cell], Path], tmp_path: Path) -> None:
    """At zero mismatch the study's RMS torque error is that of ``fjgen.sim.simulate`` on the
    config itself, run directly (same C, same duration): equal to 1e-12 relative."""
    cells, base = small_study
    cfg = load_config(base)
    for ctl in rb.CONTROLLERS:
        (cell,) = [c for c in cells if c.controller == ctl and c.b_factor == 1.0 and c.k_factor == 1.0]
        direct = metrics(simulate(cfg, "step", ctl, duration=2.0, workdir=tmp_path))["torque_error_rms"]
        assert cell.stable
        assert cell.torque_error_rms == pytest.approx(direct, rel=1e-12)


def test_grid_factors() -> None:
    f = rb.grid_factors(5, 4.0)
    np.testing.assert_allclose(f, [0.25, 0.5, 1.0, 2.0, 4.0], rtol=1e-12)
    ax = rb.axes(5, 4.0)
    assert [a.key for a in ax] == [rb.B_KEY, rb.K_KEY]
    np.testing.assert_allclose([1 + lv.label / 100 for lv in ax[0].levels], f, rtol=1e-10)


@pytest.mark.parametrize(
    ("points", "span", "message"),
    [
        (4, 8.0, "--points: an odd count >= 3"),
        (1, 8.0, "--points: an odd count >= 3"),
        (rb.MAX_POINTS + 2, 8.0, f"--points: at most {rb.MAX_POINTS}"),
        (9, 1.0, "--span: a factor > 1"),
        (9, float("nan"), "--span: a factor > 1"),
    ],
)
def test_bad_grid(points: int, span: float, message: str, capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(rb.RobustnessError, match=message.replace("(", r"\(")):
        rb.check_grid(points, span)
    assert rb.main(["--points", str(points), "--span", str(span), "-q"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("fjgen: error: ") and message in err and "\n" not in err


def test_linear_check_refuses_a_nonlinear_plant() -> None:
    raw = _raw("paper_sim")
    raw["joints"][0]["plant"] = {"coulomb_friction": 1.0}
    with pytest.raises(rb.RobustnessError, match="needs a linear plant"):
        rb.decay_rate(config_from_mapping(raw), "mnr")

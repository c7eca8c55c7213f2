"""Weights from the joint (issue 20): ``mpc.design`` and the default design of a joint without weights.

The resolved laws are checked against an independent computation written out here: the torque model
``B K^-1 tau'' + tau = u`` discretised by ``expm`` at the control period, closed by the law's first
row, its poles mapped to continuous time (``s = ln z / Ts``).
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import scipy.linalg
import yaml

from fjgen import cli, tune
from fjgen.config import DEFAULT_DESIGN_BANDWIDTH_RATIO, DEFAULT_DESIGN_DAMPING, ConfigError
from fjgen.design import unconstrained_law
from fjgen.tune import config_from_mapping

#: The datasheet joints of issue 20 (B, K) beside the paper's two (testbed, simulation).
JOINTS = [(0.15, 1200.0), (0.3, 3000.0), (0.5, 10000.0), (0.6, 374.0), (1.6, 600.0)]
TESTBED_WEIGHTS = {"prediction_dt": 0.01, "horizon": 10, "q_tau": 250.0, "q_tau_dot": 0.1, "r": 1.0e-3}


def joint_config(b: float, k: float, mpc: dict | None = None, rate: float = 4000.0) -> dict:
    data = {
        "name": "sea",
        "control_rate_hz": rate,
        "joints": [
            {"name": "j1", "motor_inertia": b, "stiffness": k, "link_inertia": 0.8, "tau_m_max": 40.0}
        ],
    }
    if mpc is not None:
        data["mpc"] = mpc
    return data


def closed_loop_poles(b: float, k: float, k_x: np.ndarray, rate: float) -> np.ndarray:
    """Continuous-time poles of the torque model under ``u = -K_x x`` sampled at ``rate`` (ZOH)."""
    w2 = k / b
    aug = np.zeros((3, 3))
    aug[0, 1], aug[1, 0], aug[1, 2] = 1.0, -w2, w2
    phi = scipy.linalg.expm(aug / rate)
    a, bb = phi[:2, :2], phi[:2, 2:]
    z = np.linalg.eigvals(a - bb @ np.reshape(k_x, (1, 2)))
    return np.log(z.astype(complex)) * rate


@pytest.mark.parametrize(("b", "k"), JOINTS)
def test_design_request_meets_damping_and_bandwidth(b: float, k: float) -> None:
    f_n = math.sqrt(k / b) / (2 * math.pi)
    bandwidth, damping = 2.0 * f_n, 0.8
    cfg = config_from_mapping(joint_config(b, k, {"design": {"bandwidth_hz": bandwidth, "damping": damping}}))
    joint = cfg.joints[0]
    assert joint.mpc.design is not None and joint.mpc.design.origin == "config"
    assert joint.mpc.offset_free  # designed weights default to the offset-free variant
    s = closed_loop_poles(b, k, unconstrained_law(joint).K_x, cfg.control_rate_hz)
    pair = s[np.argmax(np.abs(s.imag))]
    zeta = -pair.real / abs(pair)
    # the request is met by the continuous error dynamics; the sampled law is within 10 %
    assert abs(zeta - damping) <= 0.1 * damping
    assert abs(abs(pair) / (2 * math.pi) - bandwidth) <= 0.15 * bandwidth


@pytest.mark.parametrize(("b", "k"), JOINTS)
def test_default_design_scales_with_the_joint(b: float, k: float) -> None:
    cfg = config_from_mapping(joint_config(b, k))
    joint = cfg.joints[0]
    req = joint.mpc.design
    assert req is not None and req.origin == "default"
    f_n = math.sqrt(k / b) / (2 * math.pi)
    assert req.bandwidth_hz == pytest.approx(
        min(DEFAULT_DESIGN_BANDWIDTH_RATIO * f_n, 4000.0 / 40.0), rel=1e-3
    )
    assert req.damping == DEFAULT_DESIGN_DAMPING
    # the resolved law has the requested equivalent gains (SPEC section 5): K_tau = w^2, D_tau = 2 zeta w
    w = 2 * math.pi * req.bandwidth_hz
    k_x = np.ravel(unconstrained_law(joint).K_x)
    assert (k / b) * (k_x[0] + 1.0) == pytest.approx(w * w, rel=1e-6)
    assert (k / b) * k_x[1] == pytest.approx(2 * req.damping * w, rel=1e-6)
    assert "default design" in req.note and "offset_free" in req.note


def test_default_design_differs_between_joints() -> None:
    """Never the testbed's absolute numbers: two joints get two different designs."""
    soft = config_from_mapping(joint_config(0.6, 374.0)).joints[0].mpc
    stiff = config_from_mapping(joint_config(0.5, 10000.0)).joints[0].mpc
    assert soft.prediction_dt != stiff.prediction_dt and soft.q_tau != stiff.q_tau


@pytest.mark.parametrize(
    ("b", "k", "expected"), [(0.15, 1200.0, -0.77), (0.3, 3000.0, -1.14), (0.5, 10000.0, -2.64)]
)
def test_testbed_weights_invert_the_command_on_stiff_joints(b: float, k: float, expected: float) -> None:
    """The issue's figures: the paper's formulation with the testbed's weights, k_tau / (1 + k_tau)."""
    joint = config_from_mapping(joint_config(b, k, dict(TESTBED_WEIGHTS))).joints[0]
    k_tau = float(np.ravel(unconstrained_law(joint).K_x)[0])
    assert k_tau / (1 + k_tau) == pytest.approx(expected, abs=0.01)
    assert tune.paper_static_gain(joint) == pytest.approx(k_tau / (1 + k_tau), rel=1e-12)
    assert not joint.mpc.offset_free and joint.mpc.design is None


@pytest.mark.parametrize(
    ("mpc", "key", "text"),
    [
        ({"design": {"bandwidth_hz": 30.0}, "q_tau": 1.0}, "mpc.design", "drop q_tau"),
        ({"design": {"bandwidth_hz": 300.0}}, "mpc.design.bandwidth_hz", "tenth of the Nyquist"),
        ({"design": {"bandwidth_hz": -1.0}}, "mpc.design.bandwidth_hz", "must be > 0"),
        ({"design": {"bandwith_hz": 30.0}}, "mpc.design.bandwith_hz", "did you mean 'bandwidth_hz'"),
        ({"design": {"bandwidth_hz": 30.0, "damping": 9.0}}, "mpc.design.damping", "(0, 5]"),
        ({"design": {"bandwidth_hz": 30.0}, "offset_free": "yes"}, "mpc.offset_free", "true or false"),
        ({"q_tau": 1.0, "prediction_dt": 0.01, "horizon": 10}, "mpc.r", "required key is missing"),
    ],
)
def test_bad_design_requests(mpc: dict, key: str, text: str) -> None:
    with pytest.raises(ConfigError) as err:
        config_from_mapping(joint_config(0.15, 1200.0, mpc))
    assert err.value.key == key and text in str(err.value) and "\n" not in str(err.value)


def test_design_keeps_the_paper_formulation_when_asked() -> None:
    cfg = config_from_mapping(
        joint_config(0.6, 374.0, {"design": {"bandwidth_hz": 10.0, "damping": 0.9}, "offset_free": False})
    )
    joint = cfg.joints[0]
    assert not joint.mpc.offset_free
    f_ratio = 10.0 / (math.sqrt(374.0 / 0.6) / (2 * math.pi))
    # MNR, the paper's formulation: static gain 1 - (w_n / w_d)^2 (issue 20)
    assert tune.paper_static_gain(joint) == pytest.approx(1 - 1 / f_ratio**2, rel=1e-6)
    assert f"holds {tune.paper_static_gain(joint):.0%}" in joint.mpc.design.note


def test_tune_switches_to_offset_free_where_the_paper_formulation_fails(tmp_path: Path, capsys) -> None:
    """Issue 20: K_tau = 2500, D_tau = 90 (Table 2) on the datasheet joint holds 24 % of a command."""
    src = tmp_path / "sea.yaml"
    src.write_text(yaml.safe_dump(joint_config(0.15, 1200.0, dict(TESTBED_WEIGHTS))), encoding="utf-8")
    out = tmp_path / "tuned.yaml"
    assert (
        cli.main(["tune", "--config", str(src), "--gains", "K_tau=2500,D_tau=90", "-o", str(out), "-q"]) == 0
    )
    err = capsys.readouterr().err
    assert "offset_free: true written" in err and "24%" in err
    tuned = config_from_mapping(yaml.safe_load(out.read_text(encoding="utf-8"))).joints[0]
    assert tuned.mpc.offset_free
    k_x = np.ravel(unconstrained_law(tuned).K_x)
    assert (1200.0 / 0.15) * k_x[0] == pytest.approx(2500.0, rel=1e-6)


def test_tune_refuses_a_designed_joint(tmp_path: Path, capsys) -> None:
    src = tmp_path / "sea.yaml"
    src.write_text(yaml.safe_dump(joint_config(0.15, 1200.0)), encoding="utf-8")
    code = cli.main(
        ["tune", "--config", str(src), "--gains", "K_tau=2500,D_tau=90", "-o", str(tmp_path / "t.yaml")]
    )
    assert code == 2
    assert "takes its weights from mpc.design" in capsys.readouterr().err
    assert not (tmp_path / "t.yaml").exists()


@pytest.mark.parametrize(("b", "k"), JOINTS)
def test_designed_law_passes_the_closed_loop_checks(b: float, k: float) -> None:
    """Issue 20's targets, on the closed-loop analysis at generation (sampling and one tick of
    delay): a design request gives a positive static gain (1 with the offset-free default), the
    requested damping within 10 %, margins of at least 6 dB and 30 degrees, and no warning; the
    testbed's weights copied onto the same joint warn wherever they invert or halve the command."""
    from fjgen import loop

    rate = 4000.0
    f_n = math.sqrt(k / b) / (2 * math.pi)
    request = {"design": {"bandwidth_hz": 2.0 * f_n, "damping": 0.9}}
    joint = config_from_mapping(joint_config(b, k, request, rate)).joints[0]
    cl = loop.analyse_joint(joint, 0, 1.0 / rate, 0.0)
    assert cl.static_gain == pytest.approx(1.0, abs=1e-6)
    assert abs(cl.damping - 0.9) <= 0.09
    assert cl.gain_margin_db >= 6.0 and cl.phase_margin_deg >= 30.0
    assert cl.warnings() == []
    copied = config_from_mapping(joint_config(b, k, dict(TESTBED_WEIGHTS), rate)).joints[0]
    held = tune.paper_static_gain(copied)
    warned = loop.analyse_joint(copied, 0, 1.0 / rate, 0.0).warnings()
    assert (held < 0.5) == any("static gain" in w for w in warned)


def test_tune_writes_no_law_that_fails_the_checks(tmp_path: Path, capsys) -> None:
    """A request too fast for the sampling and the tick of delay (100 Hz at 4 kHz, damping 0.3):
    the gains are reachable, but the phase margin is not; fjgen tune exits 3, writes nothing, and
    names the nearest request that passes, which does pass when asked for."""
    from fjgen import loop

    src = tmp_path / "sea.yaml"
    src.write_text(yaml.safe_dump(joint_config(0.15, 1200.0, dict(TESTBED_WEIGHTS))), encoding="utf-8")
    out = tmp_path / "tuned.yaml"
    args = ["tune", "--config", str(src), "--bandwidth-hz", "100", "--damping", "0.3", "-o", str(out), "-q"]
    assert cli.main(args) == 3
    err = capsys.readouterr().err
    assert not out.exists()
    assert len(err.strip().splitlines()) == 1 and "closed-loop check" in err and "phase margin" in err
    near = err.split("the nearest request that passes: ")[1].split()
    assert near[0] == "--bandwidth-hz" and near[2] == "--damping"
    bandwidth, damping = float(near[1]), float(near[3])
    assert bandwidth < 100.0 and damping == pytest.approx(0.3)
    args = [
        "tune",
        "--config",
        str(src),
        "--bandwidth-hz",
        near[1],
        "--damping",
        near[3],
        "-o",
        str(out),
        "-q",
    ]
    assert cli.main(args) == 0
    tuned = config_from_mapping(yaml.safe_load(out.read_text(encoding="utf-8")))
    assert loop.analyse_joint(tuned.joints[0], 0, tuned.control_period, 0.0).warnings() == []
    # one step of NEAREST_STEP faster fails again: the request named is the nearest
    faster = tune.tune_joint(
        tuned.joints[0],
        tune.target_from_bandwidth(bandwidth * tune.NEAREST_STEP, damping),
        tuned.control_period,
    )
    assert loop.analyse_joint(faster.joint, 0, tuned.control_period, 0.0).warnings()

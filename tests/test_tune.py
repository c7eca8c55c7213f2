"""fjgen tune: the inverse of eq. (23), checked against an independent computation of the gains.

The independent gains come from the ZOH model in closed form (cos/sin, no expm) and the condensed
cost assembled by simulating unit responses and minimised by a stacked least-squares problem (no
Hessian, no eq. 22/23 code), cross-checked on P = I against the finite-horizon Riccati recursion.
"""

from __future__ import annotations

import copy
import json
import math
import subprocess
import sys
from dataclasses import replace

import numpy as np
import pytest
import yaml
from conftest import EXAMPLES

from fjgen import cli, load_config, tune
from fjgen.config import JointConfig

#: Largest relative difference between the independent gains and the generator's (rounding only).
INDEPENDENT_RTOL = 1e-8
#: Tolerance the round trips ask of fjgen tune (relative, each gain).
ROUND_TRIP_TOL = 1e-10


def _zoh(motor_inertia: float, stiffness: float, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Exact ZOH of B K^-1 tau'' + tau = u: tau(t) = u + (tau_0 - u) cos wt + tau'_0 sin(wt) / w."""
    w = math.sqrt(stiffness / motor_inertia)
    c, s = math.cos(w * dt), math.sin(w * dt)
    return np.array([[c, s / w], [-w * s, c]]), np.array([1.0 - c, w * s])


def independent_gains(
    motor_inertia: float,
    stiffness: float,
    dt: float,
    blocking: tuple[int, ...],
    q_tau: float,
    q_tau_dot: float,
    r: float,
) -> dict[str, float]:
    """Equivalent FBL gains of the unconstrained first move, by stacked least squares."""
    a, b = _zoh(motor_inertia, stiffness, dt)
    n = sum(blocking)
    move_of_step = np.repeat(np.arange(len(blocking)), blocking)

    def response(x0: np.ndarray, moves: np.ndarray) -> np.ndarray:
        x, out = x0.copy(), []
        for j in range(n):
            x = a @ x + b * moves[move_of_step[j]]
            out.append(x)
        return np.concatenate(out)

    m = len(blocking)
    f_x = np.column_stack([response(e, np.zeros(m)) for e in np.eye(2)])
    f_v = np.column_stack([response(np.zeros(2), e) for e in np.eye(m)])
    w = np.sqrt(np.tile([q_tau, q_tau_dot], n))
    p = np.zeros((n, m))
    p[np.arange(n), move_of_step] = 1.0
    lhs = np.vstack([w[:, None] * f_v, math.sqrt(r) * p])
    k = np.empty(2)
    for i, e in enumerate(np.eye(2)):
        rhs = -np.concatenate([w * (f_x @ e), np.zeros(n)])
        k[i] = -np.linalg.lstsq(lhs, rhs, rcond=None)[0][0]
    w2 = stiffness / motor_inertia
    return {
        "K_tau_table2": w2 * k[0],
        "K_tau_equivalent": w2 * (k[0] + 1.0),
        "D_tau_table2": w2 * k[1],
        "D_tau_equivalent": w2 * k[1],
    }


def riccati_gains(motor_inertia, stiffness, dt, horizon, q_tau, q_tau_dot, r) -> tuple[float, float]:
    """Table 2 gains of the first move of the finite-horizon LQ problem (P = I), backward Riccati."""
    a, b = _zoh(motor_inertia, stiffness, dt)
    b = b[:, None]
    q = np.diag([q_tau, q_tau_dot])
    s = np.zeros((2, 2))
    for _ in range(horizon):
        mm = q + s
        g = np.linalg.solve(r + b.T @ mm @ b, b.T @ mm @ a)
        s = a.T @ mm @ a - a.T @ mm @ b @ g
    w2 = stiffness / motor_inertia
    return float(w2 * g[0, 0]), float(w2 * g[0, 1])


def _independent(joint: JointConfig, convention: str) -> tuple[float, float]:
    m = joint.mpc
    g = independent_gains(
        joint.motor_inertia, joint.stiffness, m.prediction_dt, m.blocking, m.q_tau, m.q_tau_dot, m.r
    )
    return g[f"K_tau_{convention}"], g[f"D_tau_{convention}"]


def _rel(a, b) -> float:
    return float(np.max(np.abs(np.subtract(a, b)) / np.abs(b)))


def _joints():
    for name in ("testbed", "paper_sim", "arm7", "testbed_explicit"):
        cfg = load_config(EXAMPLES / f"{name}.yaml")
        for joint in cfg.joints:
            yield pytest.param(cfg, joint, id=f"{name}-{joint.name}")


# --------------------------------------------------------------------------------------------
# the independent computation itself


@pytest.mark.parametrize("cfg,joint", list(_joints()))
def test_independent_gains_match_the_generator(cfg, joint):
    for convention in tune.CONVENTIONS:
        assert _rel(tune.gains_of(joint, convention), _independent(joint, convention)) < INDEPENDENT_RTOL
    m = joint.mpc
    if m.moves == m.horizon:
        ric = riccati_gains(
            joint.motor_inertia, joint.stiffness, m.prediction_dt, m.horizon, m.q_tau, m.q_tau_dot, m.r
        )
        assert _rel(ric, _independent(joint, "table2")) < INDEPENDENT_RTOL


def test_testbed_gains_are_those_of_table2():
    """The testbed's weights give about the paper's Table 2 gains (3429.8, 118.2) already."""
    joint = load_config(EXAMPLES / "testbed.yaml").joints[0]
    k, d = _independent(joint, "table2")
    assert abs(k - 3429.8) / 3429.8 < 0.01 and abs(d - 118.2) / 118.2 < 0.001


# --------------------------------------------------------------------------------------------
# the search


@pytest.mark.parametrize("cfg,joint", list(_joints()))
def test_round_trip(cfg, joint):
    """Gains of an example, weights and T perturbed, tuned back: the gains again, N unchanged."""
    want = _independent(joint, "table2")
    m = joint.mpc
    start = replace(
        joint,
        mpc=replace(m, q_tau=m.q_tau * 1.7, q_tau_dot=m.q_tau_dot * 0.6, prediction_dt=m.prediction_dt * 1.3),
    )
    res = tune.tune_joint(start, tune.Target(*want, "table2"), cfg.control_period, ROUND_TRIP_TOL)
    assert res.reached, res
    assert res.max_rel_error <= ROUND_TRIP_TOL
    assert _rel(_independent(res.joint, "table2"), want) < INDEPENDENT_RTOL
    assert res.joint.mpc.blocking == m.blocking and res.joint.mpc.r == m.r
    assert res.joint.mpc.prediction_dt >= cfg.control_period
    if m.q_tau_dot == 0.0:  # a weight held at 0 stays 0 when that suffices
        assert res.joint.mpc.q_tau_dot == 0.0


def test_fixed_step_and_horizon_reach_only_a_curve():
    """The issue's measurement: at T = 10 ms and N = 10 every weight pair with K_tau = 3900 on the
    testbed has D_tau = 120.6; T must move to reach (3900, 150)."""
    import scipy.optimize

    joint = load_config(EXAMPLES / "testbed.yaml").joints[0]
    m = joint.mpc
    d_values = []
    for q_tau in (50.0, 250.0, 2000.0, 1e5):

        def k_minus(log_qd: float, q_tau: float = q_tau) -> float:
            return (
                _independent(
                    replace(joint, mpc=replace(m, q_tau=q_tau, q_tau_dot=math.exp(log_qd))), "table2"
                )[0]
                - 3900.0
            )

        log_qd = scipy.optimize.brentq(k_minus, math.log(1e-6), math.log(1e3), xtol=1e-13)
        d_values.append(
            _independent(replace(joint, mpc=replace(m, q_tau=q_tau, q_tau_dot=math.exp(log_qd))), "table2")[1]
        )
    # q_tau / r from 5e4 to 1e8: D_tau within 0.1 (0.08 %) of 120.6
    assert max(abs(d - 120.6) for d in d_values) < 0.1, d_values
    res = tune.tune_joint(joint, tune.Target(3900.0, 150.0, "table2"), 1 / 3000, keep_horizon=True)
    assert res.reached and abs(res.joint.mpc.prediction_dt - 0.01) > 1e-3
    assert _rel(_independent(res.joint, "table2"), (3900.0, 150.0)) < 1e-6


def test_bandwidth_and_damping():
    """--bandwidth-hz f --damping z: e'' + D e' + K e = 0 with K = (2 pi f)^2, D = 2 z 2 pi f,
    reached in the equivalent convention."""
    target = tune.target_from_bandwidth(12.0, 0.8)
    w = 2 * math.pi * 12.0
    assert (target.k_tau, target.d_tau, target.convention) == (
        pytest.approx(w * w),
        pytest.approx(1.6 * w),
        "equivalent",
    )
    joint = load_config(EXAMPLES / "testbed.yaml").joints[0]
    res = tune.tune_joint(joint, target, 1 / 3000)
    assert res.reached
    k, d = _independent(res.joint, "equivalent")
    # the closed-loop error dynamics s^2 + D s + K: natural frequency and damping as asked
    assert math.sqrt(k) / (2 * math.pi) == pytest.approx(12.0, rel=1e-6)
    assert d / (2 * math.sqrt(k)) == pytest.approx(0.8, rel=1e-6)


def test_horizon_changes_only_where_needed():
    """(5e5, 500) is out of the testbed's reach at N = 10; a shorter horizon reaches it."""
    joint = load_config(EXAMPLES / "testbed.yaml").joints[0]
    target = tune.Target(5e5, 500.0, "table2")
    kept = tune.tune_joint(joint, target, 1 / 3000, keep_horizon=True)
    assert not kept.reached and kept.horizons_tried == ((10, 10),)
    res = tune.tune_joint(joint, target, 1 / 3000)
    assert res.reached and res.joint.mpc.horizon != 10
    assert res.joint.mpc.moves == res.joint.mpc.horizon  # P = I stays P = I
    assert _rel(_independent(res.joint, "table2"), (5e5, 500.0)) < 1e-6
    assert res.horizons_tried[0] == (10, 10) and res.horizons_tried[-1] == (res.joint.mpc.horizon,) * 2


def test_unreachable_gives_the_nearest():
    """D_tau = 5000 needs T below the control period (D_tau stays within about 1/T: a law that
    stops tau' in one step of T has D_tau = w cos(wT) / sin(wT), about 1/T): not reached; the
    nearest is reported with its gains, which are what its settings give."""
    cfg = load_config(EXAMPLES / "testbed.yaml")
    target = tune.Target(1e4, 5000.0, "table2")
    res = tune.tune_joint(cfg.joints[0], target, cfg.control_period)
    assert not res.reached and len(res.horizons_tried) > 10
    assert _rel(_independent(res.joint, "table2"), res.gains) < INDEPENDENT_RTOL
    assert res.gains[1] < 1.01 / cfg.control_period and res.rel_errors[1] < -0.3


def test_horizon_candidates():
    assert tune.horizon_candidates((1,) * 10)[:3] == [(1,) * 8, (1,) * 12, (1,) * 6]
    assert (2,) * 10 in tune.horizon_candidates((1,) * 10)  # M kept, longer blocks
    assert tune.horizon_candidates((1, 1, 2, 2, 4))[0] == (2, 2, 4, 4, 8)
    for b in tune.horizon_candidates((2,) * 5):
        assert 1 <= sum(b) <= 100 and len(b) <= 50 and len(set(b)) == 1


# --------------------------------------------------------------------------------------------
# editing the YAML

YAML_TEXT = """\
# a comment at the top
name: demo
control_rate_hz: 1000
mpc:
  prediction_dt: 0.01   # T
  horizon: 4
  q_tau: 250.0
  r: 1.0e-3
joints:
  - {name: a, motor_inertia: 1.0, stiffness: 100.0, link_inertia: 1.0, tau_m_max: 10.0}
  - name: b             # block style
    motor_inertia: 1.0
    stiffness: 100.0
    link_inertia: 1.0
    tau_m_max: 10.0
    mpc:
      blocking:
        - 1
        - 3
  - name: c
    motor_inertia: 1.0
    stiffness: 100.0
    link_inertia: 1.0
    tau_m_max: 10.0
  - name: d
    motor_inertia: 1.0
    stiffness: 100.0
    link_inertia: 1.0
    tau_m_max: 10.0
    plant:                # a block mapping last
      motor_inertia: 1.1
# a comment at the end
"""


def test_edit_keeps_layout_and_comments():
    edits = [
        (("mpc", "prediction_dt"), 0.012345678901234567),
        (("mpc", "q_tau_dot"), 1e-05),
        (("joints", 0, "mpc", "q_tau"), 3.5),
        (("joints", 0, "mpc", "horizon"), 8),
        (("joints", 1, "mpc", "blocking"), [2, 6]),
        (("joints", 1, "mpc", "horizon"), 8),
        (("joints", 2, "mpc", "q_tau"), 7.0),
        (("joints", 3, "mpc", "q_tau"), 9.0),
        (("joints", 3, "mpc", "r"), 0.5),
    ]
    out, kept = tune.edit_config_text(YAML_TEXT, edits)
    assert kept
    for line in (
        "# a comment at the top",
        "# a comment at the end",
        "# block style",
        "# T",
        "# a block mapping",
    ):
        assert line in out
    data = yaml.safe_load(out)
    want = yaml.safe_load(YAML_TEXT)
    want["mpc"].update(prediction_dt=0.012345678901234567, q_tau_dot=1e-05)
    want["joints"][0]["mpc"] = {"q_tau": 3.5, "horizon": 8}
    want["joints"][1]["mpc"] = {"blocking": [2, 6], "horizon": 8}
    want["joints"][2]["mpc"] = {"q_tau": 7.0}
    want["joints"][3]["mpc"] = {"q_tau": 9.0, "r": 0.5}
    assert data == want  # a plain YAML 1.1 reader gets the same numbers (1.0e-05, not "1e-05")
    assert "      blocking: [2, 6]\n" in out
    load_config(want)


def test_edit_falls_back_to_the_whole_data(monkeypatch):
    """Where the text cannot be edited in place, the edited data are written whole (no comments)."""

    def refuse(text, path, value):
        raise ValueError("layout not understood")

    monkeypatch.setattr(tune, "_set_in_text", refuse)
    out, kept = tune.edit_config_text(YAML_TEXT, [(("mpc", "q_tau"), 2.0)])
    want = yaml.safe_load(YAML_TEXT)
    want["mpc"]["q_tau"] = 2.0
    assert not kept and yaml.safe_load(out) == want and "#" not in out


def test_format_value_round_trips():
    for v in (0.1, 1e-05, 2.5e5, 1e20, 0.010008370138307172, 3.0):
        text = tune.format_value(v)
        assert yaml.safe_load(f"x: {text}")["x"] == v and isinstance(yaml.safe_load(f"x: {text}")["x"], float)


# --------------------------------------------------------------------------------------------
# the command


def run(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "fjgen.cli", *args], capture_output=True, text=True)


def _main(capsys, *args: str) -> tuple[int, str, str]:
    try:
        code = cli.main(list(args))
    except SystemExit as exc:  # argparse
        code = int(exc.code or 0)
    out = capsys.readouterr()
    return code, out.out, out.err


def test_issue_example_on_the_testbed(tmp_path):
    """The issue's request: the testbed's Table 2 gains, through the command; the file keeps every
    key and comment and changes only the tuned values."""
    out = tmp_path / "tuned.yaml"
    proc = run(
        "tune",
        "--config",
        str(EXAMPLES / "testbed.yaml"),
        "--gains",
        "K_tau=3429.8,D_tau=118.2",
        "-o",
        str(out),
    )
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.startswith("j1: K_tau = 3429.8 (requested 3429.8, relative error")
    text = out.read_text()
    original = (EXAMPLES / "testbed.yaml").read_text()
    for line in original.splitlines():
        if "#" in line and not line.lstrip().startswith(("prediction_dt", "q_tau")):
            assert line in text
    new, old = yaml.safe_load(text), yaml.safe_load(original)
    assert set(new["mpc"]) == set(old["mpc"])
    changed = {k for k in old["mpc"] if new["mpc"][k] != old["mpc"][k]}
    assert changed <= {"prediction_dt", "q_tau", "q_tau_dot"} and "prediction_dt" in changed
    assert {k: v for k, v in new.items() if k != "mpc"} == {k: v for k, v in old.items() if k != "mpc"}
    joint = load_config(out).joints[0]
    assert _rel(_independent(joint, "table2"), (3429.8, 118.2)) < 1e-6


def test_tuned_config_regenerates_with_the_tuned_gains(tmp_path):
    """fjgen --config tuned.yaml accepts the file, and its report has the tuned gains."""
    src = (
        (EXAMPLES / "testbed.yaml")
        .read_text()
        .replace("  method: auto", "  method: active_set\n  iterations: 30")
    )
    cfg_path = tmp_path / "testbed.yaml"
    cfg_path.write_text(src)
    out = tmp_path / "tuned.yaml"
    proc = run(
        "tune",
        "--config",
        str(cfg_path),
        "--gains",
        "K_tau=3900,D_tau=150",
        "--convention",
        "equivalent",
        "-o",
        str(out),
    )
    assert proc.returncode == 0, proc.stderr
    gen = run("--config", str(out), "-o", str(tmp_path / "gen"), "-q")
    assert gen.returncode == 0, gen.stderr
    report = json.loads((tmp_path / "gen" / "report.json").read_text())["joints"][0]
    assert _rel((report["K_tau_equivalent"], report["D_tau_equivalent"]), (3900.0, 150.0)) < 1e-6
    assert (
        _rel(
            (report["K_tau_equivalent"], report["D_tau_equivalent"]),
            _independent(load_config(out).joints[0], "equivalent"),
        )
        < INDEPENDENT_RTOL
    )


def test_unreachable_is_one_line_and_writes_nothing(tmp_path, capsys):
    out = tmp_path / "tuned.yaml"
    out.write_text("keep me\n")
    code, stdout, stderr = _main(
        capsys,
        "tune",
        "--config",
        str(EXAMPLES / "testbed.yaml"),
        "--gains",
        "K_tau=1e4,D_tau=5000",
        "--keep-horizon",
        "-o",
        str(out),
    )
    assert code == 3
    lines = stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(
        "fjgen: error: j1: nothing reaches K_tau = 10000, D_tau = 5000"
    ), stderr
    assert "within a relative error of 1e-06" in lines[0] and "the nearest: K_tau = " in lines[0]
    nearest_d = float(lines[0].split("the nearest: K_tau = ")[1].split("D_tau = ")[1].split(" ")[0])
    err_d = float(lines[0].split("relative errors ")[1].split(", ")[1].split(")")[0])
    assert nearest_d < 3000.0 * 1.01 and err_d == pytest.approx((nearest_d - 5000) / 5000, rel=1e-3)
    assert out.read_text() == "keep me\n"
    assert [p.name for p in tmp_path.iterdir()] == ["tuned.yaml"]  # no temporary file left


def test_per_joint_gains_on_arm7(tmp_path, capsys):
    out = tmp_path / "arm7.yaml"
    code, stdout, stderr = _main(
        capsys,
        "tune",
        "--config",
        str(EXAMPLES / "arm7.yaml"),
        "--gains",
        "elbow:K_tau=9000,D_tau=150",
        "--gains",
        "wrist_1:K_tau=30000,D_tau=400",
        "-o",
        str(out),
    )
    assert code == 0, stderr
    old, new = load_config(EXAMPLES / "arm7.yaml"), load_config(out)
    for a, b in zip(old.joints, new.joints, strict=True):
        if a.name == "elbow":
            assert _rel(_independent(b, "table2"), (9000.0, 150.0)) < 1e-6
        elif a.name == "wrist_1":
            assert _rel(_independent(b, "table2"), (30000.0, 400.0)) < 1e-6
            assert b.mpc.blocking == a.mpc.blocking and b.mpc.reference == "mcr"
        else:
            assert b == a
    assert (EXAMPLES / "arm7.yaml").read_text().splitlines()[0] in out.read_text()
    assert stdout.count("K_tau = ") == 2


def test_bandwidth_for_one_joint(tmp_path, capsys):
    out = tmp_path / "arm7.yaml"
    code, stdout, stderr = _main(
        capsys,
        "tune",
        "--config",
        str(EXAMPLES / "arm7.yaml"),
        "--bandwidth-hz",
        "15",
        "--damping",
        "1",
        "--joint",
        "forearm",
        "-o",
        str(out),
    )
    assert code == 0, stderr
    joint = {j.name: j for j in load_config(out).joints}["forearm"]
    w = 2 * math.pi * 15
    assert _rel(_independent(joint, "equivalent"), (w * w, 2 * w)) < 1e-6


def test_help_lists_tune():
    proc = run("--help")
    assert proc.returncode == 0 and "tune" in proc.stdout
    proc = run("tune", "--help")
    assert proc.returncode == 0
    text = " ".join(proc.stdout.split())
    assert "K_tau = w^2 and D_tau = 2 Z w" in text and "--joint" in text and "JOINT:" in text


@pytest.mark.parametrize(
    "args,message",
    [
        (["--gains", "K_tau=1,Q_tau=2"], "--gains: unknown gain 'Q_tau'; allowed: K_tau, D_tau"),
        (["--gains", "K_tau=-5,D_tau=1"], "--gains: K_tau: must be a finite number > 0, got -5"),
        (["--gains", "K_tau=0,D_tau=1"], "--gains: K_tau: must be a finite number > 0, got 0"),
        (["--gains", "K_tau=inf,D_tau=1"], "must be a finite number > 0"),
        (["--gains", "K_tau=abc,D_tau=1"], "--gains: K_tau: not a number: 'abc'"),
        (["--gains", "K_tau"], "malformed 'K_tau'"),
        (["--gains", "K_tau=3,900,D_tau=1"], "malformed '900'"),
        (["--gains", "K_tau=5"], "give both K_tau and D_tau; 'K_tau=5' lacks D_tau"),
        (["--gains", "K_tau=1,K_tau=2"], "K_tau given twice"),
        (["--gains", "K_tau=1,D_tau=2", "--bandwidth-hz", "10", "--damping", "1"], "not both"),
        (["--bandwidth-hz", "10"], "--damping: required with --bandwidth-hz"),
        (["--bandwidth-hz", "0", "--damping", "1"], "--bandwidth-hz: must be a finite number > 0"),
        (["--bandwidth-hz", "10", "--damping", "-1"], "--damping: must be a finite number > 0"),
        (["--bandwidth-hz", "ten", "--damping", "1"], "argument --bandwidth-hz: invalid float value"),
        (
            ["--bandwidth-hz", "10", "--damping", "1", "--convention", "table2"],
            "--convention: applies to --gains",
        ),
        (["--damping", "1", "--gains", "K_tau=1,D_tau=2"], "--damping: goes with --bandwidth-hz"),
        ([], "give the gains to reach"),
        (["--gains", "K_tau=1,D_tau=2", "--joint", "j2"], "--joint: unknown joint 'j2'; joints: j1"),
        (["--gains", "j2:K_tau=1,D_tau=2"], "unknown joint 'j2'"),
        (["--gains", "j1:K_tau=1,D_tau=2", "--gains", "j1:K_tau=1,D_tau=2"], "joint 'j1' given twice"),
        (["--gains", "j1:K_tau=1,D_tau=2", "--gains", "K_tau=1,D_tau=2"], "not both"),
        (["--gains", "j1:K_tau=1,D_tau=2", "--joint", "j1"], "drop --joint"),
        (["--gains", "K_tau=1,D_tau=2", "--convention", "paper"], "invalid choice: 'paper'"),
        (
            ["--gains", "K_tau=1,D_tau=2", "--tolerance", "0"],
            "--tolerance: must be a relative error in (0, 1)",
        ),
        (
            ["--gains", "K_tau=1,D_tau=2", "--tolerance", "nan"],
            "--tolerance: must be a relative error in (0, 1)",
        ),
    ],
)
def test_bad_input_is_one_line(tmp_path, capsys, args, message):
    out = tmp_path / "tuned.yaml"
    code, stdout, stderr = _main(
        capsys, "tune", "--config", str(EXAMPLES / "testbed.yaml"), *args, "-o", str(out)
    )
    assert code == 2, stderr
    lines = stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("fjgen: error: ") and message in lines[0], stderr
    assert "Traceback" not in stderr and not out.exists()


def test_bad_files_are_one_line(tmp_path, capsys):
    bad = copy.deepcopy(yaml.safe_load((EXAMPLES / "testbed.yaml").read_text()))
    bad["joints"][0]["stiffness"] = -1.0
    (tmp_path / "bad.yaml").write_text(yaml.safe_dump(bad))
    cases = [
        (
            ["--config", str(tmp_path / "bad.yaml"), "-o", str(tmp_path / "o.yaml")],
            "joints[0].stiffness: must be > 0",
        ),
        (["--config", str(tmp_path / "none.yaml"), "-o", str(tmp_path / "o.yaml")], "no such file"),
        (["--config", str(EXAMPLES / "testbed.yaml"), "-o", str(tmp_path)], "is a directory"),
        (
            ["--config", str(EXAMPLES / "testbed.yaml"), "-o", str(tmp_path / "no" / "o.yaml")],
            "no such folder",
        ),
        (["--config", str(EXAMPLES / "testbed.yaml")], "the following arguments are required: -o/--output"),
    ]
    for args, message in cases:
        code, _, stderr = _main(capsys, "tune", *args, "--gains", "K_tau=3429.8,D_tau=118.2")
        lines = stderr.strip().splitlines()
        assert code == 2 and len(lines) == 1 and message in lines[0], (args, stderr)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bad.yaml"]

"""Faults: the fallback torque policy of the generated step (C against its numpy twin and against
a hand computation of the hold-and-ramp sequence), the fault file format, and the closed loop
under each fault kind on the testbed and on a joint with gravity (docs/faults.md states the
bounds these tests assert)."""

from __future__ import annotations

import copy
import re

import numpy as np
import pytest
from conftest import EXAMPLES, example_dict, with_precision

import fjgen
from fjgen.config import ConfigError
from fjgen.sim import simulate
from fjgen.sim.faults import RECOVERY_TOL_Q, RECOVERY_TOL_TAU, load_faults, response
from fjgen.solvers import twin
from fjgen.tune import load_config

HOLD = {"fallback": "hold", "hold_ticks": 5, "ramp_ticks": 4}


def _with_safety(data: dict, safety: dict) -> dict:
    out = copy.deepcopy(data)
    out["safety"] = dict(safety)
    return out


def _bursty_inputs(des, n: int, seed: int) -> np.ndarray:
    """(n, joints, 5) random ticks with NaN bursts of 1 to 12 ticks in tau of every joint."""
    from fjgen.solvers import instances

    rows = instances.random_inputs(des, n, seed, near_every=3)[:, :5].transpose(0, 2, 1).copy()
    rng = np.random.default_rng(seed)
    k = 3
    while k < n:
        length = int(rng.integers(1, 13))
        joint = int(rng.integers(0, rows.shape[1]))
        rows[k : k + length, joint, 0] = np.nan
        k += length + int(rng.integers(1, 6))
    return rows


@pytest.mark.parametrize(
    ("name", "precision"), [("testbed", "float"), ("testbed", "double"), ("arm7", "float")]
)
def test_fallback_hold_matches_twin(build, name, precision):
    """With safety.fallback hold, C and twin agree bit for bit over ticks with NaN bursts longer
    and shorter than hold + ramp (arm7: joint 1 overrides the policy with zero)."""
    method = "fast_gradient" if name == "arm7" else "active_set"  # both iterative kinds, budget fixed
    data = _with_safety(with_precision(example_dict(name), precision, method=method, iterations=40), HOLD)
    if name == "arm7":  # two of its joints (the design of all seven takes long), one opting out
        data["joints"] = data["joints"][:2]
        data["joints"][1]["safety"] = {"fallback": "zero"}
    ctl = build(data)
    des = ctl.design
    twins = [des.step_twin(j) for j in range(len(des.joints))]
    seen = set()
    for row in _bursty_inputs(des, 150, 5):
        res = ctl.step(*row.T)
        for j, tw in enumerate(twins):
            tau_m, u, iters, status = tw.step(*row[j])
            assert res.status[j] == status and res.iterations[j] == iters
            np.testing.assert_array_equal(res.tau_m[j], tau_m)
            np.testing.assert_array_equal(res.u[j], u)
            seen.add((j, status, bool(tau_m != 0)))
    assert (0, twin.STATUS_BAD_INPUT, True) in seen  # a held, nonzero fallback torque occurred
    from fjgen.emit import report_data

    assert ctl.workspace_bytes == report_data(des)["workspace_bytes"]  # the hold state counted
    if name == "arm7":
        assert (1, twin.STATUS_BAD_INPUT, True) not in seen  # the zero joint never holds


@pytest.mark.parametrize("precision", ["float", "double"])
def test_fallback_sequence_is_hold_then_ramp(build, precision):
    """After a valid tick with tau_m = T, the k-th consecutive bad tick gives T for k <= H,
    T (H + R - k) / R for k <= H + R, then 0 (computed here in double, agreeing to 1e-6
    relative in float); a valid tick ends the fault at once."""
    h, r = HOLD["hold_ticks"], HOLD["ramp_ticks"]
    data = with_precision(example_dict("testbed"), precision, method="active_set", iterations=40)
    ctl = build(_with_safety(data, HOLD))
    res = ctl.step(0.0, 0.0, 30.0, 0.0, 0.0)  # a large error: tau_m near a limit
    hold = float(res.tau_m[0])
    assert res.status[0] in (twin.STATUS_UNCONSTRAINED, twin.STATUS_CONSTRAINED) and abs(hold) > 10.0
    for k in range(1, h + r + 4):
        bad = ctl.step(np.nan, 0.0, 30.0, 0.0, 0.0)
        expected = hold if k <= h else (hold * (h + r - k) / r if k <= h + r else 0.0)
        assert bad.status[0] == twin.STATUS_BAD_INPUT and bad.u[0] == 0.0
        assert float(bad.tau_m[0]) == pytest.approx(expected, rel=1e-6, abs=1e-30), k
    # a valid tick ends the fault: the next bad tick holds that tick's torque again
    again = ctl.step(0.0, 0.0, -30.0, 0.0, 0.0)
    bad = ctl.step(0.0, np.inf, -30.0, 0.0, 0.0)
    assert bad.status[0] == twin.STATUS_BAD_INPUT and bad.tau_m[0] == again.tau_m[0] != 0.0


def test_fallback_zero_is_the_default_and_hashes_as_before():
    """No safety key, or fallback zero, is the same config (same hash) as before the key
    existed; hold changes the hash."""
    base = load_config(EXAMPLES / "testbed.yaml")
    header = (EXAMPLES.parent / "generated" / "testbed" / "testbed.h").read_text()
    assert f"from config {base.digest()}." in header
    zero = load_config(_with_safety(example_dict("testbed"), {"fallback": "zero"}))
    assert zero.digest() == base.digest()
    assert load_config(_with_safety(example_dict("testbed"), HOLD)).digest() != base.digest()


@pytest.mark.parametrize(
    ("safety", "joint_safety", "message"),
    [
        ({"fallback": "keep"}, None, "safety.fallback: must be 'zero' or 'hold', got 'keep'"),
        ({"fallback": "hold", "ramp_ticks": 3}, None, "safety.hold_ticks: required key is missing"),
        (
            {"fallback": "hold", "hold_ticks": 0, "ramp_ticks": 3},
            None,
            "safety.hold_ticks: must be an integer in [1, 1048576], got 0",
        ),
        (
            {"fallback": "hold", "hold_ticks": 3, "ramp_ticks": -1},
            None,
            "safety.ramp_ticks: must be an integer in [0, 1048576], got -1",
        ),
        (
            {"fallback": "hold", "hold_ticks": 2.5, "ramp_ticks": 1},
            None,
            "safety.hold_ticks: must be an integer",
        ),
        ({"hold_ticks": 3}, None, "safety.hold_ticks: is read only with fallback: hold"),
        ({"fallback": "hold", "hold": 3}, None, "safety.hold: unknown key; did you mean 'hold_ticks'?"),
        (HOLD, {"fallback": "hold", "hold_ticks": "many"}, "joints[0].safety.hold_ticks: must be an integer"),
        (None, {"ramp_ticks": 2}, "joints[0].safety.ramp_ticks: is read only with fallback: hold"),
    ],
)
def test_bad_safety_settings_name_the_key(safety, joint_safety, message):
    data = example_dict("testbed")
    if safety is not None:
        data["safety"] = safety
    if joint_safety is not None:
        data["joints"][0]["safety"] = joint_safety
    with pytest.raises(ConfigError) as err:
        load_config(data)
    assert str(err.value).startswith(message) and "\n" not in str(err.value)


def test_joint_override_of_the_policy():
    """joints[i].safety overrides the top-level safety key by key; fallback zero opts out."""
    data = _with_safety(example_dict("arm7"), HOLD)
    data["joints"][0]["safety"] = {"ramp_ticks": 9}
    data["joints"][1]["safety"] = {"fallback": "zero"}
    cfg = load_config(data)
    assert cfg.joints[0].safety == fjgen.config.SafetySettings("hold", 5, 9)
    assert cfg.joints[1].safety == fjgen.config.SafetySettings()
    assert cfg.joints[2].safety == fjgen.config.SafetySettings("hold", 5, 4)


# --------------------------------------------------------------------------------------------
# the fault file

_GOOD = {"kind": "nan", "signal": "tau", "start": 0.1, "ticks": 10}


@pytest.mark.parametrize(
    ("change", "message"),
    [
        ({"kind": "fire"}, "faults[0].kind: must be one of nan, stuck, spike"),
        ({"signal": "tua"}, "faults[0].signal: must be one of tau, tau_dot, tau_d, tau_d_dot, a_q_hat"),
        (
            {"signal": "theta_dot"},
            "faults[0].signal: theta_dot is read only by a controller with an observer",
        ),
        ({"start": -1}, "faults[0].start: must be a time >= 0 in seconds, got -1"),
        ({"start": "soon"}, "faults[0].start: must be a time >= 0 in seconds, got 'soon'"),
        ({"ticks": 0}, "faults[0].ticks: must be an integer in [1, 10000000], got 0"),
        ({"ticks": 2.5}, "faults[0].ticks: must be an integer"),
        ({"joint": "j9"}, "faults[0].joint: must be one of j1, got 'j9'"),
        ({"value": 3.0}, "faults[0].value: nan takes no value"),
        ({"colour": 1}, "faults[0].colour: unknown key; allowed: kind, signal"),
        ({"kind": "spike", "value": float("nan")}, "faults[0].value: must be a finite number, got nan"),
        (
            {"kind": "encoder_glitch", "signal": None, "encoder": "link", "value": 0.5},
            "faults[0].value: must be a nonzero whole number",
        ),
        (
            {"kind": "encoder_glitch", "signal": None, "encoder": "hall", "value": 3},
            "faults[0].encoder: must be link or motor",
        ),
        ({"kind": "stiffness_drift", "signal": None, "value": -0.5}, "faults[0].value: must be a factor > 0"),
        (
            {"kind": "missed_ticks", "signal": None, "joint": "j1"},
            "faults[0].joint: missed_ticks skips the whole",
        ),
        ({"kind": "missed_ticks"}, "faults[0].signal: is read only by the kinds nan, stuck, spike"),
    ],
)
def test_bad_fault_entries_name_the_key(change, message):
    cfg = load_config(EXAMPLES / "testbed.yaml")
    spec = {k: v for k, v in {**_GOOD, **change}.items() if v is not None}
    with pytest.raises(ConfigError) as err:
        load_faults({"faults": [spec]}, cfg)
    assert str(err.value).startswith(message) and "\n" not in str(err.value)


def test_bad_fault_files(tmp_path):
    cfg = load_config(EXAMPLES / "testbed.yaml")
    cases = {
        "list.yaml": ("- kind: nan\n", "faults: the file must be a mapping with the single key 'faults'"),
        "empty.yaml": ("faults: []\n", "faults: must be a non-empty list of faults"),
        "broken.yaml": ("faults: [\n", "faults: not valid YAML"),
    }
    for name, (text, message) in cases.items():
        (tmp_path / name).write_text(text)
        with pytest.raises(ConfigError, match=re.escape(message)):
            load_faults(tmp_path / name, cfg)
    with pytest.raises(ConfigError, match="faults: cannot read"):
        load_faults(tmp_path / "absent.yaml", cfg)


def test_cli_faults(tmp_path, build_dir, capsys):
    """fjgen simulate --faults prints one line per fault; a bad file is one line, status 2."""
    from fjgen.cli import main

    good = tmp_path / "f.yaml"
    good.write_text("faults:\n  - {kind: missed_ticks, start: 0.1, ticks: 30}\n")
    bad = tmp_path / "bad.yaml"
    bad.write_text("faults:\n  - {kind: nan, signal: tau, start: 0.1}\n")
    cfg = EXAMPLES / "testbed.yaml"
    args = ["simulate", "--config", str(cfg), "--duration", "0.3", "--workdir", str(build_dir)]
    png = tmp_path / "f.png"  # with the fault-free run beside the faulted one (tests/test_plots.py)
    assert main([*args, "--faults", str(good), "--plot", str(png)]) == 0
    out = capsys.readouterr().out.splitlines()
    lines = [x for x in out if x.startswith("fault 0")]
    assert len(lines) == 1 and "statuses [-1], tau_m within limits True" in lines[0]
    assert png.stat().st_size > 10000 and any(x.startswith("peak_tau: ") for x in out)
    assert main([*args, "--faults", str(bad)]) == 2
    err = capsys.readouterr().err
    assert err == f"fjgen: error: {bad}: faults[0].ticks: must be an integer in [1, 10000000], got None\n"
    assert main([*args, "--controller", "fbl", "--faults", str(good)]) == 2
    assert capsys.readouterr().err.count("\n") == 1


# --------------------------------------------------------------------------------------------
# the closed loop under faults (docs/faults.md)

#: Recovery band and the no-wind-up tolerances the study uses (docs/faults.md).
TOL_Q, TOL_TAU = RECOVERY_TOL_Q, RECOVERY_TOL_TAU
#: Over the last 0.1 s of a 2 s run (at least 0.8 s after every fault), the faulty run is within
#: these of the fault-free one: no wind-up in the observer, the warm start or the hold state.
FINAL_Q, FINAL_TAU = 1e-5, 0.01
DURATION = 2.0

#: (fault, statuses of the faulty ticks, bound on max |q - q_ref| [rad], bound on the recovery
#: time [s]) on the testbed, faults from 0.1 s (mid-step, tau_m saturated shortly before).
TESTBED = [
    ({"kind": "nan", "signal": "tau", "ticks": 100}, {2}, 7.5e-3, 0.7),
    ({"kind": "nan", "signal": "tau_dot", "ticks": 10}, {2}, 4e-4, 0.05),
    ({"kind": "nan", "signal": "tau_d", "ticks": 10}, {2}, 4e-4, 0.05),
    ({"kind": "nan", "signal": "tau_d_dot", "ticks": 1}, {2}, 4e-5, 0.01),
    ({"kind": "nan", "signal": "a_q_hat", "ticks": 10}, {2}, 4e-4, 0.05),
    ({"kind": "stuck", "signal": "tau", "ticks": 100}, {0}, 3.5e-3, 0.5),
    ({"kind": "spike", "signal": "tau", "value": 50.0}, {1}, 4e-4, 0.05),
    ({"kind": "offset", "signal": "tau", "ticks": 300, "value": 2.0}, {0}, 1e-2, 0.7),
    ({"kind": "drift", "signal": "tau", "ticks": 300, "value": 10.0}, {0}, 2.5e-3, 0.4),
    ({"kind": "encoder_glitch", "encoder": "link", "ticks": 10, "value": 1024}, {1}, 1.1e-3, 0.17),
    ({"kind": "encoder_glitch", "encoder": "motor", "ticks": 10, "value": 128}, {0}, 6e-5, 0.01),
    ({"kind": "missed_ticks", "ticks": 30}, {-1}, 4e-4, 0.05),
    ({"kind": "stiffness_drift", "ticks": 300, "value": 0.8}, {0}, 7e-3, 1.0),
]


@pytest.fixture(scope="module")
def testbed_clean(build_dir):
    cfg = load_config(EXAMPLES / "testbed.yaml")
    return cfg, simulate(cfg, "step", "mpc", duration=DURATION, workdir=build_dir)


@pytest.fixture(scope="module")
def gravity_clean(build_dir):
    cfg = load_config(EXAMPLES / "testbed_gravity.yaml")
    return cfg, simulate(cfg, "step", "mpc", duration=DURATION, workdir=build_dir)


def _run(cfg, clean, spec, start, build_dir):
    (fault,) = load_faults({"faults": [{**spec, "start": start}]}, cfg)
    tr = simulate(cfg, "step", "mpc", duration=DURATION, workdir=build_dir, faults=(fault,))
    names = tuple(j.name for j in cfg.joints)
    return fault, tr, response(tr, clean, fault, names, TOL_Q, TOL_TAU)


def _check_common(tr, res, statuses, final_q=FINAL_Q):
    tau_m = tr.tau_m[:, 0]
    assert np.all(np.isfinite(tau_m)) and np.all((tau_m >= tr.tau_m_min[0]) & (tau_m <= tr.tau_m_max[0]))
    assert res.tau_m_within_limits
    assert set(res.statuses) == statuses
    assert res.final_q_error <= final_q and res.final_tau_error <= FINAL_TAU, res


@pytest.mark.parametrize(("spec", "statuses", "max_dq", "max_recovery"), TESTBED, ids=lambda v: str(v))
def test_testbed_fault(testbed_clean, build_dir, spec, statuses, max_dq, max_recovery):
    """Each fault on the testbed: statuses, tau_m within limits every tick, the link deviation
    and the recovery time within their bounds, and the run rejoins the fault-free one."""
    cfg, clean = testbed_clean
    _, tr, res = _run(cfg, clean, spec, 0.1, build_dir)
    _check_common(tr, res, statuses)
    assert res.max_q_deviation <= max_dq, res
    assert res.recovery_time <= max_recovery, res  # NaN (never back) fails too


def test_gravity_hold_limits_the_drop(gravity_clean, build_dir):
    """A 100-tick NaN burst on the loaded joint: the hold policy keeps the drop below 1 mrad and
    recovers within 0.15 s; the same controller with fallback zero drops the link by more than
    10 times as much (measured: 0.61 mrad against 19 mrad)."""
    cfg, clean = gravity_clean
    spec = {"kind": "nan", "signal": "tau", "ticks": 100}
    _, tr, res = _run(cfg, clean, spec, 1.0, build_dir)
    _check_common(tr, res, {2})
    assert res.max_q_deviation <= 1e-3 and res.recovery_time <= 0.15, res
    data = example_dict("testbed_gravity")
    data.pop("safety")  # same name: the design is shared, only the policy differs
    zero_cfg = load_config(data)
    _, tz, rz = _run(zero_cfg, clean, spec, 1.0, build_dir)
    _check_common(tz, rz, {2})
    assert rz.max_q_deviation >= 10 * res.max_q_deviation, (rz, res)


def test_gravity_long_burst_holds_then_ramps_to_zero(gravity_clean, build_dir):
    """A burst longer than hold + ramp (300 > 60 + 120 ticks): the drive gets the last valid
    torque for 60 ticks, a linear ramp, then exactly 0 until the fault ends (tau_m is applied
    one tick late, simulation.delay_ticks: 1). The link drops by 75 mrad; 0.9 s after the fault
    it is back within 1e-4 rad of the fault-free run (measured 3.3e-5 rad and still closing)."""
    cfg, clean = gravity_clean
    fault, tr, res = _run(cfg, clean, {"kind": "nan", "signal": "tau", "ticks": 300}, 1.0, build_dir)
    _check_common(tr, res, {2}, final_q=1e-4)
    k0 = fault.start_tick
    applied = tr.tau_m[:, 0]
    held = applied[k0]  # computed on the last valid tick
    assert abs(held) > 10.0
    np.testing.assert_array_equal(applied[k0 : k0 + 61], held)
    ramp = held * (np.arange(119, -1, -1, dtype=np.float64) / 120.0)
    np.testing.assert_allclose(applied[k0 + 61 : k0 + 181], ramp, rtol=1e-6, atol=1e-5)
    assert np.all(applied[k0 + 181 : fault.end_tick + 1] == 0.0)
    assert res.recovery_time <= 1.0, res


@pytest.mark.parametrize(
    ("spec", "statuses", "max_dq", "max_recovery"),
    [
        ({"kind": "nan", "signal": "theta_dot", "ticks": 10}, {2}, 3e-5, 0.05),
        ({"kind": "spike", "signal": "tau_dot", "value": 1e4}, {1}, 3e-4, 0.05),
        ({"kind": "encoder_glitch", "encoder": "link", "ticks": 10, "value": 1024}, {1}, 2e-3, 0.25),
        ({"kind": "missed_ticks", "ticks": 30}, {-1}, 1e-4, 0.02),
    ],
    ids=lambda v: str(v),
)
def test_gravity_fault(gravity_clean, build_dir, spec, statuses, max_dq, max_recovery):
    """Faults on the loaded joint with the observer (theta_dot read): as on the testbed."""
    cfg, clean = gravity_clean
    _, tr, res = _run(cfg, clean, spec, 1.0, build_dir)
    _check_common(tr, res, statuses)
    assert res.max_q_deviation <= max_dq and res.recovery_time <= max_recovery, res


def test_gravity_stiffness_drift_settles(gravity_clean, build_dir):
    """The loaded joint's K drifting to 0.8 of nominal (permanent): tau_m stays within limits,
    the link settles (moves less than 1e-4 rad over the last 0.1 s) within 0.05 rad of the
    fault-free position; it does not return, since the torque reading keeps the nominal K."""
    cfg, clean = gravity_clean
    _, tr, res = _run(cfg, clean, {"kind": "stiffness_drift", "ticks": 300, "value": 0.8}, 1.0, build_dir)
    tau_m = tr.tau_m[:, 0]
    assert np.all((tau_m >= -100.0) & (tau_m <= 100.0)) and set(res.statuses) == {0}
    tail = tr.q[-300:, 0]
    assert tail.max() - tail.min() <= 1e-4
    assert res.final_q_error <= 0.05

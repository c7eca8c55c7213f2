"""Faults: the fallback torque policy of the generated step (C against its numpy twin and against
a hand computation of the hold-and-ramp sequence), the fault file format, and the closed loop
under each fault kind on the testbed and on a joint with gravity (docs/faults.md states the
bounds these tests assert)."""

from __future__ import annotations

import copy

import numpy as np
import pytest
from conftest import EXAMPLES, example_dict, with_precision

import fjgen
from fjgen.config import ConfigError, load_config
from fjgen.solvers import twin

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
    data = _with_safety(with_precision(example_dict(name), precision), HOLD)
    if name == "arm7":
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
    if name == "arm7":
        assert (1, twin.STATUS_BAD_INPUT, True) not in seen  # the zero joint never holds


@pytest.mark.parametrize("precision", ["float", "double"])
def test_fallback_sequence_is_hold_then_ramp(build, precision):
    """After a valid tick with tau_m = T, the k-th consecutive bad tick gives T for k <= H,
    T (H + R - k) / R for k <= H + R, then 0 (computed here in double, agreeing to 1e-6
    relative in float); a valid tick ends the fault at once."""
    h, r = HOLD["hold_ticks"], HOLD["ramp_ticks"]
    ctl = build(_with_safety(with_precision(example_dict("testbed"), precision), HOLD))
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

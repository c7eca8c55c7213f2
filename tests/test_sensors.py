"""The torque-sensor model (``simulation.sensors.torque``) against an independent computation:
scipy's lfilter for the low-pass, numpy rounding for the resolution, the noise from the same
seeded stream. The C loop's version is compared with the Python loop in test_sim_fast.py."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import example_dict
from scipy.signal import lfilter

import fjgen
from fjgen.config import ConfigError
from fjgen.sim.sensors import Sensors


def _config(torque: dict | None, **sensors) -> fjgen.Config:
    data = example_dict("testbed")
    sen = {"link_encoder_bits": 0, "motor_encoder_bits": 17, "tau_dot_cutoff_hz": 0.0, "seed": 3, **sensors}
    if torque is not None:
        sen["torque"] = torque
    data["simulation"]["sensors"] = sen
    data["joints"][0]["plant"] = {"stiffness": 350.0}
    return fjgen.load_config(data)


def _states(ticks: int) -> np.ndarray:
    """A deflection that rings and drifts, with rates, for one joint: (ticks, 4)."""
    t = np.arange(ticks) / 3000.0
    q = 0.1 * np.sin(7.0 * t)
    th = q + 0.05 * np.sin(90.0 * t) + 0.02 * t
    qd = 0.7 * np.cos(7.0 * t)
    thd = qd + 4.5 * np.cos(90.0 * t) + 0.02
    return np.stack([q, qd, th, thd], axis=1)


def test_torque_sensor_reading_equals_lowpass_quantised_noise():
    cfg = _config({"noise": 0.03, "resolution": 0.05, "bandwidth_hz": 200.0})
    sensors = Sensors(cfg)
    xs = _states(600)
    got = np.array([sensors.measure(x, 1).tau[0] for x in xs])
    got_rate = Sensors(cfg).measure(xs[5], 1).tau_dot[0]

    true = 350.0 * (xs[:, 2] - xs[:, 0])  # the plant's K, not the model's 374
    alpha = 1.0 - np.exp(-2.0 * np.pi * 200.0 / 3000.0)
    filtered, _ = lfilter([alpha], [1.0, alpha - 1.0], true[1:], zi=[(1.0 - alpha) * true[0]])
    filtered = np.concatenate(([true[0]], filtered))  # the filter starts at the first reading
    noise = np.random.default_rng(3).normal(scale=0.03, size=(600, 1))[:, 0]
    want = np.round(filtered / 0.05) * 0.05 + noise
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-9)
    # exact rates with a sensor: the plant's K times the deflection rate
    assert got_rate == pytest.approx(350.0 * (xs[5, 3] - xs[5, 1]), rel=1e-12)


def test_without_sensor_the_torque_is_the_encoder_deflection():
    """The deflection model: the model's K times the quantised encoder difference; a 17-bit motor
    encoder makes steps of 374 * 2 pi / 2^17 = 0.018 Nm, which the sensor does not have."""
    xs = _states(200)
    plain = Sensors(_config(None))
    lsb = 2 * np.pi / 2**17
    got = np.array([plain.measure(x, 1).tau[0] for x in xs])
    np.testing.assert_allclose(got, 374.0 * (np.round(xs[:, 2] / lsb) * lsb - xs[:, 0]), atol=1e-9)
    ideal = Sensors(_config({}))
    exact = np.array([ideal.measure(x, 1).tau[0] for x in xs])
    np.testing.assert_allclose(exact, 350.0 * (xs[:, 2] - xs[:, 0]), rtol=1e-12)


@pytest.mark.parametrize(
    "torque,extra,key,words",
    [
        ({"noise": -1.0}, {}, "simulation.sensors.torque.noise", ">= 0"),
        ({"resolution": "fine"}, {}, "simulation.sensors.torque.resolution", "must be a number"),
        ({"bandwidth_hz": 2000.0}, {}, "simulation.sensors.torque.bandwidth_hz", "half the control rate"),
        ({"bandwith_hz": 100.0}, {}, "simulation.sensors.torque.bandwith_hz", "did you mean 'bandwidth_hz'"),
        ({"noise": 0.1}, {"torque_noise": 0.1}, "simulation.sensors.torque_noise", "torque.noise"),
        ([1, 2], {}, "simulation.sensors.torque", "must be a mapping"),
    ],
)
def test_torque_sensor_errors_are_one_line(torque, extra, key, words):
    with pytest.raises(ConfigError) as info:
        _config(torque, **extra)
    text = str(info.value)
    assert text.startswith(key + ":") and words in text and "\n" not in text

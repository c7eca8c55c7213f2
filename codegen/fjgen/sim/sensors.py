"""Drive sensors: quantised motor and link encoders, joint torque from the deflection or from a
torque sensor, velocities and tau' by filtered differences, optional torque noise."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..config import Config


def quantize_step(value: np.ndarray, step: float) -> np.ndarray:
    """Round to the nearest multiple of ``step`` (half to even, as C's nearbyint); 0: unchanged."""
    if step == 0.0:
        return value
    return np.round(value / step) * step


def quantize(angle: np.ndarray, bits: int) -> np.ndarray:
    """An absolute encoder of ``bits`` bits per revolution (0: ideal)."""
    if bits == 0:
        return angle
    lsb = 2.0 * np.pi / 2.0**bits
    return np.round(angle / lsb) * lsb


class FilteredDifference:
    """First-order low-pass filtered backward difference: a causal derivative estimate."""

    def __init__(self, dt: float, cutoff_hz: float, n: int):
        self.dt = dt
        self.alpha = 1.0 - np.exp(-2.0 * np.pi * cutoff_hz * dt)
        self.prev: np.ndarray | None = None
        self.y = np.zeros(n)

    def __call__(self, v: np.ndarray) -> np.ndarray:
        """Feed one sample; returns a new array (safe to keep)."""
        if self.prev is not None:
            self.y = self.y + self.alpha * ((v - self.prev) / self.dt - self.y)
        self.prev = v
        return self.y


@dataclass
class Measurement:
    q: np.ndarray
    q_dot: np.ndarray
    theta: np.ndarray
    tau: np.ndarray
    tau_dot: np.ndarray
    theta_dot: np.ndarray


class Sensors:
    """Measurements the controller sees; ideal when bits and cutoff are 0 and there is no noise.

    The measured torque is the model's K times the encoder deflection (both encoders quantised),
    or with ``simulation.sensors.torque`` a torque sensor's reading: the plant's true joint
    torque K (theta - q) through the first-order low-pass y += alpha (tau - y) (y starts at the
    first sample; alpha = 1 - exp(-2 pi f dt)), rounded to the resolution, plus white noise.
    With exact rates tau' is then the plant's K (theta' - q'). ``fjsim.c`` does the same.
    """

    def __init__(self, config: Config):
        sim = config.simulation
        assert sim is not None
        s = sim.sensors
        self.s = s
        self.K = np.array([j.stiffness for j in config.joints])  # the controller's nominal K
        self.K_plant = np.array([j.plant.stiffness if j.plant else j.stiffness for j in config.joints])
        n = len(config.joints)
        self.n = n
        self.rng = np.random.default_rng(s.seed)
        self.ideal_rates = s.tau_dot_cutoff_hz == 0.0
        if not self.ideal_rates:
            # q', tau' and theta' from one filter over the stacked vector [q, tau, theta]
            self.diff = FilteredDifference(config.control_period, s.tau_dot_cutoff_hz, 3 * n)
        self.torque = s.torque
        if s.torque is not None:
            self.torque_alpha = torque_alpha(s.torque.bandwidth_hz, config.control_period)
        self._torque_y: np.ndarray | None = None

    def torque_reading(self, x: np.ndarray, n: int, k_plant: np.ndarray) -> np.ndarray:
        """The torque sensor's reading of state ``x`` before its noise (advances its filter)."""
        assert self.torque is not None
        true = k_plant * (x[2 * n : 3 * n] - x[:n])
        if self.torque_alpha == 0.0:
            y = true
        elif self._torque_y is None:
            y = true.copy()
        else:
            y = self._torque_y + self.torque_alpha * (true - self._torque_y)
        self._torque_y = y
        return quantize_step(y, self.torque.resolution)

    def measure(
        self, x: np.ndarray, n: int, k_plant: np.ndarray | None = None, x_true: np.ndarray | None = None
    ) -> Measurement:
        """The measurements of state ``x`` (as the encoders see it); ``k_plant`` the plant's
        stiffness now (default: the config's plant) and ``x_true`` the true state (default ``x``),
        which a torque sensor reads: an encoder fault does not reach it."""
        q, qd, th, thd = x[:n], x[n : 2 * n], x[2 * n : 3 * n], x[3 * n :]
        qm = quantize(q, self.s.link_encoder_bits)
        thm = quantize(th, self.s.motor_encoder_bits)
        kp = self.K_plant if k_plant is None else k_plant
        if self.torque is not None:
            tau = self.torque_reading(x if x_true is None else x_true, n, kp)
        else:
            tau = self.K * (thm - qm)
        if self.s.noise_rms > 0.0:
            tau = tau + self.rng.normal(scale=self.s.noise_rms, size=n)
        if self.ideal_rates:
            k_rate = kp if self.torque is not None else self.K
            return Measurement(qm, qd.copy(), thm, tau, k_rate * (thd - qd), thd.copy())
        rates = self.diff(np.concatenate((qm, tau, thm)))
        return Measurement(qm, rates[:n], thm, tau, rates[n : 2 * n], rates[2 * n :])


def torque_alpha(bandwidth_hz: float, dt: float) -> float:
    """Gain of the torque sensor's first-order low-pass; 0 for no filter."""
    return 0.0 if bandwidth_hz == 0.0 else float(1.0 - np.exp(-2.0 * np.pi * bandwidth_hz * dt))

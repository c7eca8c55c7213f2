"""Drive sensors: quantised motor and link encoders, joint torque from the deflection, velocities
and tau' by filtered differences, optional torque noise."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..config import Config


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
    """Measurements the controller sees; ideal when bits and cutoff are 0 and there is no noise."""

    def __init__(self, config: Config):
        sim = config.simulation
        assert sim is not None
        s = sim.sensors
        self.s = s
        self.K = np.array([j.stiffness for j in config.joints])  # the controller's nominal K
        n = len(config.joints)
        self.n = n
        self.rng = np.random.default_rng(s.seed)
        self.ideal_rates = s.tau_dot_cutoff_hz == 0.0
        if not self.ideal_rates:
            # q', tau' and theta' from one filter over the stacked vector [q, tau, theta]
            self.diff = FilteredDifference(config.control_period, s.tau_dot_cutoff_hz, 3 * n)

    def measure(self, x: np.ndarray, n: int) -> Measurement:
        q, qd, th, thd = x[:n], x[n : 2 * n], x[2 * n : 3 * n], x[3 * n :]
        qm = quantize(q, self.s.link_encoder_bits)
        thm = quantize(th, self.s.motor_encoder_bits)
        tau = self.K * (thm - qm)
        if self.s.torque_noise > 0.0:
            tau = tau + self.rng.normal(scale=self.s.torque_noise, size=n)
        if self.ideal_rates:
            return Measurement(qm, qd.copy(), thm, tau, self.K * (thd - qd), thd.copy())
        rates = self.diff(np.concatenate((qm, tau, thm)))
        return Measurement(qm, rates[:n], thm, tau, rates[n : 2 * n], rates[2 * n :])

"""The flexible-joint robot model (1)-(2) for one or several joints, integrated between ticks.

    M(q) q'' + C(q, q') q' + g(q) = tau + tau_ext,   tau = K (theta - q)
    B theta'' + tau = tau_m + tau_f,                  tau_f = -d_v theta' - d_c tanh(theta' / w)

Links are independent (optionally pendulums, g = m g l sin q) or a planar two-link arm with
Coriolis terms; ``tau_ext`` is an optional stiff end stop (spring-damper beyond an angle). The
motor torque is held over a tick. Linear plants (independent links, no gravity, friction or end
stop) are propagated exactly with the matrix exponential; the others with fixed-step RK4.
"""

from __future__ import annotations

import numpy as np
import scipy.linalg

from ..config import Config, ContactSettings

#: Velocity scale of the smooth Coulomb friction model [rad/s].
COULOMB_SMOOTHING = 1e-3


class Plant:
    """State ``x = [q, q', theta, theta']`` (each n joints) of the true plant."""

    def __init__(self, config: Config, contact: ContactSettings | None = None):
        sim = config.simulation
        assert sim is not None
        plants = [j.plant for j in config.joints]
        assert all(p is not None for p in plants)
        self.n = len(plants)
        self.B = np.array([p.motor_inertia for p in plants])  # type: ignore[union-attr]
        self.K = np.array([p.stiffness for p in plants])  # type: ignore[union-attr]
        self.m = np.array([p.link_inertia for p in plants])  # type: ignore[union-attr]
        self.mgl = np.array([p.gravity_torque for p in plants])  # type: ignore[union-attr]
        self.dv = np.array([p.viscous_friction for p in plants])  # type: ignore[union-attr]
        self.dc = np.array([p.coulomb_friction for p in plants])  # type: ignore[union-attr]
        self.two_link = sim.link_model == "two_link"
        self.lengths = np.array(sim.link_lengths)
        self.masses = np.array(sim.link_masses)
        self.contact = contact
        self.substeps = sim.substeps
        self.dt = config.control_period
        self.linear = not (
            self.two_link or contact is not None or np.any(self.mgl) or np.any(self.dv) or np.any(self.dc)
        )
        if self.linear:
            self._phi, self._gamma = self._exact_maps()

    # -- model terms ------------------------------------------------------------------------
    def inertia(self, q: np.ndarray) -> np.ndarray:
        """Link inertia matrix M(q)."""
        if not self.two_link:
            return np.diag(self.m)
        (l1, l2), (m1, m2) = self.lengths, self.masses
        c2 = np.cos(q[1])
        m11 = (m1 + m2) * l1**2 + m2 * l2**2 + 2 * m2 * l1 * l2 * c2
        m12 = m2 * l2**2 + m2 * l1 * l2 * c2
        return np.array([[m11, m12], [m12, m2 * l2**2]])

    def bias(self, q: np.ndarray, qd: np.ndarray) -> np.ndarray:
        """C(q, q') q' + g(q)."""
        if not self.two_link:
            return self.mgl * np.sin(q)
        (l1, l2), (_, m2) = self.lengths, self.masses
        h = m2 * l1 * l2 * np.sin(q[1])
        return np.array([-h * (2 * qd[0] * qd[1] + qd[1] ** 2), h * qd[0] ** 2]) + self.mgl * np.sin(q)

    def contact_torque(self, q: np.ndarray, qd: np.ndarray) -> np.ndarray:
        """Torque of the end stop on the link: a one-sided spring-damper beyond stop_angle."""
        if self.contact is None:
            return np.zeros(self.n)
        c = self.contact
        depth = q - c.stop_angle
        force = -c.stiffness * depth - c.damping * qd
        return np.where(depth > 0.0, np.minimum(force, 0.0), 0.0)

    def joint_torque(self, x: np.ndarray) -> np.ndarray:
        n = self.n
        return self.K * (x[2 * n : 3 * n] - x[:n])

    def link_acceleration(self, x: np.ndarray) -> np.ndarray:
        n = self.n
        q, qd = x[:n], x[n : 2 * n]
        rhs = self.joint_torque(x) - self.bias(q, qd) + self.contact_torque(q, qd)
        return np.linalg.solve(self.inertia(q), rhs) if self.two_link else rhs / self.m

    def derivative(self, x: np.ndarray, tau_m: np.ndarray) -> np.ndarray:
        n = self.n
        thd = x[3 * n :]
        tau = self.joint_torque(x)
        tau_f = -self.dv * thd - self.dc * np.tanh(thd / COULOMB_SMOOTHING)
        return np.concatenate([x[n : 2 * n], self.link_acceleration(x), thd, (tau_m + tau_f - tau) / self.B])

    def energy(self, x: np.ndarray) -> float:
        """Kinetic + spring + gravity energy (for conservation checks)."""
        n = self.n
        q, qd, th, thd = x[:n], x[n : 2 * n], x[2 * n : 3 * n], x[3 * n :]
        kin = 0.5 * qd @ self.inertia(q) @ qd + 0.5 * np.sum(self.B * thd**2)
        return float(kin + 0.5 * np.sum(self.K * (th - q) ** 2) + np.sum(self.mgl * (1 - np.cos(q))))

    # -- integration ------------------------------------------------------------------------
    def _exact_maps(self) -> tuple[np.ndarray, np.ndarray]:
        n = self.n
        a = np.zeros((4 * n, 4 * n))
        b = np.zeros((4 * n, n))
        for i in range(n):
            q, qd, th, thd = i, n + i, 2 * n + i, 3 * n + i
            a[q, qd] = 1.0
            a[qd, q], a[qd, th] = -self.K[i] / self.m[i], self.K[i] / self.m[i]
            a[th, thd] = 1.0
            a[thd, q], a[thd, th] = self.K[i] / self.B[i], -self.K[i] / self.B[i]
            b[thd, i] = 1.0 / self.B[i]
        aug = np.zeros((5 * n, 5 * n))
        aug[: 4 * n, : 4 * n] = a
        aug[: 4 * n, 4 * n :] = b
        phi = scipy.linalg.expm(aug * self.dt)
        return phi[: 4 * n, : 4 * n], phi[: 4 * n, 4 * n :]

    def rk4(self, x: np.ndarray, tau_m: np.ndarray, dt: float, substeps: int) -> np.ndarray:
        h = dt / substeps
        for _ in range(substeps):
            k1 = self.derivative(x, tau_m)
            k2 = self.derivative(x + 0.5 * h * k1, tau_m)
            k3 = self.derivative(x + 0.5 * h * k2, tau_m)
            k4 = self.derivative(x + h * k3, tau_m)
            x = x + (h / 6.0) * (k1 + 2 * k2 + 2 * k3 + k4)
        return x

    def step(self, x: np.ndarray, tau_m: np.ndarray) -> np.ndarray:
        """Advance one control period with tau_m held."""
        if self.linear:
            return self._phi @ x + self._gamma @ tau_m
        return self.rk4(x, tau_m, self.dt, self.substeps)

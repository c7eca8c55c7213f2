"""QP instance sets on which the solver is judged: random instances, with the first-move error of
the generated solver (its bit-exact twin) against the exact solution. The QPs the closed loops of
the paper's scenarios pose are drawn one floor up, by :mod:`fjgen.studies.instances`.

An instance is one cold-started control tick: the inputs ``tau, tau', tau_d, tau_d', a_q_hat``
(and ``theta'``) per joint, array shape (k, 6, joints), the layout of the firmware harness.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from . import twin
from .tables import SolverTables

if TYPE_CHECKING:
    from ..config import JointConfig
    from ..design import Design, JointDesign

FIELDS = ("tau", "tau_dot", "tau_d", "tau_d_dot", "a_q_hat", "theta_dot")


def random_inputs(
    joints: Design | Sequence[JointConfig],
    samples: int,
    seed: int,
    spread: float = 1.5,
    near_every: int = 0,
) -> np.ndarray:
    """``samples`` random cold ticks, shape (samples, 6, joints): the one random-instance generator
    of fjgen (the analysis, the test vectors, the tests and the benchmarks all draw here).

    Joint ``j`` draws from its own generator, seeded ``seed + j``: ``tau, tau_d`` uniform in
    ``spread`` times the motor range ``max |tau_m|``, ``tau', tau_d'`` the same times the natural
    frequency ``sqrt(K/B)``, ``a_q_hat`` uniform in 0.3 times the range, ``theta'`` zero. Interior
    (fast path) and saturated instances both occur.

    ``near_every = n > 0``: every n-th instance (from the first) instead has ``tau`` halved and
    ``tau_d, tau_d'`` within 1e-3 of the range of ``tau, tau'`` (noise drawn after the rest, so the
    other instances do not change), where the bounds are inactive.
    """
    if spread <= 0.0 or not np.isfinite(spread):
        raise ValueError(f"spread = {spread!r}: must be a finite number > 0")
    if near_every < 0:
        raise ValueError(f"near_every = {near_every!r}: must be 0 (none) or a positive integer")
    configs = [jd.config for jd in joints.joints] if hasattr(joints, "joints") else list(joints)
    out = np.zeros((samples, len(FIELDS), len(configs)))
    for j, c in enumerate(configs):
        rng = np.random.default_rng(seed + j)
        span = max(abs(c.tau_m_min), abs(c.tau_m_max))
        w = float(np.sqrt(c.stiffness / c.motor_inertia))
        scale = np.array([spread * span, spread * span * w])
        out[:, 0:2, j] = rng.uniform(-1.0, 1.0, (samples, 2)) * scale
        out[:, 2:4, j] = rng.uniform(-1.0, 1.0, (samples, 2)) * scale
        out[:, 4, j] = rng.uniform(-0.3, 0.3, samples) * span
        if near_every:
            near = out[::near_every, :, j]
            near[:, 0] *= 0.5
            near[:, 2:4] = near[:, 0:2] + rng.normal(size=(len(near), 2)) * [1e-3 * span, 1e-3 * span * w]
            out[::near_every, :, j] = near
    return out


@dataclass(frozen=True)
class Errors:
    """First-move errors of one joint over one instance set."""

    errors: np.ndarray  #: |u_0 - u_0 exact| per instance [Nm]
    changes: np.ndarray  #: iterations / active-set changes used (0: fast path)
    constrained: np.ndarray  #: bool, a bound was active

    @property
    def worst(self) -> float:
        return float(self.errors.max()) if self.errors.size else 0.0

    def percentile(self, q: float) -> float:
        e = self.errors[self.constrained]
        return float(np.percentile(e, q)) if e.size else 0.0


def qp_data(jd: JointDesign, inputs: np.ndarray, j: int) -> tuple[np.ndarray, ...]:
    """``x, x_d, lo, hi`` (double) of joint ``j`` for each instance, as the C step forms them."""
    x = inputs[:, 0:2, j]
    xd = inputs[:, 2:4, j].copy()
    if not jd.uses_tau_d_dot:
        xd[:, 1] = 0.0
    lo = jd.config.tau_m_min + inputs[:, 4, j]
    hi = jd.config.tau_m_max + inputs[:, 4, j]
    return x, xd, lo, hi


def first_move_errors(
    des: Design, j: int, inputs: np.ndarray, tables: SolverTables | None = None
) -> Errors:
    """The twin of the C solver (cold start, target precision) against the exact box-QP solution
    of the double-precision QP, for joint ``j`` on every instance of ``inputs``. An offset-free
    joint (SPEC section 12) is solved in ``U~ = U - tau_d 1``: its box there is shifted by -tau_d
    (the C's shift ``c - tau_d``), and the exact first move is compared as ``u_0 - tau_d``."""
    jd = des.joints[j]
    t = tables if tables is not None else jd.tables
    x, xd, lo, hi = qp_data(jd, inputs, j)
    dt = t.dtype
    td = xd[:, 0] if jd.offset_free else np.zeros(len(x))
    shift_td = xd[:, 0] if jd.offset_free else None
    c = jd.config
    lo_t, hi_t = twin.input_bounds(dt, c.tau_m_min, c.tau_m_max, inputs[:, 4, j], 0.0, shift_td)
    m = jd.moves
    approx, used = twin.solve(t, x.T.astype(dt), xd.T.astype(dt), lo_t, hi_t, np.zeros((m, len(x)), dt))
    unc = x @ jd.U_x.T + xd @ jd.U_r.T
    constrained = ~np.all((unc >= (lo - td)[:, None]) & (unc <= (hi - td)[:, None]), axis=1) | (used > 0)
    errors = np.zeros(len(x))
    for k in np.flatnonzero(constrained):
        exact = jd.solve_exact(x[k], xd[k], lo[k], hi[k])
        errors[k] = abs(float(approx[0, k]) - (exact[0] - td[k]))
    return Errors(errors, np.asarray(used), constrained)

"""QP instance sets on which the solver is judged: random instances and the QPs that the closed
loops of the paper's scenarios pose, with the first-move error of the generated solver (its
bit-exact twin) against the exact solution.

An instance is one cold-started control tick: the inputs ``tau, tau', tau_d, tau_d', a_q_hat``
(and ``theta'``) per joint, array shape (k, 6, joints), the layout of the firmware harness.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from . import twin
from .analysis import random_qps
from .tables import SolverTables

if TYPE_CHECKING:
    from ..design import Design, JointDesign

FIELDS = ("tau", "tau_dot", "tau_d", "tau_d_dot", "a_q_hat", "theta_dot")


def random_inputs(des: Design, samples: int, seed: int, spread: float = 1.5) -> np.ndarray:
    """``samples`` random ticks, each joint drawn as :func:`random_qps` does."""
    out = np.zeros((samples, len(FIELDS), len(des.joints)))
    for j, jd in enumerate(des.joints):
        c = jd.config
        x, xd, a = random_qps(
            c.tau_m_min, c.tau_m_max, c.stiffness / c.motor_inertia, samples, seed + j, spread
        )
        out[:, 0:2, j], out[:, 2:4, j], out[:, 4, j] = x, xd, a
    return out


def closed_loop_inputs(des: Design, scenarios: tuple[str, ...] = ("step", "contact")) -> np.ndarray:
    """Every tick's inputs in the closed loops of ``scenarios``, each QP solved exactly."""
    from ..sim.closed_loop import closed_loop_inputs as run

    return run(des.config, scenarios)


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
    of the double-precision QP, for joint ``j`` on every instance of ``inputs``."""
    jd = des.joints[j]
    t = tables if tables is not None else jd.tables
    x, xd, lo, hi = qp_data(jd, inputs, j)
    dt = t.dtype
    lo_t = dt.type(jd.config.tau_m_min) + inputs[:, 4, j].astype(dt)
    hi_t = dt.type(jd.config.tau_m_max) + inputs[:, 4, j].astype(dt)
    m = jd.moves
    approx, used = twin.solve(t, x.T.astype(dt), xd.T.astype(dt), lo_t, hi_t, np.zeros((m, len(x)), dt))
    unc = x @ jd.U_x.T + xd @ jd.U_r.T
    constrained = ~np.all((unc >= lo[:, None]) & (unc <= hi[:, None]), axis=1) | (used > 0)
    errors = np.zeros(len(x))
    for k in np.flatnonzero(constrained):
        exact = jd.solve_exact(x[k], xd[k], lo[k], hi[k])
        errors[k] = abs(float(approx[0, k]) - exact[0])
    return Errors(errors, np.asarray(used), constrained)

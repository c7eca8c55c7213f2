"""The numerics of a whole config: model, condensed QP, gains and solver design per joint."""

from __future__ import annotations

import functools
from collections.abc import Callable
from dataclasses import dataclass, field, fields, is_dataclass, replace
from typing import Any

import numpy as np

from . import model, qp, solver_design
from .config import MAX_ITERATIONS, Config, JointConfig
from .twin import DobTwin, StepTwin


@dataclass(frozen=True)
class JointDesign:
    """Every number the generator computes for one joint (double precision unless noted)."""

    config: JointConfig
    A_c: np.ndarray
    B_c: np.ndarray
    A_d: np.ndarray  #: eq. (7)
    B_d: np.ndarray  #: eq. (8)
    F_x: np.ndarray  #: eq. (10)
    F_u: np.ndarray  #: eq. (10)
    P: np.ndarray  #: eq. (15)
    Qbar: np.ndarray
    H: np.ndarray  #: eq. (18)
    G_x: np.ndarray  #: eq. (19): G = G_x x + G_r x_d
    G_r: np.ndarray
    U_x: np.ndarray  #: eq. (22): U* = U_x x + U_r x_d
    U_r: np.ndarray
    K_x: np.ndarray  #: eq. (23): u = -K_x x + K_c x_d
    K_c: np.ndarray
    gains: dict[str, float]
    fgm: solver_design.FgmParameters
    shift: np.ndarray
    tables: solver_design.SolverTables  #: the C tables, in the target precision
    accuracy: solver_design.AccuracyReport
    solver: solver_design.SolverChoice
    observer_gain: float = 0.0  #: disturbance observer gain 2 pi bandwidth [1/s]; 0: none

    @property
    def moves(self) -> int:
        return self.P.shape[1]

    @property
    def natural_frequency(self) -> float:
        """Natural frequency sqrt(K/B) of the torque dynamics [rad/s]."""
        return float(np.sqrt(self.config.stiffness / self.config.motor_inertia))

    @property
    def uses_tau_d_dot(self) -> bool:
        """Whether the controller reads tau_d' (SPEC section 4: MCR with Q_tau_dot = 0 does not)."""
        return bool(np.any(self.G_r[:, 1] != 0.0))

    def solve_exact(self, x: Any, x_d: Any, u_min: float, u_max: float) -> np.ndarray:
        """Exact move vector of the box-constrained QP for state ``x`` and reference ``x_d``."""
        g = self.G_x @ np.asarray(x, float) + self.G_r @ np.asarray(x_d, float)
        m = self.moves
        return solver_design.solve_box_qp(self.H, g, np.full(m, u_min), np.full(m, u_max))


@dataclass(frozen=True)
class Design:
    """The numerics of a config: one :class:`JointDesign` per joint."""

    config: Config
    joints: tuple[JointDesign, ...] = field(default_factory=tuple)

    @property
    def dtype(self) -> np.dtype:
        return np.dtype(np.float32 if self.config.precision == "float" else np.float64)

    @property
    def max_moves(self) -> int:
        return max(j.moves for j in self.joints)

    def step_twin(self, joint: int) -> StepTwin:
        """A numpy twin of the C step of one joint (observer included), freshly reset."""
        jd = self.joints[joint]
        observer = None
        if self.has_observer:
            observer = DobTwin(
                jd.observer_gain, self.config.control_period, jd.config.motor_inertia, self.dtype
            )
        return StepTwin(
            jd.tables,
            jd.config.tau_m_min,
            jd.config.tau_m_max,
            jd.uses_tau_d_dot,
            self.config.solver.warm_start,
            observer,
        )

    @property
    def has_observer(self) -> bool:
        return self.config.observer_bandwidth_hz is not None

    @property
    def input_fields(self) -> tuple[str, ...]:
        """Fields of ``<name>_input``, in order (each one value per joint)."""
        base = ("tau", "tau_dot", "tau_d", "tau_d_dot", "a_q_hat")
        return base + (("theta_dot",) if self.has_observer else ())


#: Largest fast gradient budget the generator tries when it chooses one.
MAX_AUTO_ITERATIONS = 4096
#: The active set reads the inverses after its first change from a table up to this size per joint.
FIRST_TABLE_BYTES = 16384
#: The closing refinement is left out when the error without it is below target / REFINE_MARGIN.
REFINE_MARGIN = 20.0


def _choose_solver(
    joint: JointConfig,
    config: Config,
    tables_for: Callable[..., solver_design.SolverTables],
    accuracy_of: Callable[[solver_design.SolverTables], solver_design.AccuracyReport],
) -> tuple[solver_design.SolverChoice, solver_design.SolverTables, solver_design.AccuracyReport]:
    """The solver kind, selection rule and budget of one joint: what the config fixes, the rest
    by offline analysis on the generator's instance set (:data:`solver_design.ANALYSIS_SET`).

    Active set: both selection rules run with a generous cap; the rule whose costliest tick is
    cheaper wins, and the budget is the most changes any instance needed plus a quarter (at least
    two) in reserve. Fast gradient: the smallest budget (of 16, 32, ... refined by bisection)
    whose worst first-move error meets the target. ``auto`` takes the active set unless the fast
    gradient method meets the target at a lower estimated cost.
    """
    want = config.solver.method
    fixed = config.solver.iterations
    target = solver_design.ACCURACY_TARGET[config.precision]
    m = joint.mpc.moves
    w2 = joint.stiffness / joint.motor_inertia
    notes: list[str] = []
    options: list[tuple[int, solver_design.SolverChoice, solver_design.SolverTables, Any]] = []
    if want in ("auto", "active_set"):
        cap = fixed if fixed is not None else 20 * m
        # the inverses after the first change as a table when they are small (m^3 reals)
        first = (
            m**3 * np.dtype(np.float32 if config.precision == "float" else np.float64).itemsize
            <= FIRST_TABLE_BYTES
        )
        survey = {}
        for selection in (0, 1):
            t = tables_for("active_set", cap, selection, first)
            survey[selection] = solver_design.das_survey(t, joint.tau_m_min, joint.tau_m_max, w2, cap)
            most, worst, hits = survey[selection]
            notes.append(
                f"active set, {'largest dual gain' if selection else 'largest violation'} first: at most "
                f"{most} changes{f' ({hits} instances hit the cap of {cap})' if hits else ''}, costliest "
                f"tick about {worst} M4 instructions"
            )
        selection = min(survey, key=lambda k: (survey[k][1], survey[k][0]))
        most, worst, _ = survey[selection]
        budget = fixed if fixed is not None else min(MAX_ITERATIONS, most + max(2, -(-most // 4)))
        # the closing refinement only where the accuracy needs it (ill-conditioned weights in float)
        t = tables_for("active_set", budget, selection, first, refine=False)
        acc = accuracy_of(t)
        refined = acc.worst_first_move_error > target / REFINE_MARGIN
        notes.append(
            f"without the closing refinement: worst first-move error {acc.worst_first_move_error:.3g} Nm, "
            + ("so it is kept" if refined else f"within target / {REFINE_MARGIN:g}, so it is left out")
        )
        if refined:
            t = tables_for("active_set", budget, selection, first, refine=True)
            acc = accuracy_of(t)
        if first:
            notes.append(
                f"first change from a table of {m}^3 reals ({m**3 * t.dtype.itemsize} B of flash) "
                "instead of a downdate"
            )
        ch = solver_design.SolverChoice(
            "active_set",
            budget,
            selection,
            "config" if want == "active_set" and fixed is not None else "analysis",
            most,
            worst,
            solver_design.das_bound(m, budget, selection),  # the table and refinement only lower it
            solver_design.ANALYSIS_SET,
        )
        options.append((worst, ch, t, acc))
    if want in ("auto", "fast_gradient"):
        if fixed is not None and want == "fast_gradient":
            iters = fixed
        elif want == "fast_gradient":
            iters = _fgm_budget(tables_for, accuracy_of, target)
        else:  # auto: the fast gradient budget that costs what the active set costs
            iters = max(
                1,
                (options[0][0] - solver_design.fgm_tick_cost(m, 0))
                // (solver_design.fgm_tick_cost(m, 1) - solver_design.fgm_tick_cost(m, 0)),
            )
        t = tables_for("fast_gradient", iters)
        acc = accuracy_of(t)
        cost = solver_design.fgm_tick_cost(m, iters)
        notes.append(
            f"fast gradient, {iters} iterations: worst first-move error {acc.worst_first_move_error:.3g} Nm, "
            f"about {cost} M4 instructions per constrained tick"
        )
        ch = solver_design.SolverChoice(
            "fast_gradient",
            iters,
            1,
            "config" if fixed is not None else "analysis",
            0,
            cost,
            cost,
            solver_design.ANALYSIS_SET,
        )
        entry = (cost, ch, t, acc)
        if want == "fast_gradient" or acc.worst_first_move_error <= target:
            options.append(entry)
    _, choice, tables, accuracy = min(options, key=lambda o: (o[3].worst_first_move_error > target, o[0]))
    return replace(choice, notes=tuple(notes)), tables, accuracy


def _fgm_budget(
    tables_for: Callable[..., solver_design.SolverTables],
    accuracy_of: Callable[[solver_design.SolverTables], solver_design.AccuracyReport],
    target: float,
) -> int:
    """Smallest fast gradient budget meeting ``target`` (or the largest tried)."""

    def misses(iterations: int) -> bool:
        return accuracy_of(tables_for("fast_gradient", iterations)).worst_first_move_error > target

    lo, hi = 0, 16
    while hi < MAX_AUTO_ITERATIONS and misses(hi):
        lo, hi = hi, 2 * hi
    while hi - lo > max(1, hi // 16):
        mid = (lo + hi) // 2
        if misses(mid):
            lo = mid
        else:
            hi = mid
    return hi


def design_joint(joint: JointConfig, config: Config, dtype: np.dtype) -> JointDesign:
    """Run stages 2-4 for one joint."""
    mpc = joint.mpc
    a_c, b_c = model.torque_dynamics(joint.motor_inertia, joint.stiffness)
    a_d, b_d = model.discretize_zoh(a_c, b_c, mpc.prediction_dt)
    f_x, f_u = qp.prediction_matrices(a_d, b_d, mpc.horizon)
    p = qp.blocking_matrix(mpc.blocking)
    qbar = qp.state_weights(mpc.q_tau, mpc.q_tau_dot, mpc.horizon)
    h = qp.hessian(f_u, qbar, p, mpc.r)
    g_x, g_r = qp.gradient_maps(f_x, f_u, qbar, p, mpc.reference)
    u_x, u_r = qp.unconstrained_maps(h, g_x, g_r)
    k_x, k_c = qp.feedback_gains(u_x, u_r)
    gains = qp.equivalent_fbl_gains(k_x, joint.motor_inertia, joint.stiffness)
    fgm = solver_design.fgm_parameters(h)
    shift = solver_design.shift_matrix(mpc.blocking, mpc.prediction_dt, config.control_period)

    def tables_for(
        method: str, iterations: int, selection: int = 1, first_table: bool = False, refine: bool = True
    ) -> solver_design.SolverTables:
        return solver_design.make_tables(
            fgm,
            g_x,
            g_r,
            u_x,
            u_r,
            shift,
            mpc.reference == "mnr",
            iterations,
            dtype.type,
            method,
            h,
            max(abs(joint.tau_m_min), abs(joint.tau_m_max)),
            selection,
            first_table,
            refine,
        )

    def accuracy_of(tables: solver_design.SolverTables) -> solver_design.AccuracyReport:
        return solver_design.first_move_accuracy(
            h, g_x, g_r, tables, joint.tau_m_min, joint.tau_m_max, joint.stiffness / joint.motor_inertia
        )

    choice, tables, accuracy = _choose_solver(joint, config, tables_for, accuracy_of)
    return JointDesign(
        config=joint,
        A_c=a_c,
        B_c=b_c,
        A_d=a_d,
        B_d=b_d,
        F_x=f_x,
        F_u=f_u,
        P=p,
        Qbar=qbar,
        H=h,
        G_x=g_x,
        G_r=g_r,
        U_x=u_x,
        U_r=u_r,
        K_x=k_x,
        K_c=k_c,
        gains=gains,
        fgm=fgm,
        shift=shift,
        tables=tables,
        accuracy=accuracy,
        solver=choice,
        observer_gain=2.0 * np.pi * config.observer_bandwidth_hz if config.observer_bandwidth_hz else 0.0,
    )


@functools.lru_cache(maxsize=64)
def design(config: Config) -> Design:
    """Compute the numerics of every joint of a validated config.

    The offline solver analysis takes a second or more per joint, so designs are cached per
    config (a frozen, hashable value); their arrays are read-only, so a cached design cannot be
    changed under another caller.
    """
    dtype = np.dtype(np.float32 if config.precision == "float" else np.float64)
    out = Design(config, tuple(design_joint(j, config, dtype) for j in config.joints))
    _freeze(out)
    return out


def _freeze(obj: Any) -> None:
    """Make every numpy array reachable through the dataclass fields of ``obj`` read-only."""
    if isinstance(obj, np.ndarray):
        obj.flags.writeable = False
    elif isinstance(obj, tuple | list):
        for item in obj:
            _freeze(item)
    elif is_dataclass(obj) and not isinstance(obj, type):
        for f in fields(obj):
            _freeze(getattr(obj, f.name))

"""The numerics of a whole config: model, condensed QP, gains and solver design per joint."""

from __future__ import annotations

import threading
from collections import OrderedDict
from collections.abc import Callable, Mapping
from dataclasses import asdict, dataclass, field, fields, is_dataclass, replace
from types import MappingProxyType
from typing import Any

import numpy as np

from . import cache, model, qp
from .config import Config, ConfigError, JointConfig, SafetySettings, TargetSettings
from .solvers import analysis, certify, cost, explicit, explicit_rows, reference
from .solvers import tables as tab
from .solvers.twin import DobTwin, StepTwin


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
    gains: Mapping[str, float]  #: read-only (a cached design is shared by every caller)
    fgm: tab.FgmParameters
    shift: np.ndarray
    tables: tab.SolverTables  #: the C tables, in the target precision
    accuracy: analysis.AccuracyReport
    solver: analysis.SolverChoice
    observer_gain: float = 0.0  #: disturbance observer gain 2 pi bandwidth [1/s]; 0: none

    @property
    def moves(self) -> int:
        return self.P.shape[1]

    @property
    def natural_frequency(self) -> float:
        """Natural frequency sqrt(K/B) of the torque dynamics [rad/s]."""
        return float(np.sqrt(self.config.stiffness / self.config.motor_inertia))

    def state_law(self) -> tuple[explicit_rows.LawPartition, explicit.Tree]:
        """The explicit law's partition and tree with state rows (computed once per process;
        the tables' own law where the design chose it)."""
        return explicit_rows.law_of(
            *state_law_problems(
                self.H, self.G_x, self.G_r, self.F_x, self.F_u, self.P, self.config, self.tables
            ),
            explicit.MAX_REGIONS,
        )

    @property
    def uses_tau_d_dot(self) -> bool:
        """Whether the controller reads tau_d' (SPEC section 4: MCR with Q_tau_dot = 0 does not)."""
        return bool(np.any(self.G_r[:, 1] != 0.0))

    @property
    def offset_free(self) -> bool:
        """Whether the QP is written in deviations from the input that holds tau_d (SPEC 12)."""
        return self.config.mpc.offset_free

    def solve_exact(self, x: Any, x_d: Any, u_min: float, u_max: float) -> np.ndarray:
        """Exact move vector of the QP for state ``x`` and reference ``x_d``: the box QP, or with
        ``mpc.constraints`` the soft one of SPEC section 11 (the tables' weight and rho).

        ``u_min``, ``u_max`` bound the absolute input u and the moves returned are absolute; with
        ``mpc.offset_free`` the QP is solved in ``U~ = U - tau_d 1`` (box shifted by -tau_d) and
        tau_d added back (SPEC section 12)."""
        x = np.asarray(x, float)
        x_d = np.asarray(x_d, float)
        td = float(x_d[0]) if self.offset_free else 0.0
        g = self.G_x @ x + self.G_r @ x_d
        m = self.moves
        lo, hi = u_min - td, u_max - td
        if self.config.mpc.constraints is None:
            return reference.solve_box_qp(self.H, g, np.full(m, lo), np.full(m, hi)) + td
        rows, rhs, scales = self.state_rows(x, td)
        t = self.tables
        return reference.solve_soft_qp(
            self.H, g, lo, hi, rows, rhs, scales, float(t.sc_weight), float(t.sc_rho2) / 2.0
        )[0] + td

    def state_rows(self, x: np.ndarray, tau_d: float = 0.0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The state bounds at ``x`` as rows ``E U <= e`` with the slack scale of each (the
        half-width of its bound), unnormalised, in double (SPEC section 11). ``tau_d``: the moves
        are ``U~ = U - tau_d 1`` (offset-free), so each prediction gains ``tau_d (F_u P 1)_j``."""
        sc = self.config.mpc.constraints
        assert sc is not None
        fup = self.F_u @ self.P
        rows, rhs, scales = [], [], []
        for j in sc.steps:
            for comp, bound in ((0, sc.tau), (1, sc.tau_dot)):
                if bound is not None:
                    r = 2 * (j - 1) + comp
                    pred = float(self.F_x[r] @ x) + tau_d * float(fup[r].sum())
                    half = 0.5 * (bound[1] - bound[0])
                    rows += [fup[r], -fup[r]]
                    rhs += [bound[1] - pred, pred - bound[0]]
                    scales += [half, half]
        return np.array(rows), np.array(rhs), np.array(scales)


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
            jd.config.safety.hold_ticks,
            jd.config.safety.ramp_ticks,
        )

    @property
    def has_fallback_hold(self) -> bool:
        """Whether a joint holds its last valid torque on bad ticks (workspace state for it)."""
        return any(jd.config.safety.fallback == "hold" for jd in self.joints)

    @property
    def has_observer(self) -> bool:
        return self.config.observer_bandwidth_hz is not None

    @property
    def input_fields(self) -> tuple[str, ...]:
        """Fields of ``<name>_input``, in order (each one value per joint)."""
        base = ("tau", "tau_dot", "tau_d", "tau_d_dot", "a_q_hat")
        return base + (("theta_dot",) if self.has_observer else ())


@dataclass(frozen=True)
class UnconstrainedLaw:
    """Stages 2-3 of one joint: model, condensed QP and the unconstrained law (eqs. 7-23)."""

    A_c: np.ndarray
    B_c: np.ndarray
    A_d: np.ndarray
    B_d: np.ndarray
    F_x: np.ndarray
    F_u: np.ndarray
    P: np.ndarray
    Qbar: np.ndarray
    H: np.ndarray
    G_x: np.ndarray
    G_r: np.ndarray
    U_x: np.ndarray
    U_r: np.ndarray
    K_x: np.ndarray
    K_c: np.ndarray
    gains: dict[str, float]  #: :func:`fjgen.qp.equivalent_fbl_gains` of ``K_x``


def unconstrained_law(joint: JointConfig) -> UnconstrainedLaw:
    """The discrete model, condensed QP and unconstrained law of one joint, as the generator uses them.

    This is the part of :func:`design_joint` that needs no solver analysis; ``fjgen tune`` inverts
    its ``gains`` (eq. 23) through this very function. With ``mpc.offset_free`` (SPEC section 12)
    ``G_r``, ``U_x``, ``U_r`` are the maps of the deviations ``U~ = U - tau_d 1`` the C tables
    hold, while ``K_x``, ``K_c`` give the absolute first move ``u_0 = -K_x x + K_c x_d``.
    """
    mpc = joint.mpc
    a_c, b_c = model.torque_dynamics(joint.motor_inertia, joint.stiffness)
    a_d, b_d = model.discretize_zoh(a_c, b_c, mpc.prediction_dt)
    f_x, f_u = qp.prediction_matrices(a_d, b_d, mpc.horizon)
    p = qp.blocking_matrix(mpc.blocking)
    qbar = qp.state_weights(mpc.q_tau, mpc.q_tau_dot, mpc.horizon)
    h = qp.hessian(f_u, qbar, p, mpc.r)
    g_x, g_r = qp.gradient_maps(f_x, f_u, qbar, p, mpc.reference, mpc.offset_free)
    u_x, u_r = qp.unconstrained_maps(h, g_x, g_r)
    k_x, k_c = qp.feedback_gains(u_x, u_r, mpc.offset_free)
    gains = qp.equivalent_fbl_gains(k_x, joint.motor_inertia, joint.stiffness)
    return UnconstrainedLaw(a_c, b_c, a_d, b_d, f_x, f_u, p, qbar, h, g_x, g_r, u_x, u_r, k_x, k_c, gains)


def _certificate(
    xt: tab.SolverTables,
    tree: explicit.Tree,
    part: explicit.Partition,
    names: tuple[str, ...],
    dtype: np.dtype,
    observer: bool,
) -> explicit.Certificate:
    """What the generator proves about one joint's explicit law (report.json)."""
    assert xt.xp_planes is not None and xt.xp_nodes is not None and xt.xp_grads is not None
    dim = part.parameter.dim
    return explicit.Certificate(
        regions=len(part.regions),
        laws=xt.xp_law_count,
        tree_nodes=xt.xp_node_count,
        tree_depth_max=tree.depth_max,
        table_bytes=cost.explicit_table_bytes(
            len(xt.xp_planes), xt.xp_node_count, xt.xp_law_count, len(xt.xp_grads), dim, dtype.itemsize,
            xt.xp_grad_bytes, xt.xp_node_words,
        )
        + (0 if tree.half is None else dim * dtype.itemsize),
        certified_m4_instructions=cost.certified(
            cost.explicit_tick_cost(
                tree.depth_max + (0 if tree.half is None else 1), dim, observer, xt.xp_node_words
            )
        ),
        facets_checked=part.facets_checked,
        partition_seconds=part.seconds,
        tree_seconds=tree.seconds,
        deepest_theta=tuple(float(v) for v in tree.deepest_point),
        parameter=names,
        boundary_error=explicit.boundary_error_bound(
            part, float(np.finfo(dtype).eps) / 2, 10.0 * float(np.sqrt(dim))
        ),
    )


def state_law_problems(
    h: np.ndarray,
    g_x: np.ndarray,
    g_r: np.ndarray,
    f_x: np.ndarray,
    f_u: np.ndarray,
    p: np.ndarray,
    joint: JointConfig,
    tables: tab.SolverTables,
) -> tuple[explicit_rows.RowProblem, explicit_rows.RowProblem]:
    """The hard problem and the relaxation the explicit law with state rows partitions, from
    the rows as the C reads them (``tables.state_row_tables``) computed in double."""
    sc = joint.mpc.constraints
    assert sc is not None
    dbl = tab.state_row_tables(
        replace(tables, hs=tables.hs.astype(np.float64)), f_x, f_u, p, h, sc.tau, sc.tau_dot, sc.steps,
        sc.weight, joint.tau_m_max - joint.tau_m_min,
    )
    assert dbl.sc_rows is not None and dbl.sc_data is not None
    return explicit_rows.problems(
        h, g_x, g_r, joint.mpc.reference == "mnr", bool(np.any(g_r[:, 1] != 0.0)), joint.tau_m_min,
        joint.tau_m_max, float(np.sqrt(joint.stiffness / joint.motor_inertia)), dbl.sc_rows, dbl.sc_data,
        float(dbl.sc_weight), float(dbl.sc_rho2), dbl.sc_td,
    )


#: A callback that is told, in a few words, what a long computation is doing now
#: (:class:`fjgen.progress.Progress` prints it on stderr).
ProgressFn = Callable[[str], None]


def design_joint(
    joint: JointConfig, config: Config, dtype: np.dtype, progress: ProgressFn | None = None
) -> JointDesign:
    """Run stages 2-4 for one joint; ``progress`` is told each long step (the solver analysis,
    the explicit law's partition and tree)."""
    mpc = joint.mpc
    if progress is not None:
        progress("solver analysis")
    law = unconstrained_law(joint)
    a_c, b_c, a_d, b_d = law.A_c, law.B_c, law.A_d, law.B_d
    f_x, f_u, p, qbar, h = law.F_x, law.F_u, law.P, law.Qbar, law.H
    g_x, g_r, u_x, u_r, k_x, k_c = law.G_x, law.G_r, law.U_x, law.U_r, law.K_x, law.K_c
    gains = law.gains
    fgm = tab.fgm_parameters(h)
    shift = tab.shift_matrix(mpc.blocking, mpc.prediction_dt, config.control_period)

    def tables_for(
        method: str, iterations: int, selection: int = 1, first_table: bool = False, refine: bool = True
    ) -> tab.SolverTables:
        return tab.make_tables(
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
            mpc.offset_free,
        )

    def accuracy_of(tables: tab.SolverTables) -> analysis.AccuracyReport:
        return analysis.first_move_accuracy(h, g_x, g_r, tables, joint)

    uses_tau_d_dot = bool(np.any(g_r[:, 1] != 0.0))

    def explicit_for(das: tab.SolverTables, auto: bool) -> tuple[tab.SolverTables, explicit.Certificate]:
        par = explicit.parameter(
            h,
            g_x,
            g_r,
            mpc.reference == "mnr",
            uses_tau_d_dot,
            joint.tau_m_min,
            joint.tau_m_max,
            float(np.sqrt(joint.stiffness / joint.motor_inertia)),
        )
        try:
            if auto and mpc.moves > analysis.AUTO_MAX_MOVES:
                raise explicit.ExplicitTooLarge(
                    f"{mpc.moves} moves, above the {analysis.AUTO_MAX_MOVES} that auto partitions"
                )
            part, tree = explicit.law_of(
                par,
                analysis.AUTO_MAX_REGIONS if auto else explicit.MAX_REGIONS,
                progress=progress,
            )
        except explicit.ExplicitTooLarge as exc:
            more = " (auto stops there; solver.method: explicit goes on)" if auto else ""
            raise analysis.ExplicitNotUsed(f"{exc}{more}") from exc
        except RuntimeError as exc:
            raise analysis.ExplicitNotUsed(f"the exploration did not close: {exc}") from exc
        try:
            xt = tab.explicit_tables(
                replace(das, hinv1=None), tree, part.laws, part.free_law, joint.tau_m_min, joint.tau_m_max
            )
        except ValueError as exc:
            raise analysis.ExplicitNotUsed(str(exc)) from exc
        return xt, _certificate(xt, tree, part, par.names, dtype, config.observer_bandwidth_hz is not None)

    def certify_for(das: tab.SolverTables) -> certify.Certificate:
        par = explicit.parameter(
            h, g_x, g_r, mpc.reference == "mnr", uses_tau_d_dot, joint.tau_m_min, joint.tau_m_max,
            float(np.sqrt(joint.stiffness / joint.motor_inertia)),
        )
        assert das.tol is not None
        return certify.certify(
            par, das.selection, float(das.tol), das.hinv1 is not None, das.refine, progress=progress
        )

    def state_tables_at(dt: Any, iterations: int) -> tab.SolverTables:
        sc = mpc.constraints
        assert sc is not None
        base = tab.make_tables(
            fgm, g_x, g_r, u_x, u_r, shift, mpc.reference == "mnr", iterations, dt.type, "active_set", h,
            max(abs(joint.tau_m_min), abs(joint.tau_m_max)), 0, False, False, mpc.offset_free,
        )
        return tab.state_row_tables(
            base, f_x, f_u, p, h, sc.tau, sc.tau_dot, sc.steps, sc.weight, joint.tau_m_max - joint.tau_m_min
        )

    def explicit_state_for(
        das: tab.SolverTables, auto: bool
    ) -> tuple[tab.SolverTables, explicit.Certificate]:
        rows = das.sc_count
        if auto and rows > analysis.AUTO_MAX_STATE_ROWS:
            raise analysis.ExplicitNotUsed(
                f"{rows} bounded predictions, above the {analysis.AUTO_MAX_STATE_ROWS} that auto partitions"
            )
        if auto and mpc.moves > analysis.AUTO_MAX_MOVES:
            raise analysis.ExplicitNotUsed(
                f"{mpc.moves} moves, above the {analysis.AUTO_MAX_MOVES} that auto partitions"
            )
        hard, soft = state_law_problems(h, g_x, g_r, f_x, f_u, p, joint, das)
        try:
            lp, tree = explicit_rows.law_of(
                hard,
                soft,
                analysis.AUTO_MAX_REGIONS if auto else explicit.MAX_REGIONS,
                progress=progress,
            )
        except explicit.ExplicitTooLarge as exc:
            more = " (auto stops there; solver.method: explicit goes on)" if auto else ""
            raise analysis.ExplicitNotUsed(f"{exc}{more}") from exc
        except RuntimeError as exc:
            raise analysis.ExplicitNotUsed(f"the exploration did not close: {exc}") from exc
        part = lp.part
        try:
            xt = tab.explicit_tables(
                replace(das, hinv1=None), tree, part.laws, part.free_law, joint.tau_m_min, joint.tau_m_max,
                relaxed_law=lp.relaxed_law,
            )
        except ValueError as exc:
            raise analysis.ExplicitNotUsed(str(exc)) from exc
        cert = _certificate(xt, tree, part, hard.names, dtype, config.observer_bandwidth_hz is not None)
        pieces = int(lp.region_relaxed.sum())
        return xt, replace(cert, state_parts=(len(part.regions) - pieces, pieces, len(lp.feasible)))

    try:
        if mpc.constraints is not None:
            choice, tables, accuracy = analysis.choose_state_solver(
                joint, config, state_tables_at, explicit_state_for
            )
        else:
            choice, tables, accuracy = analysis.choose_solver(
                joint, config, tables_for, accuracy_of, explicit_for, certify_for
            )
    except analysis.ExplicitNotUsed as exc:
        raise ConfigError(
            f"joints[{config.joints.index(joint)}] ({joint.name}): solver.method", f"explicit: {exc}"
        ) from exc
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
        gains=MappingProxyType(dict(gains)),
        fgm=fgm,
        shift=shift,
        tables=tables,
        accuracy=accuracy,
        solver=choice,
        observer_gain=2.0 * np.pi * config.observer_bandwidth_hz if config.observer_bandwidth_hz else 0.0,
    )


def design(config: Config, progress: ProgressFn | None = None) -> Design:
    """Compute the numerics of every joint of a validated config.

    The offline solver analysis takes a second or more per joint, so designs are cached per
    controller (the config without its simulation and plant settings, which do not change the
    generated code: a sweep over plant mismatch designs each controller once): in this process,
    and on disk (:mod:`fjgen.cache`) for the next one. Their arrays are read-only, so a cached
    design cannot be changed under another caller. ``design(c).config`` is ``c`` itself.
    ``progress`` is told each long step of a design that is computed (see :func:`design_joint`).
    """
    core = controller_part(config)
    # the fallback policy changes no numbers, nor does the drive's processor (auto ranks the kinds
    # by the M4F model, which a cpu scales alike for every kind): configs that differ only in
    # them share one design
    numerics = replace(
        core, joints=tuple(replace(j, safety=SafetySettings()) for j in core.joints), target=TargetSettings()
    )
    out = _design(numerics, progress)
    if numerics != core:
        out = replace(
            out, joints=tuple(replace(jd, config=jc) for jd, jc in zip(out.joints, core.joints, strict=True))
        )
    return out if core == config else replace(out, config=config)


def controller_part(config: Config) -> Config:
    """``config`` without what only the simulation reads (``simulation``, ``joints[i].plant``)."""
    return replace(config, simulation=None, joints=tuple(replace(j, plant=None) for j in config.joints))


def _compute(config: Config, progress: ProgressFn | None = None) -> Design:
    """The design of ``config`` computed afresh (``design.__wrapped__``: every cache bypassed)."""
    dtype = np.dtype(np.float32 if config.precision == "float" else np.float64)
    joints = []
    for i, j in enumerate(config.joints):
        label = f"{config.name}: joint {i + 1}/{len(config.joints)} ({j.name})"
        say = None if progress is None else (lambda text, label=label: progress(f"{label}: {text}"))
        joints.append(design_joint(j, config, dtype, say))
    out = Design(config, tuple(joints))
    _freeze(out)
    return out


#: Designs of this process, most recently used last (at most :data:`_MEMO_SIZE`).
_MEMO: OrderedDict[Config, Design] = OrderedDict()
_MEMO_SIZE = 64
_MEMO_LOCK = threading.Lock()


def disk_key(config: Config) -> str:
    """The cache key of the design of ``config`` (a controller part): the whole config as JSON,
    fjgen's code and the numerical libraries' versions (:func:`fjgen.cache.key`)."""
    import scipy

    return cache.key("design", asdict(config), np.__version__, scipy.__version__)


def _design(config: Config, progress: ProgressFn | None = None) -> Design:
    """The design of a controller part: from this process's memo, the disk cache, or computed."""
    with _MEMO_LOCK:
        out = _MEMO.get(config)
        if out is not None:
            _MEMO.move_to_end(config)
            return out
    name = disk_key(config)
    path = cache.entry("design", f"{name}.pickle")
    out = cache.load_object(path, name)
    if not isinstance(out, Design) or out.config != config:
        out = _compute(config, progress)
        cache.store_object(path, name, out)
    else:
        _freeze(out)
    with _MEMO_LOCK:
        _MEMO[config] = out
        while len(_MEMO) > _MEMO_SIZE:
            _MEMO.popitem(last=False)
    return out


design.__wrapped__ = _compute  # type: ignore[attr-defined]


def _freeze(obj: Any, seen: set[int] | None = None) -> None:
    """Make every numpy array reachable from ``obj`` read-only: through dataclass fields, tuples,
    lists, dict values and the attributes of fjgen's own objects, and down each array's ``.base``
    chain (a view's owner is frozen too, so nothing writes through it)."""
    seen = set() if seen is None else seen
    if id(obj) in seen:
        return
    seen.add(id(obj))
    if isinstance(obj, np.ndarray):
        arr: Any = obj
        while isinstance(arr, np.ndarray):
            arr.flags.writeable = False
            arr = arr.base
    elif isinstance(obj, tuple | list):
        for item in obj:
            _freeze(item, seen)
    elif isinstance(obj, dict):
        for item in obj.values():
            _freeze(item, seen)
    elif is_dataclass(obj) and not isinstance(obj, type):
        for f in fields(obj):
            _freeze(getattr(obj, f.name), seen)
    elif type(obj).__module__.startswith("fjgen.") and hasattr(obj, "__dict__"):
        for item in vars(obj).values():
            _freeze(item, seen)

"""``fjgen tune``: the inverse of eq. (23), weights and prediction step from FBL-style gains.

A user moving from a cascaded torque controller (eq. 4) knows its gains ``K_tau``, ``D_tau``; the
MPC whose unconstrained first move (eq. 23) has the same small-signal behaviour keeps those and
adds the motor limits. This module finds, per joint, the weights ``q_tau``, ``q_tau_dot`` and the
prediction step ``T`` (and the horizon ``N`` where the config's cannot reach the request) whose
equivalent gains (SPEC section 5, :func:`fjgen.qp.equivalent_fbl_gains`) equal the requested ones.

The gains depend on the weights only through ``q_tau / r`` and ``q_tau_dot / r`` (scaling the whole
cost changes no minimiser), so ``r`` keeps the config's value. At fixed ``T`` and ``N`` the two
ratios reach little more than a curve of ``(K_tau, D_tau)``: with ``r`` small against the state
weights, the law depends mainly on ``q_tau_dot / q_tau``, so ``T`` is part of the search. The search
is a least-squares fit of the relative gain errors in log-parameters (``log q_tau``, ``log q_tau_dot``,
``log T``) from several starts (the config's point and the best points of a fixed grid), each run
with a small pull towards the config's values (so of the many exact solutions the one nearest the
config is taken) and then polished without it. Every gain evaluation is
:func:`fjgen.design.unconstrained_law`, the generator's own code. Deterministic: fixed grids, no
random starts.

The horizon: first the config's ``N`` (and blocking); only when that cannot reach the request,
other horizons, nearest first (see :func:`horizon_candidates`), until one reaches it.
"""

from __future__ import annotations

import contextlib
import ctypes
import functools
import math
import os
import tempfile
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
import scipy.optimize
import yaml

from .config import (
    MAX_HORIZON,
    MAX_MOVES,
    Config,
    ConfigError,
    JointConfig,
    MpcSettings,
    parse_config,
    parse_mapping,
)
from .config import _BoundedLoader as _Loader
from .design import unconstrained_law

#: Gain names ``--gains`` accepts, and the conventions of SPEC section 5.
GAIN_NAMES = ("K_tau", "D_tau")
CONVENTIONS = ("table2", "equivalent")
#: Largest prediction step the search considers [s].
T_MAX = 1.0
#: Range of ``q_tau / r`` and ``q_tau_dot / r`` [s^0 and s^2] the search considers.
RATIO_MIN, RATIO_MAX = 1e-9, 1e15
#: Default largest relative error of each gain that counts as reaching the request.
DEFAULT_TOLERANCE = 1e-6
#: Weight of the pull towards the config's log-parameters in the first fit of each start.
PULL = 1e-4
#: Step of the central differences in log-parameters of the polishing Gauss-Newton iteration.
POLISH_STEP = 1e-5


@dataclass(frozen=True)
class Target:
    """Requested equivalent gains of one joint: ``K_tau`` [1/s^2], ``D_tau`` [1/s]."""

    k_tau: float
    d_tau: float
    convention: str  #: "table2" or "equivalent" (SPEC section 5)
    origin: str = ""  #: how the user gave them, for messages ("--bandwidth-hz 10 --damping 0.7")


def target_from_bandwidth(bandwidth_hz: float, damping: float) -> Target:
    """Gains whose torque-error dynamics ``e'' + D_tau e' + K_tau e = 0`` have natural frequency
    ``w = 2 pi bandwidth_hz`` and damping ratio ``damping``: ``K_tau = w^2``, ``D_tau = 2 damping w``.

    These are the error dynamics of eq. (4) in the ``equivalent`` convention of SPEC section 5
    (the one that keeps the ``+ tau`` feed-through), so the target is in that convention.
    """
    w = 2.0 * math.pi * bandwidth_hz
    return Target(
        w * w, 2.0 * damping * w, "equivalent", f"--bandwidth-hz {bandwidth_hz:g} --damping {damping:g}"
    )


def gains_of(joint: JointConfig, convention: str) -> tuple[float, float]:
    """``(K_tau, D_tau)`` of ``joint``'s unconstrained law in ``convention`` (the generator's code)."""
    g = unconstrained_law(joint).gains
    return g[f"K_tau_{convention}"], g[f"D_tau_{convention}"]


@dataclass(frozen=True)
class Result:
    """The outcome of tuning one joint."""

    original: JointConfig
    joint: JointConfig  #: the tuned joint (or, when not reached, the nearest found)
    target: Target
    gains: tuple[float, float]  #: achieved (K_tau, D_tau) in the target's convention
    reached: bool
    tolerance: float
    condition_number: float  #: of the tuned H
    horizons_tried: tuple[tuple[int, int], ...]  #: (N, M) of every blocking searched, in order

    @property
    def rel_errors(self) -> tuple[float, float]:
        return (
            (self.gains[0] - self.target.k_tau) / self.target.k_tau,
            (self.gains[1] - self.target.d_tau) / self.target.d_tau,
        )

    @property
    def max_rel_error(self) -> float:
        return max(abs(e) for e in self.rel_errors)


# --------------------------------------------------------------------------------------------
# the search


#: Multipliers of the config's move count or block length that the horizon search tries.
HORIZON_STEPS = (1, 2, 3, 4, 5, 6, 8, 10, 12, 15, 20, 25, 30, 40, 50, 60, 80, 100)


def horizon_candidates(blocking: tuple[int, ...]) -> list[tuple[int, ...]]:
    """Blockings to try after the config's own, nearest horizon first.

    Equal blocks of length ``L`` (``M`` moves): keep ``L`` with ``M'`` moves (so ``P = I`` stays
    ``P = I``), or keep ``M`` with blocks of length ``L'``, for ``M'``, ``L'`` in
    :data:`HORIZON_STEPS`, ``N' <= MAX_HORIZON`` and ``M' <= MAX_MOVES``; sorted by ``|N' - N|``,
    then ``|M' - M|``, then ``N'``. Unequal blocks: the pattern scaled by 2, 3, ... (``M`` kept).
    The config's own blocking is not in the list.
    """
    n, m = sum(blocking), len(blocking)
    found: set[tuple[int, ...]] = set()
    if len(set(blocking)) == 1:
        length = blocking[0]
        found.update((length,) * k for k in HORIZON_STEPS if k <= MAX_MOVES and k * length <= MAX_HORIZON)
        found.update((k,) * m for k in HORIZON_STEPS if k * m <= MAX_HORIZON)
    else:
        found.update(tuple(k * b for b in blocking) for k in range(2, MAX_HORIZON // n + 1))
    found.discard(blocking)
    return sorted(found, key=lambda b: (abs(sum(b) - n), abs(len(b) - m), sum(b)))


@dataclass(frozen=True)
class _Fit:
    mpc: MpcSettings
    gains: tuple[float, float]
    error: float  #: largest relative gain error
    distance: float  #: log-distance to the config's parameters


class _Problem:
    """The gain map of one joint and blocking over log-parameters, with some weights held at 0."""

    def __init__(
        self,
        joint: JointConfig,
        target: Target,
        blocking: tuple[int, ...],
        free: tuple[str, ...],
        t_min: float,
    ):
        self.joint = joint
        self.target = target
        self.blocking = blocking
        self.free = free  #: subset of ("q_tau", "q_tau_dot"), then always T
        mpc = joint.mpc
        self.x0 = np.array(
            [math.log(getattr(mpc, k)) if getattr(mpc, k) > 0 else math.nan for k in free]
            + [math.log(mpc.prediction_dt)]
        )
        r = mpc.r
        self.lower = np.array([math.log(r * RATIO_MIN)] * len(free) + [math.log(t_min)])
        self.upper = np.array([math.log(r * RATIO_MAX)] * len(free) + [math.log(max(T_MAX, t_min * 1.5))])
        self.want = np.array([target.k_tau, target.d_tau])

    def mpc_at(self, x: np.ndarray) -> MpcSettings:
        values = {k: float(math.exp(v)) for k, v in zip(self.free, x[:-1], strict=True)}
        base = self.joint.mpc
        for k in ("q_tau", "q_tau_dot"):
            if k not in self.free:
                values[k] = getattr(base, k)
        return replace(
            base,
            q_tau=values["q_tau"],
            q_tau_dot=values["q_tau_dot"],
            prediction_dt=float(math.exp(x[-1])),
            horizon=sum(self.blocking),
            blocking=self.blocking,
        )

    def gains(self, x: np.ndarray) -> np.ndarray:
        return np.array(gains_of(replace(self.joint, mpc=self.mpc_at(x)), self.target.convention))

    def residual(self, x: np.ndarray) -> np.ndarray:
        with np.errstate(all="ignore"):
            try:
                g = self.gains(x)
            except (np.linalg.LinAlgError, ValueError, OverflowError):
                return np.full(2, 1e6)
        res = (g - self.want) / self.want
        return np.where(np.isfinite(res), res, 1e6)

    def distance(self, x: np.ndarray) -> float:
        known = np.isfinite(self.x0)
        return float(np.linalg.norm((x - self.x0)[known]))

    def fit(self, start: np.ndarray) -> _Fit:
        """Pulled fit from ``start`` (bounded least squares), then polished on the gain errors alone."""
        known = np.isfinite(self.x0)
        x0 = np.where(known, self.x0, 0.0)

        def pulled(x: np.ndarray) -> np.ndarray:
            return np.concatenate([self.residual(x), PULL * ((x - x0)[known])])

        start = np.clip(start, self.lower, self.upper)
        first = scipy.optimize.least_squares(
            pulled, start, bounds=(self.lower, self.upper), method="trf", x_scale="jac", max_nfev=60
        )
        best = self.polish(first.x)
        res = self.residual(best)
        mpc = self.mpc_at(best)
        g = gains_of(replace(self.joint, mpc=mpc), self.target.convention)
        return _Fit(mpc, g, _norm(res), self.distance(best))

    def polish(self, x: np.ndarray, iterations: int = 300) -> np.ndarray:
        """Levenberg-Marquardt on the gain errors alone, in the minimum-norm form
        ``step = -J' (J J' + mu I)^-1 r`` (so with more parameters than gains the point moves as
        little as the errors allow); central-difference Jacobian; bounds held by fixing the
        parameters a step would push past them. Near-degenerate valleys (a weight held at 0) need
        the damping: a plain Gauss-Newton step overshoots along the weak direction."""
        res = self.residual(x)
        mu = 1e-9
        for _ in range(iterations):
            if _norm(res) < 1e-14:
                break
            jac = np.empty((2, len(x)))
            for i in range(len(x)):
                dx = np.zeros_like(x)
                dx[i] = POLISH_STEP
                jac[:, i] = (self.residual(x + dx) - self.residual(x - dx)) / (2 * POLISH_STEP)
            improved = False
            while mu < 1e6:
                free = np.ones(len(x), dtype=bool)
                step = np.zeros_like(x)
                for _ in range(len(x)):
                    j = jac[:, free]
                    step[:] = 0.0
                    step[free] = -j.T @ np.linalg.solve(j @ j.T + mu * np.eye(2), res)
                    out = ((x <= self.lower) & (step < 0)) | ((x >= self.upper) & (step > 0))
                    if not out.any() or not (free & ~out).any():
                        break
                    free &= ~out
                trial = np.clip(x + step, self.lower, self.upper)
                trial_res = self.residual(trial)
                if np.linalg.norm(trial_res) < np.linalg.norm(res):
                    x, res, improved = trial, trial_res, True
                    mu = max(mu / 10.0, 1e-15)
                    break
                mu *= 10.0
            if not improved:
                break
        return x

    def point_of(self, mpc: MpcSettings) -> np.ndarray | None:
        """The log-parameters of ``mpc`` in this problem (None where a free weight is 0)."""
        values = [getattr(mpc, k) for k in self.free] + [mpc.prediction_dt]
        if min(values) <= 0:
            return None
        return np.clip(np.log(values), self.lower, self.upper)

    def starts(self, count: int, extra: Sequence[MpcSettings] = (), own: bool = True) -> list[np.ndarray]:
        """The config's point (if ``own`` and defined), then the ``count`` best of a grid and ``extra``."""
        t_grid = np.linspace(self.lower[-1], self.upper[-1], 9)
        if len(self.free) == 2:
            # q_tau at the config's value (or 1e5 r if 0), q_tau_dot / q_tau over a range of time^2
            q = self.x0[0] if np.isfinite(self.x0[0]) else math.log(1e5 * self.joint.mpc.r)
            grid = [np.array([q, q + math.log(s2), t]) for s2 in np.logspace(-9, 1, 11) for t in t_grid]
        else:
            r = self.joint.mpc.r
            grid = [np.array([math.log(r * s), t]) for s in np.logspace(-2, 12, 8) for t in t_grid]
        points = [np.clip(g, self.lower, self.upper) for g in grid]
        points += [x for x in (self.point_of(m) for m in extra) if x is not None]
        scored = sorted((_norm(self.residual(x)), i) for i, x in enumerate(points))
        out = []
        if own and np.all(np.isfinite(self.x0)):
            out.append(np.clip(self.x0, self.lower, self.upper))
        out.extend(points[i] for _, i in scored[:count])
        return out


def _norm(res: np.ndarray) -> float:
    return float(np.max(np.abs(res)))


def _best(fits: Sequence[_Fit], tolerance: float) -> _Fit:
    reached = [f for f in fits if f.error <= tolerance]
    if reached:
        return min(reached, key=lambda f: (f.distance, f.error))
    return min(fits, key=lambda f: f.error)


def tune_joint(
    joint: JointConfig,
    target: Target,
    control_period: float,
    tolerance: float = DEFAULT_TOLERANCE,
    keep_horizon: bool = False,
    progress: Callable[[str], None] | None = None,
    offset_free_where_needed: bool = False,
) -> Result:
    """Weights, prediction step (and, where needed, horizon) of ``joint`` for ``target``.

    Parameters
    ----------
    joint : the joint as configured; its ``r``, reference and blocking pattern are kept.
    target : requested gains and their convention.
    control_period : smallest allowed prediction step (the config's ``prediction_dt >= 1/rate``).
    tolerance : largest relative error of each gain that counts as reached.
    keep_horizon : only the config's horizon and blocking (always so for a joint with
        ``mpc.constraints``, whose bounded steps refer to its horizon).
    offset_free_where_needed : switch the tuned joint to the offset-free variant (SPEC section 12)
        when the paper's formulation would hold less than :data:`STATIC_GAIN_MIN` of a constant
        command (the equivalent gains, and so the error dynamics, stay those found).

    Returns the tuned joint if some candidate reaches ``target`` within ``tolerance``, else the
    nearest found (``reached`` False).
    """
    mpc = joint.mpc
    t_min = control_period * (1.0 + 1e-12)
    nonzero = tuple(k for k in ("q_tau", "q_tau_dot") if getattr(mpc, k) > 0)
    frees: list[tuple[str, ...]] = []
    if len(nonzero) == 1:  # a weight the config holds at 0 stays 0 if that suffices
        frees.append(nonzero)
    frees.append(("q_tau", "q_tau_dot"))
    # a joint with state bounds keeps its horizon: its bounded prediction steps refer to it
    fixed_horizon = keep_horizon or mpc.constraints is not None
    candidates = [mpc.blocking] + ([] if fixed_horizon else horizon_candidates(mpc.blocking))
    nearest: _Fit | None = None
    chosen: _Fit | None = None
    tried: list[tuple[int, int]] = []
    with _single_thread_blas():
        for index, blocking in enumerate(candidates):
            tried.append((sum(blocking), len(blocking)))
            for free in frees:
                prob = _Problem(joint, target, blocking, free, t_min)
                # the config's own horizon gets more starts; the others need only show whether they reach
                starts = (
                    prob.starts(3)
                    if index == 0
                    else prob.starts(1, [] if nearest is None else [nearest.mpc], own=False)
                )
                best = _best([prob.fit(s) for s in starts], tolerance)
                if nearest is None or best.error < nearest.error:
                    nearest = best
                if best.error <= tolerance:
                    chosen = best
                    break
            if chosen is not None:
                break
            if progress is not None and index == 0 and len(candidates) > 1:
                progress(f"{joint.name}: horizon {sum(mpc.blocking)} cannot reach it; trying other horizons")
    assert nearest is not None
    fit = chosen if chosen is not None else nearest
    tuned = replace(joint, mpc=fit.mpc)
    if offset_free_where_needed and not tuned.mpc.offset_free and paper_static_gain(tuned) < STATIC_GAIN_MIN:
        # the same gains in the offset-free variant: identical error dynamics, static gain 1
        tuned = replace(tuned, mpc=replace(tuned.mpc, offset_free=True))
    return Result(
        original=joint,
        joint=tuned,
        target=target,
        gains=fit.gains,
        reached=chosen is not None,
        tolerance=tolerance,
        condition_number=float(np.linalg.cond(unconstrained_law(tuned).H)),
        horizons_tried=tuple(tried),
    )


#: Static gain tau / tau_d at rest below which the paper's formulation fails the closed-loop checks.
STATIC_GAIN_MIN = 0.5


def paper_static_gain(joint: JointConfig) -> float:
    """``tau / tau_d`` at rest of ``joint``'s weights in the paper's formulation (no offset-free
    term): the locked torque model ``tau = u`` under ``u = -K_x x + K_c x_d`` with ``x = (tau, 0)``,
    ``x_d = (tau_d, 0)``, so ``K_c[0] / (1 + k_tau)`` (SPEC section 12; MNR: ``k_tau / (1 + k_tau)``)."""
    law = unconstrained_law(replace(joint, mpc=replace(joint.mpc, offset_free=False)))
    k_tau = float(np.ravel(law.K_x)[0])
    return float(np.ravel(law.K_c)[0]) / (1.0 + k_tau)


@functools.lru_cache(maxsize=256)
def resolve_design(joint: JointConfig, control_period: float, where: str) -> JointConfig:
    """``joint`` with the prediction step, weights and (where needed) horizon of its design
    request ``joint.mpc.design`` (issue 20: weights from the joint).

    The request is a bandwidth and damping of the torque-error dynamics; :func:`tune_joint` finds
    the law (eq. 23) with those equivalent gains (:func:`target_from_bandwidth`), keeping ``r``,
    the reference model and the blocking pattern. The note on the request says what was chosen,
    and how much of a constant command the paper's formulation would hold (offset-free or not,
    as the config says; design requests default to offset-free). Raises ConfigError (key
    ``where``) when nothing reaches the request.
    """
    req = joint.mpc.design
    assert req is not None
    target = target_from_bandwidth(req.bandwidth_hz, req.damping)
    res = tune_joint(joint, target, control_period)
    if not res.reached:
        e_k, e_d = res.rel_errors
        raise ConfigError(
            where,
            f"no prediction step, weights and horizon reach a torque loop of {req.bandwidth_hz:g} Hz with "
            f"damping {req.damping:g} (nearest: gains off by {e_k:+.1e} and {e_d:+.1e}); lower bandwidth_hz "
            "or raise the damping",
        )
    mpc = res.joint.mpc
    static = paper_static_gain(res.joint)
    origin = "mpc.design" if req.origin == "config" else "default design (no weights given)"
    parts = [
        f"{origin}: {req.bandwidth_hz:g} Hz, damping {req.damping:g} -> prediction_dt "
        f"{mpc.prediction_dt:.4g} s, q_tau {mpc.q_tau:.4g}, q_tau_dot {mpc.q_tau_dot:.4g}, r {mpc.r:g}, "
        f"horizon {mpc.horizon} ({mpc.moves} moves)"
    ]
    if mpc.offset_free:
        parts.append(f"offset_free (the paper's formulation would hold {static:.0%} of a constant tau_d)")
    else:
        parts.append(f"the paper's formulation (holds {static:.0%} of a constant tau_d)")
    note = "; ".join(parts)
    return replace(res.joint, mpc=replace(mpc, design=replace(req, note=note)))


def config_from_mapping(data: Any) -> Config:
    """Validate plain data (as parsed from YAML) into a :class:`Config`, every design request
    resolved into weights (:func:`fjgen.config.parse_mapping` with :func:`resolve_design`)."""
    return parse_mapping(data, resolve_design)


def load_config(source: str | Path | Mapping[str, Any]) -> Config:
    """Load and validate a configuration from a YAML file path or from a mapping, every design
    request resolved into weights (:func:`fjgen.config.parse_config` with :func:`resolve_design`).

    Raises
    ------
    ConfigError
        With a one-line message naming the key, the value and what is allowed.
    """
    return parse_config(source, resolve_design)


#: Factor between the bandwidths :func:`nearest_passing` tries, and how many it tries each way.
NEAREST_STEP, NEAREST_TRIES = 1.15, 16


def equivalent_request(target: Target, joint: JointConfig) -> tuple[float, float]:
    """``(bandwidth_hz, damping)`` of the torque-error dynamics ``e'' + D e' + K e = 0`` that
    ``target`` asks for (its gains in the equivalent convention of SPEC section 5)."""
    k_eq = target.k_tau + (joint.stiffness / joint.motor_inertia if target.convention == "table2" else 0.0)
    if k_eq <= 0.0:
        return math.nan, math.nan
    w = math.sqrt(k_eq)
    return w / (2.0 * math.pi), target.d_tau / (2.0 * w)


def nearest_passing(
    joint: JointConfig,
    target: Target,
    control_period: float,
    passes: Callable[[JointConfig], bool],
    direction: int,
) -> tuple[float, float] | None:
    """The request ``(bandwidth_hz, damping)`` nearest to ``target`` whose tuned law ``passes``
    (the closed-loop checks): the target's own damping, bandwidths :data:`NEAREST_STEP` apart in
    ``direction`` (+1 up: a law short of gain; -1 down: too fast for the sampling and the delay),
    at most :data:`NEAREST_TRIES` steps (counted, not timed), each at the config's horizon; None
    when even the last step fails."""
    bandwidth, damping = equivalent_request(target, joint)
    if not math.isfinite(bandwidth):  # K_tau at or below -(K/B): start from the joint's natural frequency
        bandwidth = math.sqrt(joint.stiffness / joint.motor_inertia) / (2.0 * math.pi)
        damping = 1.0 if not math.isfinite(damping) or damping <= 0 else damping
    damping = min(max(damping, 0.05), 5.0)
    nyquist = 0.5 / control_period
    sign = 1 if direction > 0 else -1

    def at(k: int) -> float:
        return bandwidth * NEAREST_STEP ** (sign * k)

    def ok(k: int) -> bool:
        if at(k) >= 0.1 * nyquist:
            return False
        res = tune_joint(
            joint, target_from_bandwidth(at(k), damping), control_period, keep_horizon=True,
            offset_free_where_needed=True,
        )
        return res.reached and passes(res.joint)

    # the checks fail at step 0 (the request); bisect for the first step that passes, taking the
    # pass/fail boundary along one direction as single (log2 of NEAREST_TRIES tunings, not 16)
    lo, hi = 0, NEAREST_TRIES
    if not ok(hi):
        return None
    while hi - lo > 1:
        mid = (lo + hi) // 2
        if ok(mid):
            hi = mid
        else:
            lo = mid
    # three significant digits, rounded away from the failing side, so the named request passes too
    f = at(hi)
    scale = 10.0 ** (math.floor(math.log10(f)) - 2)
    f = (math.ceil(f / scale) if sign > 0 else math.floor(f / scale)) * scale
    return float(f"{f:.3g}"), float(f"{damping:.3g}")


#: How OpenBLAS builds name their thread-count functions: prefix, suffix (64-bit-integer builds).
_OPENBLAS_NAMES = (
    ("scipy_openblas_", "64_"),
    ("scipy_openblas_", ""),
    ("openblas_", "64_"),
    ("openblas_", ""),
)


@contextlib.contextmanager
def _single_thread_blas() -> Iterator[None]:
    """Run the many tiny matrix products of the search with one OpenBLAS thread.

    On a loaded machine OpenBLAS's thread hand-off makes one 3x3 ``expm`` take milliseconds
    instead of microseconds; one thread gives the same numbers (the matrices are far too small
    to be split) and is 10-1000x faster. Only OpenBLAS builds loaded into this process on Linux
    are touched; elsewhere this does nothing.
    """
    handles: list[tuple[Any, int]] = []
    try:
        maps = Path("/proc/self/maps").read_text().splitlines()
    except OSError:
        maps = []
    paths = sorted({line.split()[-1] for line in maps if "openblas" in line.rsplit("/", 1)[-1].lower()})
    for path in paths:
        try:
            lib = ctypes.CDLL(path)
        except OSError:
            continue
        for prefix, suffix in _OPENBLAS_NAMES:
            get = getattr(lib, f"{prefix}get_num_threads{suffix}", None)
            set_ = getattr(lib, f"{prefix}set_num_threads{suffix}", None)
            if get is not None and set_ is not None:
                handles.append((set_, int(get())))
                set_(1)
                break
    try:
        yield
    finally:
        for set_, n in handles:
            set_(n)


# --------------------------------------------------------------------------------------------
# the tuned config, written with the user's layout and comments


def format_value(value: Any) -> str:
    """YAML text of a value written into a config: floats round-trip exactly (``repr``) and keep a
    decimal point in the mantissa, so every YAML 1.1 reader also takes them as numbers."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        text = repr(value)
        if "e" in text:
            mant, exp = text.split("e")
            if "." not in mant:
                mant += ".0"
            text = f"{mant}e{exp}"
        elif "." not in text:
            text += ".0"
        return text
    if isinstance(value, list | tuple):
        return "[" + ", ".join(format_value(v) for v in value) + "]"
    if isinstance(value, Mapping):
        return "{" + ", ".join(f"{k}: {format_value(v)}" for k, v in value.items()) + "}"
    raise TypeError(f"cannot write {value!r}")


Path_ = tuple[str | int, ...]


def _compose(text: str) -> yaml.Node:
    node = yaml.compose(text, Loader=_Loader)  # noqa: S506 - a SafeLoader subclass
    if node is None:
        raise ValueError("empty document")
    return node


def _last_scalar_end(node: yaml.Node) -> int:
    if isinstance(node, yaml.ScalarNode):
        return int(node.end_mark.index)
    if isinstance(node, yaml.SequenceNode):
        return _last_scalar_end(node.value[-1]) if node.value else int(node.end_mark.index)
    if isinstance(node, yaml.MappingNode):
        return _last_scalar_end(node.value[-1][1]) if node.value else int(node.end_mark.index)
    raise ValueError("unexpected node")


def _value_span(node: yaml.Node, text: str) -> tuple[int, int]:
    """Text span of a value node; block collections end at their last scalar."""
    start = int(node.start_mark.index)
    if isinstance(node, yaml.ScalarNode) or getattr(node, "flow_style", False):
        return start, int(node.end_mark.index)
    return start, _last_scalar_end(node)


def _set_in_text(text: str, path: Path_, value: Any) -> str:
    """``text`` with the value at ``path`` set to ``value`` (keys and mappings created as needed)."""
    node = _compose(text)
    key_node: yaml.Node | None = None
    depth = 0
    while depth < len(path):
        key = path[depth]
        if isinstance(node, yaml.SequenceNode) and isinstance(key, int):
            node = node.value[key]
        elif isinstance(node, yaml.MappingNode) and isinstance(key, str):
            pair = next(
                ((k, v) for k, v in node.value if isinstance(k, yaml.ScalarNode) and k.value == key), None
            )
            if pair is None:
                break
            key_node, node = pair
        else:
            raise ValueError(f"cannot follow {path[: depth + 1]}")
        depth += 1
    if depth == len(path):
        start, end = _value_span(node, text)
        new = format_value(value)
        if not (isinstance(node, yaml.ScalarNode) or getattr(node, "flow_style", False)) and key_node:
            # a block collection becomes a flow one on the key's line
            start, new = int(key_node.end_mark.index), ": " + new
        # keep a comment after the value in its column where the padding allows
        pad = len(text[end:]) - len(text[end:].lstrip(" "))
        if pad and text[end + pad : end + pad + 1] == "#":
            pad = max(1, pad - (len(new) - (end - start)))
            return text[:start] + new + " " * pad + text[end:].lstrip(" ")
        return text[:start] + new + text[end:]
    # path[depth] is missing in the mapping ``node``: insert it, with nested mappings as flow
    inner: Any = value
    for key in reversed(path[depth + 1 :]):
        inner = {key: inner}
    entry = f"{path[depth]}: {format_value(inner)}"
    assert isinstance(node, yaml.MappingNode)
    if node.flow_style:
        close = int(node.end_mark.index) - 1
        if text[close] != "}":
            raise ValueError("flow mapping without its closing brace")
        sep = ", " if node.value else ""
        return text[:close] + sep + entry + text[close:]
    first_key, _ = node.value[0]
    column = int(first_key.start_mark.column)
    last_value = node.value[-1][1]
    if isinstance(last_value, yaml.ScalarNode) or getattr(last_value, "flow_style", False):
        newline = text.find("\n", int(last_value.end_mark.index))
        at = len(text) if newline < 0 else newline
        return text[:at] + "\n" + " " * column + entry + text[at:]
    at = int(first_key.start_mark.index)
    return text[:at] + entry + "\n" + " " * column + text[at:]


def _set_in_data(data: Any, path: Path_, value: Any) -> None:
    node = data
    for key in path[:-1]:
        if isinstance(node, dict) and key not in node:
            node[key] = {}
        node = node[key]
    node[path[-1]] = value


def edit_config_text(text: str, edits: Sequence[tuple[Path_, Any]]) -> tuple[str, bool]:
    """Apply ``edits`` (path, value) to the YAML ``text``.

    Returns the new text and whether the user's layout and comments were kept: the edited text
    must parse to exactly the edited data, else the data are written out whole (comments lost).
    """
    data = yaml.load(text, Loader=_Loader)  # noqa: S506 - a SafeLoader subclass
    for path, value in edits:
        _set_in_data(data, path, value)
    try:
        out = text
        for path, value in edits:
            out = _set_in_text(out, path, value)
        if yaml.load(out, Loader=_Loader) == data:  # noqa: S506
            return out, True
    except (yaml.YAMLError, ValueError, IndexError, AssertionError):
        pass
    return yaml.safe_dump(data, sort_keys=False, default_flow_style=None, width=100), False


def _config_edits(
    raw: Mapping[str, Any], index: int, old: MpcSettings, new: MpcSettings
) -> list[tuple[Path_, Any]]:
    """Where in the YAML data the changed MPC settings of joint ``index`` go.

    A key the joint overrides is edited there; a key of the top-level ``mpc`` that no other joint
    inherits is edited there (a one-joint config keeps its layout); anything else goes into the
    joint's own ``mpc`` override.
    """
    joints = raw["joints"]
    top = raw.get("mpc") or {}
    own = joints[index].get("mpc") or {}

    def place(key: str, group: tuple[str, ...]) -> Path_:
        if any(k in own for k in group):
            return ("joints", index, "mpc", key)
        shared = any(
            not any(k in (j.get("mpc") or {}) for k in group) for i, j in enumerate(joints) if i != index
        )
        if (any(k in top for k in group) or isinstance(raw.get("mpc"), Mapping)) and not shared:
            return ("mpc", key)
        return ("joints", index, "mpc", key)

    edits: list[tuple[Path_, Any]] = []
    for key in ("prediction_dt", "q_tau", "q_tau_dot", "offset_free"):
        if getattr(new, key) != getattr(old, key):
            edits.append((place(key, (key,)), getattr(new, key)))
    if new.blocking != old.blocking:
        edits.append((place("horizon", ("horizon",)), new.horizon))
        # the form the joint's blocking has now: its own key, else the top-level one, else the default M = N
        form = next((k for k in ("blocking", "moves") if k in own), None)
        if form is None:
            form = next((k for k in ("blocking", "moves") if k in top), None)
        # candidates keep the form: unequal blocks only come from a blocking list
        if form == "blocking":
            edits.append((place("blocking", ("moves", "blocking")), list(new.blocking)))
        elif form == "moves" or new.moves != new.horizon:
            edits.append((place("moves", ("moves", "blocking")), new.moves))
    return edits


def tuned_text(text: str, config: Config, results: Sequence[Result]) -> tuple[str, bool, Config]:
    """The config ``text`` with every result's MPC settings; the text, whether comments were kept,
    and the tuned config as fjgen reads it (checked: tuned joints as found, the rest unchanged)."""
    raw = yaml.load(text, Loader=_Loader)  # noqa: S506
    edits: list[tuple[Path_, Any]] = []
    names = [j.name for j in config.joints]
    for res in results:
        edits += _config_edits(raw, names.index(res.joint.name), res.original.mpc, res.joint.mpc)
    out, kept = edit_config_text(text, edits)
    tuned = config_from_mapping(yaml.load(out, Loader=_Loader))  # noqa: S506
    want = {r.joint.name: r.joint.mpc for r in results}
    for old, new in zip(config.joints, tuned.joints, strict=True):
        if new.mpc != want.get(old.name, old.mpc) or replace(new, mpc=old.mpc) != old:
            raise RuntimeError(f"internal error: the written config changes joint {old.name} unexpectedly")
    return out, kept, tuned


def write_atomically(path: Path, text: str) -> None:
    """Write ``text`` to ``path`` through a temporary file in the same folder and a rename."""
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as fh:
            fh.write(text)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise


# --------------------------------------------------------------------------------------------
# command-line input


def parse_gains(
    specs: Sequence[str], convention: str, joint_names: Sequence[str]
) -> dict[str | None, Target]:
    """``--gains [JOINT:]K_tau=V,D_tau=V`` groups into targets keyed by joint name (None: unnamed).

    Raises :class:`ConfigError` (one line) for a malformed group, an unknown or repeated gain
    name, a missing gain, a gain that is not a positive finite number, an unknown joint, a joint
    named twice, or named and unnamed groups mixed.
    """
    out: dict[str | None, Target] = {}
    for spec in specs:
        joint: str | None = None
        body = spec.strip()
        if ":" in body:
            joint, body = (s.strip() for s in body.split(":", 1))
            if joint not in joint_names:
                raise ConfigError(
                    "--gains", f"unknown joint {joint!r} in {spec!r}; joints: {', '.join(joint_names)}"
                )
        if joint in out:
            raise ConfigError("--gains", f"{'joint ' + repr(joint) if joint else 'gains'} given twice")
        values: dict[str, float] = {}
        for item in body.split(","):
            name, eq, num = (s.strip() for s in item.partition("="))
            if not eq or not name or not num:
                raise ConfigError(
                    "--gains", f"malformed {item.strip()!r} in {spec!r}; expected [JOINT:]K_tau=V,D_tau=V"
                )
            if name not in GAIN_NAMES:
                raise ConfigError("--gains", f"unknown gain {name!r}; allowed: {', '.join(GAIN_NAMES)}")
            if name in values:
                raise ConfigError("--gains", f"{name} given twice in {spec!r}")
            try:
                val = float(num)
            except ValueError:
                raise ConfigError("--gains", f"{name}: not a number: {num!r}") from None
            if not math.isfinite(val) or val <= 0:
                raise ConfigError("--gains", f"{name}: must be a finite number > 0, got {num}")
            values[name] = val
        missing = [n for n in GAIN_NAMES if n not in values]
        if missing:
            raise ConfigError("--gains", f"give both K_tau and D_tau; {spec!r} lacks {', '.join(missing)}")
        out[joint] = Target(values["K_tau"], values["D_tau"], convention, f"--gains {spec}")
    if None in out and len(out) > 1:
        raise ConfigError(
            "--gains", "give either one group without a joint name or JOINT:... groups, not both"
        )
    return out

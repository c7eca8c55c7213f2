"""Generator stage between the design and the emitter: the closed torque loop of each joint's
unconstrained law, and the plausibility of its units.

The model analysed, per joint
-----------------------------
- **Plant.** The pre-compensation (5) cancels the link coupling exactly and there is no friction,
  i.e. the link is locked (``q' = q'' = 0``, ``a_q_hat = 0``). The measured torque is the spring
  torque ``tau = K (theta - q)`` itself, and ``tau'`` is measured exactly. The motor then obeys
  ``B theta'' + tau = tau_m``, so ``B K^-1 tau'' + tau = tau_m`` (SPEC section 1), discretised by
  zero-order hold at the **control** period ``Ts = 1 / control_rate_hz`` (not the prediction
  step T): ``A_p = [[c, s/w], [-w s, c]]``, ``B_p = [1 - c, w s]`` with ``w = sqrt(K/B)``,
  ``c = cos(w Ts)``, ``s = sin(w Ts)`` (the closed form of eqs. 7-8).
- **Controller.** The unconstrained law (eq. 23) ``u_k = -K_x x_k + K_c x_d`` from
  :func:`fjgen.design.unconstrained_law`, ``K_c`` in absolute ``u`` coordinates whatever the
  formulation; the reference is constant, ``x_d = (tau_d, 0)``. Bounds are never active (the
  linear loop).
- **Delay.** One tick of computation delay: the motor torque computed at tick k is applied over
  tick k + 1, ``x_{k+1} = A_p x_k + B_p tau_m,{k-1}``.
- **Observer** (where ``observer.bandwidth_hz`` is set): the runtime's ``fj_dob_update`` as it
  runs, explicit Euler with gain ``L = 2 pi bandwidth``: ``I_k = I_{k-1} + Ts (tau_m,{k-1} -
  tau_{k-1} + r_{k-1})``, ``r_k = L (B_nom theta'_k - I_k)``, ``tau_m,k = u_k - r_k``, with
  ``theta' = tau' / K_true`` on the locked link. It commits the torque it computed, so with the
  delay it compares the motor's momentum with a torque one tick late; on the nominal plant its
  estimate is small, under a B mismatch it is ``(B_nom - B_true) theta''`` and matters.

State ``z_k = (tau_k, tau'_k, tau_m,{k-1} [, I_{k-1}, r_{k-1}, tau_{k-1}])``. The loop is broken at
the plant input: the plant takes an input ``v``, the loop's output is the delayed motor torque,
and ``v = y`` closes it (``A_cl = A_ol + B_ol C_ol``). With the return ratio ``L(z) = -C_ol (zI -
A_ol)^-1 B_ol`` a loop gain ``k`` gives ``A_ol + k B_ol C_ol``.

What is computed
----------------
- ``poles``: eigenvalues of ``A_cl``; ``s = ln z / Ts``.
- ``damping``: the smallest damping ratio ``-Re s / |s|`` of the poles other than the ones the
  stored values add (one per stored value: ``tau_m,{k-1}``, and with the observer ``r_{k-1}`` and
  ``tau_{k-1}``; these are the poles of smallest modulus, near z = 0). Negative when unstable.
- ``static_gain``: ``tau / tau_d`` at rest, ``C (I - A_cl)^-1 E`` (``k_tau/(1 + k_tau)`` for MNR,
  with or without the observer, whose estimate is zero at rest).
- ``bandwidth_hz``: the lowest frequency at which ``|tau/tau_d|`` falls to ``1/sqrt(2)`` of its
  DC value; None when the loop is unstable or it stays above that up to the Nyquist frequency.
- ``gain_margin_db``: the smallest change of the loop gain ``k``, up or down, that puts a
  closed-loop pole on the unit circle (the critical gains ``-1/L`` where ``L(e^{j theta})`` is
  real and negative, ``theta`` in [0, pi]): ``min(20 log10 k_hi, -20 log10 k_lo)``. ``inf`` when
  no gain destabilises; for an unstable loop negative: minus the change that makes it stable
  (``-inf`` when none does).
- ``phase_margin_deg``: at each gain crossover (``|L| = 1``) the angle between ``L`` and -1; the
  smallest. ``inf`` without a crossover; negated for an unstable loop.
- ``stable_k_range``, ``stable_b_range``: the interval of factors on the nominal K (B nominal) or
  B (K nominal) of the plant, controller tables unchanged, containing 1, over which the spectral
  radius of ``A_cl`` stays below 1; searched over ``[1/100, 100]`` (a log grid of
  :data:`RANGE_GRID` points per decade outward from 1, then bisection); an end of the search
  means "at least". None when the loop is unstable at nominal.

Numerics: the frequency responses are ratios of the characteristic polynomials
(``det(zI - A - b c) = det(zI - A) (1 - G)``), sampled on a log grid in [1e-6, pi] (plus a cluster
at the plant resonance, where the undamped plant puts the loop's poles on the unit circle); sign
changes of ``Im(N conj(D))`` (phase crossings) and ``|N|^2 - |D|^2`` (gain crossovers), which have
no poles, are refined by Brent's method. Numbers so extreme that this overflows give ``failure``
and a warning instead of figures. ``tests/test_loop.py`` checks every figure against a loop built
independently (scipy's ZOH, eigenvalues, gain scaling until the spectral radius crosses 1, a
dense frequency grid) and a step of the generated controller's twin.
"""

from __future__ import annotations

import cmath
import functools
import math
from dataclasses import dataclass
from typing import Any

import numpy as np
import scipy.optimize

from .config import Config, JointConfig
from .design import unconstrained_law

#: Warning thresholds of the closed-loop checks (README, "Closed loop").
MIN_STATIC_GAIN = 0.5  #: tau / tau_d at rest below this (or negative) warns
MIN_DAMPING = 0.1  #: damping ratio below this (or unstable) warns
MIN_GAIN_MARGIN_DB = 6.0
MIN_PHASE_MARGIN_DEG = 30.0
#: The stable factor range of K and of B must contain this interval (plus or minus 25 % of nominal).
REQUIRED_RANGE = (0.75, 1.25)
#: Below this k_tau a failing loop is short of gain (raise the bandwidth), above it too fast for the
#: sampling and the delay (lower it): with k_tau = 1 an MNR law holds half of a constant command.
LOW_GAIN_K_TAU = 1.0
#: Factor range searched for the stable K and B ranges, and grid points per decade.
RANGE_SEARCH = (0.01, 100.0)
RANGE_GRID = 16

#: Plausible natural frequencies sqrt(K/B) of an elastic joint [Hz]: soft series-elastic and
#: variable-stiffness drives start around 1 Hz (the paper's two joints: 3 and 4 Hz), stiff
#: harmonic-drive joints reach a few hundred Hz. Stiffness in Nm/deg read as Nm/rad makes K 57.3x
#: too small (sqrt: 7.6x); a motor inertia not reflected through the gear ratio N makes B N^2 too
#: small (sqrt: N, 50..200 for typical gears).
NATURAL_FREQUENCY_HZ = (1.0, 1000.0)
#: Plausible link_inertia / motor_inertia (B reflected to the link side): 0.4..5 in the examples;
#: an unreflected rotor inertia (B / N^2) puts it near 1e4 and above.
INERTIA_RATIO = (1e-3, 1e4)


def _inf_json(x: float) -> float | str | None:
    """A float for report.json: infinities as the strings "inf" and "-inf", NaN as null (JSON has
    neither)."""
    if math.isnan(x):
        return None
    if math.isinf(x):
        return "inf" if x > 0 else "-inf"
    return x


@dataclass(frozen=True)
class ClosedLoop:
    """Closed-loop figures of one joint (see the module docstring for the model and definitions)."""

    joint: str
    index: int
    control_period: float
    observer: bool
    poles: tuple[complex, ...]  #: eigenvalues of A_cl (z plane), by decreasing modulus
    spectral_radius: float
    static_gain: float
    damping: float
    bandwidth_hz: float | None
    gain_margin_db: float
    phase_margin_deg: float
    stable_k_range: tuple[float, float] | None
    stable_b_range: tuple[float, float] | None
    natural_frequency_hz: float  #: sqrt(K/B) / 2 pi of the nominal plant
    k_tau: float  #: the law's torque gain (first entry of K_x)
    offset_free: bool = False  #: the joint's law already has zero static error (``mpc.offset_free``)
    failure: str | None = None  #: why the analysis could not be done (non-finite numbers), or None

    @property
    def stable(self) -> bool:
        return self.spectral_radius < 1.0

    @property
    def label(self) -> str:
        return f"joints[{self.index}] ({self.joint})"

    def poles_s(self) -> tuple[complex, ...]:
        """``s = ln z / Ts`` of each pole (a pole at 0 maps to -inf)."""
        return tuple(
            complex(-math.inf, 0.0) if z == 0 else cmath.log(z) / self.control_period for z in self.poles
        )

    @property
    def remedy(self) -> str:
        """What to change when the loop is unstable or short of margin or damping. A law with
        ``k_tau`` below :data:`LOW_GAIN_K_TAU` is short of loop gain (with ``k_tau < 0`` it feeds
        the torque back positively at low frequency): more gain helps. Otherwise the law is too
        fast for the sampling and the tick of delay: less gain helps."""
        if self.k_tau < LOW_GAIN_K_TAU:
            return (
                f"k_tau = {self.k_tau:.3g} is below {LOW_GAIN_K_TAU:g}: raise the bandwidth (larger q_tau/r "
                "or a shorter prediction_dt)" + ("" if self.offset_free else ", or use mpc.offset_free: true")
            )
        return "lower the bandwidth (smaller q_tau/r or a longer prediction_dt)"

    def warnings(self) -> list[str]:
        """The checks this loop fails, one line each, naming the joint, the number and what to change."""
        w = []
        if self.failure is not None:
            return [
                f"{self.label}: the closed loop of the unconstrained law could not be analysed "
                f"({self.failure}): check the joint's numbers and weights"
            ]
        if not self.stable:
            return [
                f"{self.label}: the linear torque loop of the unconstrained law (one tick of delay at "
                f"{1 / self.control_period:g} Hz) is unstable (spectral radius {self.spectral_radius:.4g}): "
                + self.remedy
            ]
        if self.static_gain < MIN_STATIC_GAIN:
            what = "inverts" if self.static_gain < 0 else "holds only part of"
            w.append(
                f"{self.label}: the torque loop {what} a constant torque command: static gain tau/tau_d = "
                f"{self.static_gain:.3g} (below {MIN_STATIC_GAIN:g}): raise the bandwidth (larger q_tau/r, "
                "shorter prediction_dt) or use mpc.offset_free: true"
            )
        if self.damping < MIN_DAMPING:
            w.append(
                f"{self.label}: the torque loop is nearly unstable: damping ratio {self.damping:.3g} (below "
                f"{MIN_DAMPING:g}): {self.remedy}"
            )
        if self.gain_margin_db < MIN_GAIN_MARGIN_DB:
            w.append(
                f"{self.label}: gain margin {self.gain_margin_db:.3g} dB at the plant input (below "
                f"{MIN_GAIN_MARGIN_DB:g} dB): {self.remedy}"
            )
        if self.phase_margin_deg < MIN_PHASE_MARGIN_DEG:
            w.append(
                f"{self.label}: phase margin {self.phase_margin_deg:.3g} deg at the plant input (below "
                f"{MIN_PHASE_MARGIN_DEG:g} deg, one tick of delay included): {self.remedy}"
            )
        lo, hi = REQUIRED_RANGE
        for name, rng in (("K", self.stable_k_range), ("B", self.stable_b_range)):
            if rng is not None and not (rng[0] <= lo and rng[1] >= hi):
                w.append(
                    f"{self.label}: the loop stays stable only for {name} within {_range_text(rng)} of "
                    f"nominal (required: {lo:g}..{hi:g}x, i.e. +-25 %): measure {name} more exactly, or "
                    + self.remedy
                )
        return w

    def as_dict(self) -> dict[str, Any]:
        """``report.json`` ``joints[i].closed_loop``: infinite values (margins without a crossover)
        are the strings "inf"/"-inf"; ``bandwidth_hz`` and the ranges are null where undefined
        (unstable loop, no -3 dB point below Nyquist), ``static_gain`` where a pole sits at z = 1;
        a range end equal to ``range_searched`` means "at least"."""
        return {
            "model": "unconstrained law, locked link, ZOH at the control period, one tick of delay"
            + (", disturbance observer" if self.observer else ""),
            "stable": self.stable,
            "failure": self.failure,
            "spectral_radius": _inf_json(self.spectral_radius),
            "static_gain": _inf_json(self.static_gain),
            "damping": _inf_json(self.damping),
            "bandwidth_hz": self.bandwidth_hz,
            "gain_margin_db": _inf_json(self.gain_margin_db),
            "phase_margin_deg": _inf_json(self.phase_margin_deg),
            "stable_k_range": list(self.stable_k_range) if self.stable_k_range is not None else None,
            "stable_b_range": list(self.stable_b_range) if self.stable_b_range is not None else None,
            "range_searched": list(RANGE_SEARCH),
            "poles": [[z.real, z.imag] for z in self.poles],
            "poles_hz": [
                [s.real / (2 * math.pi), s.imag / (2 * math.pi)] if math.isfinite(s.real) else None
                for s in self.poles_s()
            ],
            "warnings": self.warnings(),
        }

    def table(self) -> list[tuple[str, str]]:
        """Rows of report.md's "Closed loop" table (numbers formatted here, not in the template)."""
        bw = (
            f"{self.bandwidth_hz:.4g} Hz"
            if self.bandwidth_hz is not None
            else ("undefined (unstable)" if not self.stable else "above the Nyquist frequency")
        )

        def margin(x: float, unit: str) -> str:
            return "inf (no crossover)" if x == math.inf else f"{x:.3g} {unit}"

        poles = ", ".join(
            _pole_text(z, s) for z, s in zip(self.poles, self.poles_s(), strict=True) if z.imag >= 0
        )
        return [
            ("stable (spectral radius of the closed loop)", f"{'yes' if self.stable else 'NO'} "
             f"({self.spectral_radius:.6g})"),
            ("static gain tau/tau_d at rest", f"{self.static_gain:.4g}"),
            ("damping ratio (smallest, delay poles left out)", f"{self.damping:.3g}"),
            ("bandwidth of tau/tau_d (-3 dB from its DC value)", bw),
            ("gain margin at the plant input (up or down)", margin(self.gain_margin_db, "dB")),
            ("phase margin at the plant input", margin(self.phase_margin_deg, "deg")),
            ("stable for K (B nominal), as factors of nominal", _range_text(self.stable_k_range)),
            ("stable for B (K nominal), as factors of nominal", _range_text(self.stable_b_range)),
            ("poles z (and s/2pi = ln z / (2 pi Ts))", poles),
        ]


def _range_text(rng: tuple[float, float] | None) -> str:
    if rng is None:
        return "none (unstable at nominal)"
    lo = f"<= {rng[0]:.3g}" if rng[0] <= RANGE_SEARCH[0] else f"{rng[0]:.3g}"
    hi = f">= {rng[1]:.3g}" if rng[1] >= RANGE_SEARCH[1] else f"{rng[1]:.3g}"
    return f"{lo} .. {hi}x"


def _pole_text(z: complex, s: complex) -> str:
    """One pole, a complex pair as ``a+-bj``, with its ``s / 2 pi`` in Hz."""
    if abs(z) < 1e-12:
        return "0"
    if z.imag > 0:
        return f"{z.real:.6g}+-{z.imag:.4g}j ({s.real / (2 * math.pi):.4g}+-{s.imag / (2 * math.pi):.4g}j Hz)"
    if z.real > 0:
        return f"{z.real:.6g} ({s.real / (2 * math.pi):.4g} Hz)"
    return f"{z.real:.6g}"


# --------------------------------------------------------------------------------------------
# the loop's matrices


def plant_zoh(motor_inertia: float, stiffness: float, ts: float) -> tuple[np.ndarray, np.ndarray]:
    """ZOH of ``B K^-1 tau'' + tau = tau_m`` at ``ts``: closed form of eqs. (7)-(8)."""
    w = math.sqrt(stiffness / motor_inertia)
    c, s = math.cos(w * ts), math.sin(w * ts)
    s_w = s / w if w > 0 else ts  # sin(w ts) / w -> ts as w -> 0
    return np.array([[c, s_w], [-w * s, c]]), np.array([1.0 - c, w * s])


def loop_matrices(
    k_x: np.ndarray,
    k_c: np.ndarray,
    motor_inertia: float,
    stiffness: float,
    ts: float,
    observer_gain: float,
    b_factor: float = 1.0,
    k_factor: float = 1.0,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """``A_ol, B_ol, C_ol, E`` of the loop broken at the plant input (module docstring): the closed
    loop is ``z+ = (A_ol + B_ol C_ol) z + E tau_d`` and ``tau = z[0]``. The plant has ``b_factor``
    times the nominal B and ``k_factor`` times K; the controller (and observer) the nominal ones."""
    b_true, k_true = b_factor * motor_inertia, k_factor * stiffness
    a_p, b_p = plant_zoh(b_true, k_true, ts)
    n = 6 if observer_gain > 0 else 3
    a = np.zeros((n, n))
    a[:2, :2] = a_p
    u_row = np.zeros(n)
    u_row[:2] = -np.asarray(k_x, float)
    e = np.zeros(n)
    e[2] = float(k_c[0])  # x_d = (tau_d, 0)
    if n == 6:
        # I_k = I_{k-1} + Ts (tau_m,{k-1} - tau_{k-1} + r_{k-1}); r_k = L (B_nom tau'_k / K_true - I_k)
        i_row = np.array([0.0, 0.0, ts, 1.0, ts, -ts])
        p_row = np.array([0.0, motor_inertia / k_true, 0.0, 0.0, 0.0, 0.0])
        r_row = observer_gain * (p_row - i_row)
        a[3] = i_row
        a[4] = r_row
        a[5, 0] = 1.0
        u_row = u_row - r_row
    a[2] = u_row
    b = np.zeros(n)
    b[:2] = b_p
    c = np.zeros(n)
    c[2] = 1.0
    return a, b, c, e


def _rho(a: np.ndarray) -> float:
    return float(np.max(np.abs(np.linalg.eigvals(a))))


def transfer(a: np.ndarray, b: np.ndarray, c: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Numerator and denominator of ``c (zI - a)^-1 b``: ``det(zI - a - b c) = det(zI - a) (1 - G)``,
    so ``G = (det(zI - a) - det(zI - a - b c)) / det(zI - a)`` (coefficients, highest power first)."""
    den = np.real(np.poly(a))
    num = den - np.real(np.poly(a + np.outer(b, c)))
    return num[1:], den


def _at(tf: tuple[np.ndarray, np.ndarray], theta: Any) -> tuple[Any, Any]:
    """Numerator and denominator of the transfer function ``tf`` at ``z = e^{j theta}``."""
    z = np.exp(1j * np.asarray(theta, float))
    return np.polyval(tf[0], z), np.polyval(tf[1], z)


def _at1(tf: tuple[list[float], list[float]], theta: float) -> tuple[complex, complex]:
    """:func:`_at` at one ``theta`` (Horner in Python: brentq calls it many times)."""
    z = cmath.exp(1j * theta)
    num = 0j
    for v in tf[0]:
        num = num * z + v
    den = 0j
    for v in tf[1]:
        den = den * z + v
    return num, den


def _grid(theta_n: float) -> np.ndarray:
    """Normalised frequencies in (0, pi]: a log grid plus a fine cluster at the plant resonance."""
    base = np.geomspace(1e-6, np.pi, 4000)
    near = theta_n * np.concatenate([1 - np.geomspace(1e-9, 0.5, 200), 1 + np.geomspace(1e-9, 0.5, 200)])
    near = near[(near > 0) & (near < np.pi)]
    return np.unique(np.concatenate([base, near]))


def _crossings(f: Any, theta: np.ndarray, values: np.ndarray) -> list[float]:
    """Roots of the scalar ``f`` bracketed by sign changes of ``values`` on ``theta``."""
    out = []
    s = np.sign(values)
    for i in np.flatnonzero(s[:-1] * s[1:] < 0):
        lo, hi = float(theta[i]), float(theta[i + 1])
        f_lo, f_hi = f(lo), f(hi)
        if f_lo == 0.0 or f_hi == 0.0:
            out.append(lo if f_lo == 0.0 else hi)
        elif (f_lo < 0) != (f_hi < 0):  # else a sign change within rounding: no crossing
            out.append(float(scipy.optimize.brentq(f, lo, hi, xtol=1e-15, rtol=1e-13)))
    out += [float(t) for t in theta[s == 0]]
    return out


def margins(
    a: np.ndarray, b: np.ndarray, c: np.ndarray, theta_n: float, stable: bool
) -> tuple[float, float]:
    """Gain margin [dB] and phase margin [deg] of the loop ``L = -c (zI - a)^-1 b`` (definitions
    in the module docstring); ``stable`` is whether ``a + b c`` is; ``theta_n`` the plant's
    resonance ``w Ts``, where ``L`` has its poles on the unit circle."""
    num, den = transfer(a, b, c)
    tf = (-num, den)
    tf1 = ([float(v) for v in tf[0]], [float(v) for v in tf[1]])
    theta = _grid(theta_n)
    n_, d_ = _at(tf, theta)

    # L = N / D is real where Im(N conj(D)) = 0 (no division: smooth through the plant's poles
    # on the unit circle, which are roots too and are left out); critical gains k = -1/L there
    def phase(t: float) -> float:
        n1, d1 = _at1(tf1, t)
        return (n1 * d1.conjugate()).imag

    def gain(t: float) -> float:
        n1, d1 = _at1(tf1, t)
        return abs(n1) ** 2 - abs(d1) ** 2

    crit = []
    for t in _crossings(phase, theta, (n_ * np.conj(d_)).imag) + [0.0, math.pi]:
        n1, d1 = _at1(tf1, t)
        if abs(d1) <= 1e-9 * abs(n1) or d1 == 0:  # the undamped plant pole: |L| -> inf, k -> 0
            continue
        val = n1 / d1
        if val.real < 0 and math.isfinite(-1.0 / val.real):
            crit.append(-1.0 / val.real)
    crit = sorted(set(crit))
    if stable:
        above = [k for k in crit if k > 1.0]
        below = [k for k in crit if k < 1.0]
        gm = min(
            20 * math.log10(above[0]) if above else math.inf,
            -20 * math.log10(below[-1]) if below else math.inf,
        )
    else:
        # the stable intervals of k between consecutive critical gains (0 and inf at the ends)
        edges = [0.0] + crit + [math.inf]
        gm = -math.inf
        for lo, hi in zip(edges[:-1], edges[1:], strict=True):
            if lo == 0.0 and hi == math.inf:
                continue
            mid = 2 * lo if hi == math.inf else (hi / 2 if lo == 0.0 else math.sqrt(lo * hi))
            if _rho(a + mid * np.outer(b, c)) < 1.0:
                dist = 20 * min(abs(math.log10(e)) for e in (lo, hi) if 0.0 < e < math.inf)
                gm = max(gm, -dist)
    # gain crossovers: |L| = 1
    pm = math.inf
    for t in _crossings(gain, theta, np.abs(n_) ** 2 - np.abs(d_) ** 2):
        n1, d1 = _at1(tf1, t)
        if d1 != 0:  # (|N| = |D| = 0 only where rounding swamps both)
            pm = min(pm, abs(math.degrees(cmath.phase(-n1 / d1))))
    if not stable and math.isfinite(pm):
        pm = -pm
    return gm, pm


def stable_range(
    k_x: np.ndarray,
    k_c: np.ndarray,
    joint: JointConfig,
    ts: float,
    observer_gain: float,
    which: str,
) -> tuple[float, float] | None:
    """The factor interval of ``which`` ("K" or "B") containing 1 with a stable loop (module
    docstring): the first unstable point of a log grid outward from 1, then multisection (16
    points per round) down to a relative width of 1e-5."""

    a, b, c, _ = loop_matrices(k_x, k_c, joint.motor_inertia, joint.stiffness, ts, observer_gain)
    base = a + np.outer(b, c)

    def stable(factors: np.ndarray) -> np.ndarray:
        # only the plant's rows (and the observer's theta' = tau' / K_true) change with the factor
        b_true = joint.motor_inertia * (factors if which == "B" else 1.0)
        k_true = joint.stiffness * (factors if which == "K" else 1.0)
        w = np.sqrt(k_true / b_true) * np.ones_like(factors)
        cw, sw = np.cos(w * ts), np.sin(w * ts)
        mats = np.repeat(base[None], len(factors), axis=0)
        with np.errstate(divide="ignore", invalid="ignore"):
            s_w = np.where(w > 0, sw / w, ts)
        mats[:, 0, 0], mats[:, 0, 1], mats[:, 0, 2] = cw, s_w, 1.0 - cw
        mats[:, 1, 0], mats[:, 1, 1], mats[:, 1, 2] = -w * sw, cw, w * sw
        if observer_gain > 0:
            p = observer_gain * joint.motor_inertia / k_true  # r_k's coefficient of tau'_k
            mats[:, 4, 1] = p
            mats[:, 2, 1] = -float(k_x[1]) - p
        return np.asarray(np.max(np.abs(np.linalg.eigvals(mats)), axis=1) < 1.0)

    if not stable(np.array([1.0]))[0]:
        return None
    ends = []
    for end in RANGE_SEARCH:
        grid = np.geomspace(1.0, end, int(round(abs(math.log10(end)) * RANGE_GRID)) + 1)[1:]
        ok = stable(grid)
        if ok.all():
            ends.append(end)
            continue
        i = int(np.flatnonzero(~ok)[0])
        good, bad = (1.0 if i == 0 else float(grid[i - 1])), float(grid[i])
        while abs(math.log(bad / good)) > 1e-5:
            pts = np.geomspace(good, bad, 18)[1:-1]
            ok = stable(pts)
            j = int(np.flatnonzero(~ok)[0]) if not ok.all() else len(pts)
            good, bad = (good if j == 0 else float(pts[j - 1])), (bad if j == len(pts) else float(pts[j]))
        ends.append(good)
    return ends[0], ends[1]


def analyse_joint(joint: JointConfig, index: int, control_period: float, observer_gain: float) -> ClosedLoop:
    """Closed-loop figures of one joint's unconstrained law (module docstring). Numbers so extreme
    that the analysis overflows give a :class:`ClosedLoop` whose ``failure`` says so (a warning)."""
    try:
        with np.errstate(all="ignore"):
            return _analyse_joint(joint, index, control_period, observer_gain)
    except (ArithmeticError, ValueError, np.linalg.LinAlgError) as exc:
        nan = math.nan
        return ClosedLoop(
            joint=joint.name, index=index, control_period=control_period, observer=observer_gain > 0,
            poles=(), spectral_radius=nan, static_gain=nan, damping=nan, bandwidth_hz=None,
            gain_margin_db=nan, phase_margin_deg=nan, stable_k_range=None, stable_b_range=None,
            natural_frequency_hz=math.sqrt(joint.stiffness / joint.motor_inertia) / (2 * math.pi),
            k_tau=nan, failure=str(exc).splitlines()[0] if str(exc) else type(exc).__name__,
        )


def _analyse_joint(joint: JointConfig, index: int, control_period: float, observer_gain: float) -> ClosedLoop:
    law = unconstrained_law(joint)
    k_x, k_c = np.asarray(law.K_x, float), np.asarray(law.K_c, float)
    ts = control_period
    a, b, c, e = loop_matrices(k_x, k_c, joint.motor_inertia, joint.stiffness, ts, observer_gain)
    a_cl = a + np.outer(b, c)
    poles = np.linalg.eigvals(a_cl)
    poles = poles[np.argsort(-np.abs(poles), kind="stable")]
    rho = float(np.abs(poles[0]))
    stable = rho < 1.0
    n_store = 1 if a.shape[0] == 3 else 3
    damping = math.inf
    for z in poles[: len(poles) - n_store]:
        if abs(z) == 0:
            continue
        s = complex(np.log(complex(z)))
        damping = min(damping, -s.real / abs(s) if abs(s) > 0 else 0.0)
    n = a.shape[0]
    row = np.zeros(n)
    row[0] = 1.0
    try:
        static = float(row @ np.linalg.solve(np.eye(n) - a_cl, e))
    except np.linalg.LinAlgError:
        static = math.nan
    w_n = math.sqrt(joint.stiffness / joint.motor_inertia)
    bandwidth = None
    if stable and static != 0.0 and math.isfinite(static):
        tf = transfer(a_cl, e, row)
        tf1 = ([float(v) for v in tf[0]], [float(v) for v in tf[1]])
        theta = np.geomspace(1e-7, np.pi, 4000)
        n_, d_ = _at(tf, theta)
        mag2 = np.abs(n_) ** 2 - 0.5 * static**2 * np.abs(d_) ** 2  # < 0 below 1/sqrt(2) of DC

        def rel(t: float) -> float:
            n1, d1 = _at1(tf1, t)
            return abs(n1) ** 2 - 0.5 * static**2 * abs(d1) ** 2

        below = np.flatnonzero(mag2 < 0)
        if below.size:
            i = int(below[0])
            t = float(theta[0])
            if i > 0 and rel(float(theta[i - 1])) > 0 > rel(float(theta[i])):
                t = float(scipy.optimize.brentq(rel, theta[i - 1], theta[i]))
            elif i > 0:
                t = float(theta[i])
            bandwidth = t / ts / (2 * math.pi)
    gm, pm = margins(a, b, c, w_n * ts, stable)
    return ClosedLoop(
        joint=joint.name,
        index=index,
        control_period=ts,
        observer=observer_gain > 0,
        poles=tuple(complex(z) for z in poles),
        spectral_radius=rho,
        static_gain=static,
        damping=float(damping),
        bandwidth_hz=bandwidth,
        gain_margin_db=gm,
        phase_margin_deg=pm,
        stable_k_range=stable_range(k_x, k_c, joint, ts, observer_gain, "K"),
        stable_b_range=stable_range(k_x, k_c, joint, ts, observer_gain, "B"),
        natural_frequency_hz=w_n / (2 * math.pi),
        k_tau=float(k_x[0]),
        offset_free=joint.mpc.offset_free,
    )


@functools.lru_cache(maxsize=64)
def analyse(config: Config) -> tuple[ClosedLoop, ...]:
    """:func:`analyse_joint` for every joint of a validated config (cached per config)."""
    gain = 2.0 * math.pi * config.observer_bandwidth_hz if config.observer_bandwidth_hz else 0.0
    return tuple(analyse_joint(j, i, config.control_period, gain) for i, j in enumerate(config.joints))


def loop_warnings(config: Config) -> list[str]:
    """The closed-loop checks every joint fails, one line each."""
    return [w for cl in analyse(config) for w in cl.warnings()]


# --------------------------------------------------------------------------------------------
# plausibility of units


def unit_warnings(config: Config) -> list[str]:
    """A natural frequency sqrt(K/B) outside :data:`NATURAL_FREQUENCY_HZ` or an inertia ratio
    link_inertia / motor_inertia outside :data:`INERTIA_RATIO`, one line each naming the likely slip."""
    out = []
    f_lo, f_hi = NATURAL_FREQUENCY_HZ
    r_lo, r_hi = INERTIA_RATIO
    for i, j in enumerate(config.joints):
        label = f"joints[{i}] ({j.name})"
        f_n = math.sqrt(j.stiffness / j.motor_inertia) / (2 * math.pi)
        ratio = j.link_inertia / j.motor_inertia
        if f_n < f_lo:
            out.append(
                f"{label}: natural frequency sqrt(K/B) = {f_n:.3g} Hz, below the {f_lo:g} Hz of the softest "
                f"drives: is stiffness ({j.stiffness:g}) in Nm/deg? Nm/rad is 57.3 times that"
            )
        elif f_n > f_hi:
            out.append(
                f"{label}: natural frequency sqrt(K/B) = {f_n:.4g} Hz, above the {f_hi:g} Hz of the stiffest "
                f"drives: is motor_inertia ({j.motor_inertia:g}) the rotor's? It must be reflected to the "
                "link side (times the gear ratio squared)"
            )
        if ratio > r_hi:
            out.append(
                f"{label}: link_inertia / motor_inertia = {ratio:.3g}, above {r_hi:g}: is motor_inertia "
                f"({j.motor_inertia:g}) the rotor's? It must be reflected through the gear (times N^2)"
            )
        elif ratio < r_lo:
            out.append(
                f"{label}: link_inertia / motor_inertia = {ratio:.3g}, below {r_lo:g}: is motor_inertia "
                f"({j.motor_inertia:g}) reflected through the gear twice, or link_inertia in other units?"
            )
    return out

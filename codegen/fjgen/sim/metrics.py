"""Metrics a control engineer reads off a closed-loop run (joint 0 unless told otherwise)."""

from __future__ import annotations

import math

import numpy as np

from .closed_loop import Trajectory

#: Motor-torque noise: RMS of tau_m minus its moving average over this window [s].
NOISE_WINDOW = 0.005
#: Static error: the mean of tau - tau_d over this last fraction of the run (or of the window given).
STATIC_FRACTION = 0.1
#: A run leaves its bounds where |q| reaches this many times max(1 rad, |q_d|), or the state stops
#: being finite.
Q_BOUND_FACTOR = 10.0


def _rise_time(t: np.ndarray, y: np.ndarray, target: float) -> float:
    if target == 0.0:
        return float("nan")
    frac = y / target
    try:
        t10 = t[np.flatnonzero(frac >= 0.1)[0]]
        t90 = t[np.flatnonzero(frac >= 0.9)[0]]
    except IndexError:
        return float("nan")
    return float(t90 - t10)


def _settling_time(t: np.ndarray, y: np.ndarray, target: float, band: float = 0.02) -> float:
    if target == 0.0:
        return float("nan")
    outside = np.flatnonzero(np.abs(y - target) > band * abs(target))
    if outside.size == 0:
        return 0.0
    if outside[-1] == len(t) - 1:
        return float("nan")  # never settles within the run
    return float(t[outside[-1] + 1])


def static_window(tr: Trajectory, release: tuple[float, float] | None = None) -> tuple[float, float]:
    """The settled window the static error is averaged over: the last :data:`STATIC_FRACTION` of
    the run; with ``release = (rise_time, release_time)`` (the contact scenario, whose reference
    is constant at its base torque between the two and then steps to zero) the last
    :data:`STATIC_FRACTION` of that hold, where the run reaches it."""
    t_end = float(tr.t[-1]) + float(tr.t[1] - tr.t[0])
    lo, hi = 0.0, t_end
    if release is not None and release[1] <= t_end:
        lo, hi = release
    return hi - STATIC_FRACTION * (hi - lo), hi


def runaway(tr: Trajectory, joint: int = 0) -> str | None:
    """Why the run of ``joint`` left its bounds (one phrase), or None when it stayed within them:
    a state that is no longer finite, or |q| reaching :data:`Q_BOUND_FACTOR` x max(1 rad, |q_d|)."""
    q, tau = tr.q[:, joint], tr.tau[:, joint]
    if not (np.all(np.isfinite(q)) and np.all(np.isfinite(tau))):
        return "the state left the floating-point range"
    limit = Q_BOUND_FACTOR * max(1.0, abs(float(tr.q_d[joint])))
    peak = int(np.argmax(np.abs(q)))
    if abs(q[peak]) >= limit:
        return (
            f"q reached {q[peak]:.3g} rad at t = {tr.t[peak]:.3g} s (bound {limit:g} rad, "
            f"{Q_BOUND_FACTOR:g} x max(1, |q_d|)); final q {q[-1]:.3g} rad"
        )
    return None


def torque_summary(
    tr: Trajectory, joint: int = 0, window: tuple[float, float] | None = None
) -> dict[str, float]:
    """The joint torque's peak (signed, at the largest |tau|), the static error (mean of tau - tau_d
    over ``window``, default :func:`static_window`) and the largest tracking error max |tau - tau_d|."""
    t = tr.t
    e = tr.e[:, joint]
    tau = tr.tau[:, joint]
    dt = float(t[1] - t[0])
    w0, w1 = window if window is not None else static_window(tr)
    settled = (t >= w0 - 1e-9 * dt) & (t < w1 - 1e-9 * dt)
    if not np.any(settled):
        settled[-1] = True
    with np.errstate(invalid="ignore"):
        return {
            "tau_peak": float(tau[np.nanargmax(np.abs(tau))]) if np.any(np.isfinite(tau)) else math.nan,
            "static_error": float(np.mean(e[settled])),
            "tracking_error_max": float(np.nanmax(np.abs(e))) if np.any(np.isfinite(e)) else math.nan,
        }


def metrics(tr: Trajectory, joint: int = 0) -> dict[str, float]:
    """Rise time, overshoots, settling time, torque-error peak and RMS, saturation, noise, and
    whether the run stayed within its bounds (:func:`runaway`); the peak joint torque max |tau|
    (what a gearbox bound is about), the static torque error (:func:`torque_summary` over the
    last :data:`STATIC_FRACTION` of the run) and the RMS of tau_d (the error's scale)."""
    t = tr.t
    q = tr.q[:, joint]
    e = tr.e[:, joint]
    tau_m = tr.tau_m[:, joint]
    target = float(tr.q_d[joint])
    dt = float(t[1] - t[0])
    lo, hi = tr.tau_m_min[joint], tr.tau_m_max[joint]
    sat = (tau_m >= hi - 1e-9 * abs(hi)) | (tau_m <= lo + 1e-9 * abs(lo))
    # torque-error overshoot: the largest excursion of opposite sign to the initial error
    first = e[np.flatnonzero(np.abs(e) > 1e-9)[0]] if np.any(np.abs(e) > 1e-9) else 0.0
    opposite = -np.sign(first) * e
    win = max(1, int(round(NOISE_WINDOW / dt)))
    smooth = np.convolve(tau_m, np.ones(win) / win, mode="same")
    core = slice(win, len(tau_m) - win) if len(tau_m) > 2 * win else slice(None)
    return {
        "rise_time": _rise_time(t, q, target),
        "overshoot_q_percent": float(100.0 * (q.max() - target) / abs(target)) if target else float("nan"),
        "settling_time": _settling_time(t, q, target),
        "torque_error_overshoot": float(np.sign(-first) * max(0.0, opposite.max())),
        "torque_error_peak": float(np.abs(e).max()),
        "torque_error_rms": float(np.sqrt(np.mean(e**2))),
        "time_in_saturation": float(np.count_nonzero(sat) * dt),
        "tau_m_peak": float(tau_m[np.argmax(np.abs(tau_m))]),
        "tau_m_noise_rms": float(np.sqrt(np.mean((tau_m - smooth)[core] ** 2))),
        "final_q": float(q[-1]),
        "peak_tau": float(np.abs(tr.tau[:, joint]).max()),
        "static_torque_error": torque_summary(tr, joint)["static_error"],
        "tau_d_rms": float(np.sqrt(np.mean(tr.tau_d[:, joint] ** 2))),
        "bounded": runaway(tr, joint) is None,
    }

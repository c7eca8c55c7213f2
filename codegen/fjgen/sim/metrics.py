"""Metrics a control engineer reads off a closed-loop run (joint 0 unless told otherwise)."""

from __future__ import annotations

import numpy as np

from .closed_loop import Trajectory

#: Motor-torque noise: RMS of tau_m minus its moving average over this window [s].
NOISE_WINDOW = 0.005
#: The static torque error is the mean of e over this last fraction of the run.
STATIC_FRACTION = 0.1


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


def metrics(tr: Trajectory, joint: int = 0) -> dict[str, float]:
    """Rise time, overshoots, settling time, torque-error peak and RMS, saturation, noise; the peak
    joint torque max |tau| (what a gearbox bound is about), the static torque error (mean of e
    over the last :data:`STATIC_FRACTION` of the run) and the RMS of tau_d (the error's scale)."""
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
    tail = e[-max(1, int(round(STATIC_FRACTION * len(e)))) :]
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
        "static_torque_error": float(np.mean(tail)),
        "tau_d_rms": float(np.sqrt(np.mean(tr.tau_d[:, joint] ** 2))),
        "bounded": bool(np.all(np.isfinite(q)) and np.abs(q).max() < 10 * max(1.0, abs(target))),
    }

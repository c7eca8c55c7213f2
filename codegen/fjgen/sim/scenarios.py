"""What the closed loop is driven with: the torque profile of the contact scenario (scalar and
vectorised for the C loop) and the cutoff of the numerically differentiated signals; shared by the
Python tick loop (``closed_loop.py``) and the C one (``fast.py``)."""

from __future__ import annotations

import numpy as np

#: Cutoff of the filtered differences used for numerically differentiated signals [Hz].
NUMERIC_CUTOFF_HZ = 200.0


def contact_profile(t: float, c) -> tuple[float, float, float]:
    """Smooth torque reference of the contact scenario and its first two derivatives.

    A smooth rise to ``base_torque`` over the first quarter of ``rise_time`` plus a sin^2 bump to
    ``peak_torque`` (beyond what the motor can hold) over ``rise_time``; a step to zero at
    ``release_time``.
    """
    if t >= c.release_time:
        return 0.0, 0.0, 0.0
    t_on = 0.25 * c.rise_time
    s = min(t / t_on, 1.0)
    base = c.base_torque * s * s * (3 - 2 * s)
    base_d = c.base_torque * 6 * s * (1 - s) / t_on if s < 1.0 else 0.0
    base_dd = c.base_torque * (6 - 12 * s) / t_on**2 if s < 1.0 else 0.0
    if t < c.rise_time:
        w = np.pi / c.rise_time
        amp = c.peak_torque - c.base_torque
        bump, bump_d, bump_dd = (
            amp * np.sin(w * t) ** 2,
            amp * w * np.sin(2 * w * t),
            2 * amp * w**2 * np.cos(2 * w * t),
        )
    else:
        bump = bump_d = bump_dd = 0.0
    return base + bump, base_d + bump_d, base_dd + bump_dd


def contact_profiles(t: np.ndarray, c) -> np.ndarray:
    """:func:`contact_profile` at every time of ``t`` at once: (len(t), 3), the same arithmetic
    elementwise (for the C loop, which takes the profile of every tick)."""
    t = np.asarray(t, dtype=float)
    t_on = 0.25 * c.rise_time
    s = np.minimum(t / t_on, 1.0)
    rising = s < 1.0
    base = c.base_torque * s * s * (3 - 2 * s)
    base_d = np.where(rising, c.base_torque * 6 * s * (1 - s) / t_on, 0.0)
    base_dd = np.where(rising, c.base_torque * (6 - 12 * s) / t_on**2, 0.0)
    w = np.pi / c.rise_time
    amp = c.peak_torque - c.base_torque
    bumping = t < c.rise_time
    bump = np.where(bumping, amp * np.sin(w * t) ** 2, 0.0)
    bump_d = np.where(bumping, amp * w * np.sin(2 * w * t), 0.0)
    bump_dd = np.where(bumping, 2 * amp * w**2 * np.cos(2 * w * t), 0.0)
    out = np.stack([base + bump, base_d + bump_d, base_dd + bump_dd], axis=1)
    out[t >= c.release_time] = 0.0
    return out

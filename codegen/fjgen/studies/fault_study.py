"""The fault study (docs/faults.md, ``tests/bench/faults.py``): every fault of a catalogue run in the
step scenario and measured against the fault-free run (:func:`fjgen.sim.faults.response`); where the
config holds its torque on bad ticks, the same faults under ``fallback: zero`` beside it.
The fault model itself (kinds, file format, the injector) is :mod:`fjgen.sim.faults`."""

from __future__ import annotations

from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

from ..config import Config, SafetySettings
from ..sim.closed_loop import simulate
from ..sim.faults import (
    RECOVERY_TOL_Q,
    RECOVERY_TOL_TAU,
    SIGNALS,
    Fault,
    FaultResponse,
    load_faults,
    response,
)

#: NaN burst lengths of the study [ticks].
BURSTS = (1, 10, 100)


def catalogue(config: Config, start: float) -> list[dict[str, Any]]:
    """The fault study's faults for ``config`` (fault-file entries, one fault each): NaN bursts of
    :data:`BURSTS` ticks on every controller input the config reads, a stuck torque sensor, a
    spike, a torque-sensor offset and drift, glitches of each quantised encoder, missed ticks and
    a stiffness drift, all starting at ``start`` seconds."""
    signals = [s for s in SIGNALS if s != "theta_dot" or config.observer_bandwidth_hz is not None]
    limit = max(j.tau_m_max for j in config.joints)
    out: list[dict[str, Any]] = [
        {"kind": "nan", "signal": s, "start": start, "ticks": b} for s in signals for b in BURSTS
    ]
    out += [
        {"kind": "stuck", "signal": "tau", "start": start, "ticks": 100},
        {"kind": "spike", "signal": "tau", "start": start, "ticks": 1, "value": 0.5 * limit},
        {"kind": "spike", "signal": "tau_dot", "start": start, "ticks": 1, "value": 1e4},
        {"kind": "offset", "signal": "tau", "start": start, "ticks": 300, "value": 0.02 * limit},
        {"kind": "drift", "signal": "tau", "start": start, "ticks": 300, "value": 0.1 * limit},
    ]
    assert config.simulation is not None
    sensors = config.simulation.sensors
    for enc, bits in (("link", sensors.link_encoder_bits), ("motor", sensors.motor_encoder_bits)):
        if bits:
            counts = float(2 ** max(0, bits - 13))  # a jump of 2 pi / 2^13 rad
            out.append(
                {"kind": "encoder_glitch", "encoder": enc, "start": start, "ticks": 10, "value": counts}
            )
    out += [
        {"kind": "missed_ticks", "start": start, "ticks": 30},
        {"kind": "stiffness_drift", "start": start, "ticks": 300, "value": 0.8},
    ]
    return out


@dataclass(frozen=True)
class StudyRow:
    """One fault of :func:`study`: the response, and for faults with bad ticks that of the same
    controller with ``fallback: zero`` (None where the config's policy is zero already)."""

    fault: Fault
    response: FaultResponse
    zero_policy: FaultResponse | None


def study(
    config: Config,
    workdir: str | Path,
    start: float = 1.0,
    duration: float = 2.0,
    faults: list[dict[str, Any]] | None = None,
    backend: str = "c",
) -> list[StudyRow]:
    """Run every fault of :func:`catalogue` (or ``faults``) in the step scenario and measure it
    against the fault-free run; where the config holds its torque on bad ticks, also run the
    faults with bad ticks under ``fallback: zero``."""
    names = tuple(j.name for j in config.joints)
    clean = simulate(config, "step", "mpc", duration=duration, workdir=workdir, backend=backend)
    zero_cfg = None
    if any(j.safety.fallback == "hold" for j in config.joints):
        joints = tuple(replace(j, safety=SafetySettings()) for j in config.joints)
        zero_cfg = replace(config, joints=joints)  # same name: the design is shared
    rows = []
    for spec in faults if faults is not None else catalogue(config, start):
        (fault,) = load_faults({"faults": [spec]}, config)
        tr = simulate(
            config, "step", "mpc", duration=duration, workdir=workdir, backend=backend, faults=(fault,)
        )
        res = response(tr, clean, fault, names, RECOVERY_TOL_Q, RECOVERY_TOL_TAU)
        zero = None
        if zero_cfg is not None and any(2 <= s <= 4 for s in res.statuses):
            tz = simulate(
                zero_cfg, "step", "mpc", duration=duration, workdir=workdir, backend=backend, faults=(fault,)
            )
            zero = response(tz, clean, fault, names, RECOVERY_TOL_Q, RECOVERY_TOL_TAU)
        rows.append(StudyRow(fault, res, zero))
    return rows

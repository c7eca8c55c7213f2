"""Faults injected into the closed loop: sensor faults on the signals the controller reads,
encoder glitches, missed controller ticks and a drift of the plant's stiffness.

A fault file is YAML (or the same data as a mapping)::

    faults:
      - kind: nan            # see FAULT_KINDS
        signal: tau          # nan, stuck, spike, offset, drift: one of SIGNALS
        start: 0.4           # [s] first faulty tick: round(start * control_rate_hz)
        ticks: 100           # how many ticks it lasts (>= 1)
        joint: j1            # a joint name; leave out for every joint
        value: 5.0           # spike: added [unit of the signal]; offset: added [unit];
                             # drift: rate [unit/s]; encoder_glitch: counts (nonzero integer);
                             # stiffness_drift: factor of K at the end (> 0)
        encoder: link        # encoder_glitch only: link or motor

What each kind does, tick by tick while it is active (the controller receives the changed value;
the recorded trajectory keeps the true torque and the true desired torque):

- ``nan``: the signal is NaN.
- ``stuck``: the signal keeps the value it had on the tick before the fault.
- ``spike``: ``value`` is added to the signal.
- ``offset``: ``value`` is added (a torque-sensor offset with ``signal: tau``, the default).
- ``drift``: ``value * (i + 1) * dt`` is added on the i-th faulty tick (signal default tau).
- ``encoder_glitch``: the link or motor encoder reads ``value`` counts off (2 pi / 2^bits each),
  so the torque from the deflection, the velocities by difference and the outer loop's q all
  see it; needs ``simulation.sensors.<encoder>_encoder_bits`` > 0.
- ``missed_ticks``: the controller is not called (every joint); the drive keeps applying the
  previous motor torque, the status is recorded as :data:`STATUS_MISSED`.
- ``stiffness_drift``: the plant's true K moves linearly to ``value`` times its nominal value
  over the fault and stays there; the controller's model and the torque reading (nominal K
  times the deflection) keep the nominal K.

The kinds on the controller's inputs act after the sensor filters (what a drive's signal chain
delivers to the controller); nan, stuck and spike on ``a_q_hat`` and ``tau_d`` stand for faults
of the signals these are derived from.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from ..config import MAX_FILE_BYTES, Config, ConfigError

FAULT_KINDS = (
    "nan",
    "stuck",
    "spike",
    "offset",
    "drift",
    "encoder_glitch",
    "missed_ticks",
    "stiffness_drift",
)
#: The controller inputs a signal fault can hit, in the order of the controller's arguments.
SIGNALS = ("tau", "tau_dot", "tau_d", "tau_d_dot", "a_q_hat", "theta_dot")
#: Kinds that act on one of SIGNALS.
SIGNAL_KINDS = ("nan", "stuck", "spike", "offset", "drift")
#: Status recorded on a tick whose controller call was missed.
STATUS_MISSED = -1
#: Longest fault the file format accepts [ticks].
MAX_FAULT_TICKS = 10_000_000
_KEYS = ("kind", "signal", "start", "ticks", "joint", "value", "encoder")


@dataclass(frozen=True)
class Fault:
    """One fault, validated (see the module docstring for the meaning of each field)."""

    kind: str
    start_tick: int
    ticks: int
    joint: int | None  #: index; None: every joint
    signal: str | None = None
    value: float = 0.0
    encoder: str | None = None

    @property
    def end_tick(self) -> int:
        """First tick after the fault."""
        return self.start_tick + self.ticks

    def describe(self, names: tuple[str, ...]) -> str:
        """A short label, e.g. ``nan tau 100 ticks``."""
        what = {
            "nan": f"NaN on {self.signal}",
            "stuck": f"{self.signal} stuck",
            "spike": f"spike {self.value:+g} on {self.signal}",
            "offset": f"offset {self.value:+g} on {self.signal}",
            "drift": f"drift {self.value:+g}/s on {self.signal}",
            "encoder_glitch": f"{self.encoder} encoder {self.value:+g} counts",
            "missed_ticks": "controller not called",
            "stiffness_drift": f"plant K to {self.value:g} x",
        }[self.kind]
        joint = "" if self.joint is None else f" ({names[self.joint]})"
        return f"{what}{joint}, {self.ticks} tick{'s' if self.ticks != 1 else ''}"


def _err(where: str, message: str) -> ConfigError:
    return ConfigError(where, message)


def _fault(raw: Any, where: str, config: Config) -> Fault:
    if not isinstance(raw, Mapping):
        raise _err(where, f"must be a mapping with a kind, got {type(raw).__name__}")
    for key in raw:
        if key not in _KEYS:
            raise _err(f"{where}.{key}", f"unknown key; allowed: {', '.join(_KEYS)}")
    kind = raw.get("kind")
    if kind not in FAULT_KINDS:
        raise _err(f"{where}.kind", f"must be one of {', '.join(FAULT_KINDS)}, got {kind!r}")
    rate = config.control_rate_hz
    start = raw.get("start")
    if (
        isinstance(start, bool)
        or not isinstance(start, (int, float))
        or not math.isfinite(start)
        or start < 0
    ):
        raise _err(f"{where}.start", f"must be a time >= 0 in seconds, got {start!r}")
    ticks = raw.get("ticks", 1 if kind == "spike" else None)
    if isinstance(ticks, bool) or not isinstance(ticks, int) or not 1 <= ticks <= MAX_FAULT_TICKS:
        raise _err(f"{where}.ticks", f"must be an integer in [1, {MAX_FAULT_TICKS}], got {ticks!r}")
    names = tuple(j.name for j in config.joints)
    joint_raw = raw.get("joint")
    joint = None
    if joint_raw is not None:
        if kind == "missed_ticks":
            raise _err(f"{where}.joint", "missed_ticks skips the whole controller call; leave joint out")
        if joint_raw not in names:
            raise _err(f"{where}.joint", f"must be one of {', '.join(names)}, got {joint_raw!r}")
        joint = names.index(joint_raw)
    signal = raw.get("signal", "tau" if kind in ("offset", "drift") else None)
    if kind in SIGNAL_KINDS:
        if signal not in SIGNALS:
            raise _err(f"{where}.signal", f"must be one of {', '.join(SIGNALS)}, got {signal!r}")
        if signal == "theta_dot" and config.observer_bandwidth_hz is None:
            raise _err(f"{where}.signal", "theta_dot is read only by a controller with an observer")
    elif "signal" in raw:
        raise _err(f"{where}.signal", f"is read only by the kinds {', '.join(SIGNAL_KINDS)}")
    needs_value = kind in ("spike", "offset", "drift", "encoder_glitch", "stiffness_drift")
    value_raw = raw.get("value")
    value = 0.0
    if needs_value:
        if (
            isinstance(value_raw, bool)
            or not isinstance(value_raw, (int, float))
            or not math.isfinite(value_raw)
        ):
            raise _err(f"{where}.value", f"must be a finite number, got {value_raw!r}")
        value = float(value_raw)
        if kind == "encoder_glitch" and (value == 0 or not value.is_integer()):
            raise _err(f"{where}.value", f"must be a nonzero whole number of counts, got {value_raw!r}")
        if kind == "stiffness_drift" and not value > 0:
            raise _err(f"{where}.value", f"must be a factor > 0 of the nominal stiffness, got {value_raw!r}")
    elif value_raw is not None:
        raise _err(f"{where}.value", f"{kind} takes no value")
    encoder = raw.get("encoder")
    if kind == "encoder_glitch":
        if encoder not in ("link", "motor"):
            raise _err(f"{where}.encoder", f"must be link or motor, got {encoder!r}")
        assert config.simulation is not None
        sensors = config.simulation.sensors
        bits = sensors.link_encoder_bits if encoder == "link" else sensors.motor_encoder_bits
        if bits == 0:
            raise _err(
                f"{where}.encoder",
                f"the {encoder} encoder is ideal (simulation.sensors.{encoder}_encoder_bits: 0); "
                "give it a resolution to count in",
            )
    elif encoder is not None:
        raise _err(f"{where}.encoder", "is read only by encoder_glitch")
    return Fault(str(kind), int(round(start * rate)), ticks, joint, signal, value, encoder)


def load_faults(source: str | Path | Mapping[str, Any], config: Config) -> tuple[Fault, ...]:
    """Validate a fault file (path or parsed mapping ``{faults: [...]}``) against ``config``.

    Raises :class:`~fjgen.config.ConfigError` with a one-line message naming the key.
    """
    if isinstance(source, Mapping):
        data: Any = source
    else:
        path = Path(source)
        try:
            if path.stat().st_size > MAX_FILE_BYTES:
                raise _err("faults", f"file is larger than {MAX_FILE_BYTES} bytes")
            data = yaml.safe_load(path.read_text(encoding="utf-8"))
        except OSError as exc:
            raise _err("faults", f"cannot read {path}: {exc.strerror}") from None
        except (yaml.YAMLError, UnicodeDecodeError) as exc:
            line = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
            raise _err("faults", f"not valid YAML ({line})") from None
    if not isinstance(data, Mapping) or set(data) != {"faults"}:
        raise _err("faults", "the file must be a mapping with the single key 'faults' (a list of faults)")
    items = data["faults"]
    if not isinstance(items, list) or not items:
        raise _err("faults", f"must be a non-empty list of faults, got {type(items).__name__}")
    return tuple(_fault(raw, f"faults[{i}]", config) for i, raw in enumerate(items))


class FaultInjector:
    """Applies faults tick by tick inside :func:`fjgen.sim.closed_loop.simulate`."""

    def __init__(self, faults: tuple[Fault, ...], config: Config):
        sim = config.simulation
        assert sim is not None
        self.faults = faults
        self.n = len(config.joints)
        self.dt = config.control_period
        self.lsb = {
            "link": 2.0 * np.pi / 2.0**sim.sensors.link_encoder_bits,
            "motor": 2.0 * np.pi / 2.0**sim.sensors.motor_encoder_bits,
        }
        self.k_nominal = np.array([j.plant.stiffness if j.plant else j.stiffness for j in config.joints])
        self.changes_plant = any(f.kind == "stiffness_drift" for f in faults)
        self._last: dict[str, np.ndarray] = {}
        self._stuck: dict[int, np.ndarray] = {}

    def _mask(self, f: Fault) -> np.ndarray:
        mask = np.zeros(self.n, bool)
        if f.joint is None:
            mask[:] = True
        else:
            mask[f.joint] = True
        return mask

    @staticmethod
    def _active(f: Fault, k: int) -> bool:
        return f.start_tick <= k < f.end_tick

    def encoders(self, x: np.ndarray, k: int) -> np.ndarray:
        """The plant state as the encoders read it this tick (q and theta shifted by glitches)."""
        out = x
        for f in self.faults:
            if f.kind == "encoder_glitch" and self._active(f, k):
                out = out.copy() if out is x else out
                block = 0 if f.encoder == "link" else 2
                out[block * self.n : (block + 1) * self.n] += (
                    self._mask(f) * f.value * self.lsb[str(f.encoder)]
                )
        return out

    def missed(self, k: int) -> bool:
        return any(f.kind == "missed_ticks" and self._active(f, k) for f in self.faults)

    def stiffness(self, k: int) -> np.ndarray:
        """The plant's true K during tick k."""
        factor = np.ones(self.n)
        for f in self.faults:
            if f.kind == "stiffness_drift" and k >= f.start_tick:
                share = min(1.0, (k - f.start_tick + 1) / f.ticks)
                factor = np.where(self._mask(f), factor * (1.0 + share * (f.value - 1.0)), factor)
        return self.k_nominal * factor

    def signals(self, k: int, values: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        """The controller inputs of tick k with the active signal faults applied (new arrays)."""
        out = {key: np.array(v, float) for key, v in values.items()}
        for idx, f in enumerate(self.faults):
            if f.kind not in SIGNAL_KINDS or not self._active(f, k):
                continue
            sig = str(f.signal)
            mask = self._mask(f)
            if f.kind == "nan":
                out[sig] = np.where(mask, np.nan, out[sig])
            elif f.kind == "stuck":
                if idx not in self._stuck:  # the value of the tick before the fault
                    self._stuck[idx] = self._last.get(sig, out[sig]).copy()
                out[sig] = np.where(mask, self._stuck[idx], out[sig])
            elif f.kind in ("spike", "offset"):
                out[sig] = out[sig] + mask * f.value
            else:  # drift
                out[sig] = out[sig] + mask * f.value * (k - f.start_tick + 1) * self.dt
        self._last = {key: v.copy() for key, v in out.items()}
        return out


@dataclass(frozen=True)
class FaultResponse:
    """What the controller did in one fault, against the fault-free run of the same config.

    ``recovery_time``: from the end of the fault until the link angle stays within ``tol_q``
    and the joint torque within ``tol_tau`` of the fault-free run to the end of the run (NaN:
    not back by then). ``final_q_error``, ``final_tau_error``: largest deviations over the last
    ``tail`` seconds of the run (no wind-up: the run rejoins the fault-free one).
    """

    label: str
    statuses: tuple[int, ...]  #: distinct statuses of the faulty ticks
    tau_m_within_limits: bool  #: every tick of the run
    max_q_deviation: float  #: [rad], from the start of the fault to the end of the run
    max_tau_deviation: float  #: [Nm], likewise
    recovery_time: float  #: [s]
    final_q_error: float  #: [rad]
    final_tau_error: float  #: [Nm]


def response(
    faulty: Any,
    clean: Any,
    fault: Fault,
    names: tuple[str, ...],
    tol_q: float,
    tol_tau: float,
    tail: float = 0.1,
    joint: int = 0,
) -> FaultResponse:
    """Measure :class:`FaultResponse` of joint ``joint`` from two trajectories of equal length."""
    k0, k1 = fault.start_tick, fault.end_tick
    dq = np.abs(faulty.q[:, joint] - clean.q[:, joint])
    dtau = np.abs(faulty.tau[:, joint] - clean.tau[:, joint])
    lo, hi = faulty.tau_m_min[joint], faulty.tau_m_max[joint]
    tau_m = faulty.tau_m[:, joint]
    within = bool(np.all(np.isfinite(tau_m)) and np.all((tau_m >= lo) & (tau_m <= hi)))
    outside = np.flatnonzero((dq[k1:] > tol_q) | (dtau[k1:] > tol_tau))
    dt = float(faulty.t[1] - faulty.t[0])
    if outside.size == 0:
        recovery = 0.0
    elif outside[-1] == len(dq) - k1 - 1:
        recovery = float("nan")
    else:
        recovery = float((outside[-1] + 1) * dt)
    n_tail = max(1, int(round(tail / dt)))
    return FaultResponse(
        fault.describe(names),
        tuple(sorted({int(s) for s in faulty.status[k0:k1, joint]})),
        within,
        float(dq[k0:].max()),
        float(dtau[k0:].max()),
        recovery,
        float(dq[-n_tail:].max()),
        float(dtau[-n_tail:].max()),
    )


#: Recovery band of the fault study (docs/faults.md): link angle and joint torque within these of
#: the fault-free run [rad, Nm].
RECOVERY_TOL_Q = 1e-3
RECOVERY_TOL_TAU = 0.1

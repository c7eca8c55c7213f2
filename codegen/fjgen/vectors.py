"""Test vectors for the generated controller: inputs and the outputs the C code must produce.

The expected outputs come from the numpy twin of the runtime (:mod:`fjgen.solvers.twin`), which the tests
prove equal to the host build bit for bit; they are emitted as exact hex-float literals into
``<name>_vectors.h``, which ``<name>_selftest()`` and the firmware harness replay.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .design import Design
from .solvers.instances import random_inputs

#: Ticks per vector set; sets are replayed from a fresh workspace each.
TICKS = 24
SET_NAMES = ("track", "step", "random")
#: Relative tolerance of the self-test, times each joint's torque range: what a target compiler
#: that fuses multiply-adds (-ffp-contract=fast) may change; an ISO C build matches exactly.
TOLERANCE = {"float": 1e-4, "double": 1e-9}


@dataclass(frozen=True)
class Vectors:
    names: tuple[str, ...]
    inputs: np.ndarray  #: (sets, ticks, fields, joints): Design.input_fields
    tau_m: np.ndarray  #: (sets, ticks, joints)
    status: np.ndarray  #: (sets, ticks, joints)
    tolerance: np.ndarray  #: (joints,) absolute tau_m tolerance [Nm]
    hostile: np.ndarray  #: (ticks, fields, joints): normal values mixed with hostile ones
    hostile_tau_m: np.ndarray  #: (ticks, joints)
    hostile_status: np.ndarray  #: (ticks, joints)


def _inputs(design: Design, rng: np.random.Generator, seed: int) -> np.ndarray:
    joints = design.joints
    n = len(joints)
    span = np.array([max(abs(j.config.tau_m_min), abs(j.config.tau_m_max)) for j in joints])
    w = np.array([j.natural_frequency for j in joints])
    t = np.arange(TICKS) * design.config.control_period
    out = np.zeros((len(SET_NAMES), TICKS, len(design.input_fields), n))
    # track: measured torque close to a slowly moving reference (fast path, exact)
    ref = 0.3 * span * np.sin(2 * np.pi * 5.0 * t)[:, None]
    ref_dot = 0.3 * span * 2 * np.pi * 5.0 * np.cos(2 * np.pi * 5.0 * t)[:, None]
    out[0, :, 0] = ref + 1e-3 * span * rng.normal(size=(TICKS, n))
    out[0, :, 1] = ref_dot + 1e-3 * span * w * rng.normal(size=(TICKS, n))
    out[0, :, 2] = ref
    out[0, :, 3] = ref_dot
    out[0, :, 4] = 0.05 * span * rng.normal(size=(TICKS, n))
    # step: a large step of the desired torque, held, then reversed (saturation, bounds active)
    out[1, :, 0] = np.linspace(0.0, 0.6, TICKS)[:, None] * span
    out[1, :, 1] = 3.0 * span * w * np.exp(-np.arange(TICKS) / 8.0)[:, None]
    out[1, :, 2] = np.where(np.arange(TICKS) < TICKS // 2, 1.2, -0.8)[:, None] * span
    out[1, :, 4] = 0.1 * span
    # random: anything in 1.5x the ranges, as the analysis draws it
    out[2, :, :5] = random_inputs(design, TICKS, seed)[:, :5]
    if design.has_observer:  # motor velocity: a slow drift plus noise, in every set
        out[:, :, 5] = np.cumsum(rng.normal(scale=0.05, size=(len(SET_NAMES), TICKS, n)), axis=1)
    return out.astype(design.dtype)


def hostile_values(dtype: np.dtype) -> np.ndarray:
    """Values no sensor should deliver: NaNs (quiet, negative, signalling), the infinities, 1e30
    and -1e30, the largest finite value and denormals of both signs."""
    dt = np.dtype(dtype)
    bits = np.uint32 if dt == np.float32 else np.uint64
    if dt == np.float32:
        nans = np.array([0x7FC00000, 0xFFC00000, 0x7F800001], bits).view(dt)
    else:
        nans = np.array([0x7FF8000000000000, 0xFFF8000000000000, 0x7FF0000000000001], bits).view(dt)
    fi = np.finfo(dt)
    tiny = fi.smallest_subnormal
    finite = np.array([np.inf, -np.inf, 1e30, -1e30, fi.max, 3 * tiny, -(2**10) * tiny], dt)
    return np.concatenate([nans, finite])


def hostile_inputs(design: Design, rng: np.random.Generator, every_joint: bool = False) -> np.ndarray:
    """Ticks (ticks, fields, joints) of normal inputs (as the "random" set) with one signal of each
    joint replaced by a hostile value, so that every pair (signal, value) occurs: spread over the
    joints, one tick per n pairs (the self-test), or (``every_joint``, the flag tests) for each
    joint on its own, each such tick followed by a normal one (recovery of the warm start and the
    observer). The last two ticks put a hostile value into every signal of every joint at once,
    then none."""
    hv = hostile_values(design.dtype)
    fields = len(design.input_fields)
    n = len(design.joints)
    pairs = [(f, v) for f in range(fields) for v in range(len(hv))]
    if every_joint:
        ticks = 2 * len(pairs) * n + 2
        hits = [[(g % n, pairs[g // n])] for g in range(len(pairs) * n)]
        stride = 2
    else:
        groups = -(-len(pairs) // n)
        ticks = groups + 2
        hits = [[(j, pairs[(g * n + j) % len(pairs)]) for j in range(n)] for g in range(groups)]
        stride = 1
    span = np.array([max(abs(j.config.tau_m_min), abs(j.config.tau_m_max)) for j in design.joints])
    w = np.array([j.natural_frequency for j in design.joints])
    scale = np.array([span, span * w, span, span * w, 0.3 * span, 0.5 * np.ones(n)])[:fields]
    out = (rng.uniform(-1.5, 1.5, (ticks, fields, n)) * scale[None]).astype(design.dtype)
    for g, tick_hits in enumerate(hits):
        for j, (f, v) in tick_hits:
            out[stride * g, f, j] = hv[v]
    out[ticks - 2] = hv[np.arange(fields * n).reshape(fields, n) % len(hv)]
    return out


def replay(design: Design, inputs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """tau_m and status (ticks, joints) of the twin over ticks (ticks, fields, joints) from a fresh
    workspace."""
    ticks, _, n = inputs.shape
    tau_m = np.zeros((ticks, n), design.dtype)
    status = np.zeros((ticks, n), np.int32)
    for j in range(n):
        tw = design.step_twin(j)
        tw.reset()
        for k in range(ticks):
            res = tw.step(*inputs[k, :, j])
            tau_m[k, j] = res[0]
            status[k, j] = res[3]
    return tau_m, status


def make_vectors(design: Design, seed: int = 2024) -> Vectors:
    """Replay the vector inputs through the twin and record tau_m and status per tick."""
    rng = np.random.default_rng(seed)
    inputs = _inputs(design, rng, seed)
    sets, ticks, _, n = inputs.shape
    tau_m = np.zeros((sets, ticks, n), design.dtype)
    status = np.zeros((sets, ticks, n), np.int32)
    for s in range(sets):
        tau_m[s], status[s] = replay(design, inputs[s])
    rel = TOLERANCE[design.config.precision]
    tol = np.array([rel * (jd.config.tau_m_max - jd.config.tau_m_min) for jd in design.joints])
    hostile = hostile_inputs(design, rng)
    h_tau_m, h_status = replay(design, hostile)
    return Vectors(SET_NAMES, inputs, tau_m, status, tol, hostile, h_tau_m, h_status)


def c_bits(value: float, precision: str) -> str:
    """The bit pattern of a real as a C unsigned literal (any value, NaN and infinities too)."""
    if precision == "float":
        return f"0x{int(np.array(value, np.float32).view(np.uint32)):08X}u"
    return f"0x{int(np.array(value, np.float64).view(np.uint64)):016X}u"


def c_hex(value: float, precision: str) -> str:
    """An exact hexadecimal floating literal (C99), trailing zero digits dropped."""
    x = float(value) if precision == "double" else float(np.float32(value))
    mant, exp = x.hex().split("p")
    if "." in mant:
        mant = mant.rstrip("0")
        if mant.endswith("."):
            mant += "0"
    return f"{mant}p{exp}" + ("f" if precision == "float" else "")

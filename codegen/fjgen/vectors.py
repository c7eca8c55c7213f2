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


def make_vectors(design: Design, seed: int = 2024) -> Vectors:
    """Replay the vector inputs through the twin and record tau_m and status per tick."""
    rng = np.random.default_rng(seed)
    inputs = _inputs(design, rng, seed)
    sets, ticks, _, n = inputs.shape
    tau_m = np.zeros((sets, ticks, n), design.dtype)
    status = np.zeros((sets, ticks, n), np.int32)
    for j in range(n):
        tw = design.step_twin(j)
        for s in range(sets):
            tw.reset()
            for k in range(ticks):
                res = tw.step(*inputs[s, k, :, j])
                tau_m[s, k, j] = res[0]
                status[s, k, j] = res[3]
    rel = TOLERANCE[design.config.precision]
    tol = np.array([rel * (jd.config.tau_m_max - jd.config.tau_m_min) for jd in design.joints])
    return Vectors(SET_NAMES, inputs, tau_m, status, tol)


def c_hex(value: float, precision: str) -> str:
    """An exact hexadecimal floating literal (C99), trailing zero digits dropped."""
    x = float(value) if precision == "double" else float(np.float32(value))
    mant, exp = x.hex().split("p")
    if "." in mant:
        mant = mant.rstrip("0")
        if mant.endswith("."):
            mant += "0"
    return f"{mant}p{exp}" + ("f" if precision == "float" else "")

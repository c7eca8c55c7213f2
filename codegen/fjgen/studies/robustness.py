"""Robustness of MCR and MNR to a plant that is not the model: a sweep over the true motor
inertia B and joint stiffness K, read as maps of stability and RMS torque error.

    python -m fjgen.studies.robustness [--points 9] [--contact-points 5] [--span 8] [--out docs]
                                   [--results DIR] [--study paper_sim,testbed]
                                   [--workers N | --serial]

For each study (the paper's simulation config ``examples/paper_sim.yaml``, scenario step; the
testbed ``examples/testbed.yaml``, scenarios step and contact) ``fjgen sweep`` runs MCR and
MNR over ``joints.*.plant.motor_inertia`` and ``joints.*.plant.stiffness``, each on
``points`` levels spaced logarithmically from 1/span to span times the nominal value (an odd
count, so the nominal plant is on the grid). The controller stays the nominal one: only the
simulated plant changes (one build per controller for the whole grid).

A run counts as unstable when the sweep says so (the link left 10 x max(1, |q_d|) or the state
left the floating-point range) or when the torque error does not settle: its RMS over the last
:data:`TAIL` of the run is above :data:`SETTLED` of its peak and has not fallen to
:data:`DECAYED` of its RMS over the window before (:func:`torque_loop_check`). Beside every
map :func:`decay_rate` gives the independent small-signal verdict: the slowest mode of the
linear closed loop of the unconstrained law (eq. 23) on the mismatched linear plant, with the
sensors' filters, the numerical derivatives and the computation delay of the simulation, but
no bounds, quantisation or noise.

Writes ``<out>/robustness.md``, ``<out>/robustness.csv`` and ``<out>/figures/robustness_*.png``;
the sweeps' own tables, plots and ``index.html`` go to ``--results`` (default
``build/robustness``), where a second run resumes.
"""

from __future__ import annotations

import argparse
import csv
import functools
import math
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
import scipy.linalg

from ..config import Config
from ..design import unconstrained_law
from ..sim.closed_loop import Trajectory
from ..sim.metrics import NOISE_WINDOW
from ..sim.scenarios import NUMERIC_CUTOFF_HZ
from ..tune import load_config

ROOT = Path(__file__).resolve().parents[3]

#: The reference models compared.
CONTROLLERS = ("mcr", "mnr")
#: Varied keys: the true plant only, the controller stays nominal.
B_KEY = "joints.*.plant.motor_inertia"
K_KEY = "joints.*.plant.stiffness"
#: Default grid: levels per axis, and the span (from 1/span to span times nominal). Contact
#: runs take seconds each today (a nonlinear plant integrated by RK4 in Python, 3 s of 3 kHz),
#: so their grid has its own, coarser default; with 5 and 9 levels on the same span every
#: contact level is also a step level.
DEFAULT_POINTS = 9
DEFAULT_CONTACT_POINTS = 5
DEFAULT_SPAN = 8.0
MAX_POINTS = 101
#: The tail of a run the settling test reads, as a fraction of its duration.
TAIL = 0.2
#: A settled torque error: tail RMS at most this fraction of the run's peak |e| ...
SETTLED = 0.05
#: ... or, above it, still decaying: tail RMS below this fraction of the window before it.
DECAYED = 0.9
#: A chattering motor torque: its RMS about the moving average above this fraction of half
#: the motor-torque range.
CHATTER = 0.1
#: Decay rates [1/s] within this margin of zero are "near the boundary": a run of about a
#: second cannot tell such a mode from a neutral one, so the comparison leaves them out.
BOUNDARY_MARGIN = 2.0
#: Levels per axis of the linear verdict's map (the contour drawn over the heat maps).
FINE_POINTS = 41


@dataclass(frozen=True)
class Study:
    """One config, one scenario: one sweep and one figure."""

    name: str  #: the config's name, as the maps and the table show it
    config: Path
    scenario: str
    duration: float | None = None  #: seconds per run; None: the scenario's default

    @property
    def key(self) -> str:
        return f"{self.name}_{self.scenario}"


#: Step runs last 2 s (the configs say 0.6 s and 1 s): long enough that a mode decaying at
#: BOUNDARY_MARGIN is visibly decaying in the tail. Contact keeps its default (release at 2 s,
#: one second after it).
STUDIES = (
    Study("paper_sim", ROOT / "examples" / "paper_sim.yaml", "step", 2.0),
    Study("testbed", ROOT / "examples" / "testbed.yaml", "step", 2.0),
    Study("testbed", ROOT / "examples" / "testbed.yaml", "contact"),
)


class RobustnessError(ValueError):
    """A study request that cannot run; ``str()`` is one line for the user."""


# --------------------------------------------------------------------------------------------
# the simulation's verdict


def torque_loop_check(tr: Trajectory) -> str | None:
    """Why the torque loop of a bounded run counts as unstable, or None when it settles.

    Over the last :data:`TAIL` of the run (joint 0): the motor torque chatters (the RMS of
    tau_m minus its moving average over :data:`fjgen.sim.metrics.NOISE_WINDOW` is above
    :data:`CHATTER` of half the motor-torque range: a limit cycle the bounds hold), or the
    torque error e = tau - tau_d does not settle (its RMS is above :data:`SETTLED` of the peak
    |e| and not below :data:`DECAYED` of its RMS over the window of the same length before).
    """
    e = tr.e[:, 0]
    tau_m = tr.tau_m[:, 0]
    n = len(e)
    w = max(1, int(round(TAIL * n)))
    if n < 2 * w or n < 2:
        return None
    peak = float(np.max(np.abs(e)))
    if not math.isfinite(peak):
        return "the torque error left the floating-point range"
    dt = float(tr.t[1] - tr.t[0])
    win = max(1, int(round(NOISE_WINDOW / dt)))
    smooth = np.convolve(tau_m, np.ones(win) / win, mode="same")
    hf = float(np.sqrt(np.mean((tau_m - smooth)[n - w : n - win] ** 2))) if w > win else 0.0
    half = 0.5 * float(tr.tau_m_max[0] - tr.tau_m_min[0])
    if hf > CHATTER * half:
        return (
            f"the motor torque chatters: RMS {hf:.3g} Nm about its {1e3 * NOISE_WINDOW:g} ms average "
            f"over the last {100 * TAIL:.0f} % of the run, {100 * hf / half:.0f} % of half the "
            "motor-torque range"
        )
    tail = float(np.sqrt(np.mean(e[n - w :] ** 2)))
    before = float(np.sqrt(np.mean(e[n - 2 * w : n - w] ** 2)))
    if peak == 0.0 or tail <= SETTLED * peak or tail < DECAYED * before:
        return None
    lo, hi = float(tr.tau_m_min[0]), float(tr.tau_m_max[0])
    at_limit = float(
        np.mean((tau_m[n - w :] >= hi - 1e-9 * abs(hi)) | (tau_m[n - w :] <= lo + 1e-9 * abs(lo)))
    )
    return (
        f"the torque error does not settle: RMS {tail:.3g} Nm over the last {100 * TAIL:.0f} % of the run, "
        f"{100 * tail / peak:.0f} % of its peak, {100 * tail / before:.0f} % of the window before; "
        f"motor at a limit {100 * at_limit:.0f} % of that time"
    )


# --------------------------------------------------------------------------------------------
# the independent verdict: the linear closed loop


def linear_loop(
    config: Config, reference: str, b_factor: float = 1.0, k_factor: float = 1.0, scenario: str = "step"
) -> np.ndarray:
    """Transition matrix of the small-signal closed loop, one control tick.

    The unconstrained law of eq. (23), ``u = -K_x x + K_c x_d`` with the gains of
    :func:`fjgen.design.unconstrained_law` (``reference`` mcr or mnr), behind the
    pre-compensation (5) ``tau_m = u + B q''_hat`` with the nominal B, on the true plant (1)-(2)
    with ``b_factor`` and ``k_factor`` times the plant's B and K, held over the tick (ZOH). The
    measured torque is the nominal K times the deflection, as on the drive. Step: the outer
    loop (21) closes around it. Contact: the link presses on the end stop (a spring-damper), the
    reference is exogenous (zero here). Filtered differences (``simulation.sensors.
    tau_dot_cutoff_hz``; ``derivatives: numeric``) and ``delay_ticks`` add their states. Left
    out: the bounds (inactive in the small), encoder quantisation, torque noise.
    """
    if reference not in CONTROLLERS:
        raise RobustnessError(f"reference: one of {', '.join(CONTROLLERS)}, got {reference!r}")
    if scenario not in ("step", "contact"):
        raise RobustnessError(f"scenario: step or contact, got {scenario!r}")
    sim = config.simulation
    if sim is None or len(config.joints) != 1:
        raise RobustnessError(f"{config.name}: the linear check needs one joint and a simulation section")
    joint = config.joints[0]
    plant = joint.plant
    assert plant is not None
    if (
        sim.link_model != "independent"
        or plant.gravity_torque
        or plant.viscous_friction
        or plant.coulomb_friction
    ):
        raise RobustnessError(
            f"{config.name}: the linear check needs a linear plant (independent link, no gravity or friction)"
        )
    if config.observer_bandwidth_hz is not None:
        raise RobustnessError(f"{config.name}: the linear check does not model the disturbance observer")
    k_x, k_c = _gains(joint, reference)
    dt = config.control_period
    b_n, k_n, m_n = joint.motor_inertia, joint.stiffness, joint.link_inertia
    b_t, k_t, m_t = plant.motor_inertia * b_factor, plant.stiffness * k_factor, plant.link_inertia
    k_env, d_env = (sim.contact.stiffness, sim.contact.damping) if scenario == "contact" else (0.0, 0.0)
    k_d = sim.k_d
    d_d = sim.d_d if sim.d_d is not None else 2.0 * math.sqrt(k_d * m_n)
    filtered = sim.sensors.tau_dot_cutoff_hz > 0.0
    numeric = sim.derivatives == "numeric"
    delayed = sim.delay_ticks > 0

    # the state: plant [q, q', theta, theta'], then the filters' outputs and last inputs, the delay
    names = ["q", "qd", "th", "thd"]
    if filtered:
        names += ["y_q", "y_tau", "y_th", "v_q", "v_tau", "v_th"]
    if numeric:
        names += ["z_taud", "z_qd", "w_taud", "w_qd"]
    if delayed:
        names += ["pending"]
    ns = len(names)
    at = {n: i for i, n in enumerate(names)}

    def var(name: str) -> np.ndarray:
        row = np.zeros(ns)
        row[at[name]] = 1.0
        return row

    q, qd, th, thd = var("q"), var("qd"), var("th"), var("thd")
    rows: dict[str, np.ndarray] = {}  # the next value of each state, as a row over the state

    tau_s = k_n * (th - q)  # the sensor's torque, from the nominal K
    if filtered:
        alpha = 1.0 - math.exp(-2.0 * math.pi * sim.sensors.tau_dot_cutoff_hz * dt)
        v = {"q": q, "tau": tau_s, "th": th}
        y = {s: (1 - alpha) * var(f"y_{s}") + (alpha / dt) * (v[s] - var(f"v_{s}")) for s in v}
        for s in v:
            rows[f"y_{s}"], rows[f"v_{s}"] = y[s], v[s]
        qd_s, tau_dot_s = y["q"], y["tau"]
    else:
        qd_s, tau_dot_s = qd, k_n * (thd - qd)
    tau_d = -k_d * q - d_d * qd_s if scenario == "step" else np.zeros(ns)
    q_dd_true = (k_t * (th - q) - k_env * q - d_env * qd) / m_t
    if numeric:
        beta = 1.0 - math.exp(-2.0 * math.pi * NUMERIC_CUTOFF_HZ * dt)
        w = {"taud": tau_d, "qd": qd_s}
        z = {s: (1 - beta) * var(f"z_{s}") + (beta / dt) * (w[s] - var(f"w_{s}")) for s in w}
        for s in w:
            rows[f"z_{s}"], rows[f"w_{s}"] = z[s], w[s]
        tau_d_dot, q_dd = z["taud"], z["qd"]
    else:
        q_dd = q_dd_true
        tau_d_dot = -k_d * qd_s - d_d * q_dd if scenario == "step" else np.zeros(ns)
    u = -k_x[0] * tau_s - k_x[1] * tau_dot_s + k_c[0] * tau_d + k_c[1] * tau_d_dot
    tau_m = u + b_n * q_dd  # tau_m = u - a_q_hat, a_q_hat = -B q''_hat
    applied = var("pending") if delayed else tau_m
    if delayed:
        rows["pending"] = tau_m

    a = np.array(
        [
            [0.0, 1.0, 0.0, 0.0],
            [-(k_t + k_env) / m_t, -d_env / m_t, k_t / m_t, 0.0],
            [0.0, 0.0, 0.0, 1.0],
            [k_t / b_t, 0.0, -k_t / b_t, 0.0],
        ]
    )
    aug = np.zeros((5, 5))
    aug[:4, :4] = a
    aug[3, 4] = 1.0 / b_t
    e = scipy.linalg.expm(aug * dt)
    phi, gamma = e[:4, :4], e[:4, 4]
    x = np.stack([q, qd, th, thd])
    x_next = phi @ x + np.outer(gamma, applied)
    for i, n in enumerate(("q", "qd", "th", "thd")):
        rows[n] = x_next[i]
    return np.stack([rows[n] for n in names])


@functools.lru_cache(maxsize=32)
def _gains(joint: Any, reference: str) -> tuple[np.ndarray, np.ndarray]:
    """K_x and K_c of eq. (23) for ``joint`` with ``reference`` (cached: a map asks thousands of times)."""
    law = unconstrained_law(replace(joint, mpc=replace(joint.mpc, reference=reference)))
    return np.ravel(law.K_x), np.ravel(law.K_c)


def decay_rate(
    config: Config, reference: str, b_factor: float = 1.0, k_factor: float = 1.0, scenario: str = "step"
) -> float:
    """Growth rate [1/s] of the slowest mode of :func:`linear_loop`, ``ln(max |eig|) / dt``:
    negative for a stable loop, positive for an unstable one."""
    ev = np.linalg.eigvals(linear_loop(config, reference, b_factor, k_factor, scenario))
    return float(np.log(np.max(np.abs(ev))) / config.control_period)


# --------------------------------------------------------------------------------------------
# the sweep


def grid_factors(points: int, span: float) -> np.ndarray:
    """The factors of nominal on each axis: ``points`` levels, log-spaced, 1/span to span."""
    check_grid(points, span)
    return np.geomspace(1.0 / span, span, points)


def check_grid(points: int, span: float) -> None:
    if isinstance(points, bool) or not isinstance(points, int) or points < 3 or points % 2 == 0:
        raise RobustnessError(
            f"--points: an odd count >= 3 (so the nominal plant is a grid point), got {points!r}"
        )
    if points > MAX_POINTS:
        raise RobustnessError(f"--points: at most {MAX_POINTS}, got {points}")
    if not (isinstance(span, (int, float)) and math.isfinite(span) and span > 1.0):
        raise RobustnessError(
            f"--span: a factor > 1 (the grid runs from 1/span to span times nominal), got {span!r}"
        )


def axes(points: int, span: float) -> list[Any]:
    """The two --vary axes of the sweep: B and K of the true plant, percentages of nominal."""
    from .sweep import parse_vary

    check_grid(points, span)
    lo, hi = 100.0 * (1.0 / span - 1.0), 100.0 * (span - 1.0)
    spec = f"{lo!r}%:+{hi!r}%:log:{points}"
    return [parse_vary(f"{B_KEY}={spec}"), parse_vary(f"{K_KEY}={spec}")]


#: The study's task on the engine: the sweep's run, judged by :func:`torque_loop_check` too.
def _task() -> Any:
    from .sweep import run_task

    return functools.partial(run_task, check=torque_loop_check)


@dataclass
class Cell:
    """One run of the study, reduced to what the maps show."""

    study: str
    scenario: str
    controller: str
    b_factor: float
    k_factor: float
    status: str
    reason: str
    torque_error_rms: float
    decay_rate: float  #: of the linear loop [1/s]

    @property
    def stable(self) -> bool:
        return self.status == "ok"

    @property
    def kind(self) -> str:
        """What the simulation found: stable, chatters, unsettled (:func:`torque_loop_check`),
        unbounded (the sweep's own test) or failed (a config error or an exception)."""
        if self.status == "ok":
            return "stable"
        if self.status != "unstable":
            return "failed"
        if "chatters" in self.reason:
            return "chatters"
        return "unsettled" if "does not settle" in self.reason else "unbounded"

    @property
    def linear_stable(self) -> bool:
        return self.decay_rate < 0.0

    @property
    def clear(self) -> bool:
        """Away from the boundary: the linear verdict is clear within a run's length."""
        return abs(self.decay_rate) > BOUNDARY_MARGIN


def run_study(
    study: Study,
    points: int,
    span: float,
    results: Path,
    *,
    engine: str = "dask",
    workers: int | None = None,
    cache: str | None = None,
    progress: bool = True,
) -> tuple[list[Cell], float]:
    """Sweep one study (both controllers) into ``results/<config>_<scenario>``; its cells and
    the wall time of the runs made now."""
    from .sweep import sweep

    ax = axes(points, span)
    cfg = load_config(study.config)
    if progress:
        print(f"robustness: {study.key}: {points} x {points} plants", file=sys.stderr)
    res = sweep(
        study.config,
        ax,
        (study.scenario,),
        CONTROLLERS,
        results / study.key,
        duration=study.duration,
        engine=engine,
        workers=workers,
        cache=cache,
        progress=progress,
        task=_task(),
    )
    rates: dict[tuple[str, str, float, float], float] = {}
    cells = []
    for r in res.rows:
        fb = 1.0 + float(r[ax[0].column]) / 100.0
        fk = 1.0 + float(r[ax[1].column]) / 100.0
        key = (r["scenario"], r["controller"], fb, fk)
        if key not in rates:
            rates[key] = decay_rate(cfg, r["controller"], fb, fk, r["scenario"])
        cells.append(
            Cell(
                study.name,
                r["scenario"],
                r["controller"],
                fb,
                fk,
                r["status"],
                r["reason"],
                float(r["torque_error_rms"]),
                rates[key],
            )
        )
    return cells, res.seconds


# --------------------------------------------------------------------------------------------
# maps and the report


def fine_rates(
    config: Config, scenario: str, controller: str, span: float, points: int = FINE_POINTS
) -> np.ndarray:
    """:func:`decay_rate` on a fine log grid, indexed [B level, K level]."""
    f = np.geomspace(1.0 / span, span, points)
    return np.array([[decay_rate(config, controller, fb, fk, scenario) for fk in f] for fb in f])


def plot_map(cells: Sequence[Cell], config: Config, scenario: str, span: float, path: Path) -> Path:
    """Heat maps of RMS torque error over (K, B), MCR beside MNR: unstable runs crossed out,
    the linear loop's stability boundary (decay rate 0) drawn over them, the nominal plant ringed."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.colors import LogNorm

    sub = [c for c in cells if c.scenario == scenario]
    fb = sorted({c.b_factor for c in sub})
    fk = sorted({c.k_factor for c in sub})
    stable_rms = [c.torque_error_rms for c in sub if c.stable and c.torque_error_rms > 0]
    norm = LogNorm(min(stable_rms), max(stable_rms)) if stable_rms else None
    fig, axs = plt.subplots(
        1, len(CONTROLLERS), figsize=(5.2 * len(CONTROLLERS), 5.0), squeeze=False, layout="constrained"
    )
    fine = np.geomspace(1.0 / span, span, FINE_POINTS)
    mesh = None
    for ax, ctl in zip(axs[0], CONTROLLERS, strict=True):
        grid = np.full((len(fb), len(fk)), np.nan)
        for c in sub:
            if c.controller == ctl and c.stable:
                grid[fb.index(c.b_factor), fk.index(c.k_factor)] = c.torque_error_rms
        edges_k = _edges(np.array(fk))
        edges_b = _edges(np.array(fb))
        mesh = ax.pcolormesh(edges_k, edges_b, np.ma.masked_invalid(grid), cmap="viridis", norm=norm)
        for kind, (marker, colour) in MARKERS.items():
            bad = [c for c in sub if c.controller == ctl and c.kind == kind]
            if bad:
                ks, bs = [c.k_factor for c in bad], [c.b_factor for c in bad]
                ax.scatter(ks, bs, marker=marker, c=colour, s=40, label=LABELS[kind])
        rates = fine_rates(config, scenario, ctl, span)
        if np.nanmin(rates) < 0.0 < np.nanmax(rates):
            ax.contour(fine, fine, rates, levels=[0.0], colors="k", linewidths=1.8, linestyles="dashed")
            ax.plot([], [], c="k", lw=1.8, ls="--", label="linear loop: decay rate 0")
        ax.scatter([1.0], [1.0], marker="o", facecolors="none", edgecolors="k", s=80, label="nominal plant")
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_xlabel("true K / nominal K")
        ax.set_ylabel("true B / nominal B")
        ax.set_title(f"{config.name}, {scenario}: {ctl.upper()}")
        ax.set_facecolor("0.85")
    handles: dict[str, Any] = {}
    for ax in axs[0]:
        for h, lab in zip(*ax.get_legend_handles_labels(), strict=True):
            handles.setdefault(lab, h)
    fig.legend(list(handles.values()), list(handles), loc="outside lower center", ncol=3, fontsize=8)
    if mesh is not None and norm is not None:
        fig.colorbar(mesh, ax=list(axs[0]), label="RMS torque error e = tau - tau_d [Nm] (stable runs)")
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


#: How a map marks the runs that are not stable, by :attr:`Cell.kind`.
MARKERS = {
    "unbounded": ("x", "red"),
    "chatters": ("+", "red"),
    "unsettled": ("^", "orange"),
    "failed": ("s", "k"),
}
LABELS = {
    "unbounded": "simulation: unbounded",
    "chatters": "simulation: motor torque chatters",
    "unsettled": "simulation: e does not settle",
    "failed": "run failed",
}


def _edges(levels: np.ndarray) -> np.ndarray:
    """Cell edges of a log-spaced axis (geometric midpoints, ends mirrored)."""
    mids = np.sqrt(levels[1:] * levels[:-1])
    return np.concatenate(([levels[0] ** 2 / mids[0]], mids, [levels[-1] ** 2 / mids[-1]]))


def write_csv(cells: Sequence[Cell], path: Path) -> Path:
    cols = ("study", "scenario", "controller", "b_factor", "k_factor", "status", "torque_error_rms",
            "decay_rate", "reason")  # fmt: skip
    with open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(cols)
        for c in cells:
            w.writerow(
                [
                    c.study,
                    c.scenario,
                    c.controller,
                    f"{c.b_factor:.6g}",
                    f"{c.k_factor:.6g}",
                    c.status,
                    f"{c.torque_error_rms:.6g}",
                    f"{c.decay_rate:.6g}",
                    c.reason,
                ]  # fmt: skip
            )
    return path


def agreement(cells: Sequence[Cell]) -> tuple[int, int, list[Cell]]:
    """(cells away from the boundary, of those where both verdicts agree, the ones that do not)."""
    clear = [c for c in cells if c.clear]
    bad = [c for c in clear if c.stable != c.linear_stable]
    return len(clear), len(clear) - len(bad), bad


def _factor(x: float) -> str:
    return f"{x:.3g}"


def summary(cells: Sequence[Cell], study: str, scenario: str, controller: str) -> dict[str, Any]:
    """Numbers of one map: stable count, nominal RMS, RMS range over the stable runs inside the
    factor box [0.5, 2] in both B and K, and the stable B range at nominal K."""
    sub = [c for c in cells if (c.study, c.scenario, c.controller) == (study, scenario, controller)]
    nominal = [c for c in sub if abs(c.b_factor - 1) < 1e-9 and abs(c.k_factor - 1) < 1e-9]
    box = [c for c in sub if 0.5 - 1e-9 <= c.b_factor <= 2 + 1e-9 and 0.5 - 1e-9 <= c.k_factor <= 2 + 1e-9]
    box_ok = [c.torque_error_rms for c in box if c.stable]
    at_k1 = sorted((c for c in sub if abs(c.k_factor - 1) < 1e-9), key=lambda c: c.b_factor)
    return {
        "cells": len(sub),
        "stable": sum(c.stable for c in sub),
        "nominal_rms": nominal[0].torque_error_rms if nominal else math.nan,
        "box_cells": len(box),
        "box_stable": len(box_ok),
        "box_rms_min": min(box_ok) if box_ok else math.nan,
        "box_rms_max": max(box_ok) if box_ok else math.nan,
        "stable_b_at_nominal_k": [c.b_factor for c in at_k1 if c.stable],
        "unstable_b_at_nominal_k": [c.b_factor for c in at_k1 if not c.stable],
    }


def report(
    cells: Sequence[Cell],
    figures: Sequence[tuple[Study, str]],
    points: int,
    span: float,
    command: str,
    reading: Sequence[str] = (),
    contact_points: int | None = None,
) -> str:
    """``robustness.md``: the grid, the maps, their numbers and what they show."""
    factors = grid_factors(points, span)
    contact = ""
    if contact_points is not None and any(st.scenario == "contact" for st, _ in figures):
        contact = (
            f" The contact scenario, whose runs take seconds each today, on **{contact_points} x "
            f"{contact_points}** levels of the same span (factors "
            f"{', '.join(_factor(f) for f in grid_factors(contact_points, span))})."
        )
    clear, agree, bad = agreement(cells)
    lines = [
        "# Robustness of MCR and MNR to B and K mismatch",
        "",
        f"Generated by `{command}` (`python -m fjgen.studies.robustness`, module "
        "`fjgen.studies.robustness`); every number below comes from these runs.",
        "",
        "The controller is the nominal one generated from each config; only the simulated plant changes: "
        f"`{B_KEY}` and `{K_KEY}` (the true motor inertia B and joint stiffness K) on a grid of "
        f"**{points} x {points} levels, log-spaced from 1/{span:g} to {span:g} times nominal** "
        f"(factors {', '.join(_factor(f) for f in factors)}), for MCR and MNR, through `fjgen sweep` "
        "(one closed-loop run of the generated C per grid point, controller and scenario)."
        f"{contact} {len(cells)} runs in all. Change the grid with `make robustness ROBUSTNESS_POINTS=n "
        "ROBUSTNESS_CONTACT_POINTS=m ROBUSTNESS_SPAN=s`; the sweeps' own tables, plots and summary pages "
        "are in `build/robustness/<config>_<scenario>/` (not committed; a second run resumes there), the "
        "cells of every map in [robustness.csv](robustness.csv).",
        "",
        "The measured torque is the nominal K times the deflection, as on a drive that believes its "
        "stiffness, and the pre-compensation (5) uses the nominal B; the torque error e = tau - tau_d is "
        "that of the true joint torque.",
        "",
        "**Stability, two verdicts.** *Simulation*: a run is unstable when the sweep finds it unbounded "
        f"(the link beyond 10 x max(1, |q_d|)) or its torque error does not settle: the RMS of e over the "
        f"last {100 * TAIL:.0f} % of the run is above {100 * SETTLED:.0f} % of the run's peak |e| and not "
        f"below {100 * DECAYED:.0f} % of the RMS over the window before it. *Linear*: the growth rate "
        "ln(max |eig|) / dt of the slowest mode of the small-signal closed loop of the unconstrained law "
        "(eq. 23, gains of `fjgen.design`) on the mismatched linear plant, with the sensors' filtered "
        "differences, the numerical derivatives and the computation delay of each config (step: with the "
        "outer loop (21); contact: the link on the end stop's spring-damper); no bounds, quantisation "
        "or noise. Its boundary (rate 0) is the dashed line of each map. Where the rate is within "
        f"{BOUNDARY_MARGIN:g} 1/s of zero, a run of about a second cannot tell the two apart; away from "
        f"it, the verdicts agree at **{agree} of {clear}** grid points.",
        "",
    ]
    if bad:
        lines += [
            "Where they disagree (away from the boundary):",
            "",
            "| config | scenario | controller | B / B_nom | K / K_nom | linear rate [1/s] | simulation |",
            "|---|---|---|---|---|---|---|",
        ]
        for c in bad:
            verdict = "stable" if c.stable else c.reason
            lines.append(
                f"| {c.study} | {c.scenario} | {c.controller.upper()} | {_factor(c.b_factor)} | "
                f"{_factor(c.k_factor)} | {c.decay_rate:.3g} | {verdict} |"
            )
        lines.append("")
    lines += [
        "## The maps",
        "",
        "Colour: RMS torque error of the stable runs (log scale, one scale per figure); markers: the "
        "runs the simulation finds unstable (red x: unbounded; red +: the motor torque chatters; orange "
        "triangle: the torque error does not settle); dashed black line: the linear loop's stability "
        f"boundary (decay rate 0, computed on a {FINE_POINTS} x {FINE_POINTS} grid); ringed: the nominal "
        "plant.",
        "",
        "| config | scenario | controller | stable runs | RMS e at nominal [Nm] | stable in B, K within "
        "[0.5, 2] x nominal | RMS e there [Nm] | unstable B / B_nom at nominal K |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for study, _ in figures:
        for ctl in CONTROLLERS:
            s = summary(cells, study.name, study.scenario, ctl)
            unstable_b = ", ".join(_factor(b) for b in s["unstable_b_at_nominal_k"]) or "none"
            lines.append(
                f"| {study.name} | {study.scenario} | {ctl.upper()} | {s['stable']} of {s['cells']} | "
                f"{s['nominal_rms']:.4g} | {s['box_stable']} of {s['box_cells']} | "
                f"{s['box_rms_min']:.3g} to {s['box_rms_max']:.3g} | {unstable_b} |"
            )
    lines.append("")
    for study, fig in figures:
        run = f"{study.duration:g} s runs" if study.duration else "runs of the scenario's default length"
        lines += [f"### {study.name}, {study.scenario} ({run})", "", f"![{study.key}](figures/{fig})", ""]
    if reading:
        lines += ["## What the maps show", "", *reading, ""]
    return "\n".join(lines)


def lower_b_boundary(config: Config, reference: str, scenario: str, span: float) -> float | None:
    """The smallest B / B_nom (at nominal K) down to which the linear loop stays stable, by
    bisection between 1/span and 1; None when it is stable at 1/span or unstable at nominal."""
    lo, hi = 1.0 / span, 1.0
    if (
        decay_rate(config, reference, lo, 1.0, scenario) < 0
        or decay_rate(config, reference, hi, 1.0, scenario) > 0
    ):
        return None
    for _ in range(40):
        mid = math.sqrt(lo * hi)
        if decay_rate(config, reference, mid, 1.0, scenario) > 0:
            lo = mid
        else:
            hi = mid
    return hi


def reading_notes(cells: Sequence[Cell], studies: Sequence[Study], span: float) -> list[str]:
    """The observations of the report, each computed from the cells, so it stays true of them."""
    notes: list[str] = []
    for study in studies:
        sub = [c for c in cells if (c.study, c.scenario) == (study.name, study.scenario)]
        if not sub:
            continue
        cfg = load_config(study.config)
        per = {ctl: [c for c in sub if c.controller == ctl] for ctl in CONTROLLERS}
        n_st = {ctl: sum(c.stable for c in v) for ctl, v in per.items()}
        text = (
            f"- **{study.name}, {study.scenario}.** Stable runs: MCR {n_st['mcr']}, MNR {n_st['mnr']} "
            f"of {len(per['mcr'])}."
        )
        low_b = min(c.b_factor for c in sub)
        if all(not c.stable for c in sub if c.b_factor == low_b):
            bounds = {ctl: lower_b_boundary(cfg, ctl, study.scenario, span) for ctl in CONTROLLERS}
            text += (
                f" At the lightest motor ({_factor(low_b)} x nominal B) every run is unstable, whatever K: "
                "the motor answers the same motor torque with B_nom / B times the acceleration the "
                "controller expects, more loop gain than the discrete loop takes"
            )
            if all(b is not None for b in bounds.values()):
                text += (
                    f" (the linear loop at nominal K is stable down to B = {bounds['mcr']:.3g} x nominal "
                    f"for MCR, {bounds['mnr']:.3g} for MNR)"
                )
            text += "."
        mid = [
            c for c in sub if 0.5 - 1e-9 <= c.b_factor <= 2 + 1e-9 and 0.5 - 1e-9 <= c.k_factor <= 2 + 1e-9
        ]
        if len(mid) > len(CONTROLLERS) and all(c.stable for c in mid):
            spread = {
                ctl: max(c.torque_error_rms for c in mid if c.controller == ctl)
                / min(c.torque_error_rms for c in mid if c.controller == ctl)
                for ctl in CONTROLLERS
            }
            text += (
                " Within half to twice nominal B and K every run is stable; the RMS torque error spans a "
                f"factor {spread['mcr']:.2g} (MCR) and {spread['mnr']:.2g} (MNR) there."
            )
        elif any(not c.stable for c in mid):
            text += (
                f" Within half to twice nominal B and K, {sum(not c.stable for c in mid)} of {len(mid)} runs "
                "are unstable."
            )
        sat = [c for c in sub if c.clear and c.linear_stable and not c.stable]
        held = [c for c in sat if "at a limit" in c.reason and _limit_share(c.reason) >= 50]
        if sat:
            text += (
                f" {len(sat)} runs are unstable where the linear loop is clearly stable"
                + (
                    f"; in {len(held)} of them the motor sits at a torque limit most of the tail: the "
                    "large step saturates the motor and the loop does not recover, which the "
                    "small-signal analysis cannot see"
                    if held
                    else ""
                )
                + "."
            )
        slow = [c for c in sub if not c.clear and c.linear_stable and c.kind == "unsettled"]
        if slow:
            text += (
                f" {len(slow)} runs marked as not settling have a linear decay rate between "
                f"-{BOUNDARY_MARGIN:g} 1/s and 0: a slow mode, too slow "
                "to settle within the run, rather than a divergence."
            )
        pairs = [
            (a, b)
            for a in per["mnr"]
            for b in per["mcr"]
            if (a.b_factor, a.k_factor) == (b.b_factor, b.k_factor) and a.stable and b.stable
        ]
        if pairs:
            better = sum(a.torque_error_rms < b.torque_error_rms for a, b in pairs)
            text += (
                f" MNR has the lower RMS error at {better} of the {len(pairs)} plants where both are stable."
            )
        notes.append(text)
    return notes


def _limit_share(reason: str) -> float:
    """The percentage of the tail at a motor limit that :func:`torque_loop_check` reports."""
    tail = reason.rsplit("motor at a limit", 1)[-1].strip()
    try:
        return float(tail.split("%", 1)[0])
    except ValueError:
        return 0.0


# --------------------------------------------------------------------------------------------
# command line


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(
        prog="python -m fjgen.studies.robustness",
        description="MCR and MNR over B and K mismatch of the paper's configs: maps and docs/robustness.md",
    )
    p.add_argument(
        "--points", type=int, default=DEFAULT_POINTS, help=f"levels per axis, odd (default {DEFAULT_POINTS})"
    )
    p.add_argument(
        "--contact-points",
        type=int,
        default=DEFAULT_CONTACT_POINTS,
        help=f"levels per axis of the contact scenario, odd (default {DEFAULT_CONTACT_POINTS})",
    )
    p.add_argument(
        "--span",
        type=float,
        default=DEFAULT_SPAN,
        help=f"grid from 1/span to span x nominal (default {DEFAULT_SPAN:g})",
    )
    p.add_argument(
        "--out", default=str(ROOT / "docs"), help="where robustness.md, robustness.csv and figures/ go"
    )
    p.add_argument(
        "--results", default=str(ROOT / "build" / "robustness"), help="the sweeps' folders (resumable)"
    )
    configs = ", ".join(dict.fromkeys(s.name for s in STUDIES))
    p.add_argument(
        "--study", default=configs.replace(" ", ""), help=f"comma-separated configs, from {configs}"
    )
    eng = p.add_mutually_exclusive_group()
    eng.add_argument("--serial", action="store_true", help="run in this process, without Dask")
    eng.add_argument(
        "--workers", type=int, metavar="N", help="LocalCluster worker processes (default: cores)"
    )
    p.add_argument("-q", "--quiet", action="store_true")
    args = p.parse_args(argv)
    try:
        check_grid(args.points, args.span)
        try:
            check_grid(args.contact_points, args.span)
        except RobustnessError as exc:
            raise RobustnessError(str(exc).replace("--points", "--contact-points")) from None
        known = {s.name for s in STUDIES}
        names = [n.strip() for n in args.study.split(",")]
        for n in names:
            if n not in known:
                raise RobustnessError(f"--study: {n!r} is not one of {', '.join(known)}")
        if args.workers is not None and args.workers < 1:
            raise RobustnessError(f"--workers: a positive count, got {args.workers}")
        out = Path(args.out)
        cells: list[Cell] = []
        figures: list[tuple[Study, str]] = []
        seconds = 0.0
        started = time.perf_counter()
        for study in STUDIES:
            if study.name not in names:
                continue
            points = args.contact_points if study.scenario == "contact" else args.points
            got, secs = run_study(
                study, points, args.span, Path(args.results),
                engine="serial" if args.serial else "dask", workers=args.workers, progress=not args.quiet,
            )  # fmt: skip
            cells += got
            seconds += secs
            fig = f"robustness_{study.key}.png"
            plot_map(got, load_config(study.config), study.scenario, args.span, out / "figures" / fig)
            figures.append((study, fig))
        grid = (args.points, args.contact_points, args.span)
        command = "make robustness" + (
            "" if grid == (DEFAULT_POINTS, DEFAULT_CONTACT_POINTS, DEFAULT_SPAN)
            else f" ROBUSTNESS_POINTS={args.points} ROBUSTNESS_CONTACT_POINTS={args.contact_points} "
            f"ROBUSTNESS_SPAN={args.span:g}"
        )  # fmt: skip
        write_csv(cells, out / "robustness.csv")
        notes = reading_notes(cells, [f[0] for f in figures], args.span)
        text = report(cells, figures, args.points, args.span, command, notes, args.contact_points)
        (out / "robustness.md").write_text(text)
    except RobustnessError as exc:
        print(f"fjgen: error: {exc}", file=sys.stderr)
        return 2
    if not args.quiet:
        took = time.perf_counter() - started
        print(
            f"robustness: {len(cells)} runs ({seconds:.0f} s of runs made now) in {took:.0f} s; "
            f"wrote {out / 'robustness.md'}",
            file=sys.stderr,
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

"""Figures of closed-loop runs (matplotlib, an optional dependency: pip install fjgen[plot])."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from .closed_loop import Trajectory

LABELS = {
    "mpc": "MPC (as configured)",
    "mcr": "MCR",
    "mnr": "MNR",
    "fbl": "FBL (nominal)",
    "fbl-sat": "FBL (saturated)",
}
SIGNALS = {
    "q": ("link position q [rad]", lambda tr: tr.q[:, 0]),
    "tau": ("joint torque tau [Nm]", lambda tr: tr.tau[:, 0]),
    "tau_m": ("motor torque tau_m [Nm]", lambda tr: tr.tau_m[:, 0]),
    "e": ("torque error e = tau - tau_d [Nm]", lambda tr: tr.e[:, 0]),
}


def _pyplot():
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError as exc:  # pragma: no cover - depends on the environment
        raise RuntimeError("plots need matplotlib: pip install 'fjgen[plot]'") from exc
    return plt


def overlay(
    runs: Sequence[Trajectory],
    signal: str,
    path: str | Path,
    title: str,
    ylim: tuple[float, float] | None = None,
    reference: bool = False,
) -> None:
    """One signal of several controllers over time, as the paper's figures overlay them."""
    plt = _pyplot()
    label, get = SIGNALS[signal]
    fig, ax = plt.subplots(figsize=(6.4, 3.4), dpi=110)
    for tr in runs:
        ax.plot(tr.t, get(tr), label=LABELS.get(tr.controller, tr.controller), linewidth=1.1)
    if reference:
        first = runs[0]
        shared = all(np.array_equal(tr.tau_d[:, 0], first.tau_d[:, 0]) for tr in runs)
        which = "" if shared else f" ({LABELS.get(first.controller, first.controller)} run)"
        ax.plot(first.t, first.tau_d[:, 0], "k--", linewidth=0.9, label=f"tau_d{which}")
    if ylim is not None:
        ax.set_ylim(*ylim)
    ax.set_xlabel("t [s]")
    ax.set_ylabel(label)
    ax.set_title(title, fontsize=10)
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def overview(
    tr: Trajectory,
    path: str | Path,
    baseline: Trajectory | None = None,
    tau_bound: tuple[float, float] | None = None,
) -> None:
    """The four signals of one run (``fjgen simulate --plot``), joint 0, with what they are
    judged against: q_d on q (step scenario), tau_d and the bound of ``mpc.constraints``
    (``tau_bound``) on tau, the motor limits on tau_m, the windows of injected faults shaded, and
    ``baseline`` (the same run without the faults) in grey beside it."""
    plt = _pyplot()
    fig = overview_figure(tr, baseline, tau_bound)
    fig.savefig(path)
    plt.close(fig)


def overview_figure(
    tr: Trajectory, baseline: Trajectory | None = None, tau_bound: tuple[float, float] | None = None
) -> Any:
    """The figure of :func:`overview`, not saved (the caller closes it)."""
    plt = _pyplot()
    fig, axes = plt.subplots(4, 1, figsize=(6.4, 8.0), dpi=110, sharex=True)
    dt = float(tr.t[1] - tr.t[0]) if len(tr.t) > 1 else 0.0
    for ax, (key, (label, get)) in zip(axes, SIGNALS.items(), strict=True):
        if baseline is not None:
            ax.plot(baseline.t, get(baseline), color="0.6", linewidth=1.0, label="without the faults")
        ax.plot(tr.t, get(tr), color="C0", linewidth=1.1, label="with the faults" if baseline else None)
        if key == "q" and tr.scenario == "step":
            ax.axhline(float(tr.q_d[0]), color="k", linestyle="--", linewidth=0.9, label="q_d")
        if key == "tau":
            ax.plot(tr.t, tr.tau_d[:, 0], "k--", linewidth=0.9, label="tau_d")
            if tau_bound is not None:
                for i, b in enumerate(tau_bound):
                    ax.axhline(b, color="C3", linestyle=":", linewidth=1.0,
                               label="mpc.constraints.tau" if i == 0 else None)  # fmt: skip
        if key == "tau_m" and len(tr.tau_m_min) and len(tr.tau_m_max):
            for i, b in enumerate((float(tr.tau_m_min[0]), float(tr.tau_m_max[0]))):
                ax.axhline(b, color="C3", linestyle="-.", linewidth=1.0,
                           label="motor limits" if i == 0 else None)  # fmt: skip
        for i, f in enumerate(tr.faults):
            ax.axvspan(f.start_tick * dt, f.end_tick * dt, color="C1", alpha=0.18, linewidth=0,
                       label="fault" if i == 0 else None)  # fmt: skip
        ax.set_ylabel(label, fontsize=8)
        ax.grid(True, alpha=0.3)
        if ax.get_legend_handles_labels()[0]:
            ax.legend(fontsize=7, loc="best")
    axes[-1].set_xlabel("t [s]")
    faults = f", {len(tr.faults)} fault{'s' if len(tr.faults) != 1 else ''}" if tr.faults else ""
    axes[0].set_title(f"{LABELS.get(tr.controller, tr.controller)}, {tr.scenario}{faults}", fontsize=10)
    fig.tight_layout()
    return fig

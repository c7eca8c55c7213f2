"""Figures of closed-loop runs (matplotlib, an optional dependency: pip install fjgen[plot])."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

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


def overview(tr: Trajectory, path: str | Path) -> None:
    """The four signals of one run (``fjgen simulate --plot``)."""
    plt = _pyplot()
    fig, axes = plt.subplots(4, 1, figsize=(6.4, 7.5), dpi=110, sharex=True)
    for ax, (key, (label, get)) in zip(axes, SIGNALS.items(), strict=True):
        ax.plot(tr.t, get(tr), linewidth=1.1)
        if key == "tau":
            ax.plot(tr.t, tr.tau_d[:, 0], "k--", linewidth=0.9, label="tau_d")
            ax.legend(fontsize=8)
        ax.set_ylabel(label, fontsize=8)
        ax.grid(True, alpha=0.3)
    axes[-1].set_xlabel("t [s]")
    axes[0].set_title(f"{LABELS.get(tr.controller, tr.controller)}, {tr.scenario}", fontsize=10)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)

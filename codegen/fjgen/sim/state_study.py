"""State bounds in closed loop (paper eq. 14, SPEC section 11): the testbed's contact with a
gearbox rating as a joint-torque bound, and its step with a torque-rate bound, each beside the
box-only MNR and saturated FBL. Writes figures and a section of docs/paper-reproduction.md.
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np

from ..config import Config, StateConstraints
from .closed_loop import Trajectory, simulate
from .plots import overlay

#: The gearbox rating of the contact study [Nm] (the contact reference peaks at 130 Nm).
GEARBOX_RATING = 80.0
#: The torque-rate bound of the step study [Nm/s]; the box-only MNR step peaks near 500 Nm/s.
RATE_BOUND = 300.0


def bounded(config: Config, tau: tuple[float, float] | None, tau_dot: tuple[float, float] | None) -> Config:
    """``config`` with the state bounds on every prediction step of every joint (weight auto)."""
    joints = []
    for j in config.joints:
        sc = StateConstraints(tau=tau, tau_dot=tau_dot, steps=tuple(range(1, j.mpc.horizon + 1)), weight=None)
        joints.append(replace(j, mpc=replace(j.mpc, constraints=sc)))
    return replace(config, name=f"{config.name}_bounded", joints=tuple(joints))


def _rate(tr: Trajectory) -> np.ndarray:
    """Joint-torque rate of the true plant by differences of the recorded torque [Nm/s]."""
    return np.diff(tr.tau[:, 0]) / np.diff(tr.t)


def run(config: Config, workdir: Path) -> dict[str, dict[str, Trajectory]]:
    """The six runs: contact and step, each box-only MNR, bounded MNR and saturated FBL."""
    contact_cfg = bounded(config, (-GEARBOX_RATING, GEARBOX_RATING), None)
    step_cfg = bounded(config, None, (-RATE_BOUND, RATE_BOUND))
    out: dict[str, dict[str, Trajectory]] = {}
    for scenario, cfg, label in (
        ("contact", contact_cfg, f"mnr, joint torque within {GEARBOX_RATING:g} Nm"),
        ("step", step_cfg, f"mnr, torque rate within {RATE_BOUND:g} Nm/s"),
    ):
        out[scenario] = {
            "mnr": simulate(config, scenario, "mnr", workdir=workdir / f"{scenario}-box"),
            "bounded": replace(
                simulate(cfg, scenario, "mnr", workdir=workdir / f"{scenario}-bounded"), controller=label
            ),
            "fbl-sat": simulate(config, scenario, "fbl-sat", workdir=workdir),
        }
    return out


def section(runs: dict[str, dict[str, Trajectory]], figures: Path) -> list[str]:
    """Figures into ``figures`` and the markdown lines of the section (tables of 3+ columns, so
    :func:`fjgen.sim.paper.read_numbers` does not read them)."""
    contact, step = runs["contact"], runs["step"]
    order_c = [contact[k] for k in ("fbl-sat", "mnr", "bounded")]
    order_s = [step[k] for k in ("fbl-sat", "mnr", "bounded")]
    overlay(
        order_c,
        "tau",
        figures / "state_contact_torque.png",
        f"Contact with a {GEARBOX_RATING:g} Nm gearbox bound: joint torque",
        reference=True,
    )
    overlay(
        order_c,
        "tau_m",
        figures / "state_contact_motor_torque.png",
        "Contact with the gearbox bound: motor torque",
    )
    overlay(order_c, "e", figures / "state_contact_error.png", "Contact with the gearbox bound: torque error")
    overlay(
        order_s,
        "tau",
        figures / "state_step_torque.png",
        f"Step with a {RATE_BOUND:g} Nm/s torque-rate bound: joint torque",
        reference=True,
    )
    overlay(
        order_s, "tau_m", figures / "state_step_motor_torque.png", "Step with the rate bound: motor torque"
    )

    def row_c(key: str, tr: Trajectory) -> str:
        st = tr.status[:, 0].astype(int)
        rms = float(np.sqrt(np.mean(tr.e[:, 0] ** 2)))
        return (
            f"| {tr.controller} | {np.max(np.abs(tr.tau[:, 0])):.2f} | {np.max(np.abs(tr.tau_m[:, 0])):.1f} "
            f"| {rms:.2f} | {int(np.sum(st == 5))} | {int(tr.iterations.max())} |"
        )

    def row_s(key: str, tr: Trajectory) -> str:
        st = tr.status[:, 0].astype(int)
        return (
            f"| {tr.controller} | {np.max(np.abs(_rate(tr))):.1f} | {np.max(np.abs(tr.tau[:, 0])):.2f} "
            f"| {np.max(np.abs(tr.tau_m[:, 0])):.1f} | {int(np.sum(st == 5))} | {int(tr.iterations.max())} |"
        )

    lines = [
        "",
        "## State bounds (paper eq. 14): a gearbox rating and a torque-rate bound",
        "",
        "The paper's problem (13)-(14) also bounds the predicted states; `mpc.constraints` adds them "
        "(SPEC section 11: hard whenever the motor limits allow it, otherwise relaxed by one shared slack, "
        "status 5 `STATE_BOUND_RELAXED`). Testbed config, MNR on every step of the horizon, solved by the "
        "active set in float; this section is written by `fjgen.sim.state_study`.",
        "",
        f"**Contact** (reference peaking at {max(contact['mnr'].tau_d[:, 0]):.0f} Nm) with "
        f"|tau| <= {GEARBOX_RATING:g} Nm on the predicted joint torque:",
        "",
        "| controller | largest joint torque [Nm] | largest motor torque [Nm] | RMS error [Nm] "
        "| ticks relaxed | most changes |",
        "|---|---|---|---|---|---|",
        *(row_c(k, contact[k]) for k in ("fbl-sat", "mnr", "bounded")),
        "",
        "![contact torque](figures/state_contact_torque.png) "
        "![contact motor torque](figures/state_contact_motor_torque.png) "
        "![contact error](figures/state_contact_error.png)",
        "",
        f"The bounded MNR holds the joint torque at the rating while the reference exceeds it, and tracks "
        f"the reference again once it falls below; the box-only MNR and saturated FBL pass the rating by the "
        f"margins in the table. The residual above {GEARBOX_RATING:g} Nm is the plant's own: the bound holds "
        f"on the model's prediction, and the end stop's stiffness is not in the torque model.",
        "",
        f"**Step** (q_d = 0.25 rad) with |tau'| <= {RATE_BOUND:g} Nm/s on the predicted torque rate:",
        "",
        "| controller | largest torque rate [Nm/s] | largest joint torque [Nm] | largest motor torque [Nm] "
        "| ticks relaxed | most changes |",
        "|---|---|---|---|---|---|",
        *(row_s(k, step[k]) for k in ("fbl-sat", "mnr", "bounded")),
        "",
        "![step torque](figures/state_step_torque.png) "
        "![step motor torque](figures/state_step_motor_torque.png)",
        "",
        "Torque rates are differences of the simulated joint torque over one control period.",
    ]
    return lines

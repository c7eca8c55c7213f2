"""State bounds in closed loop (paper eq. 14, SPEC section 11): the testbed's contact with a
gearbox rating as a joint-torque bound, and its step with a torque-rate bound, each beside the
box-only MNR and saturated FBL. Writes figures and a section of docs/paper-reproduction.md.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import replace
from pathlib import Path

import numpy as np

from ..config import Config, StateConstraints
from ..sim.closed_loop import Trajectory, simulate
from ..sim.plots import overlay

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


def explicit_bounded(config: Config, tau: tuple[float, float]) -> Config:
    """``config`` with the torque bound on the first prediction step only, five moves and the
    explicit law (examples/testbed_gearbox_explicit.yaml): the variant whose partition fits."""
    joints = []
    for j in config.joints:
        sc = StateConstraints(tau=tau, tau_dot=None, steps=(1,), weight=None)
        blocking = (j.mpc.horizon // EXPLICIT_MOVES,) * EXPLICIT_MOVES
        joints.append(replace(j, mpc=replace(j.mpc, blocking=blocking, constraints=sc)))
    return replace(
        config,
        name=f"{config.name}_bounded_explicit",
        joints=tuple(joints),
        solver=replace(config.solver, method="explicit", iterations=None),
    )


#: Moves of the explicit variant of the contact study.
EXPLICIT_MOVES = 5


def _rate(tr: Trajectory) -> np.ndarray:
    """Joint-torque rate of the true plant by differences of the recorded torque [Nm/s]."""
    return np.diff(tr.tau[:, 0]) / np.diff(tr.t)


def run(config: Config, workdir: Path) -> dict[str, dict[str, Trajectory]]:
    """The seven runs: contact and step, each box-only MNR, bounded MNR and saturated FBL; and
    the contact with the explicit law bounded on its first step."""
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
    xcfg = explicit_bounded(config, (-GEARBOX_RATING, GEARBOX_RATING))
    out["contact"]["explicit"] = replace(
        simulate(xcfg, "contact", "mnr", workdir=workdir / "contact-explicit"),
        controller=f"mnr, explicit law, step 1 within {GEARBOX_RATING:g} Nm",
    )
    return out


CONTROLLERS = ("fbl-sat", "mnr", "bounded")
#: The contact study's controllers: the explicit law's too.
CONTACT_CONTROLLERS = (*CONTROLLERS, "explicit")


def measure(runs: dict[str, dict[str, Trajectory]]) -> dict[str, float]:
    """The study's numbers (``s7.<scenario>.<controller>.<metric>``) for the report."""
    out: dict[str, float] = {
        "s7.gearbox_rating": GEARBOX_RATING,
        "s7.rate_bound": RATE_BOUND,
        "s7.contact.tau_d_peak": float(np.max(runs["contact"]["mnr"].tau_d[:, 0])),
    }
    for scenario, by in runs.items():
        for key, tr in by.items():
            st = tr.status[:, 0].astype(int)
            pre = f"s7.{scenario}.{key}"
            out[f"{pre}.tau_peak"] = float(np.max(np.abs(tr.tau[:, 0])))
            out[f"{pre}.tau_dot_peak"] = float(np.max(np.abs(_rate(tr))))
            out[f"{pre}.tau_m_peak"] = float(np.max(np.abs(tr.tau_m[:, 0])))
            out[f"{pre}.error_rms"] = float(np.sqrt(np.mean(tr.e[:, 0] ** 2)))
            out[f"{pre}.ticks_relaxed"] = float(np.sum(st == 5))
            out[f"{pre}.most_changes"] = float(tr.iterations.max())
    return out


def figures(runs: dict[str, dict[str, Trajectory]], figs: Path) -> None:
    """The study's figures into ``figs``."""
    order_c = [runs["contact"][k] for k in CONTACT_CONTROLLERS]
    order_s = [runs["step"][k] for k in CONTROLLERS]
    rating, rate = GEARBOX_RATING, RATE_BOUND
    overlay(
        order_c,
        "tau",
        figs / "state_contact_torque.png",
        f"Contact with a {rating:g} Nm gearbox bound: joint torque",
        reference=True,
    )
    overlay(order_c, "tau_m", figs / "state_contact_motor_torque.png", "Contact with the bound: motor torque")
    overlay(order_c, "e", figs / "state_contact_error.png", "Contact with the bound: torque error")
    overlay(
        order_s,
        "tau",
        figs / "state_step_torque.png",
        f"Step with a {rate:g} Nm/s torque-rate bound: joint torque",
        reference=True,
    )
    overlay(order_s, "tau_m", figs / "state_step_motor_torque.png", "Step with the rate bound: motor torque")


def section(n: Mapping[str, float], fmt: Callable[[float], str]) -> list[str]:
    """The markdown of the section, from the numbers alone (tables of six columns, so
    :func:`fjgen.studies.paper.read_numbers` does not read them)."""
    rating, rate = n["s7.gearbox_rating"], n["s7.rate_bound"]
    label = {
        "fbl-sat": "saturated FBL",
        "mnr": "MNR, input box only",
        "bounded": "MNR with the state bound",
        "explicit": f"MNR, explicit law, bound on step 1, M = {EXPLICIT_MOVES}",
    }

    def row(scenario: str, key: str, metrics: tuple[str, ...]) -> str:
        pre = f"s7.{scenario}.{key}"
        vals = " | ".join(fmt(n[f"{pre}.{c}"]) for c in metrics)
        return (
            f"| {label[key]} | {vals} | {int(n[f'{pre}.ticks_relaxed'])} | {int(n[f'{pre}.most_changes'])} |"
        )

    contact = ("tau_peak", "tau_m_peak", "error_rms")
    step = ("tau_dot_peak", "tau_peak", "tau_m_peak", "error_rms")
    return [
        "## State bounds (paper eq. 14): a gearbox rating and a torque-rate bound",
        "",
        "The paper's problem (13)-(14) also bounds the predicted states; `mpc.constraints` adds them "
        "(SPEC section 11: hard whenever the motor limits allow it, otherwise relaxed by one shared "
        "slack, status 5 `STATE_BOUND_RELAXED`). Testbed config, MNR, the bound on every step of the "
        "horizon, solved by the active set in float (`fjgen.studies.state_study`).",
        "",
        f"**Contact** (reference peaking at {fmt(n['s7.contact.tau_d_peak'])} Nm) with the predicted "
        f"joint torque bounded to {fmt(rating)} Nm:",
        "",
        "| controller | largest joint torque [Nm] | largest motor torque [Nm] | RMS error [Nm] "
        "| ticks relaxed | most changes |",
        "|---|---|---|---|---|---|",
        *(row("contact", k, contact) for k in CONTACT_CONTROLLERS),
        "",
        "![contact torque](figures/state_contact_torque.png) "
        "![contact motor torque](figures/state_contact_motor_torque.png) "
        "![contact error](figures/state_contact_error.png)",
        "",
        f"With the bound, MNR holds the joint torque at the rating while the reference exceeds it, "
        f"and tracks the reference again once it falls below; the box-only MNR and saturated FBL pass "
        f"the rating by the margins in the table. What is left above {fmt(rating)} Nm is the plant's "
        "own: the bound holds on the model's prediction. The explicit law (last row; "
        "`examples/testbed_gearbox_explicit.yaml`, the partition of the same soft problem with the "
        f"bound on the first prediction step and {EXPLICIT_MOVES} moves, which fits a drive's flash) "
        "needs no iteration (most changes 0): the tree finds the region, and its law gives the move.",
        "",
        f"**Step** (q_d = 0.25 rad) with the predicted torque rate bounded to {fmt(rate)} Nm/s:",
        "",
        "| controller | largest torque rate [Nm/s] | largest joint torque [Nm] | largest motor torque [Nm] "
        "| RMS error [Nm] | ticks relaxed | most changes |",
        "|---|---|---|---|---|---|---|",
        *(row("step", k, step) for k in CONTROLLERS),
        "",
        "![step torque](figures/state_step_torque.png) "
        "![step motor torque](figures/state_step_motor_torque.png)",
        "",
        "Torque rates are differences of the simulated joint torque over one control period.",
        "",
    ]

"""Reproduce the paper's simulation study (section 4) and testbed experiments (section 5).

    python -m fjgen.studies.paper [--out docs]

Runs every scenario with every controller the paper compares, writes the figures that
correspond to the paper's Figs. 2-4, 6-8 and 9-10 into ``<out>/figures/`` and the report
``<out>/paper-reproduction.md``: each number or claim of the paper beside what these runs
measure, the criterion that decides whether they agree, and the verdict that criterion gives.

The report is made in two steps: :func:`measure` reduces the runs to named numbers, and
:func:`claims` turns those numbers (and nothing else) into the rows of the claims table, each
verdict computed from its criterion. The report lists the numbers too, so the table can be
checked against them (``tests/test_paper.py``).
"""

from __future__ import annotations

import argparse
import math
import tempfile
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..config import Config
from ..sim.closed_loop import Trajectory, simulate
from ..sim.metrics import metrics
from ..sim.plots import overlay
from ..tune import load_config
from . import offset_study, state_study

ROOT = Path(__file__).resolve().parents[3]

#: Paper's values (sections 4 and 5).
PAPER_FBL_FIRST = 1.333e5  #: nominal FBL, initial motor torque [Nm]
PAPER_FBL_MIN = -3.915e4  #: nominal FBL, then down to [Nm]
PAPER_FBL_SECOND = 391.5  #: nominal FBL, second peak [Nm]
PAPER_MCR_E_OVERSHOOT = -92.8  #: MCR torque-error overshoot, simulated step [Nm]
PAPER_TAU_AT_SAT = 55.0  #: joint torque at which the motors saturate in contact [Nm]

#: Criteria. "No overshoot" allows this fraction of the step (of q) or of the motor-torque limit (of e).
NO_OVERSHOOT = 0.005
#: A link that ends further than this fraction of the step from q_d (in the tail) has not settled.
STABLE_BAND = 0.10
#: The tail of a run the stability criterion reads: this fraction of its duration.
TAIL = 0.2
#: "Almost identical" link positions: within this fraction of the step.
ALMOST_IDENTICAL = 0.05
#: Values given to four digits by the paper: agree within this relative tolerance.
REL_TIGHT = 1e-3
#: A value of the same order: same sign, within this factor.
SAME_ORDER = 2.0
#: Magnitudes that agree: within this relative tolerance.
REL_MAGNITUDE = 0.10
#: A "significant" torque-error overshoot: at least this fraction of the peak torque error.
SIGNIFICANT = 0.10
#: "Start at the full motor torque": at the limit within this time [s] (3 ticks at 3 kHz).
START_WITHIN = 1e-3
#: "Far less noisy": below this fraction.
FAR_LESS = 0.5

Numbers = Mapping[str, float]


@dataclass(frozen=True)
class Claim:
    """One row of the claims table; ``holds`` is the criterion evaluated on the numbers."""

    key: str
    section: str
    claim: str
    paper: str
    measured: str
    criterion: str
    holds: bool
    yes: str = "agrees"
    no: str = "differs"
    note: str = ""

    @property
    def word(self) -> str:
        return self.yes if self.holds else self.no

    @property
    def verdict(self) -> str:
        return f"{self.word}: {self.note}" if self.note else self.word


def _fmt(v: float) -> str:
    return f"{v:.4g}"


def _pct(v: float) -> str:
    return f"{100 * v:+.3g} %"


def _share(v: float) -> str:
    """A fraction as a percentage, e.g. 0.005 -> '0.5 %'."""
    return f"{100 * v:.3g} %"


def _rel(measured: float, paper: float) -> float:
    return measured / paper - 1.0


def _same_order(measured: float, paper: float) -> bool:
    return measured * paper > 0 and 1.0 / SAME_ORDER <= measured / paper <= SAME_ORDER


def claims(n: Numbers) -> list[Claim]:
    """The rows of the claims table, a pure function of the numbers :func:`measure` returns."""
    out: list[Claim] = []
    s4_step, s5_step = n["s4.q_d"], n["s5.q_d"]

    # --- section 4: simulation study ---------------------------------------------------------
    x = n["s4.fbl.tau_m_first"]
    out.append(
        Claim(
            "fbl_first",
            "4",
            "Nominal FBL: initial motor torque",
            "1.333e5 Nm",
            f"{_fmt(x)} Nm ({_pct(_rel(x, PAPER_FBL_FIRST))})",
            f"within {_share(REL_TIGHT)} of the paper's value",
            abs(_rel(x, PAPER_FBL_FIRST)) <= REL_TIGHT,
        )
    )
    reason = (
        "the value depends on how tau_d'' is formed in the first milliseconds (here from the model at "
        "1 kHz, q''' = tau'/m) and on the integration step, which the paper does not state"
    )
    for key, label, paper_text, paper_v in (
        ("fbl_min", "Nominal FBL: then down to", "-3.915e4 Nm", PAPER_FBL_MIN),
        ("fbl_second", "Nominal FBL: second peak", "391.5 Nm", PAPER_FBL_SECOND),
    ):
        x = n["s4.fbl.tau_m_min" if key == "fbl_min" else "s4.fbl.second_peak"]
        ok = _same_order(x, paper_v)
        out.append(
            Claim(
                key,
                "4",
                label,
                paper_text,
                f"{_fmt(x)} Nm ({_pct(_rel(x, paper_v))})",
                f"same sign and within a factor of {SAME_ORDER:g} of the paper's value",
                ok,
                yes="same order",
                note=(reason if key == "fbl_min" else "same reason as the row above") if ok else "",
            )
        )
    dev = n["s4.fbl-sat.tail_dev"]
    ok = dev >= STABLE_BAND * s4_step
    out.append(
        Claim(
            "fbl_sat_unstable",
            "4",
            "Saturated FBL loses stability",
            "unstable (Fig. 3)",
            f"link at {_fmt(n['s4.fbl-sat.final_q'])} rad after {_fmt(n['s4.duration'])} s; max |q - q_d| "
            f"over the last {_share(TAIL)} of the run {_fmt(dev)} rad; peak torque error "
            f"{_fmt(n['s4.fbl-sat.torque_error_peak'])} Nm",
            f"max |q - q_d| over the last {_share(TAIL)} of the run >= {_share(STABLE_BAND)} of the step",
            ok,
            note="the clipped law winds up and the link runs away from q_d" if ok else "",
        )
    )
    d_mcr, d_mnr = n["s4.mcr.tail_dev"], n["s4.mnr.tail_dev"]
    out.append(
        Claim(
            "mpc_stable",
            "4",
            "MCR and MNR stay stable under saturation",
            "stable",
            f"max |q - q_d| over the last {_share(TAIL)}: MCR {_fmt(d_mcr)}, MNR {_fmt(d_mnr)} rad; final q: "
            f"MCR {_fmt(n['s4.mcr.final_q'])}, MNR {_fmt(n['s4.mnr.final_q'])} rad",
            f"max |q - q_d| over the last {_share(TAIL)} of the run < {_share(STABLE_BAND)} of the step, "
            "for both",
            max(d_mcr, d_mnr) < STABLE_BAND * s4_step,
            note="still settling; the compliance law's static error is zero"
            if max(d_mcr, d_mnr) < STABLE_BAND * s4_step
            else "",
        )
    )
    t_mcr, t_mnr = n["s4.mcr.t_unsat"], n["s4.mnr.t_unsat"]
    out.append(
        Claim(
            "mnr_leaves_first",
            "4",
            "Both MPCs start at the torque limit; MNR leaves it earlier",
            "qualitative",
            f"MCR leaves saturation at {_fmt(t_mcr)} s, MNR at {_fmt(t_mnr)} s",
            "both saturated from the start (leave it at t > 0), and t_MNR < t_MCR",
            t_mcr > 0 and t_mnr > 0 and t_mnr < t_mcr,
        )
    )
    x = n["s4.mcr.torque_error_overshoot"]
    rel = abs(x) / abs(PAPER_MCR_E_OVERSHOOT) - 1.0
    ok = abs(rel) <= REL_MAGNITUDE and x * PAPER_MCR_E_OVERSHOOT < 0
    out.append(
        Claim(
            "mcr_e_overshoot",
            "4",
            "MCR torque-error overshoot",
            "-92.8 Nm",
            f"{_fmt(x)} Nm (magnitude {_pct(rel)})",
            f"magnitude within {_share(REL_MAGNITUDE)} of the paper's, sign opposite: SPEC section 9 fixes "
            "e = tau - tau_d, while the paper's figure plots the error the other way round",
            ok,
        )
    )
    x, limit = n["s4.mnr.torque_error_overshoot"], n["s4.tau_m_limit"]
    ok = abs(x) <= NO_OVERSHOOT * limit
    out.append(
        Claim(
            "mnr_no_e_overshoot",
            "4",
            "MNR torque error converges without overshoot",
            "no overshoot",
            f"{_fmt(x)} Nm (MCR: {_fmt(n['s4.mcr.torque_error_overshoot'])} Nm)",
            f"|torque-error overshoot| <= {_share(NO_OVERSHOOT)} of the motor-torque limit "
            f"({_fmt(NO_OVERSHOOT * limit)} Nm)",
            ok,
            note=f"within the tolerance, not zero ({_fmt(x)} Nm)" if ok and x != 0 else "",
        )
    )
    x = n["s4.mcr_vs_fbl"]
    out.append(
        Claim(
            "mcr_like_fbl",
            "4",
            "After 0.2 s MCR and nominal link positions almost identical",
            "qualitative",
            f"max |q_MCR - q_FBL| = {_fmt(x)} rad for t > 0.2 s ({_share(x / s4_step)} of the step)",
            f"max |q_MCR - q_FBL| for t > 0.2 s < {_share(ALMOST_IDENTICAL)} of the step",
            x < ALMOST_IDENTICAL * s4_step,
        )
    )

    # --- section 5.2: testbed step -----------------------------------------------------------
    o_mnr, o_fbl, o_mcr = (n[f"s5.{c}.overshoot_q_percent"] / 100.0 for c in ("mnr", "fbl-sat", "mcr"))
    ok = max(o_mnr, o_fbl) <= NO_OVERSHOOT
    strict = [(name, o) for name, o in (("MNR", o_mnr), ("FBL", o_fbl)) if o > 0]
    out.append(
        Claim(
            "no_q_overshoot",
            "5.2",
            "MNR and saturated FBL reach q_d critically damped, without overshoot",
            "no overshoot",
            f"overshoot of q: MNR {_pct(o_mnr)}, FBL {_pct(o_fbl)} of the step",
            f"overshoot of q <= {_share(NO_OVERSHOOT)} of the step, for both (damping is not checked)",
            ok,
            note=(
                "within the tolerance, not zero: "
                + " and ".join(
                    f"{name} exceeds q_d by {_share(o)} of the step ({_fmt(o * s5_step * 1e3)} mrad)"
                    for name, o in strict
                )
                if ok and strict
                else ""
            ),
        )
    )
    r_mcr, r_mnr = n["s5.mcr.rise_time"], n["s5.mnr.rise_time"]
    out.append(
        Claim(
            "mcr_faster",
            "5.2",
            "MCR: faster link response",
            "qualitative",
            f"rise time MCR {_fmt(r_mcr)} s, MNR {_fmt(r_mnr)} s",
            "rise time (10-90 %) of MCR < MNR's",
            r_mcr < r_mnr,
        )
    )
    ok = o_mcr > NO_OVERSHOOT
    out.append(
        Claim(
            "mcr_q_overshoot",
            "5.2",
            "MCR: link response with overshoot and oscillation",
            "qualitative",
            f"overshoot of q: MCR {_pct(o_mcr)} of the step",
            f"overshoot of q > {_share(NO_OVERSHOOT)} of the step (oscillation is not checked)",
            ok,
            note=""
            if ok
            else "the simulated joint has no friction, cable elasticity or link damping beyond the model, "
            "and the outer loop is exactly critically damped",
        )
    )
    p_mcr, p_mnr = n["s5.mcr.torque_error_peak"], n["s5.mnr.torque_error_peak"]
    rms_mcr, rms_mnr = n["s5.mcr.torque_error_rms"], n["s5.mnr.torque_error_rms"]
    ok = p_mcr < p_mnr
    if ok:
        note = ""
    elif p_mcr == p_mnr:
        initial = p_mcr == n["s5.mcr.e_initial"] == n["s5.mnr.e_initial"]
        note = (
            "the peaks are equal"
            + (" (both the initial error |e(0)|)" if initial else "")
            + "; MCR's RMS error is "
            + ("the larger" if rms_mcr > rms_mnr else "the smaller")
        )
    else:
        note = "MCR's peak is the larger; its RMS error is " + (
            "the larger" if rms_mcr > rms_mnr else "the smaller"
        )
    out.append(
        Claim(
            "mcr_smaller_peak_e",
            "5.2",
            "MCR: smaller maximal torque error",
            "qualitative",
            f"peak |e|: MCR {_fmt(p_mcr)}, MNR {_fmt(p_mnr)} Nm; RMS e: MCR {_fmt(rms_mcr)}, "
            f"MNR {_fmt(rms_mnr)} Nm",
            "peak |e| of MCR < MNR's",
            ok,
            note=note,
        )
    )
    x, xm = n["s5.mcr.torque_error_overshoot"], n["s5.mnr.torque_error_overshoot"]
    out.append(
        Claim(
            "mcr_e_overshoot_significant",
            "5.2",
            "MCR: but a significant torque-error overshoot",
            "qualitative",
            f"torque-error overshoot MCR {_fmt(x)} Nm ({_share(abs(x) / p_mcr)} of its peak |e|), "
            f"MNR {_fmt(xm)} Nm",
            f"|overshoot| of MCR >= {_share(SIGNIFICANT)} of its peak |e|, and > MNR's",
            abs(x) >= SIGNIFICANT * p_mcr and abs(x) > abs(xm),
        )
    )
    starts = {c: n[f"s5.{c}.t_first_limit"] for c in ("fbl-sat", "mcr", "mnr")}
    out.append(
        Claim(
            "start_at_limit",
            "5.2",
            "All controllers start at the full motor torque",
            "qualitative",
            "tau_m first at the limit: "
            + ", ".join(f"{c} {_fmt(v * 1e3)} ms" for c, v in starts.items())
            + f"; time in saturation: FBL {_fmt(n['s5.fbl-sat.time_in_saturation'] * 1e3)} ms, MCR "
            f"{_fmt(n['s5.mcr.time_in_saturation'] * 1e3)} ms, MNR "
            f"{_fmt(n['s5.mnr.time_in_saturation'] * 1e3)} ms",
            f"tau_m at its limit within the first {_fmt(START_WITHIN * 1e3)} ms, for every controller "
            "(one tick of it is the computation delay)",
            all(v <= START_WITHIN for v in starts.values()),
        )
    )
    nf, nn, nc = (n[f"s5.{c}.tau_m_noise_rms"] for c in ("fbl-sat", "mnr", "mcr"))
    out.append(
        Claim(
            "noise_ranking",
            "5.2",
            "Motor-torque noise ranks FBL > MNR > MCR",
            "ranking",
            f"RMS of high-passed tau_m: FBL {_fmt(nf)}, MNR {_fmt(nn)}, MCR {_fmt(nc)} Nm",
            "RMS noise FBL > MNR > MCR",
            nf > nn > nc,
        )
    )

    # --- section 5.3: contact ----------------------------------------------------------------
    at_sat = {c: n[f"s6.{c}.tau_at_sat"] for c in ("fbl-sat", "mcr", "mnr")}
    ok = all(abs(_rel(v, PAPER_TAU_AT_SAT)) <= REL_MAGNITUDE for v in at_sat.values())
    out.append(
        Claim(
            "sat_at_55",
            "5.3",
            "Motors saturate at 100 Nm when the joint torque reaches about 55 Nm",
            "55 Nm",
            "joint torque at first saturation: " + ", ".join(f"{k} {_fmt(v)} Nm" for k, v in at_sat.items()),
            f"within {_share(REL_MAGNITUDE)} of 55 Nm, for every controller",
            ok,
            note=""
            if ok
            else "here nothing but the spring loads the motor while the link rests on the stop (theta'' is "
            "small and no motor friction is modelled), so the motor saturates only as the joint torque nears "
            "the motor-torque limit. Saturating at 55 Nm on the testbed means about 45 Nm of motor-side "
            "losses there (gear friction); the paper does not quantify them, so the model leaves them out",
        )
    )
    rms = {c: n[f"s6.{c}.rms_after"] for c in ("fbl-sat", "mcr", "mnr")}
    out.append(
        Claim(
            "after_sat_ranking",
            "5.3",
            "Right after saturation: FBL lowest error, MCR slight overshoot, MNR largest error",
            "ranking",
            f"RMS torque error from the end of saturation ({_fmt(n['s6.after0'])} s) to the release: "
            + ", ".join(f"{k} {_fmt(v)} Nm" for k, v in rms.items()),
            "RMS error FBL < MCR < MNR (MCR's overshoot is not checked)",
            rms["fbl-sat"] < rms["mcr"] < rms["mnr"],
        )
    )
    nc6, ns5 = n["s6.fbl-sat.tau_m_noise_rms"], n["s5.fbl-sat.tau_m_noise_rms"]
    ok = nc6 < FAR_LESS * ns5
    out.append(
        Claim(
            "contact_noise",
            "5.3",
            "In contact FBL's motor torque is far less noisy than in free motion",
            "qualitative",
            f"noise FBL: contact {_fmt(nc6)} Nm vs step {_fmt(ns5)} Nm",
            f"noise in contact < {_share(FAR_LESS)} of that in the step",
            ok,
            note="the contact reference is analytic, so tau_d'' carries no sensor noise" if ok else "",
        )
    )
    return out


# --- measuring ---------------------------------------------------------------------------------
RUNS = {
    "s4": ("step", ("fbl", "fbl-sat", "mcr", "mnr")),
    "s5": ("step", ("fbl-sat", "mcr", "mnr")),
    "s6": ("contact", ("fbl-sat", "mcr", "mnr")),
}
METRIC_COLUMNS = (
    ("rise_time", "rise time s"),
    ("overshoot_q_percent", "overshoot q %"),
    ("settling_time", "settling s"),
    ("torque_error_overshoot", "torque-error overshoot Nm"),
    ("torque_error_peak", "peak abs e Nm"),
    ("torque_error_rms", "RMS e Nm"),
    ("time_in_saturation", "time saturated s"),
    ("tau_m_noise_rms", "tau_m noise Nm"),
)


def _first_unsaturated(tr: Trajectory) -> float:
    """Time at which tau_m first leaves the saturation it starts in [s] (0: never saturated)."""
    tau_m = tr.tau_m[:, 0]
    hi, lo = tr.tau_m_max[0], tr.tau_m_min[0]
    sat = (tau_m >= hi - 1e-6) | (tau_m <= lo + 1e-6)
    start = np.flatnonzero(sat)
    if start.size == 0:
        return 0.0
    after = np.flatnonzero(~sat[start[0] :])
    return float(tr.t[start[0] + after[0]]) if after.size else float(tr.t[-1])


def _first_at_limit(tr: Trajectory) -> float:
    """Time at which tau_m first reaches either motor-torque limit [s] (inf: never)."""
    tau_m = tr.tau_m[:, 0]
    k = np.flatnonzero((tau_m >= tr.tau_m_max[0] - 1e-6) | (tau_m <= tr.tau_m_min[0] + 1e-6))
    return float(tr.t[k[0]]) if k.size else math.inf


def _first_saturation(tr: Trajectory) -> float | None:
    k = np.flatnonzero(tr.tau_m[:, 0] >= tr.tau_m_max[0] - 1e-6)
    return float(tr.t[k[0]]) if k.size else None


def _window_rms(tr: Trajectory, t0: float, t1: float) -> float:
    w = (tr.t >= t0) & (tr.t < t1)
    return float(np.sqrt(np.mean(tr.e[w, 0] ** 2)))


def _tail_deviation(tr: Trajectory) -> float:
    """max |q - q_d| over the last TAIL of the run [rad]."""
    k0 = int(round(len(tr.t) * (1.0 - TAIL)))
    return float(np.abs(tr.q[k0:, 0] - tr.q_d[0]).max())


def measure(runs: Mapping[str, Mapping[str, Trajectory]], contact) -> dict[str, float]:
    """Every number the report states, by name: ``runs[study][controller]`` for the studies of
    :data:`RUNS`; ``contact`` the contact settings of the testbed config."""
    n: dict[str, float] = {}
    for study, group in runs.items():
        for c, tr in group.items():
            for k, v in metrics(tr).items():
                n[f"{study}.{c}.{k}"] = float(v)
    s4, s5, s6 = runs["s4"], runs["s5"], runs["s6"]
    n["s4.q_d"], n["s5.q_d"] = float(s4["mcr"].q_d[0]), float(s5["mcr"].q_d[0])
    n["s4.tau_m_limit"] = float(s4["mcr"].tau_m_max[0])
    n["s4.duration"] = float(s4["fbl-sat"].t[-1])
    tm = s4["fbl"].tau_m[:, 0]
    k_min = int(np.argmin(tm))
    n["s4.fbl.tau_m_first"], n["s4.fbl.tau_m_min"] = float(tm[0]), float(tm[k_min])
    n["s4.fbl.second_peak"] = float(tm[k_min:].max())
    for c, tr in s4.items():
        n[f"s4.{c}.tail_dev"] = _tail_deviation(tr)
    for c in ("mcr", "mnr"):
        n[f"s4.{c}.t_unsat"] = _first_unsaturated(s4[c])
    late = s4["mcr"].t > 0.2
    n["s4.mcr_vs_fbl"] = float(np.abs(s4["mcr"].q[late, 0] - s4["fbl"].q[late, 0]).max())
    for c, tr in s5.items():
        n[f"s5.{c}.t_first_limit"] = _first_at_limit(tr)
        n[f"s5.{c}.e_initial"] = float(abs(tr.e[0, 0]))
    ends = []
    for c, tr in s6.items():
        ts = _first_saturation(tr)
        n[f"s6.{c}.tau_at_sat"] = float(np.interp(ts, tr.t, tr.tau[:, 0])) if ts is not None else math.nan
        sat = np.flatnonzero((tr.tau_m[:, 0] >= tr.tau_m_max[0] - 1e-6) & (tr.t < contact.release_time))
        ends.append(float(tr.t[sat[-1]]) if sat.size else 0.0)
    n["s6.after0"] = max(ends)
    for c, tr in s6.items():
        n[f"s6.{c}.rms_after"] = _window_rms(tr, n["s6.after0"], contact.release_time)
    for k in ("base_torque", "peak_torque", "rise_time", "release_time"):
        n[f"s6.contact.{k}"] = float(getattr(contact, k))
    return n


# --- the report, a pure function of the numbers --------------------------------------------------
def _cell(text: str) -> str:
    return text.replace("|", "\\|")


def claims_table(n: Numbers) -> list[str]:
    rows = [
        "| section | paper | paper's value | measured here | criterion | verdict |",
        "|---|---|---|---|---|---|",
    ]
    for c in claims(n):
        cells = (c.section, c.claim, c.paper, c.measured, c.criterion, c.verdict)
        rows.append("| " + " | ".join(_cell(x) for x in cells) + " |")
    return rows


NUMBERS_HEADING = "## Numbers behind the verdicts"


def report(n: Numbers) -> str:
    """The text of ``paper-reproduction.md`` from the numbers alone."""
    cl = claims(n)
    agree = sum(c.holds for c in cl)
    lines = [
        "# Reproducing the paper's studies",
        "",
        "Generated by `make paper` (`python -m fjgen.studies.paper`); every number below comes from the runs "
        "it made. The torque controllers are the generated C (through cffi) for MCR and MNR, and FBL (4); "
        "all share the pre-compensation (5). The plant is the flexible-joint model (1)-(2), integrated "
        "between ticks with the motor torque held.",
        "",
        "## Set-up",
        "",
        "- **Section 4** (`examples/paper_sim.yaml`): m = 2, B = 1.6, K = 600, |tau_m| <= 200 Nm, 1 kHz, "
        "T = 5 ms, N = M = 10, Q_tau = 500, Q_tau_dot = 0, R = 1e-3; FBL K_tau = 2.5e5, D_tau = 1e3; "
        "q_d step of 1 rad, K_d = 200, D_d = 40; ideal sensors, derivatives of tau_d from the model.",
        "- **Section 5** (`examples/testbed.yaml`): M = 1, B = 0.6, K = 374, |tau_m| <= 100 Nm, 3 kHz, "
        "Table 2 weights; FBL K_tau = 3429.8, D_tau = 118.2; 23-bit link encoder, 20-bit motor encoder "
        "(assumed), tau' by a filtered difference (300 Hz), tau_d' and tau_d'' by filtered differences "
        "(200 Hz) as on the testbed, one tick of computation delay. Step of 0.25 rad with K_d = 100, "
        "D_d = 20. Contact: the link rests on a stiff end stop (2e4 Nm/rad, 50 Nms/rad); tau_d rises "
        f"smoothly to {_fmt(n['s6.contact.base_torque'])} Nm with a bump to "
        f"{_fmt(n['s6.contact.peak_torque'])} Nm over {_fmt(n['s6.contact.rise_time'])} s "
        "(beyond what 100 Nm of motor torque can hold), and steps to zero at "
        f"{_fmt(n['s6.contact.release_time'])} s.",
        "",
        "## The paper's numbers and claims beside this project's",
        "",
        "Each verdict is computed from the numbers by the criterion beside it (`fjgen.studies.paper.claims`; "
        "`tests/test_paper.py` checks that each follows from the numbers listed at the end). "
        f"{agree} of {len(cl)} criteria hold.",
        "",
        *claims_table(n),
        "",
        "## Figures",
        "",
        "Simulation study (section 4): ![Fig. 2](figures/fig2_sim_motor_torque.png) "
        "![Fig. 3](figures/fig3_sim_link_position.png) ![Fig. 4](figures/fig4_sim_torque_error.png)",
        "",
        "Testbed step (section 5.2): ![Fig. 6](figures/fig6_testbed_position.png) "
        "![Fig. 7](figures/fig7_testbed_torque.png) ![Fig. 8](figures/fig8_testbed_motor_torque.png)",
        "",
        "Contact (section 5.3): ![Fig. 9](figures/fig9_contact_torque.png) "
        "![Fig. 10](figures/fig10_contact_motor_torque.png)",
        "",
        "## Metrics of every run",
        "",
        "| run | " + " | ".join(label for _, label in METRIC_COLUMNS) + " |",
        "|---|" + "---|" * len(METRIC_COLUMNS),
    ]
    for study, label in (("s4", "sim step"), ("s5", "testbed step"), ("s6", "contact")):
        for c in RUNS[study][1]:
            vals = " | ".join(_fmt(n[f"{study}.{c}.{k}"]) for k, _ in METRIC_COLUMNS)
            lines.append(f"| {label}, {c} | {vals} |")
    lines += [
        "",
        "Rise time: 10-90 % of the link step; settling: 2 % band (nan: not within the run, or no step); "
        "torque-error overshoot: the largest excursion of e opposite in sign to the initial error; "
        "motor-torque noise: RMS of tau_m minus its 5 ms moving average.",
        "",
        *state_study.section(n, _fmt),
        *offset_study.section(n, _fmt),
        NUMBERS_HEADING,
        "",
        "Every number the verdicts and tables above are computed from, at full precision "
        "(`fjgen.studies.paper.measure`): s4 the simulated step, s5 the testbed step, s6 the contact, s7 "
        "the state bounds (`fjgen.studies.state_study.measure`), s8 the contact with and without zero static "
        "error (`fjgen.studies.offset_study.measure`).",
        "",
        "| number | value |",
        "|---|---|",
        *[f"| {k} | {v!r} |" for k, v in sorted(n.items())],
        "",
    ]
    return "\n".join(lines)


def read_numbers(text: str) -> dict[str, float]:
    """The numbers listed in a report :func:`report` wrote."""
    section = text.split(NUMBERS_HEADING, 1)[1]
    out: dict[str, float] = {}
    for line in section.splitlines():
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if len(cells) == 2 and cells[0] not in ("number", "---"):
            out[cells[0]] = float(cells[1])
    return out


def run_studies(workdir: Path) -> tuple[dict[str, dict[str, Trajectory]], dict[str, float]]:
    """Every run of :data:`RUNS` and the numbers :func:`measure` reads off them."""
    sim_cfg = load_config(ROOT / "examples" / "paper_sim.yaml")
    bed_cfg = load_config(ROOT / "examples" / "testbed.yaml")
    cfgs: dict[str, Config] = {"s4": sim_cfg, "s5": bed_cfg, "s6": bed_cfg}
    runs = {
        study: {c: simulate(cfgs[study], scenario, c, workdir=workdir) for c in controllers}
        for study, (scenario, controllers) in RUNS.items()
    }
    numbers = measure(runs, bed_cfg.simulation.contact)  # type: ignore[union-attr]
    state_runs = state_study.run(bed_cfg, workdir)
    numbers.update(state_study.measure(state_runs))
    runs.update({f"s7.{scenario}": by for scenario, by in state_runs.items()})
    offset_runs = offset_study.run(bed_cfg, workdir, runs["s6"])
    numbers.update(offset_study.measure(offset_runs, bed_cfg.simulation.contact))  # type: ignore[union-attr]
    runs.update({f"s8.{variant}": by for variant, by in offset_runs.items()})
    return runs, numbers


def reproduce(out: Path, workdir: Path) -> Path:
    figs = out / "figures"
    figs.mkdir(parents=True, exist_ok=True)
    runs, numbers = run_studies(workdir)
    s4, s5, s6 = runs["s4"], runs["s5"], runs["s6"]
    order4 = [s4[c] for c in ("fbl", "fbl-sat", "mcr", "mnr")]
    order5 = [s5[c] for c in ("fbl-sat", "mcr", "mnr")]
    order6 = [s6[c] for c in ("fbl-sat", "mcr", "mnr")]
    overlay(
        order4,
        "tau_m",
        figs / "fig2_sim_motor_torque.png",
        "Fig. 2: motor torque, simulated step (nominal FBL clipped from view)",
        ylim=(-450, 450),
    )
    overlay(
        order4,
        "q",
        figs / "fig3_sim_link_position.png",
        "Fig. 3: link position, simulated step",
        ylim=(-0.2, 2.0),
    )
    overlay(
        order4,
        "e",
        figs / "fig4_sim_torque_error.png",
        "Fig. 4: torque error, simulated step",
        ylim=(-700, 700),
    )
    overlay(order5, "q", figs / "fig6_testbed_position.png", "Fig. 6: joint position, testbed step")
    overlay(
        order5, "tau", figs / "fig7_testbed_torque.png", "Fig. 7: joint torque, testbed step", reference=True
    )
    overlay(order5, "tau_m", figs / "fig8_testbed_motor_torque.png", "Fig. 8: motor torque, testbed step")
    overlay(
        order6, "tau", figs / "fig9_contact_torque.png", "Fig. 9: joint torque in contact", reference=True
    )
    overlay(order6, "tau_m", figs / "fig10_contact_motor_torque.png", "Fig. 10: motor torque in contact")

    state_study.figures({k: runs[f"s7.{k}"] for k in ("contact", "step")}, figs)

    path = out / "paper-reproduction.md"
    path.write_text(report(numbers))
    return path


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=ROOT / "docs")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory(prefix="fjgen-paper-") as tmp:
        path = reproduce(args.out, Path(tmp))
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

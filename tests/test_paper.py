"""The claims table of docs/paper-reproduction.md: each verdict follows from its numbers by its
criterion, flips when a number is moved across the criterion, and the committed report is what
the current code makes from the current runs."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from fjgen.sim.closed_loop import Trajectory
from fjgen.studies import paper

DOC = Path(__file__).resolve().parents[1] / "docs" / "paper-reproduction.md"
TICK = 1 / 3000

#: (claim, numbers under which the criterion holds, numbers under which it does not). Each side
#: sets every number the criterion reads, so the outcome does not depend on the committed runs.
CASES = [
    ("fbl_first", {"s4.fbl.tau_m_first": 1.3333e5}, {"s4.fbl.tau_m_first": 1.333e5 * 1.0015}),
    ("fbl_first", {"s4.fbl.tau_m_first": 1.333e5 * 0.9991}, {"s4.fbl.tau_m_first": 1.333e5 * 0.9989}),
    ("fbl_min", {"s4.fbl.tau_m_min": -3.328e4}, {"s4.fbl.tau_m_min": -3.915e4 * 2.01}),
    ("fbl_min", {"s4.fbl.tau_m_min": -3.915e4 / 1.99}, {"s4.fbl.tau_m_min": 3.328e4}),
    ("fbl_second", {"s4.fbl.second_peak": 338.2}, {"s4.fbl.second_peak": 391.5 / 2.01}),
    (
        "fbl_sat_unstable",
        {"s4.q_d": 1.0, "s4.fbl-sat.tail_dev": 0.49},
        {"s4.q_d": 1.0, "s4.fbl-sat.tail_dev": 0.099},
    ),
    (
        "mpc_stable",
        {"s4.q_d": 1.0, "s4.mcr.tail_dev": 0.049, "s4.mnr.tail_dev": 0.071},
        {"s4.q_d": 1.0, "s4.mcr.tail_dev": 0.049, "s4.mnr.tail_dev": 0.101},
    ),
    (
        "mnr_leaves_first",
        {"s4.mcr.t_unsat": 0.061, "s4.mnr.t_unsat": 0.044},
        {"s4.mcr.t_unsat": 0.044, "s4.mnr.t_unsat": 0.061},
    ),
    (
        "mnr_leaves_first",  # MNR never saturated: it cannot "leave" the limit earlier
        {"s4.mcr.t_unsat": 0.061, "s4.mnr.t_unsat": 0.044},
        {"s4.mcr.t_unsat": 0.061, "s4.mnr.t_unsat": 0.0},
    ),
    # the sign is opposite by convention (e = tau - tau_d): the paper's sign here would differ
    ("mcr_e_overshoot", {"s4.mcr.torque_error_overshoot": 88.21}, {"s4.mcr.torque_error_overshoot": -88.21}),
    ("mcr_e_overshoot", {"s4.mcr.torque_error_overshoot": 102.0}, {"s4.mcr.torque_error_overshoot": 102.2}),
    (
        "mnr_no_e_overshoot",
        {"s4.tau_m_limit": 200.0, "s4.mnr.torque_error_overshoot": 0.16},
        {"s4.tau_m_limit": 200.0, "s4.mnr.torque_error_overshoot": 1.01},
    ),
    ("mcr_like_fbl", {"s4.q_d": 1.0, "s4.mcr_vs_fbl": 0.0305}, {"s4.q_d": 1.0, "s4.mcr_vs_fbl": 0.0501}),
    (
        "no_q_overshoot",
        {"s5.mnr.overshoot_q_percent": 0.12, "s5.fbl-sat.overshoot_q_percent": -0.08},
        {"s5.mnr.overshoot_q_percent": 0.51, "s5.fbl-sat.overshoot_q_percent": -0.08},
    ),
    (
        "no_q_overshoot",
        {"s5.mnr.overshoot_q_percent": 0.12, "s5.fbl-sat.overshoot_q_percent": 0.49},
        {"s5.mnr.overshoot_q_percent": 0.12, "s5.fbl-sat.overshoot_q_percent": 0.51},
    ),
    (
        "mcr_faster",
        {"s5.mcr.rise_time": 0.3137, "s5.mnr.rise_time": 0.3427},
        {"s5.mcr.rise_time": 0.3427, "s5.mnr.rise_time": 0.3427},
    ),
    ("mcr_q_overshoot", {"s5.mcr.overshoot_q_percent": 0.51}, {"s5.mcr.overshoot_q_percent": 0.49}),
    (
        "mcr_smaller_peak_e",
        {"s5.mcr.torque_error_peak": 24.9, "s5.mnr.torque_error_peak": 25.0},
        {"s5.mcr.torque_error_peak": 25.0, "s5.mnr.torque_error_peak": 25.0},
    ),
    (
        "mcr_e_overshoot_significant",
        {
            "s5.mcr.torque_error_overshoot": 10.1,
            "s5.mcr.torque_error_peak": 25.0,
            "s5.mnr.torque_error_overshoot": 0.44,
        },
        {
            "s5.mcr.torque_error_overshoot": 2.4,
            "s5.mcr.torque_error_peak": 25.0,
            "s5.mnr.torque_error_overshoot": 0.44,
        },
    ),
    (
        "mcr_e_overshoot_significant",
        {
            "s5.mcr.torque_error_overshoot": 10.1,
            "s5.mcr.torque_error_peak": 25.0,
            "s5.mnr.torque_error_overshoot": 0.44,
        },
        {
            "s5.mcr.torque_error_overshoot": 10.1,
            "s5.mcr.torque_error_peak": 25.0,
            "s5.mnr.torque_error_overshoot": 10.2,
        },
    ),
    (
        "start_at_limit",
        {"s5.fbl-sat.t_first_limit": TICK, "s5.mcr.t_first_limit": TICK, "s5.mnr.t_first_limit": 3 * TICK},
        {"s5.fbl-sat.t_first_limit": TICK, "s5.mcr.t_first_limit": 4 * TICK, "s5.mnr.t_first_limit": TICK},
    ),
    (
        "start_at_limit",
        {"s5.fbl-sat.t_first_limit": TICK, "s5.mcr.t_first_limit": TICK, "s5.mnr.t_first_limit": TICK},
        {"s5.fbl-sat.t_first_limit": TICK, "s5.mcr.t_first_limit": TICK, "s5.mnr.t_first_limit": math.inf},
    ),
    (
        "noise_ranking",
        {"s5.fbl-sat.tau_m_noise_rms": 17.3, "s5.mnr.tau_m_noise_rms": 1.38, "s5.mcr.tau_m_noise_rms": 0.40},
        {"s5.fbl-sat.tau_m_noise_rms": 17.3, "s5.mnr.tau_m_noise_rms": 0.39, "s5.mcr.tau_m_noise_rms": 0.40},
    ),
    (
        "sat_at_55",
        {"s6.fbl-sat.tau_at_sat": 50.0, "s6.mcr.tau_at_sat": 55.0, "s6.mnr.tau_at_sat": 60.0},
        {"s6.fbl-sat.tau_at_sat": 55.0, "s6.mcr.tau_at_sat": 55.0, "s6.mnr.tau_at_sat": 61.0},
    ),
    (
        "after_sat_ranking",
        {"s6.fbl-sat.rms_after": 0.25, "s6.mcr.rms_after": 3.37, "s6.mnr.rms_after": 9.07},
        {"s6.fbl-sat.rms_after": 0.25, "s6.mcr.rms_after": 9.07, "s6.mnr.rms_after": 3.37},
    ),
    (
        "contact_noise",
        {"s6.fbl-sat.tau_m_noise_rms": 3.44, "s5.fbl-sat.tau_m_noise_rms": 17.3},
        {"s6.fbl-sat.tau_m_noise_rms": 8.7, "s5.fbl-sat.tau_m_noise_rms": 17.3},
    ),
]


@pytest.fixture(scope="module")
def committed() -> dict[str, float]:
    """The numbers the committed report lists."""
    return paper.read_numbers(DOC.read_text())


def _claim(numbers: dict[str, float], key: str) -> paper.Claim:
    found = [c for c in paper.claims(numbers) if c.key == key]
    assert len(found) == 1, key
    return found[0]


def test_every_claim_has_a_case_and_a_criterion(committed):
    claims = paper.claims(committed)
    keys = [c.key for c in claims]
    assert len(keys) == len(set(keys))
    assert set(keys) == {case[0] for case in CASES}
    for c in claims:
        assert c.criterion and c.verdict.startswith(c.yes if c.holds else c.no), c.key


@pytest.mark.parametrize("key,holds,fails", CASES, ids=[f"{c[0]}-{i}" for i, c in enumerate(CASES)])
def test_verdict_follows_from_numbers_and_flips(committed, key, holds, fails):
    yes = _claim({**committed, **holds}, key)
    no = _claim({**committed, **fails}, key)
    assert yes.holds and yes.verdict.startswith(yes.yes)
    assert not no.holds and no.verdict.startswith(no.no)
    assert yes.yes != no.no


def test_the_two_corrected_verdicts(committed):
    """Issue 11: MNR's +0.12 % overshoot is said to be within a stated tolerance and not zero;
    MCR's 'smaller maximal torque error' does not hold when the peaks are equal and its RMS is
    the larger."""
    c = _claim(
        {**committed, "s5.mnr.overshoot_q_percent": 0.1197, "s5.fbl-sat.overshoot_q_percent": -0.08},
        "no_q_overshoot",
    )
    assert c.holds and "0.5 %" in c.criterion and "not zero" in c.verdict and "MNR exceeds" in c.verdict
    exact = _claim(
        {**committed, "s5.mnr.overshoot_q_percent": 0.0, "s5.fbl-sat.overshoot_q_percent": -0.08},
        "no_q_overshoot",
    )
    assert exact.verdict == "agrees"
    equal = {
        "s5.mcr.torque_error_peak": 25.0,
        "s5.mnr.torque_error_peak": 25.0,
        "s5.mcr.e_initial": 25.0,
        "s5.mnr.e_initial": 25.0,
        "s5.mcr.torque_error_rms": 4.135,
        "s5.mnr.torque_error_rms": 3.698,
    }
    c = _claim({**committed, **equal}, "mcr_smaller_peak_e")
    assert not c.holds
    assert "peaks are equal" in c.verdict and "initial error" in c.verdict and "the larger" in c.verdict
    c = _claim({**committed, **equal, "s5.mcr.torque_error_rms": 3.0}, "mcr_smaller_peak_e")
    assert "the smaller" in c.verdict
    # the overshoot half of the old row is its own row now, judged on its own numbers
    assert _claim({**committed, **equal}, "mcr_e_overshoot_significant").word in ("agrees", "differs")


def test_committed_report_is_what_its_numbers_give(committed):
    """Every line of docs/paper-reproduction.md, verdicts included, is what paper.report makes of
    the numbers listed in it."""
    text = DOC.read_text()
    assert paper.report(committed) == text
    for c in paper.claims(committed):
        assert c.verdict.replace("|", "\\|") in text


def test_committed_numbers_are_current(tmp_path, committed):
    """The committed numbers are those the runs give today (make paper after a change that moves
    them). Same build: the numbers are bit-identical; rtol 1e-9 leaves room for another libm."""
    _, numbers = paper.run_studies(tmp_path)
    assert set(numbers) == set(committed)
    for k, v in numbers.items():
        assert np.isclose(v, committed[k], rtol=1e-9, atol=0.0, equal_nan=True), (k, v, committed[k])


def _trajectory(tau_m: np.ndarray, q: np.ndarray, q_d: float = 1.0) -> Trajectory:
    z = np.zeros((len(tau_m), 1))
    return Trajectory(
        t=np.arange(len(tau_m)) * 0.001,
        q=q.reshape(-1, 1),
        q_dot=z,
        theta=z,
        tau=z,
        tau_d=z,
        tau_m=tau_m.reshape(-1, 1),
        u=z,
        status=z,
        iterations=z,
        q_d=np.array([q_d]),
        joint_names=("j",),
        controller="mnr",
        scenario="step",
        tau_m_min=np.array([-10.0]),
        tau_m_max=np.array([10.0]),
    )


def test_measures_on_a_hand_made_run():
    tau_m = np.array([0.0, 10.0, 10.0, 10.0, 4.0, -10.0, 0.0, 0.0, 0.0, 0.0])
    q = np.array([0.0, 0.2, 0.5, 0.8, 1.1, 1.05, 0.98, 1.01, 1.0, 0.97])
    tr = _trajectory(tau_m, q)
    assert paper._first_at_limit(tr) == pytest.approx(0.001)
    assert paper._first_unsaturated(tr) == pytest.approx(0.004)
    assert paper._first_saturation(tr) == pytest.approx(0.001)
    assert paper._tail_deviation(tr) == pytest.approx(0.03)  # last 2 of 10 ticks: 1.0, 0.97
    assert paper._first_at_limit(_trajectory(np.zeros(10), q)) == math.inf

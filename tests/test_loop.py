"""The closed-loop analysis of fjgen/loop.py against an independent computation.

The test builds its own closed loop: the plant discretised by scipy's ``cont2discrete`` at the
control period, and one tick of the controller (unconstrained law, one tick of delay, the
runtime's observer) written out as the C runs it; the matrices follow from applying that tick
to unit vectors. Gain margins come from scaling the loop gain until the spectral radius crosses
1, phase margins from a dense frequency grid; a step simulated with the numpy twin of the
generated controller checks the static gain and the damping.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
import scipy.signal
from conftest import EXAMPLES, example_dict

import fjgen
from fjgen import loop
from fjgen.design import unconstrained_law

#: The datasheet series-elastic joints of issue 20 (K [Nm/rad], B [kg m^2]) with the testbed's
#: weights: (K, B, static gain the issue measured).
SEA = ((1200.0, 0.15, -0.77), (3000.0, 0.3, -1.14), (10000.0, 0.5, -2.64))


def sea(stiffness: float = 1200.0, inertia: float = 0.15, observer_hz: float | None = None, **mpc) -> dict:
    """The issue's joint (link 0.8 kg m^2, +-40 Nm, 4 kHz) with the testbed example's weights."""
    data = example_dict("testbed")
    data.update(name="sea", precision="double", control_rate_hz=4000)
    data["solver"] = {"method": "fast_gradient", "iterations": 50}
    data["mpc"].update(mpc)
    data["joints"] = [
        {"name": "sea", "motor_inertia": inertia, "stiffness": stiffness, "link_inertia": 0.8,
         "tau_m_max": 40.0}
    ]
    if observer_hz is not None:
        data["observer"] = {"bandwidth_hz": observer_hz}
    return data


def unstable() -> dict:
    """paper_sim predicting with T = 2 ms at a 1 kHz control rate and a high q_tau: the law
    ignores the tick of delay and the loop is unstable."""
    data = example_dict("paper_sim")
    data["mpc"].update(prediction_dt=0.002, q_tau=5e4)
    data["solver"] = {"method": "fast_gradient", "iterations": 50}
    return data


# --------------------------------------------------------------------------------------------
# the test's own loop


class OwnLoop:
    """One control tick of plant, delay, law and observer, written out as the C runs it.

    State ``(I, r_prev, tau_prev, cmd_prev, tau, tau_dot)``: the observer's integral and last
    estimate, the torque the observer was last told of, the motor torque computed in the last
    tick (applied in this one) and the plant state."""

    def __init__(self, data: dict, b_factor: float = 1.0, k_factor: float = 1.0):
        cfg = fjgen.load_config(data)
        self.joint = joint = cfg.joints[0]
        law = unconstrained_law(joint)
        self.k_x, self.k_c = np.array(law.K_x), np.array(law.K_c)
        self.ts = cfg.control_period
        self.gain = 2 * math.pi * cfg.observer_bandwidth_hz if cfg.observer_bandwidth_hz else 0.0
        self.b_nom = joint.motor_inertia
        self.k_true = joint.stiffness * k_factor
        w2 = self.k_true / (joint.motor_inertia * b_factor)
        sys_d = scipy.signal.cont2discrete(
            (np.array([[0.0, 1.0], [-w2, 0.0]]), np.array([[0.0], [w2]]), np.eye(2), np.zeros((2, 1))),
            self.ts,
            method="zoh",
        )
        self.a_p, self.b_p = sys_d[0], sys_d[1][:, 0]

    def tick(
        self, s: np.ndarray, tau_d: float, plant_input: float | None = None, k: float = 1.0
    ) -> np.ndarray:
        i_prev, r_prev, tau_prev, cmd_prev, tau, tau_dot = s
        x = np.array([tau, tau_dot])
        r = 0.0
        i_new = 0.0
        if self.gain:
            i_new = i_prev + self.ts * ((cmd_prev - tau_prev) + r_prev)
            theta_dot = tau_dot / self.k_true  # locked link
            r = self.gain * (self.b_nom * theta_dot - i_new)
        u = -self.k_x @ x + self.k_c[0] * tau_d
        cmd = u - r
        v = k * cmd_prev if plant_input is None else plant_input
        x_next = self.a_p @ x + self.b_p * v
        return np.array([i_new, r, tau, cmd, x_next[0], x_next[1]])

    def closed(self, k: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
        """``A`` and ``E`` of ``s+ = A s + E tau_d`` with loop gain ``k`` at the plant input."""
        eye = np.eye(6)
        a = np.column_stack([self.tick(eye[i], 0.0, k=k) for i in range(6)])
        return a, self.tick(np.zeros(6), 1.0)

    def open(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``F, G, C``: the loop broken at the plant input (input v, output the command applied next)."""
        eye = np.eye(6)
        f = np.column_stack([self.tick(eye[i], 0.0, plant_input=0.0) for i in range(6)])
        g = self.tick(np.zeros(6), 0.0, plant_input=1.0)
        return f, g, eye[3]


def rho(a: np.ndarray) -> float:
    return float(np.max(np.abs(np.linalg.eigvals(a))))


def relevant(poles: np.ndarray) -> np.ndarray:
    """Poles away from the exact zeros the structure adds (unobservable stored values)."""
    return poles[np.abs(poles) > 1e-9]


def first_change(f, start: float, stop: float, ratio: float = 1.003) -> float | None:
    """Bisection on log k for the first k from ``start`` toward ``stop`` where ``f`` changes."""
    step = ratio if stop > start else 1 / ratio
    k, here = start, f(start)
    while (k < stop) if stop > start else (k > stop):
        nxt = k * step
        if f(nxt) != here:
            lo, hi = k, nxt
            for _ in range(60):
                mid = math.sqrt(lo * hi)
                lo, hi = (mid, hi) if f(mid) == here else (lo, mid)
            return math.sqrt(lo * hi)
        k = nxt
    return None


def gain_margin_by_scaling(t: OwnLoop) -> float:
    def stable(k: float) -> bool:
        return rho(t.closed(k)[0]) < 1.0

    up, down = first_change(stable, 1.0, 1e3), first_change(stable, 1.0, 1e-3)
    dists = [abs(20 * math.log10(k)) for k in (up, down) if k is not None]
    if not dists:
        return math.inf if stable(1.0) else -math.inf
    return min(dists) if stable(1.0) else -min(dists)


def response(a: np.ndarray, b: np.ndarray, theta: np.ndarray) -> np.ndarray:
    """``(e^{j theta} I - a)^-1 b`` at every theta, solved frequency by frequency (in chunks)."""
    out = []
    for part in np.array_split(theta, max(1, len(theta) // 20000)):
        z = np.exp(1j * part)
        rhs = np.broadcast_to(b.astype(complex), (len(z), len(b)))[..., None]
        out.append(np.linalg.solve(z[:, None, None] * np.eye(len(b)) - a, rhs)[..., 0])
    return np.concatenate(out)


def phase_margin_on_grid(t: OwnLoop, points: int = 100_000) -> float:
    f, g, c = t.open()
    theta = np.concatenate([np.geomspace(1e-6, 1e-2, points // 4), np.linspace(1e-2, np.pi, points)])
    loop_tf = -(response(f, g, theta) @ c)  # L = -C (zI - F)^-1 G
    mag = np.abs(loop_tf) - 1.0
    idx = np.flatnonzero(np.sign(mag[:-1]) * np.sign(mag[1:]) < 0)
    best = math.inf
    for i in idx:
        w = mag[i] / (mag[i] - mag[i + 1])  # linear interpolation between the two grid points
        val = loop_tf[i] + w * (loop_tf[i + 1] - loop_tf[i])
        best = min(best, abs(math.degrees(np.angle(-val))))
    return best if rho(t.closed()[0]) < 1.0 or math.isinf(best) else -best


CASES = {
    "sea": sea(),
    "sea_3000": sea(3000.0, 0.3),
    "sea_10000": sea(10000.0, 0.5),
    "sea_observer": sea(observer_hz=20.0),
    "testbed": example_dict("testbed"),
    "testbed_gravity": example_dict("testbed_gravity"),
    "paper_sim": example_dict("paper_sim"),
    "unstable": unstable(),
}


@pytest.fixture(scope="module", params=sorted(CASES))
def case(request):
    data = CASES[request.param]
    return request.param, data, loop.analyse(fjgen.load_config(data))[0], OwnLoop(data)


def test_poles_static_gain_bandwidth(case):
    """Poles to 1e-9, static gain to 1e-9, damping of the non-delay poles to 1e-7, bandwidth from
    a dense grid to 1e-4 relative, against the test's own loop."""
    name, data, cl, t = case
    a, e = t.closed()
    mine = np.sort_complex(relevant(np.linalg.eigvals(a)))
    theirs = np.sort_complex(relevant(np.array(cl.poles)))
    np.testing.assert_allclose(theirs, mine, atol=1e-9)
    assert cl.stable == (rho(a) < 1.0) and cl.spectral_radius == pytest.approx(rho(a), abs=1e-12)
    static = np.linalg.solve(np.eye(6) - a, e)[4]
    assert cl.static_gain == pytest.approx(static, rel=1e-9, abs=1e-12)
    if data["mpc"]["reference"] == "mnr":  # the formula k_tau / (1 + k_tau)
        k_tau = float(t.k_x[0])
        assert cl.static_gain == pytest.approx(k_tau / (1 + k_tau), rel=1e-9)
    # damping: every pole but those of the stored values (smallest modulus): the delayed command,
    # and with the observer the last estimate and torque; without it the test's loop carries
    # three unused states more (exact zeros)
    poles = np.linalg.eigvals(a)
    poles = poles[np.argsort(np.abs(poles))][3 if t.gain else 4 :]
    zeta = min(-np.log(p).real / abs(np.log(p)) for p in poles)
    assert cl.damping == pytest.approx(zeta, abs=1e-7)
    if not cl.stable:
        assert cl.bandwidth_hz is None
        return
    theta = np.linspace(1e-6, np.pi, 100_000)
    mag = np.abs(response(a, e, theta)[:, 4]) / abs(static) - 1 / math.sqrt(2)
    i = int(np.flatnonzero(mag < 0)[0])
    crossing = theta[i - 1] + (theta[i] - theta[i - 1]) * mag[i - 1] / (mag[i - 1] - mag[i])
    f_bw = crossing / t.ts / (2 * math.pi)
    assert cl.bandwidth_hz == pytest.approx(f_bw, rel=1e-4)


def test_margins_by_independent_methods(case):
    """Gain margin against scaling the loop gain until the spectral radius crosses 1 (to 1e-3 dB),
    phase margin against a dense frequency grid (to 0.01 degrees)."""
    name, data, cl, t = case
    gm = gain_margin_by_scaling(t)
    if math.isinf(gm):
        assert cl.gain_margin_db == gm
    else:
        assert cl.gain_margin_db == pytest.approx(gm, abs=1e-3), name
    assert cl.phase_margin_deg == pytest.approx(phase_margin_on_grid(t), abs=0.01), name


def test_stable_ranges_by_spectral_radius(case):
    """Each end of the stable K and B ranges: stable just inside, unstable just outside (the
    test's own loop with the plant's K or B scaled), unless it is the end of the search."""
    name, data, cl, t = case
    if not cl.stable:
        assert cl.stable_k_range is None and cl.stable_b_range is None
        return
    for which, rng in (("K", cl.stable_k_range), ("B", cl.stable_b_range)):
        assert rng is not None and rng[0] < 1.0 < rng[1]
        for end, inward in ((rng[0], 1.001), (rng[1], 1 / 1.001)):
            kw = "k_factor" if which == "K" else "b_factor"
            inside = rho(OwnLoop(data, **{kw: end * inward}).closed()[0])
            assert inside < 1.0, (name, which, end)
            if end not in loop.RANGE_SEARCH:
                outside = rho(OwnLoop(data, **{kw: end / inward}).closed()[0])
                assert outside >= 1.0, (name, which, end)


@pytest.mark.parametrize("observer", [0.0, 2 * math.pi * 40.0])
def test_offset_free_law_has_static_gain_one(observer):
    """The offset-free law u = tau_d - K_x (x - x_d) (SPEC section 12) is K_c = K_x + (1, 0) in
    absolute coordinates: the same analysis gives a static gain of 1 (to 1e-12), nothing special."""
    law = unconstrained_law(fjgen.load_config(sea()).joints[0])
    k_c = np.asarray(law.K_x) + np.array([1.0, 0.0])
    a, b, c, e = loop.loop_matrices(law.K_x, k_c, 0.15, 1200.0, 1 / 4000, observer)
    n = len(e)
    static = np.linalg.solve(np.eye(n) - (a + np.outer(b, c)), e)[0]
    assert static == pytest.approx(1.0, abs=1e-12)


def test_without_observer_k_and_b_ranges_mirror():
    """Without the observer only K/B enters the plant: the B range is the reciprocal K range."""
    cl = loop.analyse(fjgen.load_config(sea()))[0]
    assert cl.stable_k_range is not None and cl.stable_b_range is not None
    assert cl.stable_b_range[0] == pytest.approx(1 / cl.stable_k_range[1], rel=1e-4)


def _simulate_step(data: dict, tau_d: float, ticks: int) -> np.ndarray:
    """The numpy twin of the generated controller (bit-exact to the C) on the locked-link plant,
    one tick of delay: tau at each tick."""
    cfg = fjgen.load_config(data)
    des = fjgen.design(cfg)
    twin = des.step_twin(0)
    t = OwnLoop(data)
    x = np.zeros(2)
    pending = 0.0
    out = np.zeros(ticks)
    for k in range(ticks):
        tau_m, _, _, status = twin.step(x[0], x[1], tau_d, 0.0, 0.0, x[1] / t.k_true)
        assert status == 0  # the unconstrained law throughout
        out[k] = x[0]
        x = t.a_p @ x + t.b_p * pending
        pending = float(tau_m)
    return out


def test_simulated_step_has_the_predicted_static_gain_and_damping():
    """The issue's joint: tau settles at static_gain * tau_d (1e-6), and the poles fitted to the
    simulated response (a third-order recurrence by least squares) have the predicted damping."""
    data = sea()
    cl = loop.analyse(fjgen.load_config(data))[0]
    tau = _simulate_step(data, 1.0, 1500)
    assert tau[-1] == pytest.approx(cl.static_gain, abs=1e-6)
    assert cl.static_gain == pytest.approx(-0.77, abs=0.01)
    seg = tau[1:400]
    rows = np.column_stack([seg[2:-1], seg[1:-2], seg[:-3], np.ones(len(seg) - 3)])
    coef = np.linalg.lstsq(rows, seg[3:], rcond=None)[0]
    fitted = np.roots([1.0, -coef[0], -coef[1], -coef[2]])
    pair = fitted[np.argmax(np.abs(fitted.imag))]
    s = np.log(pair)
    assert -s.real / abs(s) == pytest.approx(cl.damping, rel=1e-4)


def test_simulated_step_with_observer_follows_the_model():
    """With the disturbance observer the twin's response is the analysed loop's (the matrices of
    fjgen.loop), tick by tick."""
    data = sea(observer_hz=40.0)
    cfg = fjgen.load_config(data)
    cl = loop.analyse(cfg)[0]
    tau = _simulate_step(data, 2.0, 1500)
    law = unconstrained_law(cfg.joints[0])
    a, b, c, e = loop.loop_matrices(law.K_x, law.K_c, 0.15, 1200.0, cfg.control_period, 2 * math.pi * 40.0)
    s = np.zeros(6)
    ref = np.zeros(1500)
    for k in range(1500):
        ref[k] = s[0]
        s = (a + np.outer(b, c)) @ s + e * 2.0
    np.testing.assert_allclose(tau, ref, atol=1e-9)
    assert tau[-1] / 2.0 == pytest.approx(cl.static_gain, abs=1e-6)


@pytest.mark.parametrize("stiffness,inertia,gain", SEA)
def test_static_gain_warning_fires_for_the_sea_joints(stiffness, inertia, gain):
    cfg = fjgen.load_config(sea(stiffness, inertia))
    cl = loop.analyse(cfg)[0]
    assert cl.static_gain == pytest.approx(gain, abs=0.01)
    msgs = [w for w in loop.loop_warnings(cfg) if "static gain" in w]
    assert len(msgs) == 1 and f"{cl.static_gain:.3g}" in msgs[0] and "joints[0] (sea)" in msgs[0]
    assert "offset_free" in msgs[0] and "\n" not in msgs[0]


def test_no_closed_loop_warning_for_the_testbed():
    assert loop.loop_warnings(fjgen.load_config(EXAMPLES / "testbed.yaml")) == []


def test_unstable_loop_warns_once_with_negative_margins():
    cl = loop.analyse(fjgen.load_config(unstable()))[0]
    assert not cl.stable and cl.gain_margin_db < 0 and cl.phase_margin_deg < 0 and cl.damping < 0
    (msg,) = cl.warnings()
    assert "unstable" in msg and f"{cl.spectral_radius:.4g}" in msg


@pytest.mark.parametrize("name", ["sea_10000", "unstable"])
def test_the_remedy_named_helps(name):
    """The SEA joint with K = 10000 is short of gain (k_tau < 0), the unstable paper_sim variant
    too fast for its tick of delay: the change each warning names (q_tau four times larger, or
    four times smaller) raises both margins, the opposite change lowers them."""
    data = CASES[name]
    cl = loop.analyse(fjgen.load_config(data))[0]
    more = "raise the bandwidth" in cl.remedy
    assert more == (name == "sea_10000") and any(cl.remedy in w for w in cl.warnings())
    for factor, better in ((4.0, more), (0.25, not more)):
        changed = json.loads(json.dumps(data))
        changed["mpc"]["q_tau"] *= factor
        new = loop.analyse(fjgen.load_config(changed))[0]
        assert (new.gain_margin_db > cl.gain_margin_db) == better, (factor, new.gain_margin_db)
        assert (new.phase_margin_deg > cl.phase_margin_deg) == better, (factor, new.phase_margin_deg)


def test_margin_and_range_warnings():
    """The SEA joint with K = 10000, B = 0.5 fails the margins too; a ClosedLoop narrowed by hand
    fails the range check (the interval must contain 0.75..1.25)."""
    cl = loop.analyse(fjgen.load_config(sea(10000.0, 0.5)))[0]
    text = " | ".join(cl.warnings())
    assert "gain margin" in text and "phase margin" in text
    from dataclasses import replace

    narrow = replace(loop.analyse(fjgen.load_config(EXAMPLES / "testbed.yaml"))[0], stable_b_range=(0.8, 3.0))
    (msg,) = narrow.warnings()
    assert "B within 0.8 .. 3x" in msg and "0.75..1.25x" in msg


def test_report_json_stays_valid_with_infinite_margins():
    """Infinite margins are the strings "inf"/"-inf" in report.json; no NaN or Infinity tokens."""
    from dataclasses import replace

    from fjgen.emit import report_data

    cl = loop.analyse(fjgen.load_config(EXAMPLES / "testbed.yaml"))[0]
    d = replace(cl, gain_margin_db=math.inf, phase_margin_deg=-math.inf).as_dict()
    assert d["gain_margin_db"] == "inf" and d["phase_margin_deg"] == "-inf"
    json.dumps(d, allow_nan=False)
    rep = report_data(fjgen.design(fjgen.load_config(sea())))
    text = json.dumps(rep, allow_nan=False)
    got = json.loads(text)["joints"][0]["closed_loop"]
    assert got["static_gain"] == pytest.approx(-0.769, abs=1e-3) and len(got["warnings"]) == 1
    assert set(got) >= {
        "static_gain", "damping", "bandwidth_hz", "gain_margin_db", "phase_margin_deg", "stable_k_range",
        "stable_b_range", "poles", "warnings",
    }
    bad = json.dumps(report_data(fjgen.design(fjgen.load_config(unstable()))), allow_nan=False)
    got = json.loads(bad)["joints"][0]["closed_loop"]
    assert got["stable_k_range"] is None and got["bandwidth_hz"] is None and not got["stable"]


def test_extreme_numbers_give_a_warning_not_an_exception():
    """K/B = 1e600 overflows the discretisation: the analysis says so in a warning."""
    data = sea(1e300, 1e-300)
    cl = loop.analyse(fjgen.load_config(data))[0]
    (msg,) = cl.warnings()
    assert cl.failure is not None and "could not be analysed" in msg and "joints[0] (sea)" in msg
    json.dumps(cl.as_dict(), allow_nan=False)
    assert dict(cl.table())  # report.md still renders


# --------------------------------------------------------------------------------------------
# plausibility of units


@pytest.mark.parametrize("path", sorted(EXAMPLES.glob("*.yaml")), ids=lambda p: p.stem)
def test_no_unit_warning_on_the_examples(path: Path):
    assert loop.unit_warnings(fjgen.load_config(path)) == []


@pytest.mark.parametrize("stiffness,inertia,gain", SEA)
def test_no_unit_warning_on_the_sea_joints(stiffness, inertia, gain):
    assert loop.unit_warnings(fjgen.load_config(sea(stiffness, inertia))) == []


def test_unit_warnings_name_the_slip():
    data = example_dict("testbed")
    data["joints"][0]["stiffness"] = 374.0 / 57.3  # the testbed's stiffness in Nm/deg
    (msg,) = loop.unit_warnings(fjgen.load_config(data))
    assert "joints[0] (j1)" in msg and "Nm/deg" in msg and "0.525 Hz" in msg
    data = sea()
    data["joints"][0]["motor_inertia"] = 0.15 / 100**2  # the rotor's inertia, gear ratio 100
    msgs = loop.unit_warnings(fjgen.load_config(data))
    assert len(msgs) == 2 and all("reflected" in m for m in msgs)
    assert "natural frequency" in msgs[0] and "link_inertia / motor_inertia = 5.33e+04" in msgs[1]

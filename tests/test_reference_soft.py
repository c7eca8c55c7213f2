"""The soft-constrained reference of issue 14 (``solve_soft_qp``) against independent computations.

Instances come from the testbed design (SPEC section 11): the predicted joint torque of steps
1..N is ``tau_j = (F_x x)_j + (F_u P U)_j`` (the even rows of the prediction), bounded by
``|tau_j| <= 80 Nm``; a current torque of 150 Nm puts step 1 beyond reach of the input box.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import replace
from typing import Any

import numpy as np
import pytest
from conftest import EXAMPLES

from fjgen.design import design, unconstrained_law
from fjgen.solvers import reference
from fjgen.solvers.reference import solve_box_qp, solve_soft_qp
from fjgen.tune import load_config

BOUND = 80.0  #: [Nm]
RATE_BOUND = 4000.0  #: [Nm/s]
LIMIT = 100.0  #: the testbed's motor limit [Nm]


def _rows(f_x: np.ndarray, f_u: np.ndarray, p: np.ndarray, x: np.ndarray, rate: bool) -> tuple[Any, Any]:
    """``E U <= e`` for ``|tau_j| <= 80`` (and ``|tau'_j| <= 4000`` if ``rate``) on every step."""
    s = f_u @ p
    parts, rhs = [s[0::2], -s[0::2]], [BOUND - f_x[0::2] @ x, BOUND + f_x[0::2] @ x]
    if rate:
        parts += [s[1::2], -s[1::2]]
        rhs += [RATE_BOUND - f_x[1::2] @ x, RATE_BOUND + f_x[1::2] @ x]
    return np.vstack(parts), np.concatenate(rhs)


def _instances(law: Any, count: int, seed: int, rate: bool = False) -> list[dict[str, Any]]:
    """Random states, references and a_q_hat: a fifth start at 150 Nm (infeasible), two fifths
    inside the bound with a reference beyond it, the rest anywhere."""
    rng = np.random.default_rng(seed)
    out = []
    for k in range(count):
        side = rng.choice([-1.0, 1.0])
        if k % 5 == 0:  # step 1 out of reach
            x = np.array([150.0 * side, rng.uniform(-1000.0, 1000.0)])
        elif k % 5 in (1, 2):  # inside the bound, the reference beyond it: rows active when feasible
            x = np.array([side * rng.uniform(65.0, 79.0), rng.uniform(-300.0, 300.0)])
        else:
            x = np.array([rng.uniform(-130.0, 130.0), rng.uniform(-3000.0, 3000.0)])
        if k % 5 in (1, 2):  # MNR: the reference is the free response of x_d, rising past the bound
            x_d = side * np.array([rng.uniform(100.0, 130.0), rng.uniform(3000.0, 8000.0)])
        else:
            x_d = np.array([rng.uniform(-130.0, 130.0), rng.uniform(-500.0, 500.0)])
        a = rng.uniform(-20.0, 20.0)
        rows, rhs = _rows(law.F_x, law.F_u, law.P, x, rate)
        out.append(
            {
                "x": x,
                "h": law.H,
                "g": law.G_x @ x + law.G_r @ x_d,
                "lo": np.full(law.H.shape[0], -LIMIT + a),
                "hi": np.full(law.H.shape[0], LIMIT + a),
                "rows": rows,
                "rhs": rhs,
                "scales": rng.uniform(0.5, 2.0, rhs.size),
                # from below the multipliers to the size of the auto weight (3.3e9 on the testbed)
                "weight": (weight := float(10.0 ** rng.uniform(-2.0, 10.0))),
                "rho": weight * float(10.0 ** rng.uniform(-4.0, -2.0)),  # the generator's: 1e-3 w
                "rate": rate,
            }
        )
    return out


def _solve(case: dict[str, Any], solver: str = "qpoases") -> tuple[np.ndarray, float]:
    keys = ("h", "g", "lo", "hi", "rows", "rhs", "scales", "weight", "rho")
    return solve_soft_qp(*(case[k] for k in keys), solver=solver)


# --------------------------------------------------------------------------------------------
# brute force: every active set, for M <= 4


def _enumerate(
    q2: np.ndarray, q: np.ndarray, c: np.ndarray, d: np.ndarray, pairs: np.ndarray
) -> np.ndarray | None:
    """``argmin 1/2 z' Q2 z + q' z`` s.t. ``C z <= d`` by trying every active set of at most
    ``n`` rows, no two of one pair (the two sides of one bound); a strictly convex QP has an
    optimal set of independent rows, so the first set whose KKT system holds (feasible point,
    non-negative multipliers, stationarity to rounding) gives the optimum. None: infeasible."""
    n = q.size
    gscale = 1.0 + np.abs(q).max()
    for size in range(n + 1):
        for active in itertools.combinations(range(c.shape[0]), size):
            if len(set(pairs[list(active)])) < size:
                continue
            ca = c[list(active)]
            kkt = np.block([[q2, ca.T], [ca, np.zeros((size, size))]])
            try:
                sol = np.linalg.solve(kkt, np.concatenate([-q, d[list(active)]]))
            except np.linalg.LinAlgError:
                continue
            z, lam = sol[:n], sol[n:]
            tol = 1e-9 * (1.0 + np.abs(c) @ np.abs(z) + np.abs(d))
            if (
                np.all(c @ z <= d + tol)
                and np.all(lam >= -1e-9 * gscale)
                and np.abs(q2 @ z + q + ca.T @ lam).max() <= 1e-9 * gscale
            ):
                return z
    return None


def _brute_force(case: dict[str, Any]) -> tuple[np.ndarray, float]:
    """The same soft formulation, decided and solved by enumeration alone (no LP, no QP solver)."""
    h, g, lo, hi = case["h"], case["g"], case["lo"], case["hi"]
    e_mat, e, s = case["rows"], case["rhs"], case["scales"]
    m, r = h.shape[0], e.size
    # the rows come as (upper rows, lower rows) of each bounded quantity: row i pairs with i + r/2
    # the two sides of one bounded quantity on one step pair up: (upper rows, lower rows) per quantity
    steps = r // (4 if case["rate"] else 2)
    row_pairs = m + np.concatenate(
        [np.arange(steps)] * 2 + ([steps + np.arange(steps)] * 2 if case["rate"] else [])
    )
    eye = np.eye(m)
    c = np.vstack([eye, -eye, e_mat])
    d = np.concatenate([hi, -lo, e])
    pairs = np.concatenate([np.arange(m), np.arange(m), row_pairs])
    u = _enumerate(2.0 * h, g, c, d, pairs)
    if u is not None:
        return u, 0.0
    q2 = np.zeros((m + 1, m + 1))
    q2[:m, :m] = 2.0 * h
    q2[m, m] = 2.0 * case["rho"]
    eye1 = np.eye(m + 1)
    c = np.vstack([eye1[:m], -eye1, np.hstack([e_mat, -s[:, None]])])
    d = np.concatenate([hi, -lo, [0.0], e])
    pairs = np.concatenate([np.arange(m), np.arange(m + 1), row_pairs + 1])
    z = _enumerate(q2, np.append(g, case["weight"]), c, d, pairs)
    assert z is not None, "the soft problem is always feasible"
    return z[:m], float(z[m])


#: testbed variants small enough to enumerate: blocking (so N and M) and whether tau' is bounded too
SMALL = {
    "M3_N3_tau": ((1, 1, 1), False),
    "M2_N4_tau_and_rate": ((1, 3), True),
    "M4_N4_tau": ((1, 1, 1, 1), False),
}


@pytest.mark.parametrize("name", list(SMALL))
def test_against_brute_force(name: str):
    """Small testbed variants (M <= 4): moves within 1e-7 Nm and the slack within 1e-9 (relative)
    of the enumeration of every active set, the feasibility decision identical."""
    blocking, rate = SMALL[name]
    joint = load_config(EXAMPLES / "testbed.yaml").joints[0]
    joint = replace(joint, mpc=replace(joint.mpc, horizon=sum(blocking), blocking=blocking))
    law = unconstrained_law(joint)
    counts = {"box": 0, "rows active": 0, "relaxed": 0}
    for case in _instances(law, 60, seed=11, rate=rate):
        u, sigma = _solve(case)
        u_bf, sigma_bf = _brute_force(case)
        assert (sigma == 0.0) == (sigma_bf == 0.0), (sigma, sigma_bf)
        np.testing.assert_allclose(u, u_bf, rtol=0, atol=1e-7)
        assert abs(sigma - sigma_bf) <= 1e-9 * max(1.0, sigma_bf), (sigma, sigma_bf)
        if sigma > 0.0:
            counts["relaxed"] += 1
        else:
            counts["box" if np.all(case["rows"] @ u < case["rhs"] - 1e-9) else "rows active"] += 1
    assert min(counts.values()) >= 8, counts


# --------------------------------------------------------------------------------------------
# the testbed itself, M = N = 10


@pytest.fixture(scope="module")
def testbed() -> Any:
    return design(load_config(EXAMPLES / "testbed.yaml")).joints[0]


def test_feasible_answers_are_the_hard_ones(testbed: Any):
    """On 300 instances: where the hard problem is feasible the slack is exactly 0.0 and every row
    holds (to 1e-9 Nm); where the box optimum already meets every bound the answer is
    solve_box_qp's (to 1e-7 Nm); the 150 Nm starts are infeasible, with a slack at least the
    violation step 1 cannot avoid."""
    seen = {"box": 0, "rows active": 0, "relaxed": 0}
    for case in _instances(testbed, 300, seed=3):
        u, sigma = _solve(case)
        assert np.all(u >= case["lo"]) and np.all(u <= case["hi"])
        box = solve_box_qp(case["h"], case["g"], case["lo"], case["hi"])
        step1 = testbed.F_x[0] @ case["x"]  # predicted tau_1 without the move
        reach = testbed.F_u[0, 0] * np.array([case["lo"][0], case["hi"][0]])
        unavoidable = max(abs(step1) + np.min(np.sign(step1) * reach) - BOUND, 0.0)
        if abs(case["x"][0]) == 150.0:
            assert unavoidable > 0.0
        if sigma == 0.0:
            assert unavoidable == 0.0
            assert np.all(case["rows"] @ u <= case["rhs"] + 1e-9)
            if np.all(case["rows"] @ box <= case["rhs"]):
                np.testing.assert_allclose(u, box, rtol=0, atol=1e-7)
                seen["box"] += 1
            else:
                assert np.max(case["rows"] @ u - case["rhs"]) >= -1e-7
                seen["rows active"] += 1
        else:
            assert sigma > 0.0
            # one shared slack: the worst scaled violation is at most sigma, and step 1 needs
            # at least its unavoidable excess
            assert np.max((case["rows"] @ u - case["rhs"]) / case["scales"]) <= sigma * (1 + 1e-9)
            row = 0 if step1 > 0 else 10  # tau_1 <= 80 or -tau_1 <= 80
            assert sigma * case["scales"][row] >= unavoidable * (1 - 1e-9)
            seen["relaxed"] += 1
    assert min(seen.values()) >= 20, seen


def test_qpoases_and_daqp_agree(testbed: Any):
    """Two QP solvers on the same explicit-slack problem: moves within 1e-8 Nm, slack 1e-10."""
    pytest.importorskip("daqp", reason="daqp is in the bench extra: pip install -e '.[bench]'")
    both = {"hard": 0, "soft": 0}
    for case in _instances(testbed, 200, seed=5, rate=True):
        u1, s1 = _solve(case)
        u2, s2 = _solve(case, solver="daqp")
        assert (s1 == 0.0) == (s2 == 0.0)
        np.testing.assert_allclose(u1, u2, rtol=0, atol=1e-8)
        assert abs(s1 - s2) <= 1e-10 * max(1.0, s1)
        both["hard" if s1 == 0.0 else "soft"] += 1
    assert min(both.values()) >= 30, both


def test_weight_and_rho_change_only_the_relaxed_answers(testbed: Any):
    """The hard answer does not depend on w and rho; a relaxed one does, and a larger w gives a
    smaller slack (the violation costs more)."""
    feasible = relaxed = 0
    for case in _instances(testbed, 60, seed=9):
        u1, s1 = _solve(case)
        u2, s2 = _solve({**case, "weight": case["weight"] * 100.0, "rho": case["rho"] * 3.0})
        if s1 == 0.0:
            assert s2 == 0.0 and np.array_equal(u1, u2)
            feasible += 1
        else:
            assert 0.0 < s2 <= s1 * (1 + 1e-9)
            relaxed += 1
    assert feasible >= 10 and relaxed >= 10


def test_no_rows_is_the_box_qp(testbed: Any):
    case = _instances(testbed, 1, seed=2)[0]
    u, sigma = solve_soft_qp(
        case["h"], case["g"], case["lo"], case["hi"], np.zeros((0, 10)), np.zeros(0), np.zeros(0), 1.0, 1.0
    )
    assert sigma == 0.0
    np.testing.assert_allclose(u, solve_box_qp(case["h"], case["g"], case["lo"], case["hi"]), atol=1e-7)


def test_a_wrong_answer_raises(testbed: Any, monkeypatch: pytest.MonkeyPatch):
    """The KKT check uses its own multipliers: a solver answer moved by 1e-4 Nm is refused."""
    cases = _instances(testbed, 10, seed=4)
    hard = next(c for c in cases if _solve(c)[1] == 0.0)
    soft = next(c for c in cases if _solve(c)[1] > 0.0)
    solve = reference._solve_qp

    def off(*args: Any) -> np.ndarray:
        z = solve(*args)
        z[1] += 1e-4 if z[1] < args[3][1] - 1e-3 else -1e-4
        return z

    monkeypatch.setattr(reference, "_solve_qp", off)
    for case in (hard, soft):
        with pytest.raises(RuntimeError, match="KKT conditions not met"):
            _solve(case)


@pytest.mark.parametrize(
    "change, expect",
    [
        ({"h": np.ones((10, 9))}, "H must be a square matrix"),
        ({"g": np.zeros(9)}, "G must have shape (10,)"),
        ({"rows": np.zeros((20, 9))}, "rows must be an (r, 10) matrix"),
        ({"rhs": np.zeros(19)}, "rhs and scales must have shape (20,)"),
        ({"scales": np.zeros(20)}, "every scale must be > 0"),
        ({"weight": 0.0}, "weight must be a finite number > 0"),
        ({"weight": math.inf}, "weight must be a finite number > 0"),
        ({"rho": -1.0}, "rho must be a finite number > 0"),
        ({"lo": np.full(10, 200.0)}, "lo must be <= hi"),
        ({"rhs": np.full(20, math.nan)}, "must be finite"),
    ],
)
def test_bad_input(testbed: Any, change: dict[str, Any], expect: str):
    case = {**_instances(testbed, 1, seed=2)[0], **change}
    with pytest.raises(ValueError) as info:
        _solve(case)
    assert expect in str(info.value) and "\n" not in str(info.value)
    with pytest.raises(ValueError, match="solver must be one of qpoases, daqp"):
        _solve(_instances(testbed, 1, seed=2)[0], solver="osqp")

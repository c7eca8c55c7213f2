"""The accuracy the solver promises, on instance sets the tests draw themselves.

Targets (the solver issue): worst first-move error, cold start, at most 1e-2 Nm in float and 1e-4
Nm in double, on random QPs (interior and saturated) and on the QPs the closed loops of the
paper's step and contact scenarios pose. The generated C (through cffi) and its numpy twin are
both compared with the exact box-QP solution of the double-precision QP (KKT-checked dual active
set, itself checked against qpOASES in test_numerics).
"""

from __future__ import annotations

import functools

import numpy as np
import pytest
from conftest import example_dict, with_precision

import fjgen
from fjgen.cli import design_warnings
from fjgen.emit import report_data
from fjgen.solvers import instances, twin
from fjgen.solvers.analysis import ACCURACY_TARGET, das_survey
from fjgen.studies import instances as loop_instances


@functools.cache
def closed_loop(name: str) -> np.ndarray:
    """The constrained ticks of both scenarios, thinned to at most about 300 (the states do not
    depend on the precision: the loop runs with the exact solver)."""
    des = fjgen.design(fjgen.load_config(example_dict(name)))
    inputs = loop_instances.closed_loop_inputs(des)
    constrained = inputs[instances.first_move_errors(des, 0, inputs).constrained]
    return constrained[:: max(1, len(constrained) // 300)]


def check_set(build, name: str, precision: str, inputs: np.ndarray) -> instances.Errors:
    """The active set (testbed's auto now takes the explicit law: tests/test_explicit_c.py)."""
    data = with_precision(example_dict(name), precision, method="active_set")
    cfg = fjgen.load_config(data)
    des = fjgen.design(cfg)
    jd = des.joints[0]
    assert jd.solver.method == "active_set"
    twin_err = instances.first_move_errors(des, 0, inputs)
    # the generated C on the same instances, cold (solve_qp), bit for bit the twin
    ctl = build(data)
    x, xd, lo, hi = instances.qp_data(jd, inputs, 0)
    dt = des.dtype
    lo_t, hi_t = twin.input_bounds(dt, jd.config.tau_m_min, jd.config.tau_m_max, inputs[:, 4, 0])
    c_first = np.array(
        [ctl.solve_qp(x[k], xd[k], float(lo_t[k]), float(hi_t[k]))[0] for k in range(len(x))], float
    )
    u_twin, _ = twin.solve(
        jd.tables, x.T.astype(dt), xd.T.astype(dt), lo_t, hi_t, np.zeros((jd.moves, len(x)), dt)
    )
    assert np.array_equal(c_first, u_twin[0].astype(float))
    return twin_err


@pytest.mark.parametrize("precision", ["float", "double"])
@pytest.mark.parametrize("name", ["testbed", "paper_sim"])
def test_first_move_error_random_qps(build, name, precision):
    des = fjgen.design(fjgen.load_config(with_precision(example_dict(name), precision)))
    inputs = instances.random_inputs(des, 300, seed=424242)  # not a seed the generator uses
    err = check_set(build, name, precision, inputs)
    assert err.constrained.sum() > 250  # mostly saturated: the hard cases
    assert err.worst <= ACCURACY_TARGET[precision], err.worst


@pytest.mark.parametrize("precision", ["float", "double"])
@pytest.mark.parametrize("name", ["testbed", "paper_sim"])
def test_first_move_error_closed_loop_qps(build, name, precision):
    inputs = closed_loop(name)
    assert len(inputs) > 100
    err = check_set(build, name, precision, inputs)
    assert err.worst <= ACCURACY_TARGET[precision], err.worst


#: "Far above" the chosen budget: this many times it.
FAR = 20


@pytest.mark.parametrize("name", ["testbed", "paper_sim", "arm7"])
def test_budget_covers_every_instance_of_the_search(name):
    """The chosen budget is never the limit on the analysis set: with a budget FAR times larger
    no instance needs more changes than the chosen budget allows, none reaches even the larger
    cap, and the costliest tick is the same (so the accuracy figure is that of a finished solve)."""
    data = example_dict(name)
    data["solver"] = {"method": "active_set"}  # auto may take the explicit law, which has no budget
    des = fjgen.design(fjgen.load_config(data))
    for jd in des.joints:
        assert jd.solver.method == "active_set", jd.config.name
        budget = jd.tables.iterations
        most, cost, hits = das_survey(jd.tables, jd.config, budget)
        most_far, cost_far, hits_far = das_survey(jd.tables, jd.config, FAR * budget)
        assert hits_far == 0, jd.config.name  # every instance finishes below the larger cap
        assert most_far < budget, (jd.config.name, most_far, budget)  # ... and below the budget
        assert (most, cost, hits) == (most_far, cost_far, 0), jd.config.name
        assert most_far == jd.solver.worst_changes, jd.config.name


def test_too_small_a_budget_warns():
    data = with_precision(example_dict("paper_sim"), "float", method="active_set", iterations=3)
    des = fjgen.design(fjgen.load_config(data))
    assert des.joints[0].accuracy.worst_first_move_error > 1e-2
    (msg,) = [w for w in design_warnings(des) if "budget" in w]
    assert "active_set budget of 3" in msg and "raise solver.iterations" in msg


def test_fast_gradient_without_budget_gets_one_that_meets_the_target():
    """method: fast_gradient without iterations searches the budget (testbed: a few hundred)."""
    data = with_precision(example_dict("testbed"), "double", method="fast_gradient")
    jd = fjgen.design(fjgen.load_config(data)).joints[0]
    assert jd.solver.method == "fast_gradient" and jd.solver.chosen_by == "analysis"
    assert jd.accuracy.worst_first_move_error <= 1e-4
    assert 100 < jd.tables.iterations <= 4096


def test_auto_weighs_every_kind_and_reports_them():
    """testbed: auto weighs both selection rules of the active set, the fast gradient method and
    the explicit law, and takes the law (its certified worst case is far below the active set's
    bound at its budget, and its tables fit the cap); the certificate is in report.json."""
    des = fjgen.design(fjgen.load_config(example_dict("testbed")))
    data = report_data(des)["joints"][0]["solver"]
    assert data["method"] == "explicit" and data["chosen_by"] == "analysis"
    text = " ".join(data["options"])
    assert "largest violation" in text and "largest dual gain" in text and "fast gradient" in text
    assert "explicit law:" in text and "so the explicit law is used" in text
    cert = data["explicit"]
    assert cert["table_bytes"] <= des.config.solver.max_table_bytes
    assert cert["certified_m4_instructions"] < des.joints[0].solver.bound_estimate * 10
    assert set(cert) >= {"regions", "laws", "tree_nodes", "tree_depth_max", "table_bytes",
                         "certified_m4_instructions"}

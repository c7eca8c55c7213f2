"""``fjgen simulate --plot`` shows what a run is judged against: q_d, tau_d and the bound of
mpc.constraints, the motor limits, the fault windows and the run without the faults."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("matplotlib")

from fjgen.sim.closed_loop import Trajectory  # noqa: E402
from fjgen.sim.faults import Fault  # noqa: E402
from fjgen.sim.plots import overview, overview_figure  # noqa: E402


def _trajectory(faults: tuple[Fault, ...] = (), offset: float = 0.0) -> Trajectory:
    t = np.arange(300) / 1000.0
    col = (np.sin(20 * t) + offset)[:, None]
    return Trajectory(
        t, 0.25 * col, col, 0.25 * col, 30 * col, 25 * col, 90 * col, 90 * col, np.zeros((300, 1)),
        np.zeros((300, 1)), np.array([0.25]), ("j1",), "mnr", "step", np.array([-100.0]), np.array([100.0]),
        faults=faults,
    )  # fmt: skip


def _labels(ax) -> list[str]:
    return ax.get_legend_handles_labels()[1]


def test_overview_draws_limits_reference_bounds_faults_and_the_fault_free_run(tmp_path):
    fault = Fault("spike", 100, 50, 0, "tau", 5.0)
    faulted, clean = _trajectory((fault,), 0.1), _trajectory()
    fig = overview_figure(faulted, clean, (-80.0, 80.0))
    q_ax, tau_ax, tau_m_ax, e_ax = fig.axes[:4]
    for ax in (q_ax, tau_ax, tau_m_ax, e_ax):
        assert {"without the faults", "with the faults", "fault"} <= set(_labels(ax))
        # the fault window, shaded from its first tick to the tick after its last, in seconds
        (span,) = ax.patches
        x0, x1 = span.get_x(), span.get_x() + span.get_width()
        assert x0 == pytest.approx(0.100) and x1 == pytest.approx(0.150)

    def hlines(ax) -> set[float]:
        return {float(line.get_ydata()[0]) for line in ax.lines if len(set(line.get_ydata())) == 1}

    assert "q_d" in _labels(q_ax) and 0.25 in hlines(q_ax)
    assert "tau_d" in _labels(tau_ax) and {-80.0, 80.0} <= hlines(tau_ax)
    assert "motor limits" in _labels(tau_m_ax) and {-100.0, 100.0} <= hlines(tau_m_ax)
    # the grey line is the fault-free run itself
    grey = next(line for line in tau_m_ax.lines if line.get_label() == "without the faults")
    np.testing.assert_array_equal(grey.get_ydata(), clean.tau_m[:, 0])
    overview(faulted, tmp_path / "f.png", clean, (-80.0, 80.0))
    assert (tmp_path / "f.png").stat().st_size > 10000


def test_overview_without_faults_or_bounds(tmp_path):
    fig = overview_figure(_trajectory())
    assert "motor limits" in _labels(fig.axes[2]) and "mpc.constraints.tau" not in _labels(fig.axes[1])
    assert not any(ax.patches for ax in fig.axes[:4])

"""The QP instances the closed loops of the paper's scenarios pose: every tick's controller inputs,
for the tests, the benchmarks and the firmware harness to replay through the solvers
(:mod:`fjgen.solvers.instances` scores them)."""

from __future__ import annotations

import numpy as np

from ..design import Design
from ..sim.closed_loop import closed_loop_inputs as _run


def closed_loop_inputs(
    des: Design, scenarios: tuple[str, ...] = ("step", "contact"), backend: str = "exact"
) -> np.ndarray:
    """Every tick's inputs in the closed loops of ``scenarios``, each QP solved exactly (or by the
    generated C with ``backend="c"``), shape (ticks, 6, joints) as :mod:`fjgen.solvers.instances`."""
    return _run(des.config, scenarios, backend)

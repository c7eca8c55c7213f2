"""The drive processors fjgen prices a controller on: each cpu's compiler flags, the QEMU board
that models it, whether its FPU does double precision, and the cycles-per-instruction figure the
time estimate uses (QEMU counts instructions, not cycles; the figure is an assumption, stated in
report.md beside every time it produces, and a config may override it).

The instruction model itself (:mod:`fjgen.solvers.cost`) is calibrated on the Cortex-M4F in single
precision; :attr:`Cpu.model_scale` carries it to the other cpus and precisions where QEMU shows
that it holds (tests/test_firmware.py proves each scale with the model's margin). A pair with no
scale (double precision in software floating point) has no certified figure.
"""

from __future__ import annotations

from dataclasses import dataclass, field


@dataclass(frozen=True)
class Cpu:
    """One drive processor."""

    name: str  #: the config's ``target.cpu``
    board: str  #: QEMU ``-M`` machine that models it
    qemu_cpu: str  #: QEMU ``-cpu``
    gcc_flags: tuple[str, ...]  #: arm-none-eabi-gcc flags of its FPU and instruction set
    double_fpu: bool  #: the FPU does double precision (else double runs in software)
    cycles_per_instruction: float  #: default of ``target.cycles_per_instruction``
    cpi_basis: str  #: why that figure, one line for report.md
    #: ``{precision: factor}``: the M4F single-precision instruction model times this factor
    #: bounds this cpu's counts (with :data:`fjgen.solvers.cost.MODEL_MARGIN_PERCENT`)
    model_scale: dict[str, float] = field(default_factory=dict)


CPUS: dict[str, Cpu] = {
    "cortex-m4f": Cpu(
        "cortex-m4f",
        "mps2-an386",
        "cortex-m4",
        ("-mcpu=cortex-m4", "-mthumb", "-mfpu=fpv4-sp-d16", "-mfloat-abi=hard"),
        False,
        1.25,
        "3-stage pipeline, single-cycle MAC, 1-cycle FPU ops; loads and branches add about a quarter",
        {"float": 1.0},
    ),
    "cortex-m7": Cpu(
        "cortex-m7",
        "mps2-an500",
        "cortex-m7",
        ("-mcpu=cortex-m7", "-mthumb", "-mfpu=fpv5-d16", "-mfloat-abi=hard"),
        True,
        1.0,
        "6-stage dual-issue pipeline with caches on; dual issue offsets load-use and branch stalls",
        # measured (tests/bench/firmware.py --scales, arm-none-eabi-gcc 12 -O2, QEMU 7.2): counts up
        # to 1.031 x the M4F estimate in float (paper_sim), 1.018 x in double (testbed's explicit law)
        {"float": 0.99, "double": 0.97},
    ),
    "cortex-m33": Cpu(
        "cortex-m33",
        "mps2-an505",
        "cortex-m33",
        ("-mcpu=cortex-m33", "-mthumb", "-mfpu=fpv5-sp-d16", "-mfloat-abi=hard"),
        False,
        1.25,
        "3-stage pipeline like the M4F's; single-precision FPU",
        # measured likewise: counts up to 1.041 x the M4F estimate in float (paper_sim); double runs
        # in software floating point and has no model
        {"float": 1.0},
    ),
}

DEFAULT_CPU = "cortex-m4f"
DEFAULT_CLOCK_HZ = 168e6
DEFAULT_PERIOD_SHARE = 0.5

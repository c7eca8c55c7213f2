"""Real time: the certified worst case of one step on the drive's processor against its period.

Each joint's solver carries a bound on the Cortex-M4F instructions of its tick in single precision
(the cost model of :mod:`fjgen.solvers.cost` with its margin, which tests/test_firmware.py proves on
QEMU): the explicit law's deepest path, the fast gradient method's fixed budget, the active set's
dearest sequence of changes (certified for every input, or at a sampled budget). The cpu of the
config's ``target:`` section scales that bound by the factor QEMU proves for the cpu and precision
(:attr:`fjgen.cpus.Cpu.model_scale`); a pair with no factor (double precision in software floating
point) has no bound. The whole step is the sum over its joints. The time is the instructions times
the cycles per instruction over the clock, an estimate whose assumption report.md states: QEMU counts
instructions, not cycles.

A step fits when its time is at most ``target.period_share`` of the control period; a joint fits
when it takes at most its even share of that (the allowed share over the number of joints).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from .config import Config
from .cpus import CPUS
from .design import Design, JointDesign
from .solvers.cost import on_cpu
from .solvers.kinds import kind_of_tables


@dataclass(frozen=True)
class JointTiming:
    """One joint's certified worst case on the target."""

    name: str
    method: str  #: the solver kind
    instructions: int | None  #: on the target cpu; None where the cpu and precision have no model
    certified: bool  #: True: for every input; False: at a budget found by sampling, or no model
    fits: bool  #: within its even share of the allowed part of the period


@dataclass(frozen=True)
class Timing:
    """The whole step's certified worst case against the period (report.json ``timing``)."""

    cpu: str
    clock_hz: float
    cycles_per_instruction: float
    cpi_basis: str
    period_s: float
    period_share: float  #: allowed share of the period
    instructions: int | None  #: the whole step; None where some joint has no model
    seconds: float | None
    share: float | None  #: of the period
    fits: bool
    certified: bool  #: every joint's figure holds for every input
    joints: tuple[JointTiming, ...]
    advice: tuple[str, ...]  #: what would fit, when the step does not

    def as_dict(self) -> dict[str, Any]:
        """report.json's ``timing`` object."""
        return {
            "cpu": self.cpu,
            "clock_hz": self.clock_hz,
            "cycles_per_instruction": self.cycles_per_instruction,
            "period_s": self.period_s,
            "period_share": self.period_share,
            "instructions": self.instructions,
            "seconds": self.seconds,
            "share": self.share,
            "fits": self.fits,
            "certified": self.certified,
            "joints": [
                {
                    "name": j.name,
                    "method": j.method,
                    "instructions": j.instructions,
                    "certified": j.certified,
                    "fits": j.fits,
                }
                for j in self.joints
            ],
            "advice": list(self.advice),
        }

    def warnings(self) -> list[str]:
        """One line when the step does not fit (``--strict`` makes it an error)."""
        if self.fits:
            return []
        allowed = self.period_share * self.period_s
        if self.seconds is None:
            lacking = [j.name for j in self.joints if j.instructions is None]
            head = (
                f"timing: no certified worst case on the {self.cpu} (joint{'s' if len(lacking) > 1 else ''} "
                f"{', '.join(lacking)}: double precision runs in software floating point there)"
            )
        else:
            head = (
                f"timing: the step takes up to {self.instructions:,} {self.cpu} instructions, "
                f"{self.seconds * 1e6:.1f} us at {self.clock_hz / 1e6:g} MHz and "
                f"{self.cycles_per_instruction:g} CPI, {100 * (self.share or 0):.0f} % of the "
                f"{self.period_s * 1e6:.1f} us period: "
                f"{self.seconds / allowed:.2f}x the {100 * self.period_share:g} % allowed"
            )
        return [head + ("; would fit: " + "; ".join(self.advice) if self.advice else "")]


def _joint_m4(jd: JointDesign) -> tuple[int, bool]:
    """The certified Cortex-M4F single-precision instructions of a joint's tick, and whether the
    figure holds for every input (the explicit law and the fast gradient method always; the active
    set where its certificate completed)."""
    return int(jd.solver.bound_estimate), jd.solver.certified


def _seconds(instructions: int, cfg: Config, cpi: float | None = None) -> float:
    """The time of ``instructions`` at the target's clock and CPI (or ``cpi``)."""
    t = cfg.target
    return instructions * (t.cycles_per_instruction if cpi is None else cpi) / t.clock_hz


def timing_of(design: Design) -> Timing:
    """The certified worst case of ``design``'s step on its config's target, and the verdict."""
    cfg = design.config
    t = cfg.target
    period = cfg.control_period
    allowed = t.period_share * period
    m4 = [_joint_m4(jd) for jd in design.joints]
    each = allowed / len(design.joints)
    joints = []
    for jd, (count, cert) in zip(design.joints, m4, strict=True):
        n = kind_of_tables(jd.tables).on_cpu(count, t.cpu, cfg.precision)
        joints.append(
            JointTiming(
                jd.config.name,
                jd.solver.method,
                n,
                cert and n is not None,
                n is not None and _seconds(n, cfg) <= each,
            )
        )
    total = None if any(j.instructions is None for j in joints) else sum(j.instructions or 0 for j in joints)
    seconds = None if total is None else _seconds(total, cfg)
    fits = seconds is not None and seconds <= allowed
    return Timing(
        t.cpu,
        t.clock_hz,
        t.cycles_per_instruction,
        t.cycles_per_instruction_basis,
        period,
        t.period_share,
        total,
        seconds,
        None if seconds is None else seconds / period,
        fits,
        all(j.certified for j in joints),
        tuple(joints),
        () if fits else tuple(_advice(design, sum(c for c, _ in m4))),
    )


def _advice(design: Design, m4_total: int) -> list[str]:
    """What would make the step fit, computed where it can be (rate, clock, cpu, precision) and
    named where it needs a new design (fewer bounded steps, fewer moves)."""
    cfg = design.config
    t = cfg.target
    out = []
    here = on_cpu(m4_total, t.cpu, cfg.precision)
    if here is not None:
        need = _seconds(here, cfg) / (t.period_share * cfg.control_period)
        out.append(f"control_rate_hz at most {cfg.control_rate_hz / need:.4g}")
        if t.clock_hz * need <= 2e9:
            out.append(f"clock_hz at least {t.clock_hz * need / 1e6:.4g} MHz")
    for name, cpu in CPUS.items():
        if name == t.cpu:
            continue
        n = on_cpu(m4_total, name, cfg.precision)
        if n is None:
            continue
        share = _seconds(n, cfg, cpu.cycles_per_instruction) / cfg.control_period
        if share <= t.period_share:
            out.append(f"target.cpu {name} ({100 * share:.0f} % of the period at the same clock)")
    if cfg.precision == "double":
        n = on_cpu(m4_total, t.cpu, "float")
        if n is not None:
            share = _seconds(n, cfg) / cfg.control_period
            out.append(f"precision float ({100 * share:.0f} % of the period on the {t.cpu})")
    dear = max(design.joints, key=lambda jd: jd.solver.bound_estimate)
    rows = dear.config.mpc.constraints
    iterative = kind_of_tables(dear.tables).iterative  # its tick grows with the rows and the moves
    if iterative and rows is not None:
        out.append(
            f"fewer bounded prediction steps on {dear.config.name} "
            f"(mpc.constraints.steps, now {len(rows.steps)})"
        )
    if dear.moves > 1 and iterative:
        out.append(f"fewer moves on {dear.config.name} (mpc.moves or mpc.blocking, now {dear.moves})")
    return out

"""make bench, faults in the closed loop: every fault kind of fjgen.sim.faults on the testbed
(faults from 0.1 s, in the middle of the 0.25 rad step) and on the loaded joint of
examples/testbed_gravity.yaml (faults from 1.0 s, holding the link near the horizontal), each
against the fault-free run; on the loaded joint, faults with bad ticks also with fallback zero.

    python tests/bench/faults.py [--benchmarks BENCHMARKS.md] [--doc docs/faults.md]
"""

from __future__ import annotations

import argparse
import math
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT / "codegen"))

from benchmarks import machine, update_section  # noqa: E402

import fjgen  # noqa: E402
from fjgen.sim.faults import RECOVERY_TOL_Q, RECOVERY_TOL_TAU  # noqa: E402
from fjgen.studies.fault_study import StudyRow, study  # noqa: E402

#: (example, start of every fault [s])
CASES = (("testbed", 0.1), ("testbed_gravity", 1.0))
DURATION = 2.0


def _ms(seconds: float) -> str:
    return "not back" if math.isnan(seconds) else f"{seconds * 1e3:.4g}"


def _rows(name: str, rows: list[StudyRow]) -> list[str]:
    out = []
    for row in rows:
        r, z = row.response, row.zero_policy
        zero = f"{z.max_q_deviation * 1e3:.3g} / {_ms(z.recovery_time)}" if z is not None else ""
        statuses = ", ".join(str(s) for s in r.statuses)
        out.append(
            f"| {name} | {r.label} | {statuses} | {'yes' if r.tau_m_within_limits else '**no**'} | "
            f"{r.max_q_deviation * 1e3:.3g} | {r.max_tau_deviation:.3g} | {_ms(r.recovery_time)} | "
            f"{r.final_q_error:.2g} | {zero} |"
        )
    return out


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--benchmarks", type=Path)
    ap.add_argument("--doc", type=Path, default=ROOT / "docs" / "faults.md")
    args = ap.parse_args()
    table = [
        "| joint | fault | statuses of the faulty ticks | tau_m within limits, every tick | "
        "max \\|q - q_ref\\| [mrad] | max \\|tau - tau_ref\\| [Nm] | recovery [ms] | "
        "\\|q - q_ref\\| at the end [rad] | "
        "fallback zero instead: max \\|q - q_ref\\| [mrad] / recovery [ms] |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    started = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="fjgen-faults-") as work:
        for name, start in CASES:
            cfg = fjgen.load_config(ROOT / "examples" / f"{name}.yaml")
            table += _rows(name, study(cfg, work, start=start, duration=DURATION))
    seconds = time.perf_counter() - started
    lines = [
        f"Command: `python tests/bench/faults.py --benchmarks BENCHMARKS.md` (part of `make bench`), "
        f"{machine()}, {seconds:.0f} s. The generated C through cffi, {DURATION:g} s runs of the step "
        "scenario; testbed faults start at 0.1 s (mid-step), testbed_gravity faults at 1.0 s (link held "
        "against gravity, fallback hold for 60 ticks then a 120-tick ramp). q_ref, tau_ref: the fault-free "
        f"run. Recovery: from the end of the fault until q and tau stay within {RECOVERY_TOL_Q:g} rad and "
        f"{RECOVERY_TOL_TAU:g} Nm of it; at the end: the largest |q - q_ref| over the last 0.1 s. Status "
        "-1: the controller was not called. Definitions and the bounds the tests assert: docs/faults.md.",
        "",
        *table,
    ]
    print("\n".join(lines))
    if args.benchmarks:
        update_section(
            args.benchmarks,
            "faults",
            ["## Faults in the closed loop (`make bench`)", "", *lines],
            measured=[name for name, _ in CASES],
        )
    if args.doc:
        update_section(args.doc, "faults-table", lines, measured=[name for name, _ in CASES])
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

"""BENCHMARKS.md section "timing": every example's real-time verdict on the cpu its config names,
read from the committed generated/<name>/report.json (``timing``, :mod:`fjgen.timing`).

    python tests/bench/timing.py [--benchmarks BENCHMARKS.md]
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parents[1]
sys.path.insert(0, str(HERE))

from benchmarks import update_section  # noqa: E402

#: The examples make generate writes (Makefile EXAMPLES), in its order.
EXAMPLES = (
    "sea", "paper_sim", "testbed", "arm7", "testbed_explicit", "testbed_gearbox", "testbed_gearbox_explicit"
)


def rows() -> list[str]:
    """One table row per example."""
    out = []
    for name in EXAMPLES:
        tm = json.loads((ROOT / "generated" / name / "report.json").read_text())["timing"]
        kinds = ", ".join(sorted({j["method"] for j in tm["joints"]}))
        if tm["instructions"] is None:
            figures = "no model | - | -"
        else:
            figures = f"{tm['instructions']:,} | {tm['seconds'] * 1e6:.1f} us | {100 * tm['share']:.1f} %"
        verdict = "yes" if tm["fits"] else "no: " + "; ".join(tm["advice"][:3])
        out.append(
            f"| {name} | {tm['cpu']} at {tm['clock_hz'] / 1e6:g} MHz, {tm['cycles_per_instruction']:g} CPI | "
            f"{1 / tm['period_s']:g} Hz | {len(tm['joints'])} ({kinds}) | {figures} | "
            f"{'every input' if tm['certified'] else 'sampled'} | {100 * tm['period_share']:g} % | "
            f"{verdict} |"
        )
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--benchmarks", type=Path)
    args = ap.parse_args()
    lines = [
        "## Real time on the drive: every example's verdict (`python tests/bench/timing.py`)",
        "",
        "From each example's `generated/<name>/report.json` (`timing`): the whole step's certified worst "
        "case on the cpu of its `target:` section (the cost model with its margin, carried to the cpu by "
        "the factor tests/test_firmware.py proves on QEMU), the time at the clock and CPI the config "
        "states, and whether it fits the allowed share of the control period. The QEMU counts beside "
        "these bounds are in the firmware section.",
        "",
        "| example | cpu | rate | joints (kinds) | instructions | time | share of the period | "
        "bound holds for | allowed | fits? |",
        "|---|---|---|---|---|---|---|---|---|---|",
        *rows(),
    ]
    print("\n".join(lines))
    if args.benchmarks:
        update_section(args.benchmarks, "timing", lines, measured=list(EXAMPLES))
    return 0


if __name__ == "__main__":
    sys.exit(main())

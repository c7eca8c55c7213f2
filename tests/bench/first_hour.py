"""The first hour of a new user (issue 21), timed as the user meets it: whole commands in fresh
processes, a fresh design and build cache for each cold run, the same cache for the warm one.

Wall-clock seconds of single runs on a shared machine: the figures say what a user waits, not a
regression gate (the load at the time is stated). Writes the ``first-hour`` section of BENCHMARKS.md.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from benchmarks import machine, update_section

ROOT = Path(__file__).resolve().parents[2]
FJGEN = [sys.executable, "-m", "fjgen.cli"]


def timed(args: list[str], cache: Path, cwd: Path) -> float:
    """Seconds of one command with ``cache`` as its design and build cache; it must succeed."""
    env = {**os.environ, "FJGEN_CACHE_DIR": str(cache)}
    start = time.perf_counter()
    subprocess.run(FJGEN + args, cwd=cwd, env=env, check=True, capture_output=True)
    return time.perf_counter() - start


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--benchmarks", type=Path, default=ROOT / "BENCHMARKS.md")
    args = p.parse_args()
    rows = []
    load = os.getloadavg()[0]
    with tempfile.TemporaryDirectory(prefix="fjgen-first-hour-") as tmp:
        work = Path(tmp)
        for name, cmd in (
            (
                "`fjgen --config examples/sea.yaml` (one joint, explicit law)",
                ["--config", "examples/sea.yaml"],
            ),
            (
                "`fjgen simulate --config examples/testbed.yaml`",
                ["simulate", "--config", "examples/testbed.yaml"],
            ),
        ):
            cache = work / f"cache{len(rows)}"
            full = [*cmd, "-q"] if cmd[0] == "simulate" else [*cmd, "-o", str(work / "out"), "--force", "-q"]
            cold = timed(full, cache, ROOT)
            warm = timed(full, cache, ROOT)
            rows.append(f"| {name} | {cold:.1f} s | {warm:.1f} s |")
        sweep = [
            "sweep",
            "--config",
            "examples/testbed.yaml",
            "--vary",
            "mpc.q_tau=100:1000:log:3",
            "--controller",
            "mnr,mcr",
            "--scenario",
            "step",
            "--out",
            str(work / "sweep"),
            "-q",
        ]
        cold = timed(sweep, work / "cache_sweep", ROOT)
        rows.append(f"| six-controller weight sweep (`{' '.join(sweep[:9])} ...`) | {cold:.1f} s | - |")
    lines = [
        "## The first hour of a new user (tests/bench/first_hour.py)",
        "",
        f"Machine: {machine()}; load average {load:.2f} when it started. Wall-clock seconds of one run "
        "each, in fresh processes; cold: an empty design and build cache, warm: the same command again.",
        "",
        "| command | cold | warm |",
        "|---|---|---|",
        *rows,
    ]
    update_section(args.benchmarks, "first-hour", lines, measured=["sea", "testbed"])
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    sys.exit(main())

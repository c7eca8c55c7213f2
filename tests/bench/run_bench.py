"""Speed of the closed loop and of the controller calls, side by side in one run.

    python tests/bench/run_bench.py [--benchmarks BENCHMARKS.md] [--repeats 5]

Medians over repeats, with ratios, on this machine (stated in the output): the machine is shared
and noisy, so nothing here is asserted by a test.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parents[1]


from benchmarks import machine, update_section  # noqa: E402

import fjgen  # noqa: E402
from fjgen.sim import simulate  # noqa: E402
from fjgen.solvers import instances  # noqa: E402


def closed_loop(cfg, scenario, controller, repeats, workdir, backend="c"):
    # the Python tick loop, so the cffi step and its numpy twin are compared in the same loop (the
    # C loop that simulate runs by default: tests/bench/sim_speed.py)
    runs = [
        simulate(cfg, scenario, controller, workdir=workdir, backend=backend, engine="python")
        for _ in range(repeats)
    ]
    loop = statistics.median(r.loop_seconds for r in runs)
    return runs[0].t[-1] + cfg.control_period, loop


def call_times(cfg, workdir, n=20000):
    ctl = fjgen.build(cfg, workdir)
    tw = ctl.design.step_twin(0)
    inputs = instances.random_inputs(ctl.design, n, 0)[:, :5, 0]  # joint 0's ticks (the testbed has one)
    out = {}
    for label, fn in (("cffi step", ctl.step), ("numpy twin step", tw.step)):
        samples = []
        for _ in range(5):
            m = n if label == "cffi step" else n // 20
            t0 = time.perf_counter()
            for row in inputs[:m]:
                fn(*row)
            samples.append((time.perf_counter() - t0) / m)
        out[label] = statistics.median(samples)
    return out


def solver_label(cfg) -> str:
    """What the generated solver of joint 0 runs, read from its design (not a fixed text)."""
    jd = fjgen.design(cfg).joints[0]
    t = jd.tables
    if jd.solver.method == "active_set":
        rule = "largest dual gain" if t.selection else "largest violation"
        return (
            f"dual active set, at most {t.iterations} changes of the active set (rule: {rule}"
            f"{', with refinement' if t.refine else ''}; the analysis set needs {jd.solver.worst_changes})"
        )
    return f"fast gradient, {t.iterations} iterations"


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--benchmarks", type=Path)
    ap.add_argument("--repeats", type=int, default=5)
    args = ap.parse_args()
    bed = fjgen.load_config(ROOT / "examples" / "testbed.yaml")
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        wd = Path(tmp)
        for scenario, controller, backend in (
            ("step", "mnr", "c"),
            ("step", "mcr", "c"),
            ("step", "fbl-sat", "c"),
            ("step", "mnr", "twin"),
            ("contact", "mnr", "c"),
        ):
            sim_s, loop_s = closed_loop(bed, scenario, controller, args.repeats, wd, backend)
            rows.append((scenario, controller, backend, sim_s, loop_s, sim_s / loop_s))
            print(
                f"{scenario} {controller} ({backend}): {sim_s:.2f} s simulated in {loop_s:.3f} s "
                f"= {sim_s / loop_s:.1f}x real time"
            )
        calls = call_times(bed, wd)
    for k, v in calls.items():
        print(f"{k}: {v * 1e6:.2f} us per call")
    if args.benchmarks:
        lines = [
            "## Closed loop and controller calls (`make bench`)",
            "",
            f"On {machine()}; medians of {args.repeats} runs; the testbed config (one joint, 3 kHz, "
            f"float, {solver_label(bed)}), the Python tick loop (`engine=\"python\"`) alone (the build "
            "excluded). Real-time factor = simulated time / wall time. The loop in one C call that "
            "`simulate` runs by default is in the next section.",
            "",
            "| scenario | controller | backend | simulated s | wall s | x real time |",
            "|---|---|---|---|---|---|",
        ]
        for sc, c, b, sim_s, loop_s, f in rows:
            lines.append(f"| {sc} | {c} | {b} | {sim_s:.2f} | {loop_s:.3f} | {f:.1f} |")
        ratio = calls["numpy twin step"] / calls["cffi step"]
        lines += [
            "",
            "| call | us per call |",
            "|---|---|",
            *[f"| {k} | {v * 1e6:.2f} |" for k, v in calls.items()],
            "",
            f"The cffi step is {ratio:.0f}x faster than the numpy twin of the same C code. In this loop "
            "the contact scenario integrates the nonlinear plant (end stop) with RK4 substeps in numpy, "
            "which dominates its wall time.",
        ]
        update_section(args.benchmarks, "bench", lines, measured=["testbed"])
    return 0


if __name__ == "__main__":
    sys.exit(main())

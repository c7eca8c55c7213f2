"""Closed-loop speed of the two engines of ``fjgen.sim.simulate`` side by side, and sweep
throughput on one and two Dask workers, in one run.

    python tests/bench/sim_speed.py [--benchmarks BENCHMARKS.md] [--repeats 3] [--runs 5]

Real-time factor = simulated time / wall time of the tick loop (builds excluded), medians over
``--repeats`` runs on one core: the Python tick loop (``engine="python"``) and the loop in one C
call (``engine="c"``, the default). Sweep: ``fjgen.studies.sweep`` on a LocalCluster of 1 and 2 worker
processes (one thread each), a plant-mismatch sweep of the testbed whose controllers are built
and designed on every worker before the clock starts; runs per second = runs / wall time of the
sweep (task scheduling, metrics and the per-run report lookup included), scaling efficiency =
rate(2) / (2 rate(1)). The machine is shared and noisy, so nothing here is asserted by a test.
"""

from __future__ import annotations

import argparse
import logging
import os
import statistics
import sys
import tempfile
from pathlib import Path
from typing import Any

HERE = Path(__file__).resolve().parent
ROOT = HERE.parents[1]

from benchmarks import machine, update_section  # noqa: E402

import fjgen  # noqa: E402
from fjgen.sim import simulate  # noqa: E402

EXAMPLES = ROOT / "examples"
CONFIGS = ("testbed", "paper_sim", "arm7")
#: The sweep: 5 x 4 plant mismatches, both scenarios, one MPC and saturated FBL.
SWEEP_AXES = ("joints.*.plant.stiffness=-20%:+20%:5", "joints.*.plant.motor_inertia=-10%:+10%:4")
SWEEP_SCENARIOS = ("step", "contact")
SWEEP_CONTROLLERS = ("mnr", "fbl-sat")


def real_time(cfg: Any, scenario: str, engine: str, repeats: int, workdir: Path) -> tuple[float, float]:
    """Simulated seconds and the median x real time of ``repeats`` runs."""
    runs = [simulate(cfg, scenario, "mpc", workdir=workdir, engine=engine) for _ in range(repeats)]
    sim_s = float(runs[0].t[-1] + cfg.control_period)
    return sim_s, sim_s / statistics.median(r.loop_seconds for r in runs)


def _warm(data: dict[str, Any], controllers: tuple[str, ...], cache: str) -> None:
    """On a worker: design and load every controller of the sweep, as its first runs would."""
    from fjgen.studies.sweep import build_for_sweep, controller_config, m4_cost
    from fjgen.tune import config_from_mapping

    cfg = config_from_mapping(data)
    fjgen.design(cfg)
    for ctl in controllers:
        cc = controller_config(cfg, ctl)
        if cc is not None:
            build_for_sweep(cc, Path(cache))
            m4_cost(cc)


def sweep_rate(workers: int, cache: Path, out: Path) -> tuple[int, float, int]:
    """Runs, runs per second and failed runs of the sweep on ``workers`` LocalCluster workers."""
    import yaml
    from distributed import Client, LocalCluster

    from fjgen.studies.sweep import parse_vary, sweep

    path = EXAMPLES / "testbed.yaml"
    data = yaml.safe_load(path.read_text())
    with (
        LocalCluster(
            n_workers=workers,
            threads_per_worker=1,
            processes=True,
            dashboard_address=None,
            silence_logs=logging.ERROR,
        ) as cluster,
        Client(cluster) as client,
    ):
        client.run(_warm, data, SWEEP_CONTROLLERS, str(cache))
        res = sweep(
            path,
            [parse_vary(a) for a in SWEEP_AXES],
            SWEEP_SCENARIOS,
            SWEEP_CONTROLLERS,
            out,
            scheduler=cluster.scheduler_address,
            cache=str(cache),
            progress=False,
            plots=False,
        )
    failed = sum(r["status"] != "ok" for r in res.rows)
    return res.ran, res.ran / res.seconds, failed


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--benchmarks", type=Path)
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args()
    load = os.getloadavg()[0]
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        wd = Path(tmp)
        for name in CONFIGS:
            cfg = fjgen.load_config(EXAMPLES / f"{name}.yaml")
            simulate(cfg, "step", "mpc", duration=0.01, workdir=wd)  # the build, outside the clock
            for scenario in ("step", "contact"):
                sim_s, old = real_time(cfg, scenario, "python", args.repeats, wd)
                _, new = real_time(cfg, scenario, "c", max(5, args.repeats), wd)
                rows.append((name, cfg, scenario, sim_s, old, new))
                print(f"{name} {scenario}: python loop {old:.1f}x, C loop {new:.1f}x real time")
        rates = {}
        for workers in (1, 2):
            ran, rate, failed = sweep_rate(workers, wd / "cache", wd / f"sweep{workers}")
            rates[workers] = (ran, rate, failed)
            print(f"sweep on {workers} worker(s): {ran} runs, {rate:.1f} runs/s ({failed} not ok)")
    efficiency = rates[2][1] / (2 * rates[1][1])
    print(f"scaling efficiency 1 -> 2 workers: {100 * efficiency:.0f} %")
    if args.benchmarks:
        lines = [
            "## Closed-loop engines and sweep throughput (`make bench`: tests/bench/sim_speed.py)",
            "",
            f"On {machine()} (load average {load:.1f} when it started: the machine is shared, "
            "so other processes take their part of both cores), in one run; x real time = "
            "simulated time / wall time of the tick loop (the build excluded), medians of "
            f"{args.repeats} runs (C: {max(5, args.repeats)}), one core each. `python`: the tick "
            'loop of `closed_loop.py` (`simulate(..., engine="python")`); `C`: the whole run in one '
            'call of `fjsim.c` with the generated step (`engine="c"`, what `simulate` runs by default). '
            "Controller `mpc` (as configured); the contact scenario is the nonlinear end-stop plant "
            "(RK4 substeps), the step the exact discrete map. Targets: 100x (step) and 50x (contact).",
            "",
            "| config | joints | rate | scenario | simulated s | python x real time | C x real time "
            "| speed-up |",
            "|---|---|---|---|---|---|---|---|",
        ]
        for name, cfg, sc, sim_s, old, new in rows:
            lines.append(
                f"| {name} | {len(cfg.joints)} | {cfg.control_rate_hz:g} Hz | {sc} | {sim_s:.2f} | "
                f"{old:.1f} | {new:.0f} | {new / old:.0f}x |"
            )
        lines += [
            "",
            f"Sweep (`fjgen.studies.sweep` on a `distributed.LocalCluster`, one thread per worker process): "
            f"the testbed over {' and '.join(f'`{a}`' for a in SWEEP_AXES)}, scenarios "
            f"{', '.join(SWEEP_SCENARIOS)}, controllers {', '.join(SWEEP_CONTROLLERS)}; controllers "
            "designed and built on every worker first, then the wall time of the sweep (scheduling, "
            "metrics and the per-run lookup of the Cortex-M4F cost included).",
            "",
            "| workers | runs | runs per second | not ok |",
            "|---|---|---|---|",
            *[f"| {w} | {ran} | {rate:.1f} | {failed} |" for w, (ran, rate, failed) in rates.items()],
            "",
            f"Scaling efficiency from 1 to 2 workers: {100 * efficiency:.0f} % "
            "(rate on 2 / (2 x rate on 1)).",
        ]
        update_section(args.benchmarks, "sim-speed", lines, measured=list(CONFIGS))
    return 0


if __name__ == "__main__":
    sys.exit(main())

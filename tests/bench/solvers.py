"""The generated solver beside the peers, on the same QP instances, in one run.

    python tests/bench/solvers.py [--benchmarks BENCHMARKS.md] [--instances 400] [--figures DIR]

For testbed and paper_sim in float and double, on two instance sets (random QPs, and the QPs the
closed loops of the paper's step and contact scenarios pose), the generated code as the offline
analysis configures it and the fast gradient method at 30 iterations (C harness timed per
instance with clock_gettime, and through cffi) against DAQP, OSQP (default and tight), qpOASES
through casadi, and the exact reference (KKT-checked dual active set in double). Per solver: the
median and mean time per constrained solve and the max and 95th percentile first-move error over
the instances with an active bound. Then accuracy against the budget for both solver kinds
(figures), and the closed loops against the exactly solved closed loop. Peers are the `bench`
extra (pip install '.[bench]'); a missing one is reported, not fatal.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import yaml

HERE = Path(__file__).resolve().parent
ROOT = HERE.parents[1]

from benchmarks import machine, update_section  # noqa: E402

import fjgen  # noqa: E402
from fjgen.resources import runtime_source  # noqa: E402
from fjgen.solvers.reference import solve_box_qp  # noqa: E402

HARNESS = r"""
#define _POSIX_C_SOURCE 199309L
#include <stdio.h>
#include <stdlib.h>
#include <time.h>
#include "PREFIX.h"
int main(int argc, char **argv)
{
    static PREFIX_workspace ws;
    PREFIX_real u[UPPER_MAX_MOVES];
    int iters;
    long n, k, rep, reps = atol(argv[2]);
    FILE *f = fopen(argv[1], "rb");
    double *d;
    struct timespec t0, t1;
    double first = 0.0;
    (void)argc;
    fread(&n, sizeof n, 1, f);
    d = malloc(sizeof(double) * 6 * (size_t)n);
    fread(d, sizeof(double), 6 * (size_t)n, f);
    fclose(f);
    PREFIX_init(&ws);
    for (k = 0; k < n; ++k) {
        const double *r = &d[6 * k];
        const PREFIX_real x[2] = {(PREFIX_real)r[0], (PREFIX_real)r[1]};
        const PREFIX_real xd[2] = {(PREFIX_real)r[2], (PREFIX_real)r[3]};
        clock_gettime(CLOCK_MONOTONIC, &t0);
        for (rep = 0; rep < reps; ++rep) {
            PREFIX_solve_qp(&ws, 0, x, xd, (PREFIX_real)r[4], (PREFIX_real)r[5], u, &iters);
            first += (double)u[0];
        }
        clock_gettime(CLOCK_MONOTONIC, &t1);
        printf("%.3f\n",
               ((double)(t1.tv_sec - t0.tv_sec) * 1e9 + (double)(t1.tv_nsec - t0.tv_nsec)) / (double)reps);
    }
    fprintf(stderr, "%g\n", first);
    return 0;
}
"""


def instance_sets(des, n: int) -> dict[str, tuple[np.ndarray, ...]]:
    """Random QPs (the report's distribution, seed 11) and the constrained QPs of the closed loops
    (step and contact, each tick solved exactly), at most ``n`` of each; (x, xd, lo, hi)."""
    from fjgen.solvers import instances
    from fjgen.studies import instances as loop_instances

    jd = des.joints[0]
    out = {}
    for label, inputs in (
        ("random", instances.random_inputs(des, n, 11)),
        ("closed loop", loop_instances.closed_loop_inputs(des)),
    ):
        x, xd, lo, hi = instances.qp_data(jd, inputs, 0)
        unc = x @ jd.U_x.T + xd @ jd.U_r.T
        constrained = ~np.all((unc >= lo[:, None]) & (unc <= hi[:, None]), axis=1)
        if label == "closed loop":
            keep = np.flatnonzero(constrained)
            keep = keep[:: max(1, len(keep) // n)][:n]
            x, xd, lo, hi = x[keep], xd[keep], lo[keep], hi[keep]
        out[label] = (x, xd, lo, hi)
    return out


def c_harness_ns(cfg, gen: Path, data: np.ndarray, reps: int) -> np.ndarray:
    """Nanoseconds per solve of each instance (mean over ``reps`` repeats), median of 3 runs."""
    prefix = cfg.name
    src = gen / "bench_main.c"
    src.write_text(HARNESS.replace("PREFIX", prefix).replace("UPPER", prefix.upper()))
    exe = gen / "bench"
    runtime = runtime_source(cfg.precision)
    subprocess.run(
        [
            "gcc",
            "-std=c99",
            "-O2",
            "-I",
            str(gen),
            str(src),
            str(gen / f"{prefix}.c"),
            str(gen / runtime),
            "-o",
            str(exe),
        ],
        check=True,
        capture_output=True,
    )
    binf = gen / "inst.bin"
    with open(binf, "wb") as fh:
        fh.write(np.int64(len(data)).tobytes())
        fh.write(np.ascontiguousarray(data, dtype=np.float64).tobytes())
    runs = [
        np.array(
            subprocess.run(
                [str(exe), str(binf), str(reps)], capture_output=True, text=True, check=True
            ).stdout.split(),
            float,
        )
        for _ in range(3)
    ]
    return np.median(np.stack(runs), axis=0)


def row(name, seconds, first, exact, mask):
    err = np.abs(np.asarray(first) - exact)[mask]
    t = np.asarray(seconds, float)[mask] if len(seconds) == len(mask) else np.asarray(seconds, float)
    return {
        "solver": name,
        "us": float(np.median(t)) * 1e6 if t.size else float("nan"),
        "mean": float(np.mean(t)) * 1e6 if t.size else float("nan"),
        "max": float(err.max()),
        "p95": float(np.percentile(err, 95)),
    }


def missing(name):
    return {
        "solver": f"{name}: not installed",
        "us": float("nan"),
        "mean": float("nan"),
        "max": float("nan"),
        "p95": float("nan"),
    }


def generated_variants(data: dict) -> list[tuple[str, dict]]:
    cfg = fjgen.load_config(data)
    jd = fjgen.design(cfg).joints[0]
    label = f"generated, {jd.solver.method} ({jd.tables.iterations}, chosen offline)"
    if jd.solver.method == "explicit":  # what solve_qp runs for it; the step is in the explicit section
        n = jd.tables.iterations
        label = f"generated, explicit: solve_qp = active set <= {n}, then the law (chosen offline)"
    fgm = dict(data, solver={"method": "fast_gradient", "iterations": 30}, name=f"{cfg.name}_fgm30")
    return [(label, data), ("generated, fast_gradient (30)", fgm)]


def bench_set(data: dict, qps: tuple[np.ndarray, ...], workdir: Path) -> list[dict]:
    cfg = fjgen.load_config(data)
    jd = fjgen.design(cfg).joints[0]
    x, xd, lo, hi = qps
    n = len(x)
    m = jd.moves
    g = x @ jd.G_x.T + xd @ jd.G_r.T
    t0 = time.perf_counter()
    exact_u = np.array([solve_box_qp(jd.H, g[k], np.full(m, lo[k]), np.full(m, hi[k])) for k in range(n)])
    ref_us = (time.perf_counter() - t0) / n * 1e6
    exact = exact_u[:, 0]
    unc = x @ jd.U_x.T + xd @ jd.U_r.T
    mask = ~np.all((unc >= lo[:, None]) & (unc <= hi[:, None]), axis=1)
    rows = [{"solver": "exact reference (Python)", "us": ref_us, "mean": ref_us, "max": 0.0, "p95": 0.0}]
    for label, d2 in generated_variants(data):
        c2 = fjgen.load_config(d2)
        ctl = fjgen.build(c2, workdir)
        dt = ctl.dtype
        first, times = [], []
        for k in range(n):
            t = time.perf_counter()
            u = ctl.solve_qp(x[k], xd[k], float(dt.type(lo[k])), float(dt.type(hi[k])))
            times.append(time.perf_counter() - t)
            first.append(float(u[0]))
        rows.append(row(f"{label}, cffi", times, first, exact, mask))
        gen = workdir / f"gen_{c2.name}"
        fjgen.generate(c2, gen, force=True)
        ns = c_harness_ns(c2, gen, np.column_stack([x, xd, lo, hi]), 200)
        rows.append(row(f"{label}, C harness", ns * 1e-9, first, exact, mask))
    try:
        import daqp

        A = np.zeros((0, m))
        sense = np.zeros(m, dtype=np.int32)
        first, times = [], []
        for k in range(n):
            xs, _, flag, info = daqp.solve(2 * jd.H, g[k], A, np.full(m, hi[k]), np.full(m, lo[k]), sense)
            times.append(info["solve_time"])
            first.append(xs[0])
        rows.append(row("DAQP (own solve time)", times, first, exact, mask))
    except ImportError:
        rows.append(missing("DAQP"))
    try:
        import osqp
        import scipy.sparse as sp

        for label, opts in (
            ("OSQP default", {}),
            ("OSQP tight", {"eps_abs": 1e-9, "eps_rel": 1e-9, "polish": True, "max_iter": 200000}),
        ):
            prob = osqp.OSQP()
            prob.setup(
                sp.csc_matrix(2 * jd.H),
                g[0],
                sp.identity(m, format="csc"),
                np.full(m, lo[0]),
                np.full(m, hi[0]),
                verbose=False,
                **opts,
            )
            first, times = [], []
            for k in range(n):
                prob.update(q=g[k], l=np.full(m, lo[k]), u=np.full(m, hi[k]))
                res = prob.solve()
                times.append(res.info.solve_time)
                first.append(res.x[0])
            rows.append(row(label + " (own solve time)", times, first, exact, mask))
    except ImportError:
        rows.append(missing("OSQP"))
    import casadi as ca

    hs = ca.DM(2 * jd.H)
    qp = ca.conic("S", "qpoases", {"h": hs.sparsity(), "a": ca.Sparsity(0, m)}, {"printLevel": "none"})
    first, times = [], []
    for k in range(n):
        t = time.perf_counter()
        r = qp(h=hs, g=g[k], lbx=lo[k], ubx=hi[k])
        times.append(time.perf_counter() - t)
        first.append(float(r["x"][0]))
    rows.append(row("qpOASES via casadi (wall, call overhead included)", times, first, exact, mask))
    return rows, int(mask.sum()), n


def budget_curves(data: dict, qps: tuple[np.ndarray, ...]) -> dict[str, list[tuple[int, float, float]]]:
    """Worst and 95th-percentile first-move error against the budget, both kinds (twin)."""
    from dataclasses import replace

    from fjgen.solvers import twin

    cfg = fjgen.load_config(data)
    jd = fjgen.design(cfg).joints[0]
    x, xd, lo, hi = qps
    m = jd.moves
    g = x @ jd.G_x.T + xd @ jd.G_r.T
    exact = np.array(
        [solve_box_qp(jd.H, g[k], np.full(m, lo[k]), np.full(m, hi[k]))[0] for k in range(len(x))]
    )
    unc = x @ jd.U_x.T + xd @ jd.U_r.T
    mask = ~np.all((unc >= lo[:, None]) & (unc <= hi[:, None]), axis=1)
    curves = {}
    for method, budgets in (
        ("active_set", list(range(1, jd.solver.worst_changes + 5))),
        ("fast_gradient", [10, 30, 100, 300, 1000, 3000, 10000]),
    ):
        d2 = dict(data, solver={"method": method, "iterations": 1}, name=f"{cfg.name}_{method}")
        t0 = fjgen.design(fjgen.load_config(d2)).joints[0].tables
        dt = t0.dtype
        pts = []
        for b in budgets:
            t = replace(t0, iterations=b)
            u, _ = twin.solve(
                t, x.T.astype(dt), xd.T.astype(dt), lo.astype(dt), hi.astype(dt), np.zeros((m, len(x)), dt)
            )
            err = np.abs(u[0].astype(float) - exact)[mask]
            pts.append((b, float(err.max()), float(np.percentile(err, 95))))
        curves[method] = pts
    return curves


def plot_curves(curves_by_config: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(10, 3.8))
    for ax, method, xlabel in (
        (axes[0], "active_set", "budget of active-set changes"),
        (axes[1], "fast_gradient", "fast gradient iterations"),
    ):
        for label, curves in curves_by_config.items():
            b, worst, p95 = zip(*curves[method], strict=True)
            (line,) = ax.semilogy(b, np.maximum(worst, 1e-14), "-o", ms=3, label=f"{label}, worst")
            ax.semilogy(b, np.maximum(p95, 1e-14), "--", color=line.get_color(), label=f"{label}, p95")
        if method == "fast_gradient":
            ax.set_xscale("log")
        ax.axhline(1e-2, color="k", lw=0.6, ls=":")
        ax.axhline(1e-4, color="k", lw=0.6, ls=":")
        ax.set_xlabel(xlabel)
        ax.set_ylabel("first-move error [Nm], cold start")
        ax.grid(True, which="both", lw=0.3)
    axes[0].legend(fontsize=6)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def closed_loop_rows(label: str, data: dict, workdir: Path) -> list[str]:
    """Each scenario run with the generated controllers and with every QP solved exactly."""
    from fjgen.sim import simulate

    lines = []
    for scenario in ("step", "contact"):
        ref = None
        runs = [("exact QP every tick", data, "exact")] + [
            (label, d2, "c") for label, d2 in generated_variants(data)
        ]
        for controller, d2, backend in runs:
            cfg = fjgen.load_config(d2)
            jd = fjgen.design(cfg).joints[0]
            reference = cfg.joints[0].mpc.reference
            tr = simulate(cfg, scenario, reference, backend=backend, workdir=workdir / f"cl_{cfg.name}")
            e = tr.tau[:, 0] - tr.tau_d[:, 0]
            dt = cfg.control_period
            cost = float(np.sum(jd.config.mpc.q_tau * e**2 + jd.config.mpc.r * tr.u[:, 0] ** 2) * dt)
            rms = float(np.sqrt(np.mean(e**2)))
            if ref is None:
                ref = (cost, tr)
                lines.append(f"| {label} | {scenario} | {controller} | {cost:.6g} | 0 | {rms:.4g} | 0 |")
                continue
            dev = float(np.max(np.abs(tr.tau_m[:, 0] - ref[1].tau_m[:, 0])))
            lines.append(
                f"| {label} | {scenario} | {controller} | {cost:.6g} | {cost / ref[0] - 1:+.2e} | {rms:.4g} "
                f"| {dev:.3g} |"
            )
    return lines


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--benchmarks", type=Path)
    ap.add_argument("--instances", type=int, default=400)
    ap.add_argument("--figures", type=Path, default=ROOT / "docs" / "figures")
    args = ap.parse_args()
    out = [
        "## Solvers side by side (`make bench`)",
        "",
        f"On {machine()}. Two instance sets per config: random QPs (the report's distribution, seed "
        "11) and the constrained QPs that the closed loops of the step and contact scenarios pose (each "
        "tick solved exactly; subsampled). Every solver gets the same instances. First-move error against "
        "the exact reference over the instances with an active bound; time per constrained solve, median "
        "and mean (C harness: per instance the mean of 200 repeats, median of 3 runs; peers: their own "
        "reported solve time). Ratios are to DAQP in the same run.",
        "",
    ]
    curves_by_config = {}
    verdicts = []
    cl = [
        "### Closed loop against the exactly solved closed loop",
        "",
        "Cost J = sum over ticks of (Q_tau e^2 + R u^2) dt with e = tau - tau_d; the change of J against "
        "the loop whose QP is solved exactly every tick (in double), the RMS torque error, and the largest "
        "difference of the motor torque from that loop. A float row differs from the exact loop also "
        "through the float data path (inputs rounded to float32, then amplified by the loop's encoder "
        "quantisation and filtered differences), whatever the solver; the double rows isolate the solver.",
        "",
        "| config | scenario | controller | J | J / J_exact - 1 | RMS e Nm "
        "| max abs(tau_m - tau_m exact) Nm |",
        "|---|---|---|---|---|---|---|",
    ]
    with tempfile.TemporaryDirectory() as tmp:
        for name in ("testbed", "paper_sim"):
            for precision in ("float", "double"):
                data = yaml.safe_load((ROOT / "examples" / f"{name}.yaml").read_text())
                data["precision"] = precision
                data["name"] = f"{name}_{precision}"
                des = fjgen.design(fjgen.load_config(data))
                sets = instance_sets(des, args.instances)
                for set_name, qps in sets.items():
                    rows, constrained, n = bench_set(data, qps, Path(tmp))
                    daqp = next((r for r in rows if r["solver"].startswith("DAQP (")), None)
                    label = (
                        f"{name} ({precision}), {set_name}: {constrained} of {n} instances with an "
                        "active bound"
                    )
                    out += [
                        f"### {label}",
                        "",
                        "| solver | us per solve, median | mean | median vs DAQP | mean vs DAQP "
                        "| max first-move error Nm | p95 Nm |",
                        "|---|---|---|---|---|---|---|",
                    ]
                    gen = next(r for r in rows if "chosen offline), C harness" in r["solver"])
                    target = 1e-2 if precision == "float" else 1e-4
                    speed = gen["us"] / daqp["us"] if daqp else float("nan")
                    verdicts.append(
                        f"| {name} {precision} | {set_name} | {gen['max']:.2g} Nm "
                        f"({'meets' if gen['max'] <= target else 'misses'} {target:g}) | {gen['us']:.3g} us, "
                        f"{speed:.2g}x DAQP ({'faster' if speed < 1 else 'slower'}) |"
                    )
                    for r in rows:
                        rm = r["us"] / daqp["us"] if daqp else float("nan")
                        rmean = r["mean"] / daqp["mean"] if daqp else float("nan")
                        out.append(
                            f"| {r['solver']} | {r['us']:.3g} | {r['mean']:.3g} | {rm:.2g}x | {rmean:.2g}x "
                            f"| {r['max']:.2g} | {r['p95']:.2g} |"
                        )
                        print(f"{label}: {r['solver']}: {r['us']:.3g} us, max {r['max']:.2g}")
                    out.append("")
                curves_by_config[f"{name} {precision}"] = budget_curves(data, sets["random"])
                cl += closed_loop_rows(f"{name} {precision}", data, Path(tmp))
    args.figures.mkdir(parents=True, exist_ok=True)
    fig = args.figures / "accuracy-vs-budget.png"
    plot_curves(curves_by_config, fig)
    out += [
        "### Accuracy against the budget",
        "",
        f"![first-move error against the budget]({fig.relative_to(ROOT).as_posix()})",
        "",
        "Worst first-move error over the random set, cold start, twin of the C code in the config's "
        "precision (dotted: the 1e-2 and 1e-4 Nm targets).",
        "",
        "| config | kind | budget: worst first-move error Nm |",
        "|---|---|---|",
    ]
    for label, curves in curves_by_config.items():
        for method, pts in curves.items():
            out.append(f"| {label} | {method} | " + ", ".join(f"{b}: {w:.2g}" for b, w, _ in pts) + " |")
    out += ["", *cl, ""]
    out += [
        "### The solver targets, from the tables above",
        "",
        "Generated solver as configured (C harness) on each set: worst first-move error against the "
        "target of its precision, median time per constrained solve against DAQP's. The Cortex-M4F "
        "instruction counts are in the firmware section (`make firmware`).",
        "",
        "| config | set | worst first-move error | median time per solve |",
        "|---|---|---|---|",
        *verdicts,
        "",
    ]
    if args.benchmarks:
        update_section(args.benchmarks, "solvers", out, measured=["testbed", "paper_sim"])
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""The generated solver beside the peers, on the same QP instances, in one run.

    python tests/bench/solvers.py [--benchmarks BENCHMARKS.md] [--instances 400]

For testbed and paper_sim in float and double, both solver kinds of the generated code (C harness
timed with clock_gettime, and through cffi) against DAQP, OSQP (default and tight), qpOASES through
casadi, and the exact reference (KKT-checked dual active set in double). Per solver: median time
per solve and the max and 95th percentile first-move error over the instances with an active bound.
Peers are the `bench` extra (pip install '.[bench]'); a missing one is reported, not fatal.
"""

from __future__ import annotations

import argparse
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import yaml

HERE = Path(__file__).resolve().parent
ROOT = HERE.parents[1]

import fjgen  # noqa: E402
from fjgen.benchmarks import machine, update_section  # noqa: E402
from fjgen.solver_design import solve_box_qp  # noqa: E402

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
    clock_gettime(CLOCK_MONOTONIC, &t0);
    for (rep = 0; rep < reps; ++rep) {
        for (k = 0; k < n; ++k) {
            const double *r = &d[6 * k];
            const PREFIX_real x[2] = {(PREFIX_real)r[0], (PREFIX_real)r[1]};
            const PREFIX_real xd[2] = {(PREFIX_real)r[2], (PREFIX_real)r[3]};
            PREFIX_solve_qp(&ws, 0, x, xd, (PREFIX_real)r[4], (PREFIX_real)r[5], u, &iters);
            first += (double)u[0];
        }
    }
    clock_gettime(CLOCK_MONOTONIC, &t1);
    printf("%.3f %g\n",
           ((double)(t1.tv_sec - t0.tv_sec) * 1e9 + (double)(t1.tv_nsec - t0.tv_nsec)) / (double)(n * reps),
           first);
    return 0;
}
"""


def instances(jd, n, seed=11):
    rng = np.random.default_rng(seed)
    lim = max(abs(jd.config.tau_m_min), abs(jd.config.tau_m_max))
    scale = np.array([1.5 * lim, 1.5 * lim * jd.natural_frequency])
    x = rng.uniform(-1, 1, (n, 2)) * scale
    xd = rng.uniform(-1, 1, (n, 2)) * scale
    a = rng.uniform(-0.3, 0.3, n) * lim
    return x, xd, jd.config.tau_m_min + a, jd.config.tau_m_max + a


def c_harness_ns(cfg, gen: Path, data: np.ndarray, reps: int) -> float:
    prefix = cfg.name
    src = gen / "bench_main.c"
    src.write_text(HARNESS.replace("PREFIX", prefix).replace("UPPER", prefix.upper()))
    exe = gen / "bench"
    runtime = "fj_mpc_f32.c" if cfg.precision == "float" else "fj_mpc_f64.c"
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
    samples = [
        float(
            subprocess.run(
                [str(exe), str(binf), str(reps)], capture_output=True, text=True, check=True
            ).stdout.split()[0]
        )
        for _ in range(3)
    ]
    return statistics.median(samples)


def row(name, times, first, exact, mask):
    err = np.abs(np.asarray(first) - exact)[mask]
    return {
        "solver": name,
        "us": statistics.median(times) * 1e6 if times else float("nan"),
        "max": float(err.max()),
        "p95": float(np.percentile(err, 95)),
    }


def bench_config(data: dict, n: int, workdir: Path) -> tuple[str, list[dict]]:
    cfg = fjgen.load_config(data)
    des = fjgen.design(cfg)
    jd = des.joints[0]
    x, xd, lo, hi = instances(jd, n)
    m = jd.moves
    g = x @ jd.G_x.T + xd @ jd.G_r.T
    exact_u = np.array([solve_box_qp(jd.H, g[k], np.full(m, lo[k]), np.full(m, hi[k])) for k in range(n)])
    exact = exact_u[:, 0]
    unc = x @ jd.U_x.T + xd @ jd.U_r.T
    mask = ~np.all((unc >= lo[:, None]) & (unc <= hi[:, None]), axis=1)
    rows = []
    t0 = time.perf_counter()
    for k in range(n):
        solve_box_qp(jd.H, g[k], np.full(m, lo[k]), np.full(m, hi[k]))
    rows.append(
        {
            "solver": "exact reference (Python)",
            "us": (time.perf_counter() - t0) / n * 1e6,
            "max": 0.0,
            "p95": 0.0,
        }
    )
    for method, iters in (("fast_gradient", cfg.solver.iterations), ("active_set", 40)):
        d2 = dict(data, solver={"method": method, "iterations": iters}, name=f"{cfg.name}_{method}")
        c2 = fjgen.load_config(d2)
        ctl = fjgen.build(c2, workdir)
        dt = ctl.dtype
        first, times = [], []
        for k in range(n):
            t = time.perf_counter()
            u = ctl.solve_qp(x[k], xd[k], float(dt.type(lo[k])), float(dt.type(hi[k])))
            times.append(time.perf_counter() - t)
            first.append(float(u[0]))
        rows.append(row(f"generated {method} ({iters}), cffi", times, first, exact, mask))
        gen = workdir / f"gen_{c2.name}"
        fjgen.generate(c2, gen, force=True)
        ns = c_harness_ns(c2, gen, np.column_stack([x, xd, lo, hi]), 200)
        rows.append({**row(f"generated {method} ({iters}), C harness", [ns * 1e-9], first, exact, mask)})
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
        rows.append(
            {"solver": "DAQP: not installed", "us": float("nan"), "max": float("nan"), "p95": float("nan")}
        )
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
        rows.append(
            {"solver": "OSQP: not installed", "us": float("nan"), "max": float("nan"), "p95": float("nan")}
        )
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
    label = f"{cfg.name} ({cfg.precision}), {int(mask.sum())} of {n} instances with an active bound"
    return label, rows


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--benchmarks", type=Path)
    ap.add_argument("--instances", type=int, default=400)
    args = ap.parse_args()
    out = [
        "## Solvers side by side (`make bench`)",
        "",
        f"On {machine()}; the same random QPs for every solver (the report's distribution, seed 11); "
        "first-move error against the exact reference, over the instances with an active bound; "
        "time: median per solve (C harness: mean over 200 passes, median of 3 runs).",
        "",
    ]
    with tempfile.TemporaryDirectory() as tmp:
        for name in ("testbed", "paper_sim"):
            for precision in ("float", "double"):
                data = yaml.safe_load((ROOT / "examples" / f"{name}.yaml").read_text())
                data["precision"] = precision
                data["name"] = f"{name}_{precision}"
                label, rows = bench_config(data, args.instances, Path(tmp))
                daqp_us = next((r["us"] for r in rows if r["solver"].startswith("DAQP (")), float("nan"))
                out += [
                    f"### {label}",
                    "",
                    "| solver | us per solve | vs DAQP | max first-move error Nm | p95 Nm |",
                    "|---|---|---|---|---|",
                ]
                for r in rows:
                    ratio = r["us"] / daqp_us if daqp_us == daqp_us and daqp_us > 0 else float("nan")
                    out.append(
                        f"| {r['solver']} | {r['us']:.3g} | {ratio:.2g}x | {r['max']:.2g} | {r['p95']:.2g} |"
                    )
                    print(f"{label}: {r['solver']}: {r['us']:.3g} us, max {r['max']:.2g}, p95 {r['p95']:.2g}")
                out.append("")
    if args.benchmarks:
        update_section(args.benchmarks, "solvers", out)
    return 0


if __name__ == "__main__":
    sys.exit(main())

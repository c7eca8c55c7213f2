"""make bench, the explicit law: partition and tree of each example, the certificate, first-move
accuracy on wide random and closed-loop instances, host time per step beside DAQP on the same
QPs, PPOPT on a bounded box beside fjgen's count in that box, and a figure of the partition.

    python tests/bench/explicit.py [--benchmarks BENCHMARKS.md] [--figures docs/figures] [--no-ppopt]
"""

from __future__ import annotations

import argparse
import copy
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import yaml

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT / "codegen"))

from benchmarks import machine, update_section  # noqa: E402

import fjgen  # noqa: E402
from fjgen.resources import runtime_source  # noqa: E402
from fjgen.solvers import explicit, instances, twin  # noqa: E402
from fjgen.studies import instances as loop_instances  # noqa: E402

#: Configs of the comparison: the example made for the law, and the paper's M = N = 10 joints with
#: the law forced and the cap lifted (so the sizes are reported whatever auto would decide).
CONFIGS = (
    ("testbed_explicit", {}),
    ("testbed", {"solver": {"method": "explicit", "max_table_bytes": 1 << 20}}),
    ("paper_sim", {"solver": {"method": "explicit", "max_table_bytes": 1 << 20}}),
)

HARNESS = r"""
#define _POSIX_C_SOURCE 199309L
#include <stdio.h>
#include <stdlib.h>
#include <time.h>
#include "PREFIX.h"
int main(int argc, char **argv)
{
    FILE *f = fopen(argv[1], "rb");
    long n, k;
    int reps = atoi(argv[2]), rep;
    double *d;
    double sink = 0.0;
    static PREFIX_workspace ws;
    PREFIX_input in;
    PREFIX_output out;
    if (fread(&n, sizeof n, 1, f) != 1) return 1;
    d = malloc(sizeof(double) * 5 * (size_t)n);
    if (fread(d, sizeof(double), 5 * (size_t)n, f) != 5 * (size_t)n) return 1;
    PREFIX_init(&ws);
    for (k = 0; k < n; ++k) {
        struct timespec t0, t1;
        in.tau[0] = (PREFIX_real)d[5 * k];
        in.tau_dot[0] = (PREFIX_real)d[5 * k + 1];
        in.tau_d[0] = (PREFIX_real)d[5 * k + 2];
        in.tau_d_dot[0] = (PREFIX_real)d[5 * k + 3];
        in.a_q_hat[0] = (PREFIX_real)d[5 * k + 4];
        clock_gettime(CLOCK_MONOTONIC, &t0);
        for (rep = 0; rep < reps; ++rep) {
            PREFIX_step(&ws, &in, &out);
            sink += (double)out.tau_m[0];
        }
        clock_gettime(CLOCK_MONOTONIC, &t1);
        printf("%.3f\n", ((double)(t1.tv_sec - t0.tv_sec) * 1e9 + (double)(t1.tv_nsec - t0.tv_nsec)) / reps);
    }
    fprintf(stderr, "%g\n", sink);
    return 0;
}
"""


def config_of(name: str, override: dict, precision: str) -> fjgen.Config:
    data = yaml.safe_load((ROOT / "examples" / f"{name}.yaml").read_text())
    data = copy.deepcopy(data)
    for key, value in override.items():
        data[key] = dict(data.get(key, {}), **value)
    data["precision"] = precision
    data["name"] = f"{data['name']}_{precision}" + ("_forced" if override else "")
    return fjgen.load_config(data)


def step_ns(cfg: fjgen.Config, inputs: np.ndarray, work: Path, reps: int = 2000) -> np.ndarray:
    """Host nanoseconds per ``<name>_step`` on each instance (gcc -O2), median of 3 runs."""
    gen = work / cfg.name
    fjgen.generate(cfg, gen, force=True)
    (gen / "bench_step.c").write_text(HARNESS.replace("PREFIX", cfg.name))
    runtime = runtime_source(cfg.precision)
    exe = gen / "bench_step"
    subprocess.run(
        [
            "gcc",
            "-std=c99",
            "-O2",
            "-I",
            str(gen),
            str(gen / "bench_step.c"),
            str(gen / f"{cfg.name}.c"),
            str(gen / runtime),
            "-o",
            str(exe),
        ],
        check=True,
        capture_output=True,
    )
    binf = gen / "inst.bin"
    with open(binf, "wb") as fh:
        fh.write(np.int64(len(inputs)).tobytes())
        fh.write(np.ascontiguousarray(inputs[:, :5, 0], dtype=np.float64).tobytes())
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


def daqp_seconds(jd, inputs: np.ndarray) -> np.ndarray | None:
    try:
        import daqp
    except ImportError:
        return None
    x, xd, lo, hi = instances.qp_data(jd, inputs, 0)
    g = x @ jd.G_x.T + xd @ jd.G_r.T
    m = jd.moves
    out = []
    for k in range(len(x)):
        _, _, _, info = daqp.solve(
            2 * jd.H,
            g[k],
            np.zeros((0, m)),
            np.full(m, hi[k]),
            np.full(m, lo[k]),
            np.zeros(m, dtype=np.int32),
        )
        out.append(info["solve_time"])
    return np.array(out)


def theta_box(jd) -> np.ndarray:
    """The bounded box of the issue's comparison: |e_tau| <= 3 tau_max, |e_tau'| <= 3 tau_max
    sqrt(K/B), |c| <= 0.3 tau_max."""
    span = max(abs(jd.config.tau_m_min), abs(jd.config.tau_m_max))
    return np.array([3 * span, 3 * span * jd.natural_frequency, 0.3 * span])


def regions_in_box(part: explicit.Partition, box: np.ndarray) -> int:
    """Regions whose intersection with |theta_i| <= box_i is full-dimensional (and not a sliver)."""
    par = part.parameter
    # theta_i = scale_i (lift phi)_i
    rows = np.vstack([par.scale[:, None] * part.lift, -par.scale[:, None] * part.lift])
    bounds = np.concatenate([box, box])
    count = 0
    for reg in part.regions:
        item = (reg.a[reg.facets], reg.b[reg.facets], reg.verts, reg.rays)
        for row, bnd in zip(rows, bounds, strict=True):
            n = np.linalg.norm(row)
            item = explicit._clip(*item, np.append(row / n, bnd / n), 0)  # noqa: SLF001
            if item is None:
                break
        if item is not None and explicit._width(*item) > explicit.SLIVER:  # noqa: SLF001
            count += 1
    return count


def ppopt_regions(jd, box: np.ndarray) -> tuple[int, float] | None:
    """PPOPT's combinatorial mp-QP solver on the same QP in V over the box (regions, seconds)."""
    try:
        from ppopt.mp_solvers.solve_mpqp import mpqp_algorithm, solve_mpqp
        from ppopt.mpqp_program import MPQP_Program
    except ImportError:
        return None
    c = jd.config
    par = explicit.parameter(
        jd.H,
        jd.G_x,
        jd.G_r,
        c.mpc.reference == "mnr",
        jd.uses_tau_d_dot,
        c.tau_m_min,
        c.tau_m_max,
        jd.natural_frequency,
    )
    m = jd.moves
    a = np.vstack([np.eye(m), -np.eye(m)])
    b = np.concatenate([np.full(m, c.tau_m_max), np.full(m, -c.tau_m_min)]).reshape(-1, 1)
    d = par.dim
    a_t = np.vstack([np.eye(d), -np.eye(d)])
    b_t = np.concatenate([box, box]).reshape(-1, 1)
    prog = MPQP_Program(a, b, np.zeros((m, 1)), par.gmap, 2 * jd.H, a_t, b_t, np.zeros((2 * m, d)))
    t0 = time.perf_counter()
    sol = solve_mpqp(prog, mpqp_algorithm.combinatorial)
    return len(sol.critical_regions), time.perf_counter() - t0


def figure(jd, path: Path) -> None:
    """Slice c = 0 of the partition (the tree's leaves, coloured by law), over the box."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t = jd.tables
    box = theta_box(jd)
    e0 = np.linspace(-box[0], box[0], 500)
    e1 = np.linspace(-box[1], box[1], 500)
    law = np.zeros((len(e1), len(e0)), int)
    f = t.dtype.type
    for i, b in enumerate(e1):
        for k, a in enumerate(e0):
            law[i, k] = twin.explicit_law(t, [f(a), f(b), f(0.0)])[1]
    fig, ax = plt.subplots(figsize=(7, 5))
    ax.imshow(
        law,
        origin="lower",
        aspect="auto",
        cmap="tab20",
        extent=(-box[0], box[0], -box[1], box[1]),
        interpolation="nearest",
    )
    ax.set_xlabel("tau - tau_d [Nm]")
    ax.set_ylabel("tau' - tau_d' [Nm/s]")
    ax.set_title(
        f"{jd.config.name}: explicit law at c = 0, {len(np.unique(law))} of {t.xp_law_count} laws "
        "in view (colour = leaf law)"
    )
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--benchmarks", type=Path)
    ap.add_argument("--figures", type=Path, default=ROOT / "docs" / "figures")
    ap.add_argument("--no-ppopt", action="store_true")
    args = ap.parse_args()
    lines = [f"Machine: {machine()}. `python tests/bench/explicit.py` (make bench).", ""]
    lines += [
        "| config | precision | regions (all of R^d) | laws | tree nodes | depth | tables B | certified M4 "
        "instructions | partition s | tree s |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    acc_rows, time_rows, box_rows = [], [], []
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        for name, override in CONFIGS:
            for precision in ("float", "double"):
                cfg = config_of(name, override, precision)
                des = fjgen.design(cfg)
                jd = des.joints[0]
                x = jd.solver.explicit
                lines.append(
                    f"| {name}{' (explicit forced, cap lifted)' if override else ''} | {precision} | "
                    f"{x.regions} | {x.laws} | {x.tree_nodes} | {x.tree_depth_max} | {x.table_bytes} | "
                    f"{x.certified_m4_instructions} | {x.partition_seconds:.1f} | {x.tree_seconds:.1f} |"
                )
                wide = instances.random_inputs(des, 2000, seed=31, spread=15.0)
                loop = loop_instances.closed_loop_inputs(des)
                errs = [instances.first_move_errors(des, 0, s).worst for s in (wide, loop)]
                acc_rows.append(f"| {name} | {precision} | {errs[0]:.3g} | {errs[1]:.3g} |")
                if precision == "float":
                    base = instances.random_inputs(des, 400, seed=11)
                    ns = step_ns(cfg, base, work)
                    dq = daqp_seconds(jd, base)
                    unc = instances.first_move_errors(des, 0, base).constrained
                    ratio = (
                        f"{np.median(dq[unc]) * 1e9 / np.median(ns[unc]):.1f}x"
                        if dq is not None
                        else "DAQP not installed"
                    )
                    dq_txt = f"{np.median(dq[unc]) * 1e9:.0f}" if dq is not None else "-"
                    time_rows.append(
                        f"| {name} | {np.median(ns[unc]):.0f} | {np.max(ns):.0f} | {dq_txt} | {ratio} |"
                    )
                    if not override:
                        figure(jd, args.figures / "explicit-partition.png")
                    part = explicit.partition(
                        explicit.parameter(
                            jd.H,
                            jd.G_x,
                            jd.G_r,
                            jd.config.mpc.reference == "mnr",
                            jd.uses_tau_d_dot,
                            jd.config.tau_m_min,
                            jd.config.tau_m_max,
                            jd.natural_frequency,
                        )
                    )
                    inbox = regions_in_box(part, theta_box(jd))
                    pp = None if args.no_ppopt else ppopt_regions(jd, theta_box(jd))
                    pp_txt = f"{pp[0]} in {pp[1]:.1f} s" if pp else "not run (PPOPT missing or --no-ppopt)"
                    speed = f"{pp[1] / part.seconds:.0f}x" if pp else "-"
                    box_rows.append(
                        f"| {name} | {inbox} of {len(part.regions)} (whole space in {part.seconds:.1f} s) | "
                        f"{pp_txt} | {speed} |"
                    )
    lines += [
        "",
        "First-move error against the exact QP (inputs rounded to the precision), worst case [Nm]:",
        "",
        "| config | precision | 2000 random, 15x the analysis spread | closed-loop QPs (step, contact) |",
        "|---|---|---|---|",
        *acc_rows,
        "",
        "Host time of one `<name>_step` (gcc -O2, median over the constrained ones of 400 random instances) "
        "beside DAQP's own solve time on the same QPs [ns]:",
        "",
        "| config | step median | step max | DAQP median | DAQP / step |",
        "|---|---|---|---|---|",
        *time_rows,
        "",
        "Regions in the bounded box |e_tau| <= 3 tau_max, |e_tau'| <= 3 tau_max sqrt(K/B), "
        "|c| <= 0.3 tau_max (full-dimensional intersections), fjgen (which partitions all of R^3) beside "
        "PPOPT's combinatorial mp-QP solver on the box:",
        "",
        "| config | fjgen: regions meeting the box | PPOPT: regions, time | PPOPT time / fjgen time |",
        "|---|---|---|---|",
        *box_rows,
        "",
        "Figure: `docs/figures/explicit-partition.png` (slice c = 0 of testbed_explicit's law).",
    ]
    text = "\n".join(lines)
    print(text)
    if args.benchmarks:
        update_section(
            args.benchmarks,
            "explicit",
            ["## The explicit law (`make bench`)", "", *lines],
            measured=[name for name, _ in CONFIGS],
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

"""Build a generated controller into a bare-metal Cortex-M4F program, run it on QEMU, measure.

    python firmware_sim/run.py [--configs testbed arm7 paper_sim] [--benchmarks BENCHMARKS.md] [--sweep]

For each config: generate, compile with arm-none-eabi-gcc as a firmware would, run the vector
replay on ``qemu-system-arm -M mps2-an386`` with ``-icount`` (exact instruction counts), and the
same harness on the host with gcc and clang under ASan and UBSan. Reports flash and RAM of the
controller alone, the worst-case stack of ``<name>_step`` from the call graph, and instructions
per step. ``--sweep`` adds the table over N, M and the iteration budget. Exit 1 on any mismatch.
"""

from __future__ import annotations

import argparse
import copy
import shutil
import sys
from pathlib import Path
from typing import Any

import numpy as np
import yaml

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
sys.path.insert(0, str(ROOT / "codegen"))
sys.path.insert(0, str(ROOT / "tests" / "bench"))  # benchmarks.py, the BENCHMARKS.md writers' helpers

from benchmarks import example_config, update_section  # noqa: E402

import fjgen  # noqa: E402
from fjgen.solvers import instances  # noqa: E402
from fjgen.studies import instances as loop_instances  # noqa: E402
from fjgen.target import (  # noqa: E402
    CFLAGS,
    CLOCK_MHZ,
    CPU_FLAGS,
    CYCLES_PER_INSTRUCTION,
    ICOUNT_SHIFT,
    INSTALL_HINT,
    TargetResult,
    build_and_run_host,
    build_and_run_target,
    missing_tools,
)


def variant(base: dict, horizon: int, moves: int, iterations: int | None) -> fjgen.Config:
    """The base config with N and M changed; ``iterations`` a fast gradient budget, or None for
    the solver the offline analysis chooses."""
    data = copy.deepcopy(base)
    data["name"] = f"{base['name']}_n{horizon}_m{moves}_" + (f"i{iterations}" if iterations else "auto")
    data["mpc"].update(horizon=horizon, moves=moves)
    data["solver"] = (
        {"method": "fast_gradient", "iterations": iterations} if iterations else {"method": "auto"}
    )
    return fjgen.load_config(data)


def instance_inputs(cfg: fjgen.Config) -> tuple[np.ndarray, str]:
    """400 random ticks (seed 11) and, for one-joint configs, the constrained ticks of the step
    and contact closed loops (every QP solved exactly; thinned to at most 600)."""
    des = fjgen.design(cfg)
    parts = [instances.random_inputs(des, 400, 11)]
    text = "400 random"
    if len(cfg.joints) == 1 and des.joints[0].solver.method == "explicit":
        # the explicit law's deepest leaf: the costliest step there is (the certificate's path)
        deep = np.zeros((1, len(instances.FIELDS), 1))
        theta = des.joints[0].solver.explicit.deepest_theta
        t = des.joints[0].tables
        if t.natural and not t.sc_count:  # (e_tau, e_tau', c); with state rows the state itself
            deep[0, 0, 0], deep[0, 1, 0], deep[0, 4, 0] = theta
        else:
            deep[0, :2, 0], deep[0, 2, 0], deep[0, 4, 0] = theta[:2], theta[2], theta[-1]
            if len(theta) == 5:
                deep[0, 3, 0] = theta[3]
            if t.offset_free:  # theta's c is a_q_hat - tau_d there (SPEC section 12)
                deep[0, 4, 0] += theta[2]
        parts.insert(0, np.concatenate([deep, -deep]))  # and its mirror image
        text = "the deepest leaf (and its mirror) + " + text
    if len(cfg.joints) == 1:
        # with state bounds the closed loop runs the generated C (its QPs solved exactly by
        # qpOASES per tick would take minutes); the constrained ticks are kept as before
        bounded = des.joints[0].config.mpc.constraints is not None
        loop = loop_instances.closed_loop_inputs(des, backend="c" if bounded else "exact")
        loop = loop[instances.first_move_errors(des, 0, loop).constrained]
        loop = loop[:: max(1, len(loop) // 600)]
        parts.append(loop)
        text += f" + {len(loop)} closed-loop"
    return np.concatenate(parts), text


def _table(results: list[TargetResult], period_us: float) -> list[str]:
    rows = [
        "| config | precision | flash B (objects) | flash B (a firmware that steps it) | RAM B (static) | "
        "workspace B | stack of step B | "
        "instructions per step min / median / max | est. us (max) | share of period | max tau_m deviation |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in results:
        dev = max(s["max_dev"] for s in r.sets)
        us = r.micros(r.instr_max)
        rows.append(
            f"| {r.name} | {r.precision} | {r.flash} | {r.flash_step} | {r.ram} | {r.workspace} | {r.stack} | "
            f"{r.instr_min} / {r.instr_median} / {r.instr_max} | {us:.1f} | {100 * us / period_us:.1f} % | "
            f"{dev:.2g} Nm |"
        )
    return rows


def state_bound_costs(workdir: Path) -> list[tuple[str, str, Any, TargetResult, TargetResult]]:
    """QEMU counts of the testbed with state bounds over a growing number of bounded steps (and a
    rate bound), each beside the box-only active set on the same instances."""
    from fjgen.sim import simulate

    base = yaml.safe_load((ROOT / "examples" / "testbed.yaml").read_text())
    cases = [
        ("tau within 80 Nm", [1], "contact", {"tau": [-80.0, 80.0]}),
        ("tau within 80 Nm", [1, 2, 3], "contact", {"tau": [-80.0, 80.0]}),
        ("tau within 80 Nm", [1, 2, 3, 4, 5], "contact", {"tau": [-80.0, 80.0]}),
        ("tau within 80 Nm", "all", "contact", {"tau": [-80.0, 80.0]}),
        ("tau' within 300 Nm/s", "all", "step", {"tau_dot": [-300.0, 300.0]}),
    ]
    box_data = copy.deepcopy(base)
    box_data.update(name="testbed_box_as", solver={"method": "active_set"})
    box_cfg = fjgen.load_config(box_data)
    out = []
    for i, (label, steps, scenario, bounds) in enumerate(cases):
        data = copy.deepcopy(base)
        data["name"] = f"testbed_state_{i}"
        data["mpc"]["constraints"] = {**bounds, "steps": steps}
        cfg = fjgen.load_config(data)
        rec: list[np.ndarray] = []
        simulate(cfg, scenario, "mpc", record=rec)
        loop = np.stack(rec)
        loop = loop[instances.first_move_errors(fjgen.design(cfg), 0, loop).constrained]
        inputs = np.concatenate([instances.random_inputs(fjgen.design(cfg), 200, 11), loop])
        r = build_and_run_target(cfg, workdir / "state" / cfg.name, instances=inputs)
        b = build_and_run_target(box_cfg, workdir / "state" / f"box_{i}", instances=inputs)
        box_max = int((b.instances or {}).get("instr_max", 0))
        text = "1..10" if steps == "all" else ", ".join(map(str, steps))
        print(
            f"state bounds {label} steps {text}: {(r.instances or {}).get('instr_max')} instructions max "
            f"(box-only {box_max}); {len(loop)} closed-loop ticks"
        )
        out.append((label, text, fjgen.design(cfg).joints[0], r, b))
    return out


def explicit_state_costs(workdir: Path) -> list[tuple[str, Any, TargetResult]]:
    """QEMU counts of the explicit law with the 80 Nm bound (testbed_gearbox_explicit) beside the
    box-only explicit law of the same joint (five moves), on the same instances: both deepest
    leaves (and their mirrors), 200 random ticks and the bounded law's constrained contact ticks."""
    bounded = example_config(ROOT / "examples", "testbed_gearbox_explicit")
    base = yaml.safe_load((ROOT / "examples" / "testbed.yaml").read_text())
    box = variant(base, bounded.joints[0].mpc.horizon, bounded.joints[0].mpc.moves, None)
    parts = []
    for cfg in (bounded, box):
        inputs, _ = instance_inputs(cfg)
        parts.append(inputs)
    inputs = np.concatenate(parts)
    out = []
    for label, cfg in (("80 Nm on step 1", bounded), ("box only", box)):
        jd = fjgen.design(cfg).joints[0]
        assert jd.solver.method == "explicit", (cfg.name, jd.solver.method)
        r = build_and_run_target(cfg, workdir / "explicit_state" / cfg.name, instances=inputs)
        print(
            f"explicit law, {label}: {(r.instances or {}).get('instr_max')} instructions max, certified "
            f"{jd.solver.explicit.certified_m4_instructions}"
        )
        out.append((label, jd, r))
    return out


def state_bound_lines(state_rows: list[tuple[str, str, Any, TargetResult, TargetResult]]) -> list[str]:
    """The BENCHMARKS table of :func:`state_bound_costs`."""
    lines = [
        "State bounds (`mpc.constraints`, issue 14) on the testbed, active set in float: instructions per "
        "cold step over 200 random instances (seed 11) and every constrained tick of the bounded "
        "controller's own closed loop (contact for the torque bound, step for the rate bound), beside the "
        "box-only active set on the same instances. The solver keeps the box solver's free-set inverse "
        "and only a small Schur complement for the active rows, and takes violated bounds before rows; "
        "the aim of 1.5 times the box-only worst case is not met: the costliest ticks are relaxations "
        "and ticks with many active rows, which need 20 to 60 changes where the box alone needs about "
        "ten.",
        "",
        "| bounds | bounded steps | budget (changes) | flash B | instructions median / p99 / max "
        "| est. us (max) | box-only median / max on the same instances | ratio of the max |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for label, steps, jd, r, b in state_rows:
        inst = r.instances or {}
        box = b.instances or {}
        top = inst.get("instr_max", 0)
        box_max = int(box.get("instr_max", 0))
        counts = f"{inst.get('instr_median')} / {inst.get('instr_p99')} / {top}"
        lines.append(
            f"| {label} | {steps} | {jd.tables.iterations} | {r.flash} | {counts} "
            f"| {r.micros(top):.1f} | {box.get('instr_median')} / {box_max} | {top / box_max:.2f} |"
        )
    return lines


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument(
        "--configs",
        nargs="+",
        default=[
            "testbed",
            "testbed_explicit",
            "arm7",
            "paper_sim",
            "paper_sim@float",
            "testbed_gearbox",
            "testbed_gearbox_explicit",
            "testbed:active_set",
            "testbed:fast_gradient:30",
            "arm7:fast_gradient:40",
        ],
        help="example names; NAME:METHOD[:BUDGET] runs it with that solver (see example_config)",
    )
    ap.add_argument("--workdir", type=Path, default=ROOT / "build" / "firmware")
    ap.add_argument("--benchmarks", type=Path)
    ap.add_argument("--sweep", action="store_true")
    ap.add_argument(
        "--state-only",
        action="store_true",
        help="only the state-bound costs; with --benchmarks rewrite only their table",
    )
    args = ap.parse_args()
    missing = missing_tools()
    if missing:
        print(f"firmware: missing {', '.join(missing)}; install with: {INSTALL_HINT}", file=sys.stderr)
        return 2
    if args.state_only:
        state_rows = state_bound_costs(args.workdir)
        if args.benchmarks:
            update_section(
                args.benchmarks,
                "firmware-state",
                state_bound_lines(state_rows),
                measured=["testbed_gearbox_explicit", "testbed"],
            )
        return 0 if all(r.passed and b.passed for _, _, _, r, b in state_rows) else 1
    ok = True
    results = []
    replays = []
    for name in args.configs:
        cfg = example_config(ROOT / "examples", name)
        inputs, text = instance_inputs(cfg)
        r = build_and_run_target(cfg, args.workdir / cfg.name, instances=inputs)
        results.append(r)
        replays.append((cfg, text, r))
        print(
            f"firmware {name}: {'PASS' if r.passed else 'FAIL'}; instructions per step "
            f"{r.instr_min}/{r.instr_median}/{r.instr_max}; instances {r.instances}; flash {r.flash} B; "
            f"stack {r.stack} B"
        )
        if not r.passed:
            print(r.output, file=sys.stderr)
        ok &= r.passed
        for cc in ("gcc", "clang"):
            if shutil.which(cc) is None:
                print(f"firmware {name}: host {cc} not installed, not run", file=sys.stderr)
                continue
            passed, out = build_and_run_host(cfg, args.workdir / cfg.name, cc)
            print(f"host {cc} ASan+UBSan {name}: {'PASS' if passed else 'FAIL'}")
            if not passed:
                print(out, file=sys.stderr)
            ok &= passed
    sweep = []
    if args.sweep:
        base = yaml.safe_load((ROOT / "examples" / "testbed.yaml").read_text())
        grid = [
            (5, 5, None),
            (10, 5, None),
            (10, 10, None),
            (20, 5, None),
            (20, 10, None),
            (5, 5, 30),
            (10, 10, 30),
            (20, 10, 30),
            (10, 10, 100),
        ]
        for n, m, it in grid:
            cfg = variant(base, n, m, it)
            r = build_and_run_target(
                cfg,
                args.workdir / "sweep" / cfg.name,
                instances=instances.random_inputs(fjgen.design(cfg), 200, 11),
            )
            ok &= r.passed
            sweep.append((n, m, it, fjgen.design(cfg).joints[0], r))
            print(f"sweep N={n} M={m} iterations={it}: {r.instr_max} instructions max, flash {r.flash} B")
    state_rows = state_bound_costs(args.workdir) if args.sweep else []
    ok &= all(r.passed for _, _, _, r, _ in state_rows)
    explicit_rows = explicit_state_costs(args.workdir) if args.sweep else []
    for _, jd, r in explicit_rows:
        top = (r.instances or {}).get("instr_max", 0)
        ok &= r.passed and 0 < top <= jd.solver.explicit.certified_m4_instructions
    if args.benchmarks:
        period = 1e6 / 3000.0
        lines = [
            "## Generated controller on an emulated Cortex-M4F (`make firmware`)",
            "",
            f"arm-none-eabi-gcc `{' '.join(CPU_FLAGS + CFLAGS)}`; QEMU `-M mps2-an386 -icount "
            f"shift={ICOUNT_SHIFT}` counts executed instructions exactly (the same on every run). Flash and "
            "RAM are `arm-none-eabi-size` of the controller's own objects (tables, entry points, runtime; "
            "the self-test and vectors excluded); the workspace is caller-owned and listed apart. Stack: "
            "`-fstack-usage` frames summed along the deepest `-fcallgraph-info` path from `<name>_step`. "
            f"Time estimate: {CYCLES_PER_INSTRUCTION} cycles per instruction at {CLOCK_MHZ:g} MHz "
            "(QEMU models no pipeline; an assumption, not a measurement), as a share of the 333 us period "
            "at 3 kHz. Max deviation: |tau_m| target vs host build over all vector sets.",
            "",
            *_table(results, period),
            "",
            "Cold-started steps on instance sets (`instances=`: the workspace initialised before every "
            "step, so nothing leans on a warm start; tau_m equal to the host twin's bit for bit), against "
            "the generator's estimate for the costliest tick it analysed (for the explicit law: its "
            "certified worst case, the deepest path of the tree, which no count may exceed; report.md; "
            "the estimate models "
            "single-precision arithmetic on the FPU, while a double config such as paper_sim runs in "
            "software floating point on the M4F, which paper_sim@float shows):",
            "",
            "| config | solver | instances | instructions min / median / p99 / max | est. us (max) "
            "| generator's estimate | max deviation from host |",
            "|---|---|---|---|---|---|---|",
        ]
        for cfg, text, r in replays:
            inst = r.instances or {}
            jd = fjgen.design(cfg).joints
            solver = ", ".join(sorted({f"{j.solver.method} ({j.tables.iterations})" for j in jd}))
            est = sum(j.solver.worst_tick_estimate for j in jd)
            top = inst.get("instr_max", 0)
            if all(j.solver.method == "explicit" for j in jd) and top > est:
                print(
                    f"firmware {cfg.name}: {top} instructions exceed the certificate {est}", file=sys.stderr
                )
                ok = False
            lines.append(
                f"| {cfg.name} | {solver} | {text} | {inst.get('instr_min')} / {inst.get('instr_median')} / "
                f"{inst.get('instr_p99')} / {top} | {r.micros(top):.1f} | {est} | {inst.get('max_dev')} |"
            )
        if sweep:
            lines += [
                "",
                "Growth with the horizon N and the moves M (testbed weights, float), for the solver the "
                "generator chooses and for the fast gradient method at fixed budgets; instructions per "
                "cold step over 200 random instances and the vectors:",
                "",
                "| N | M | solver | flash B | stack B | instructions median / max | est. us (max) "
                "| first-move error (report) |",
                "|---|---|---|---|---|---|---|---|",
            ]
            for n, m, _, jd, r in sweep:
                top = max(r.instr_max, (r.instances or {}).get("instr_max", 0))
                lines.append(
                    f"| {n} | {m} | {jd.solver.method} ({jd.tables.iterations}) | {r.flash} | {r.stack} | "
                    f"{(r.instances or {}).get('instr_median')} / {top} | {r.micros(top):.1f} | "
                    f"{jd.accuracy.worst_first_move_error:.2g} Nm |"
                )
        if state_rows:
            lines += ["", "<!-- firmware-state:begin -->", *state_bound_lines(state_rows)]
            lines.append("<!-- firmware-state:end -->")
        if explicit_rows:
            lines += [
                "",
                "The explicit law with the state bound (`examples/testbed_gearbox_explicit.yaml`: 80 Nm on "
                "the first prediction step, five moves; issue 14) beside the box-only explicit law of the "
                "same joint, on the same instances (both laws' deepest leaves and their mirrors, 400 "
                "random ticks each, the closed loops' constrained ticks). The certified figure is the "
                "deepest path of the tree through the cost model, for every input:",
                "",
                "| law | regions | tree depth | tables B | flash B | instructions median / max | certified "
                "| certified vs box-only |",
                "|---|---|---|---|---|---|---|---|",
            ]
            box_cert = explicit_rows[-1][1].solver.explicit.certified_m4_instructions
            for label, jd, r in explicit_rows:
                inst = r.instances or {}
                cert = jd.solver.explicit
                lines.append(
                    f"| {label} | {cert.regions} | {cert.tree_depth_max} | {cert.table_bytes} | {r.flash} | "
                    f"{inst.get('instr_median')} / {inst.get('instr_max')} | "
                    f"{cert.certified_m4_instructions} | {cert.certified_m4_instructions / box_cert:.2f} |"
                )
        update_section(args.benchmarks, "firmware", lines, measured=[*args.configs, "testbed"])
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())

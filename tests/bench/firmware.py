"""Build generated controllers into bare-metal programs for each cpu fjgen prices, run them on
the QEMU board of that cpu, measure (``make firmware``).

    python tests/bench/firmware.py [--configs testbed arm7 paper_sim] [--cpus cortex-m4f cortex-m7]
        [--benchmarks BENCHMARKS.md] [--sweep]

For each config and each cpu it runs on (:func:`cpus_for`: the Cortex-M4F and the Cortex-M7 every
config, the Cortex-M33 the float ones): generate, compile with arm-none-eabi-gcc as a firmware
would, run the vector replay and an instance replay on the cpu's board (``mps2-an386``,
``mps2-an500``, ``mps2-an505``) with ``-icount`` (exact instruction counts), and once per config
the same harness on the host with gcc and clang under ASan and UBSan. Reports flash and RAM of
the controller alone, the worst-case stack of ``<name>_step`` from the call graph, the
instructions per step beside the certified bound for that cpu (:func:`certified_bound`), and the
time both take at the cpu's clock and cycles per instruction. ``--sweep`` adds the tables over N,
M and the iteration budget and the state bounds (Cortex-M4F). Exit 1 on any mismatch or on a
count above its certified bound.
"""

from __future__ import annotations

import argparse
import copy
import math
import shutil
import sys
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
import yaml

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT / "codegen"))
sys.path.insert(0, str(ROOT / "tests" / "bench"))  # benchmarks.py, the BENCHMARKS.md writers' helpers

from benchmarks import example_config, measured_line, update_section  # noqa: E402

#: The committed outputs the state-bound costs are measured on (variants of them).
STATE_MEASURED = ("testbed_gearbox_explicit", "testbed")

import fjgen  # noqa: E402
from fjgen.config import TargetSettings  # noqa: E402
from fjgen.cpus import CPUS  # noqa: E402
from fjgen.solvers import analysis, cost, instances, twin  # noqa: E402
from fjgen.studies import instances as loop_instances  # noqa: E402
from fjgen.target import (  # noqa: E402
    CFLAGS,
    ICOUNT_SHIFT,
    INSTALL_HINT,
    TargetResult,
    build_and_run_host,
    build_and_run_target,
    clock_and_cpi,
    missing_tools,
)
from fjgen.timing import timing_of  # noqa: E402

#: The configs ``make firmware`` runs (NAME:METHOD[:BUDGET] and @PRECISION: see example_config).
CONFIGS = [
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
]


def cpus_for(cfg: fjgen.Config, cpus: list[str]) -> list[str]:
    """The cpus of ``cpus`` a config runs on: every one where its precision runs on the FPU or
    where the Cortex-M4F's software double is wanted as the reference it always was; the
    Cortex-M33 only in float (its double would be software floating point, uncertified, and the
    M4F already shows what that costs)."""
    return [c for c in cpus if cfg.precision == "float" or CPUS[c].double_fpu or c == "cortex-m4f"]


def on_cpu(cfg: fjgen.Config, cpu: str) -> fjgen.Config:
    """``cfg`` with ``target.cpu`` set to ``cpu`` (its clock and share kept; the cpu's own cycles
    per instruction unless the config sets them for this cpu). The design does not depend on the
    target, so this costs no new design."""
    t = cfg.target
    cpi = t.cycles_per_instruction if t.cpu == cpu else CPUS[cpu].cycles_per_instruction
    return replace(cfg, target=TargetSettings(cpu, t.clock_hz, t.period_share, cpi))


def certified_bound(cfg: fjgen.Config, cpu: str) -> int | None:
    """Instructions no step of ``cfg`` exceeds on ``cpu``, as report.json's ``timing`` states them
    for the config on that cpu (:func:`fjgen.timing.timing_of`: every joint's certified
    Cortex-M4F figure carried to the cpu by its measured scale), or None where the cpu has no
    model for the precision."""
    return timing_of(fjgen.design(on_cpu(cfg, cpu))).instructions


def model_rows(des, top: int) -> tuple[np.ndarray, np.ndarray]:
    """The costliest cold ticks the analysis finds for each joint, and the cost model's estimate
    of each (M4 instructions, before the margin).

    Per joint: the active set's analysis instances (:func:`analysis.analysis_inputs`) ranked by
    the estimate of their trace; the fast gradient method's constrained ones (all cost the same);
    the explicit law's deepest path (and its mirror) first, then the analysis instances, each
    estimated at the deepest path. Row i holds every joint's i-th costliest instance, so a
    multi-joint step is estimated by the sum of its joints' estimates.
    """
    cols, ests = [], []
    for jd in des.joints:
        t = jd.tables
        inputs = analysis.analysis_inputs(jd.config)[:, :, 0]
        if t.method == "explicit":
            deep = np.zeros((2, inputs.shape[1]))
            # theta's entries into the input fields (tau, tau', tau_d, tau_d', a_q_hat, ...)
            field = {"tau - tau_d": 0, "tau_dot - tau_d_dot": 1, "tau": 0, "tau_dot": 1, "tau_d": 2}
            field |= {"tau_d_dot": 3, "c": 4}
            cert = jd.solver.explicit
            for name, value in zip(cert.parameter, cert.deepest_theta, strict=True):
                deep[0, field[name]] = value
            deep[1] = -deep[0]
            inputs = np.vstack([deep, inputs])
            est = np.full(
                len(inputs),
                cost.explicit_tick_cost(
                    t.xp_depth + (t.xp_half is not None), t.xp_dim, des.has_observer, t.xp_node_words
                ),
            )
        elif t.method == "active_set":
            _, est = analysis.das_estimates(t, jd.config, inputs)
            order = np.argsort(-est, kind="stable")
            inputs, est = inputs[order], est[order]
        else:
            lo, hi = twin.input_bounds(t.dtype, jd.config.tau_m_min, jd.config.tau_m_max, inputs[:, 4])
            x, xd = inputs[:, 0:2].T.astype(t.dtype), inputs[:, 2:4].T.astype(t.dtype)
            unc = twin.affine(t.ux, t.ur, x, xd, t.natural)
            inputs = inputs[~np.all((unc >= lo) & (unc <= hi), axis=0)]
            est = np.full(len(inputs), cost.fgm_tick_cost(jd.moves, t.iterations))
        assert np.all(est[:top] > 0), jd.config.name  # constrained ticks only
        cols.append(inputs[:top])
        ests.append(est[:top])
    return np.stack(cols, axis=2), np.sum(ests, axis=0)


#: The configs whose costliest ticks are replayed to prove and measure the model per cpu: every
#: float example, paper_sim in float and in double (its own precision, which runs in software
#: floating point on the Cortex-M4F and M33, outside the model, and on the Cortex-M7's FPU), and
#: the active set and fast gradient method on the testbed (auto takes the explicit law there).
COST_CONFIGS = {
    "testbed": {},
    "testbed_explicit": {},
    "arm7": {},
    "paper_sim": {"precision": "float"},
    "testbed_active_set": {"solver": {"method": "active_set"}},
    "testbed_fast_gradient": {"solver": {"method": "fast_gradient", "iterations": 30}},
    "paper_sim_double": {"precision": "double"},
}


def example_data(name: str) -> dict[str, Any]:
    """``examples/<name>.yaml`` as plain data, read as fjgen reads a config (its YAML loader takes
    ``216.0e6`` for a number, which plain YAML 1.1 leaves a string)."""
    from fjgen.config import _BoundedLoader

    text = (ROOT / "examples" / f"{name}.yaml").read_text()
    return yaml.load(text, Loader=_BoundedLoader)  # noqa: S506 - a SafeLoader subclass


def cost_config(name: str, precision: str | None = None) -> fjgen.Config:
    """The config of :data:`COST_CONFIGS` ``name`` (in ``precision`` if given)."""
    base = name.removesuffix("_active_set").removesuffix("_fast_gradient").removesuffix("_double")
    data = example_data(base)
    data.update(COST_CONFIGS[name])
    if precision is not None:
        data["precision"] = precision
    return fjgen.load_config(data)


def measure_scales(cpus: list[str], workdir: Path) -> dict[str, dict[str, float]]:
    """Per cpu and precision its FPU runs, the smallest factor s (two decimals, rounded up) with
    every replayed count of :data:`COST_CONFIGS`' costliest ticks (:func:`model_rows`, in that
    precision) at most estimate x s x (1 + MODEL_MARGIN_PERCENT / 100): the ``model_scale`` of
    :data:`fjgen.cpus.CPUS`. Prints the need of each config."""
    out: dict[str, dict[str, float]] = {}
    margin = 1 + cost.MODEL_MARGIN_PERCENT / 100
    for cpu in cpus:
        for precision in ("float", "double") if CPUS[cpu].double_fpu else ("float",):
            need = 0.0
            seen: set[str] = set()
            for name in COST_CONFIGS:
                cfg = cost_config(name, precision)
                if cfg.name in seen:  # paper_sim and paper_sim_double in one precision
                    continue
                seen.add(cfg.name)
                rows, est = model_rows(fjgen.design(cfg), top=40)
                r = build_and_run_target(
                    cfg, workdir / "scales" / cpu / f"{name}_{precision}", instances=rows, cpu=cpu
                )
                assert r.passed and r.instances is not None, r.output
                counts = np.array(r.instances["counts"], dtype=float)
                here = float(np.max(counts / (est * margin)))
                print(f"scale {cpu} {precision} {name}: needs {here:.4f} (counts / estimate max "
                      f"{float(np.max(counts / est)):.4f})")
                need = max(need, here)
            out.setdefault(cpu, {})[precision] = math.ceil(round(need * 100, 6)) / 100
            print(f"scale {cpu} {precision}: {out[cpu][precision]:.2f}")
    return out


@dataclass
class Replay:
    """One config's replay on one cpu, with the certified bound for that cpu (None: no model)."""

    cfg: fjgen.Config
    text: str  #: what the instances are
    result: TargetResult
    bound: int | None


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


def _table(results: list[tuple[fjgen.Config, TargetResult]]) -> list[str]:
    rows = [
        "| config | cpu | precision | flash B (objects) | flash B (a firmware that steps it) | "
        "RAM B (static) | workspace B | stack of step B | "
        "instructions per step min / median / max | est. us (max) | share of period | max tau_m deviation |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for cfg, r in results:
        dev = max(s["max_dev"] for s in r.sets)
        us = r.micros(r.instr_max, *clock_and_cpi(cfg, r.cpu))
        period_us = 1e6 / cfg.control_rate_hz
        rows.append(
            f"| {r.name} | {r.cpu} | {r.precision} | {r.flash} | {r.flash_step} | {r.ram} | {r.workspace} | "
            f"{r.stack} | {r.instr_min} / {r.instr_median} / {r.instr_max} | {us:.1f} | "
            f"{100 * us / period_us:.1f} % | {dev:.2g} Nm |"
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




def run_examples(names: list[str], cpus: list[str], workdir: Path) -> tuple[bool, list[Replay]]:
    """Every config of ``names`` on each cpu of :func:`cpus_for`: the vector and instance replays
    on QEMU (a count above the certified bound fails), and once per config the host harness
    under ASan and UBSan with gcc and clang."""
    ok = True
    replays: list[Replay] = []
    for name in names:
        cfg = example_config(ROOT / "examples", name)
        inputs, text = instance_inputs(cfg)
        for cpu in cpus_for(cfg, cpus):
            there = on_cpu(cfg, cpu)
            r = build_and_run_target(there, workdir / cpu / cfg.name, instances=inputs, cpu=cpu)
            bound = certified_bound(cfg, cpu)
            top = max(r.instr_max, (r.instances or {}).get("instr_max", 0))
            replays.append(Replay(there, text, r, bound))
            print(
                f"firmware {name} on {cpu}: {'PASS' if r.passed else 'FAIL'}; instructions per step "
                f"{r.instr_min}/{r.instr_median}/{r.instr_max}; instances max "
                f"{(r.instances or {}).get('instr_max')}; certified {bound}; flash {r.flash} B; "
                f"stack {r.stack} B"
            )
            if not r.passed:
                print(r.output, file=sys.stderr)
            if bound is not None and top > bound:
                print(f"firmware {name} on {cpu}: {top} instructions exceed {bound}", file=sys.stderr)
            ok &= r.passed and (bound is None or top <= bound)
        ok &= _host_harness(name, cfg, workdir)
    return ok, replays


def _host_harness(name: str, cfg: fjgen.Config, workdir: Path) -> bool:
    """The harness on the host under ASan and UBSan, with each of gcc and clang installed."""
    ok = True
    for cc in ("gcc", "clang"):
        if shutil.which(cc) is None:
            print(f"firmware {name}: host {cc} not installed, not run", file=sys.stderr)
            continue
        passed, out = build_and_run_host(cfg, workdir / "host" / cfg.name, cc)
        print(f"host {cc} ASan+UBSan {name}: {'PASS' if passed else 'FAIL'}")
        if not passed:
            print(out, file=sys.stderr)
        ok &= passed
    return ok


#: The sweep over N, M and the fast gradient's budget (None: the solver the analysis chooses).
SWEEP_GRID = [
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


def run_sweep(workdir: Path) -> tuple[bool, list[tuple[int, int, int | None, Any, TargetResult]]]:
    """The testbed over :data:`SWEEP_GRID` on the Cortex-M4F, 200 random instances each."""
    base = yaml.safe_load((ROOT / "examples" / "testbed.yaml").read_text())
    ok = True
    sweep = []
    for n, m, it in SWEEP_GRID:
        cfg = variant(base, n, m, it)
        r = build_and_run_target(
            cfg,
            workdir / "sweep" / cfg.name,
            instances=instances.random_inputs(fjgen.design(cfg), 200, 11),
            cpu="cortex-m4f",
        )
        ok &= r.passed
        sweep.append((n, m, it, fjgen.design(cfg).joints[0], r))
        print(f"sweep N={n} M={m} iterations={it}: {r.instr_max} instructions max, flash {r.flash} B")
    return ok, sweep


def header_lines(cpus: list[str]) -> list[str]:
    """The section's opening: flags, boards, what is measured, the time assumptions."""
    flags = "; ".join(f"{c}: `{' '.join([*CPUS[c].gcc_flags, *CFLAGS])}`" for c in cpus)
    boards = ", ".join(f"`{CPUS[c].board}` ({c})" for c in cpus)
    cpi = ", ".join(f"{CPUS[c].cycles_per_instruction:g} ({c}: {CPUS[c].cpi_basis})" for c in cpus)
    return [
        "## Generated controller on emulated Cortex-M cpus (`make firmware`)",
        "",
        f"arm-none-eabi-gcc per cpu, {flags}. QEMU {boards} with `-icount shift={ICOUNT_SHIFT}` counts "
        "executed instructions exactly (the same on every run). Flash and "
        "RAM are `arm-none-eabi-size` of the controller's own objects (tables, entry points, runtime; "
        "the self-test and vectors excluded); the workspace is caller-owned and listed apart. Stack: "
        "`-fstack-usage` frames summed along the deepest `-fcallgraph-info` path from `<name>_step`. "
        "Time estimate: the instructions at the config's clock (168 MHz unless its `target` says "
        f"otherwise) and the cpu's cycles per instruction, {cpi} (QEMU models no pipeline; an "
        "assumption, not a measurement), as a share of the config's control period. Max deviation: "
        "|tau_m| target vs host build over all vector sets.",
        "",
    ]


def replay_lines(replays: list[Replay]) -> list[str]:
    """The instance replays per (config, cpu), the certified bound beside the QEMU maximum."""
    lines = [
        "Cold-started steps on instance sets (`instances=`: the workspace initialised before every "
        "step, so nothing leans on a warm start; tau_m equal to the host twin's bit for bit) and the "
        "vectors, against the certified bound for that cpu (every joint's certified figure of "
        "report.md, the explicit law's certificate or an iterative kind's bound at its budget, "
        "carried from the Cortex-M4F model by the cpu's measured scale, `fjgen.cpus`; none where "
        "double runs in software floating point, the Cortex-M4F's paper_sim), and the time of both "
        "at the cpu's clock and cycles per instruction:",
        "",
        "| config | cpu | solver | instances | instructions min / median / p99 / max "
        "| QEMU max | certified | max / certified | us (max) | us (certified) | share of period (certified) "
        "| max deviation from host |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for rep in replays:
        cfg, r, bound = rep.cfg, rep.result, rep.bound
        inst = r.instances or {}
        jd = fjgen.design(cfg).joints
        solver = ", ".join(sorted({f"{j.solver.method} ({j.tables.iterations})" for j in jd}))
        top = max(r.instr_max, inst.get("instr_max", 0))
        clock, cpi = clock_and_cpi(cfg, r.cpu)
        period_us = 1e6 / cfg.control_rate_hz
        cert = "none" if bound is None else str(bound)
        ratio = "" if bound is None else f"{top / bound:.2f}"
        cert_us = "" if bound is None else f"{r.micros(bound, clock, cpi):.1f}"
        share = "" if bound is None else f"{100 * r.micros(bound, clock, cpi) / period_us:.1f} %"
        lines.append(
            f"| {cfg.name} | {r.cpu} | {solver} | {rep.text} | {inst.get('instr_min')} / "
            f"{inst.get('instr_median')} / {inst.get('instr_p99')} / {inst.get('instr_max')} | {top} "
            f"| {cert} | {ratio} | {r.micros(top, clock, cpi):.1f} | {cert_us} | {share} "
            f"| {inst.get('max_dev')} |"
        )
    return lines


def sweep_lines(sweep: list[tuple[int, int, int | None, Any, TargetResult]]) -> list[str]:
    """The table of :func:`run_sweep`."""
    lines = [
        "",
        "Growth with the horizon N and the moves M (testbed weights, float, Cortex-M4F), for the solver "
        "the generator chooses and for the fast gradient method at fixed budgets; instructions per "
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
    return lines


def explicit_lines(explicit_rows: list[tuple[str, Any, TargetResult]]) -> list[str]:
    """The table of :func:`explicit_state_costs`."""
    lines = [
        "",
        "The explicit law with the state bound (`examples/testbed_gearbox_explicit.yaml`: 80 Nm on "
        "the first prediction step, five moves; issue 14) beside the box-only explicit law of the "
        "same joint, on the same instances (both laws' deepest leaves and their mirrors, 400 "
        "random ticks each, the closed loops' constrained ticks), Cortex-M4F. The certified figure is "
        "the deepest path of the tree through the cost model, for every input:",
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
    return lines


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    ap = argparse.ArgumentParser()
    ap.add_argument(
        "--configs",
        nargs="+",
        default=CONFIGS,
        help="example names; NAME:METHOD[:BUDGET] runs it with that solver (see example_config)",
    )
    ap.add_argument("--cpus", nargs="+", choices=list(CPUS), default=list(CPUS))
    ap.add_argument("--workdir", type=Path, default=ROOT / "build" / "firmware")
    ap.add_argument("--benchmarks", type=Path)
    ap.add_argument("--sweep", action="store_true")
    ap.add_argument(
        "--scales",
        action="store_true",
        help="only measure each cpu's model_scale (fjgen.cpus) on the costliest analysed ticks",
    )
    ap.add_argument(
        "--state-only",
        action="store_true",
        help="only the state-bound costs; with --benchmarks rewrite only their table",
    )
    return ap.parse_args(argv)


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    missing = missing_tools()
    if missing:
        print(f"firmware: missing {', '.join(missing)}; install with: {INSTALL_HINT}", file=sys.stderr)
        return 2
    if args.scales:
        print(measure_scales(args.cpus, args.workdir))
        return 0
    if args.state_only:
        state_rows = state_bound_costs(args.workdir)
        if args.benchmarks:
            update_section(
                args.benchmarks,
                "firmware-state",
                state_bound_lines(state_rows),
                measured=list(STATE_MEASURED),
            )
        return 0 if all(r.passed and b.passed for _, _, _, r, b in state_rows) else 1
    ok, replays = run_examples(args.configs, args.cpus, args.workdir)
    sweep: list[tuple[int, int, int | None, Any, TargetResult]] = []
    state_rows: list[tuple[str, str, Any, TargetResult, TargetResult]] = []
    explicit_rows: list[tuple[str, Any, TargetResult]] = []
    if args.sweep:
        swept, sweep = run_sweep(args.workdir)
        state_rows = state_bound_costs(args.workdir)
        explicit_rows = explicit_state_costs(args.workdir)
        ok &= swept and all(r.passed for _, _, _, r, _ in state_rows)
        for _, jd, r in explicit_rows:
            top = (r.instances or {}).get("instr_max", 0)
            ok &= r.passed and 0 < top <= jd.solver.explicit.certified_m4_instructions
    if args.benchmarks:
        lines = header_lines(args.cpus) + _table([(rep.cfg, rep.result) for rep in replays]) + [""]
        lines += replay_lines(replays)
        if sweep:
            lines += sweep_lines(sweep)
        if state_rows:
            lines += ["", "<!-- firmware-state:begin -->", measured_line(STATE_MEASURED)]
            lines += state_bound_lines(state_rows)
            lines.append("<!-- firmware-state:end -->")
        if explicit_rows:
            lines += explicit_lines(explicit_rows)
        update_section(args.benchmarks, "firmware", lines, measured=[*args.configs, "testbed"])
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())

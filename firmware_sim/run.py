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
import re
import shutil
import statistics
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

import yaml

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
sys.path.insert(0, str(ROOT / "codegen"))

import fjgen  # noqa: E402
from fjgen.benchmarks import update_section  # noqa: E402

ARM_CC = "arm-none-eabi-gcc"
ARM_SIZE = "arm-none-eabi-size"
QEMU = "qemu-system-arm"
ICOUNT_SHIFT = 10
CPU_FLAGS = ["-mcpu=cortex-m4", "-mthumb", "-mfpu=fpv4-sp-d16", "-mfloat-abi=hard"]
CFLAGS = ["-std=c99", "-O2", "-ffunction-sections", "-fdata-sections", "-Wall", "-Wextra", "-Werror"]
#: Assumptions for the time estimate (QEMU counts instructions, not cycles).
CLOCK_MHZ = 168.0
CYCLES_PER_INSTRUCTION = 1.25
INSTALL_HINT = (
    "apt-get install -y --no-install-recommends gcc-arm-none-eabi libnewlib-arm-none-eabi qemu-system-arm"
)


def missing_tools() -> list[str]:
    return [t for t in (ARM_CC, ARM_SIZE, QEMU) if shutil.which(t) is None]


@dataclass
class TargetResult:
    name: str
    precision: str
    sets: list[dict[str, float]]
    selftest: int
    passed: bool
    flash: int
    ram: int
    stack: int
    workspace: int
    output: str

    @property
    def instr_max(self) -> int:
        return int(max(s["instr_max"] for s in self.sets))

    @property
    def instr_median(self) -> int:
        return int(statistics.median(s["instr_median"] for s in self.sets))

    @property
    def instr_min(self) -> int:
        return int(min(s["instr_min"] for s in self.sets))

    def micros(self, instr: float) -> float:
        return instr * CYCLES_PER_INSTRUCTION / CLOCK_MHZ


def _run(cmd: list[str], **kw) -> subprocess.CompletedProcess[str]:
    proc = subprocess.run(cmd, capture_output=True, text=True, **kw)
    if proc.returncode != 0:
        raise RuntimeError(f"{' '.join(cmd)}\n{proc.stdout}\n{proc.stderr}")
    return proc


def _defines(prefix: str) -> list[str]:
    return [
        f'-DFW_HEADER="{prefix}.h"',
        f'-DFW_VECTORS="{prefix}_vectors.h"',
        f"-DFW_PREFIX={prefix}",
        f"-DFW_UPPER={prefix.upper()}",
    ]


def parse_output(text: str) -> list[dict[str, float]]:
    sets = []
    for m in re.finditer(
        r"set (\w+): max_dev (\S+) tol (\S+) over (\d+) status_mismatch (\d+) "
        r"instr_min (\d+) instr_median (\d+) instr_max (\d+)",
        text,
    ):
        sets.append(
            {
                "set": m.group(1),
                "max_dev": float(m.group(2)),
                "tol": float(m.group(3)),
                "over": int(m.group(4)),
                "status_mismatch": int(m.group(5)),
                "instr_min": int(m.group(6)),
                "instr_median": int(m.group(7)),
                "instr_max": int(m.group(8)),
            }
        )
    return sets


def stack_of(objdir: Path, root: str) -> int:
    """Worst-case stack of ``root``: its own frame plus the deepest callee chain (-fcallgraph-info=su)."""
    frames: dict[str, int] = {}
    edges: dict[str, set[str]] = {}
    for ci in objdir.glob("*.ci"):
        text = ci.read_text()
        for m in re.finditer(r'node: \{ title: "([^"]+)" label: "([^"]*)"', text):
            sm = re.search(r"(\d+) bytes \(static\)", m.group(2))
            frames[m.group(1)] = max(frames.get(m.group(1), 0), int(sm.group(1)) if sm else 0)
        for m in re.finditer(r'edge: \{ sourcename: "([^"]+)" targetname: "([^"]+)"', text):
            edges.setdefault(m.group(1), set()).add(m.group(2))

    def depth(f: str, seen: frozenset[str]) -> int:
        if f in seen:
            raise RuntimeError(f"recursion through {f}")
        return frames.get(f, 0) + max((depth(c, seen | {f}) for c in edges.get(f, ())), default=0)

    if root not in frames:
        raise RuntimeError(f"no call-graph node for {root}")
    return depth(root, frozenset())


def build_and_run_target(cfg: fjgen.Config, workdir: Path, regenerate: bool = True) -> TargetResult:
    """Generate ``cfg`` into ``workdir/src`` (unless ``regenerate`` is false), build, run on QEMU."""
    gen = workdir / "src"
    if regenerate:
        fjgen.generate(cfg, gen, force=True)
    objdir = workdir / "obj"
    objdir.mkdir(parents=True, exist_ok=True)
    prefix = cfg.name
    controller = [gen / f"{prefix}.c", gen / ("fj_mpc_f32.c" if cfg.precision == "float" else "fj_mpc_f64.c")]
    objs = []
    for src in controller + [gen / f"{prefix}_selftest.c"]:
        obj = objdir / (src.stem + ".o")
        _run(
            [
                ARM_CC,
                *CPU_FLAGS,
                *CFLAGS,
                "-fstack-usage",
                "-fcallgraph-info=su",
                "-I",
                str(gen),
                "-c",
                str(src),
                "-o",
                str(obj),
            ],
            cwd=objdir,
        )
        objs.append(obj)
    for src, extra in (
        (HERE / "harness.c", [*_defines(prefix), "-DFW_TARGET", f"-DFW_ICOUNT_SHIFT={ICOUNT_SHIFT}"]),
        (HERE / "startup.c", []),
    ):
        obj = objdir / (src.stem + ".o")
        _run(
            [
                ARM_CC,
                *CPU_FLAGS,
                "-std=c99",
                "-O2",
                "-ffunction-sections",
                "-fdata-sections",
                *extra,
                "-I",
                str(gen),
                "-c",
                str(src),
                "-o",
                str(obj),
            ]
        )
        objs.append(obj)
    elf = workdir / "app.elf"
    _run(
        [
            ARM_CC,
            *CPU_FLAGS,
            "--specs=rdimon.specs",
            "-nostartfiles",
            "-T",
            str(HERE / "mps2_an386.ld"),
            "-Wl,--gc-sections",
            *map(str, objs),
            "-o",
            str(elf),
        ]
    )
    size_out = _run([ARM_SIZE, *[str(objdir / (s.stem + ".o")) for s in controller]]).stdout
    text = data = bss = 0
    for line in size_out.splitlines()[1:]:
        t, d, b = (int(v) for v in line.split()[:3])
        text, data, bss = text + t, data + d, bss + b
    proc = subprocess.run(
        [
            QEMU,
            "-M",
            "mps2-an386",
            "-cpu",
            "cortex-m4",
            "-nographic",
            "-monitor",
            "none",
            "-semihosting-config",
            "enable=on,target=native",
            "-icount",
            f"shift={ICOUNT_SHIFT},align=off,sleep=off",
            "-kernel",
            str(elf),
        ],
        capture_output=True,
        text=True,
        timeout=120,
    )
    sets = parse_output(proc.stdout)
    m = re.search(r"selftest: (\d+) mismatches", proc.stdout)
    selftest = int(m.group(1)) if m else -1
    des = fjgen.design(cfg)
    from fjgen.emit import report_data

    return TargetResult(
        name=cfg.name,
        precision=cfg.precision,
        sets=sets,
        selftest=selftest,
        passed=proc.returncode == 0 and "result: PASS" in proc.stdout and len(sets) == 3,
        flash=text + data,
        ram=data + bss,
        stack=stack_of(objdir, f"{prefix}_step"),
        workspace=report_data(des)["workspace_bytes"],
        output=proc.stdout + proc.stderr,
    )


def build_and_run_host(cfg: fjgen.Config, workdir: Path, compiler: str) -> tuple[bool, str]:
    """The same harness on the host, under AddressSanitizer and UndefinedBehaviorSanitizer."""
    gen = workdir / "src"
    fjgen.generate(cfg, gen, force=True)
    exe = workdir / f"host_{compiler}"
    prefix = cfg.name
    sources = [
        gen / f"{prefix}.c",
        gen / ("fj_mpc_f32.c" if cfg.precision == "float" else "fj_mpc_f64.c"),
        gen / f"{prefix}_selftest.c",
        HERE / "harness.c",
    ]
    _run(
        [
            compiler,
            "-std=c99",
            "-O1",
            "-g",
            "-fsanitize=address,undefined",
            "-fno-sanitize-recover=all",
            "-fno-omit-frame-pointer",
            "-Wall",
            "-Wextra",
            *_defines(prefix),
            "-I",
            str(gen),
            *map(str, sources),
            "-o",
            str(exe),
        ]
    )
    proc = subprocess.run([str(exe)], capture_output=True, text=True, timeout=120)
    return proc.returncode == 0 and "result: PASS" in proc.stdout, proc.stdout + proc.stderr


def variant(base: dict, horizon: int, moves: int, iterations: int) -> fjgen.Config:
    data = copy.deepcopy(base)
    data["name"] = f"{base['name']}_n{horizon}_m{moves}_i{iterations}"
    data["mpc"].update(horizon=horizon, moves=moves)
    data["solver"]["iterations"] = iterations
    return fjgen.load_config(data)


def _table(results: list[TargetResult], period_us: float) -> list[str]:
    rows = [
        "| config | precision | flash B | RAM B (static) | workspace B | stack of step B | "
        "instructions per step min / median / max | est. us (max) | share of period | max tau_m deviation |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in results:
        dev = max(s["max_dev"] for s in r.sets)
        us = r.micros(r.instr_max)
        rows.append(
            f"| {r.name} | {r.precision} | {r.flash} | {r.ram} | {r.workspace} | {r.stack} | "
            f"{r.instr_min} / {r.instr_median} / {r.instr_max} | {us:.1f} | {100 * us / period_us:.1f} % | "
            f"{dev:.2g} Nm |"
        )
    return rows


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument(
        "--configs",
        nargs="+",
        default=["testbed", "arm7", "paper_sim", "testbed:active_set", "arm7:active_set"],
        help="example names; NAME:active_set runs it with the dual active-set solver (40 changes)",
    )
    ap.add_argument("--workdir", type=Path, default=ROOT / "build" / "firmware")
    ap.add_argument("--benchmarks", type=Path)
    ap.add_argument("--sweep", action="store_true")
    args = ap.parse_args()
    missing = missing_tools()
    if missing:
        print(f"firmware: missing {', '.join(missing)}; install with: {INSTALL_HINT}", file=sys.stderr)
        return 2
    ok = True
    results = []
    for name in args.configs:
        base, _, method = name.partition(":")
        data = yaml.safe_load((ROOT / "examples" / f"{base}.yaml").read_text())
        if method:
            data["name"] = f"{base}_{method}"
            data["solver"] = {"method": method, "iterations": 40}
        cfg = fjgen.load_config(data)
        r = build_and_run_target(cfg, args.workdir / name.replace(":", "_"))
        results.append(r)
        print(
            f"firmware {name}: {'PASS' if r.passed else 'FAIL'}; instructions per step "
            f"{r.instr_min}/{r.instr_median}/{r.instr_max}; flash {r.flash} B; stack {r.stack} B"
        )
        if not r.passed:
            print(r.output, file=sys.stderr)
        ok &= r.passed
        for cc in ("gcc", "clang"):
            if shutil.which(cc) is None:
                print(f"firmware {name}: host {cc} not installed, not run", file=sys.stderr)
                continue
            passed, out = build_and_run_host(cfg, args.workdir / name.replace(":", "_"), cc)
            print(f"host {cc} ASan+UBSan {name}: {'PASS' if passed else 'FAIL'}")
            if not passed:
                print(out, file=sys.stderr)
            ok &= passed
    sweep = []
    if args.sweep:
        base = yaml.safe_load((ROOT / "examples" / "testbed.yaml").read_text())
        grid = [
            (5, 5, 30),
            (10, 5, 30),
            (10, 10, 30),
            (20, 5, 30),
            (20, 10, 30),
            (20, 20, 30),
            (10, 10, 10),
            (10, 10, 100),
            (10, 10, 300),
        ]
        for n, m, it in grid:
            cfg = variant(base, n, m, it)
            r = build_and_run_target(cfg, args.workdir / "sweep" / cfg.name)
            ok &= r.passed
            sweep.append((n, m, it, r))
            print(f"sweep N={n} M={m} iterations={it}: {r.instr_max} instructions max, flash {r.flash} B")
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
        ]
        if sweep:
            lines += [
                "",
                "Growth with the horizon N, the moves M and the iteration budget (testbed weights, "
                "float, instructions per step over the vector sets):",
                "",
                "| N | M | iterations | flash B | stack B | instructions min / median / max "
                "| est. us (max) |",
                "|---|---|---|---|---|---|---|",
            ]
            for n, m, it, r in sweep:
                lines.append(
                    f"| {n} | {m} | {it} | {r.flash} | {r.stack} | {r.instr_min} / {r.instr_median} / "
                    f"{r.instr_max} | {r.micros(r.instr_max):.1f} |"
                )
        update_section(args.benchmarks, "firmware", lines)
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())

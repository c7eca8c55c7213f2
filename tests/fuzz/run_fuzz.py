"""Build and run the libFuzzer target of the generated step for example configs.

    python tests/fuzz/run_fuzz.py [--seconds S] [--configs testbed paper_sim arm7] [--benchmarks FILE]

Each config is fuzzed for S seconds with AddressSanitizer and UndefinedBehaviorSanitizer; the
executions and the result go to stdout and, with --benchmarks, into that file's fuzz section.
Exit status 1 when a target crashes or a tau_m leaves its limits.
"""

from __future__ import annotations

import argparse
import re
import shutil
import subprocess
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parents[1]
sys.path.insert(0, str(ROOT / "codegen"))


import fjgen  # noqa: E402
from fjgen.benchmarks import example_config, machine, update_section  # noqa: E402


def build_target(name: str, workdir: Path, tamper: bool = False) -> Path:
    """Generate ``examples/<name>.yaml`` and link it into the fuzz target; ``NAME:METHOD[:BUDGET]``
    switches the example's solver (see ``fjgen.benchmarks.example_config``).

    ``tamper`` narrows the limits the harness checks to +-1e-3 Nm, so a correct controller trips
    the check: the tests use it to show the oracle can fail.
    """
    cfg = example_config(ROOT / "examples", name)
    gen = workdir / name.replace(":", "_") / "src"
    fjgen.generate(cfg, gen, force=True)
    if tamper:
        header = gen / f"{cfg.name}.h"
        text = re.sub(
            r"(_TAU_M_M(IN|AX)_LIST) \{.*\}",
            lambda m: m.group(1) + (" { -1e-3 }" if m.group(2) == "IN" else " { 1e-3 }"),
            header.read_text(),
        )
        header.write_text(text)
    exe = gen.parent / "fuzz_step"
    clang = shutil.which("clang")
    if clang is None:
        raise SystemExit("run_fuzz: clang is not installed (apt-get install clang libclang-rt-dev)")
    cmd = [
        clang,
        "-std=c99",
        "-g",
        "-O1",
        "-fsanitize=fuzzer,address,undefined",
        "-fno-sanitize-recover=all",
        f'-DFZ_HEADER="{cfg.name}.h"',
        f"-DFZ_PREFIX={cfg.name}",
        f"-DFZ_UPPER={cfg.name.upper()}",
        "-I",
        str(gen),
        str(HERE / "fuzz_step.c"),
        *[str(p) for p in sorted(gen.glob("*.c"))],
        "-o",
        str(exe),
    ]
    proc = subprocess.run(cmd, capture_output=True, text=True)
    if proc.returncode != 0:
        raise SystemExit(
            f"run_fuzz: building the fuzz target failed (is libclang-rt-dev installed?)\n{proc.stderr}"
        )
    return exe


def run_target(exe: Path, seconds: int) -> tuple[int, int, str]:
    corpus = exe.parent / "corpus"
    corpus.mkdir(exist_ok=True)
    proc = subprocess.run(
        [
            str(exe),
            f"-max_total_time={seconds}",
            "-print_final_stats=1",
            "-max_len=4096",
            f"-artifact_prefix={exe.parent}/",
            str(corpus),
        ],
        capture_output=True,
        text=True,
    )
    log = proc.stderr
    m = re.search(r"stat::number_of_executed_units:\s*(\d+)", log)
    execs = int(m.group(1)) if m else 0
    return proc.returncode, execs, log


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seconds", type=int, default=60)
    ap.add_argument(
        "--configs",
        nargs="+",
        default=["testbed", "paper_sim", "arm7", "testbed:fast_gradient:30", "paper_sim:fast_gradient:30"],
    )
    ap.add_argument("--workdir", type=Path, default=ROOT / "build" / "fuzz")
    ap.add_argument("--benchmarks", type=Path)
    args = ap.parse_args()
    rows, failed = [], False
    for name in args.configs:
        exe = build_target(name, args.workdir)
        rc, execs, log = run_target(exe, args.seconds)
        result = "clean" if rc == 0 else f"FAILED (exit {rc})"
        failed |= rc != 0
        print(f"fuzz {name}: {execs} executions in {args.seconds} s: {result}")
        if rc != 0:
            print(log[-3000:], file=sys.stderr)
        rows.append(f"| {name} | {args.seconds} | {execs} | {result} |")
    if args.benchmarks:
        update_section(
            args.benchmarks,
            "fuzz",
            [
                "## Fuzzing the generated step (`make fuzz`)",
                "",
                f"libFuzzer with AddressSanitizer and UndefinedBehaviorSanitizer (clang), on {machine()}. "
                "The input bytes are raw reals fed to "
                "`<name>_step` tick after tick; a tau_m that is not finite or leaves its limits aborts.",
                "",
                "| config | seconds | executions | result |",
                "|---|---|---|---|",
                *rows,
            ],
        )
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())

"""A short libFuzzer run of the generated step under ASan and UBSan, and the coverage measurement
of `make fuzz` checked against llvm-cov's own summary (the long run is `make fuzz`)."""

from __future__ import annotations

import importlib.util
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from conftest import ROOT, missing_system_tool, require_tool

import fjgen
from fjgen.resources import runtime_files

pytestmark = pytest.mark.fuzz

spec = importlib.util.spec_from_file_location("run_fuzz", ROOT / "tests" / "fuzz" / "run_fuzz.py")
run_fuzz = importlib.util.module_from_spec(spec)
sys.modules["run_fuzz"] = run_fuzz
spec.loader.exec_module(run_fuzz)


def _libfuzzer_available(tmp_path: Path) -> bool:
    clang = require_tool("clang")
    src = tmp_path / "probe.c"
    src.write_text(
        "#include <stdint.h>\n#include <stddef.h>\n"
        "int LLVMFuzzerTestOneInput(const uint8_t *d, size_t n) { (void)d; (void)n; return 0; }\n"
    )
    proc = subprocess.run(
        [clang, "-fsanitize=fuzzer,address,undefined", str(src), "-o", str(tmp_path / "p")],
        capture_output=True,
    )
    return proc.returncode == 0


@pytest.fixture
def fuzz_ok(tmp_path):
    if not _libfuzzer_available(tmp_path):
        missing_system_tool("libFuzzer runtime missing: apt-get install libclang-rt-dev (.ci/run does)")


@pytest.mark.parametrize(
    "name",
    [
        "testbed",
        "testbed_explicit",
        "paper_sim:fast_gradient:30",
        "testbed_gearbox",
        "testbed_gearbox_explicit",
    ],
)
def test_fuzz_step_briefly(tmp_path, fuzz_ok, name):
    """Active set, explicit law, fast gradient, and both with state rows: a few seconds each, every
    tick checked."""
    target = run_fuzz.build_target(name, tmp_path)
    run = run_fuzz.run_target(target, 3)
    assert run.returncode == 0, run.log[-2000:]
    assert run.execs > 1000
    assert run.steps > 10 * run.execs  # -len_control=0: long inputs from the start
    # every joint of every step counted once, by its status; hostile bytes reach the fallback
    joints = len(fjgen.load_config(ROOT / "examples" / f"{name.split(':')[0]}.yaml").joints)
    assert len(run.step_status) == len(run_fuzz.STATUS_NAMES) and sum(run.step_status) == run.steps * joints
    assert run.step_status[0] and run.step_status[1] and run.step_status[2], run.step_status
    assert sum(run.qp_status) > 0 and run.qp_status[4] > 0  # non-finite bounds: BAD_ARGUMENT


def test_fuzz_oracle_can_fail(tmp_path, fuzz_ok):
    target = run_fuzz.build_target("testbed", tmp_path, tamper=True)
    run = run_fuzz.run_target(target, 10)
    assert run.returncode != 0 and "deadly signal" in run.log and "fuzz_step: tick" in run.log


def test_coverage_agrees_with_llvm_cov_summary(tmp_path, fuzz_ok):
    """The per-line counts parsed from `llvm-cov show` give, file by file, the covered and total
    lines that `llvm-cov export -summary-only` reports (exactly)."""
    for tool in ("llvm-profdata", "llvm-cov"):
        if shutil.which(tool) is None:
            missing_system_tool(f"{tool} missing: apt-get install llvm (.ci/run does)")
    target = run_fuzz.build_target("testbed", tmp_path)
    assert run_fuzz.run_target(target, 2).returncode == 0
    counts = run_fuzz.line_counts(target, tmp_path)
    exe = target.exe.parent / "fuzz_step_cov"
    sources = sorted(str(p) for p in target.src.iterdir() if p.suffix in run_fuzz.SOURCE_SUFFIXES)
    summary = run_fuzz.line_summary(exe, target.exe.parent / "cov.profdata", sources)
    # the testbed steps with the explicit law and runs the box active set for solve_qp: those
    # kinds' files, the shared helpers and the step hold code in its build, the others none
    runtime = {"fj_base.inc", "fj_explicit.inc", "fj_das.inc", "fj_step.inc"}
    assert set(counts) == runtime | {"testbed.c", "testbed_selftest.c"}
    assert runtime <= set(runtime_files())
    for fname, lines in counts.items():
        assert (sum(1 for c in lines.values() if c > 0), len(lines)) == summary[fname], fname
    # the fuzzer reaches most of the runtime within seconds; the solve_qp entry is driven too
    covered = sum(summary[f][0] for f in runtime)
    total = sum(summary[f][1] for f in runtime)
    assert covered > 0.5 * total
    assert summary["testbed.c"][0] == summary["testbed.c"][1]


def test_parse_show_counts():
    text = (
        "/a/x.c:\n    1|       |#include <y.h>\n    2|  1.20k|int f(void)\n    3|      0|{\n\n"
        "/b/z.inc:\n   7|      3|  return 0;\n"
    )
    assert run_fuzz.parse_show(text) == {"x.c": {2: 1200, 3: 0}, "z.inc": {7: 3}}

"""A short libFuzzer run of the generated step under ASan and UBSan (the long one is `make fuzz`)."""

from __future__ import annotations

import importlib.util
import subprocess
import sys
from pathlib import Path

import pytest
from conftest import ROOT, missing_system_tool, require_tool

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


@pytest.mark.parametrize("name", ["testbed", "paper_sim", "paper_sim:fast_gradient:30"])
def test_fuzz_step_briefly(tmp_path, fuzz_ok, name):
    exe = run_fuzz.build_target(name, tmp_path)
    rc, execs, log = run_fuzz.run_target(exe, 4)
    assert rc == 0, log[-2000:]
    assert execs > 1000


def test_fuzz_oracle_can_fail(tmp_path, fuzz_ok):
    exe = run_fuzz.build_target("testbed", tmp_path, tamper=True)
    rc, _, log = run_fuzz.run_target(exe, 20)
    assert rc != 0 and "deadly signal" in log

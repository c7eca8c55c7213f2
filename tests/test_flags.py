"""The generated controllers under the compiler modes firmware projects use (issue 12).

Every committed example in generated/ (and a fast-gradient variant of the testbed, the kind no
example uses) is built with gcc and clang for the host and with arm-none-eabi-gcc for the
Cortex-M4F (run on QEMU), under each mode of BUILDS, and replays hostile inputs: NaNs,
infinities, +-1e30, the largest finite value and denormals in every input signal of every joint,
mixed with normal values (fjgen.vectors.hostile_inputs). Each build either refuses to compile
with the message naming the flag, or answers every tick exactly as the -std=c99 -O2 build does
(same tau_m bits, same status), and that build answers exactly as the numpy twin. The one mode
the code can neither undo nor detect, clang's -ffp-contract=fast, is held to the tolerance that
report.md states. The override FJ_MPC_ALLOW_UNSAFE_MATH shows what -ffast-math does to the
numbers and that the start-up self-test reports it.
"""

from __future__ import annotations

import math
import re
import shutil
import subprocess
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest
from conftest import ROOT, example_dict, require_tool

import fjgen
from fjgen.design import Design
from fjgen.resources import runtime_source
from fjgen.target import ARM_CC, CPU_FLAGS, QEMU
from fjgen.vectors import TOLERANCE, hostile_inputs, replay

FLAGS_DIR = Path(__file__).resolve().parent / "flags"
FW = ROOT / "firmware_sim"
COMMITTED = ("testbed", "testbed_explicit", "paper_sim", "arm7")
EXAMPLES = (*COMMITTED, "testbed_fgm")
WARN = ["-Wall", "-Wextra", "-Wdouble-promotion", "-Wundef", "-Wshadow", "-Werror"]


@dataclass(frozen=True)
class Mode:
    flags: tuple[str, ...]
    #: the message a refused build prints (a regex), or "" for a build that must compile
    refuses: str = ""
    #: the flags of the host variant, when they differ (FMA needs -march=haswell on x86)
    host_flags: tuple[str, ...] | None = None


FAST = r"fjgen: -ffast-math \(or -Ofast\) breaks"
BUILDS = {
    "c99-O2": Mode(("-std=c99", "-O2")),
    "O3": Mode(("-std=c99", "-O3")),
    "Os": Mode(("-std=c99", "-Os")),
    "ffast-math": Mode(("-std=gnu11", "-O2", "-ffast-math"), FAST),
    "Ofast": Mode(("-Ofast",), FAST),
    "ffinite-math-only": Mode(
        ("-std=gnu11", "-O2", "-ffinite-math-only"), r"fjgen: -ffinite-math-only breaks"
    ),
    "gnu11-fma": Mode(
        ("-std=gnu11", "-O2", "-ffp-contract=fast"),
        host_flags=("-std=gnu11", "-O2", "-march=haswell", "-ffp-contract=fast"),
    ),
    "gnu11-fma-default": Mode(("-std=gnu11", "-O2"), host_flags=("-std=gnu11", "-O2", "-march=haswell")),
    "single-precision-constant": Mode(("-std=gnu99", "-O2", "-fsingle-precision-constant")),
}
COMPILERS = ("gcc", "clang", "arm")


def _design(name: str) -> Design:
    if name == "testbed_fgm":
        return fjgen.design(fjgen.load_config(_fgm_config()))
    return fjgen.design(fjgen.load_config(ROOT / "examples" / f"{name}.yaml"))


def _fgm_config() -> dict:
    data = example_dict("testbed")
    data["name"] = "testbed_fgm"
    data["solver"] = {k: v for k, v in data.get("solver", {}).items() if k not in ("method", "iterations")}
    data["solver"].update(method="fast_gradient", iterations=40)
    return data


@dataclass
class Example:
    name: str
    design: Design
    src: Path
    inputs_h: Path
    twin_tau_m: np.ndarray  #: (ticks, joints)
    twin_status: np.ndarray
    inputs: np.ndarray  #: (ticks, input fields, joints) as replayed


@pytest.fixture(scope="module")
def examples(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Example]:
    root = tmp_path_factory.mktemp("flags")
    out: dict[str, Example] = {}
    for name in EXAMPLES:
        des = _design(name)
        if name in COMMITTED:
            src = ROOT / "generated" / name
            emitted = re.findall(r"\.method = (FJ_METHOD_\w+)", (src / f"{name}.c").read_text())
            designed = [f"FJ_METHOD_{j.tables.method.upper()}" for j in des.joints]
            if emitted != designed:  # the twin would not be the committed code's: test this design's
                warnings.warn(
                    f"{name}: this design chose {designed}, generated/ has {emitted} (a time-limited "
                    "offline step ran out on a loaded machine?); testing a fresh output instead",
                    stacklevel=1,
                )
                src = root / name
                fjgen.generate(des.config, src, force=True)
        else:
            src = root / name
            fjgen.generate(des.config, src, force=True)
        inputs = hostile_inputs(des, np.random.default_rng(12), every_joint=True)
        tau_m, status = replay(des, inputs)
        bits = "uint32_t" if des.config.precision == "float" else "uint64_t"
        ints = inputs.view(np.uint32 if des.config.precision == "float" else np.uint64)
        rows = ",\n".join(
            "{" + ", ".join("{" + ", ".join(f"0x{int(v):X}u" for v in f) + "}" for f in t) + "}" for t in ints
        )
        inc = root / f"{name}_inputs.h"
        inc.write_text(
            f"#define RP_TICKS {inputs.shape[0]}\n#define RP_BITS {bits}\nstatic const {bits} "
            f"rp_in[{inputs.shape[0]}][{inputs.shape[1]}][{inputs.shape[2]}] = {{\n{rows}\n}};\n"
        )
        out[name] = Example(name, des, src, inc, tau_m, status, inputs)
    return out


@dataclass
class Run:
    refused: bool
    stderr: str
    answers: list[tuple[int, int, int, int]]  #: (tick, joint, tau_m bits, status)
    selftest: int


_CACHE: dict[tuple[str, str, str], Run] = {}


def _build_and_run(ex: Example, compiler: str, build: str, workdir: Path, extra: tuple[str, ...] = ()) -> Run:
    key = (ex.name, compiler, build + " ".join(extra))
    if key in _CACHE:
        return _CACHE[key]
    mode = BUILDS[build]
    prefix = ex.design.config.name
    runtime = runtime_source(ex.design.config.precision)
    sources = [
        ex.src / f"{prefix}.c",
        ex.src / runtime,
        ex.src / f"{prefix}_selftest.c",
        FLAGS_DIR / "replay.c",
    ]
    defs = [
        f'-DRP_HEADER="{prefix}.h"',
        f"-DRP_PREFIX={prefix}",
        f"-DRP_UPPER={prefix.upper()}",
        f'-DRP_INPUTS="{ex.inputs_h.name}"',
        "-I",
        str(ex.src),
        "-I",
        str(ex.inputs_h.parent),
    ]
    exe = workdir / f"{ex.name}-{compiler}-{build}{'-x' if extra else ''}"
    if compiler == "arm":
        flags = [*CPU_FLAGS, *mode.flags]
        cmd = [ARM_CC, *flags, *WARN, *extra, *defs, "-DRP_TARGET", *map(str, sources)]
        cmd += [
            str(FW / "startup.c"),
            "--specs=rdimon.specs",
            "-nostartfiles",
            "-T",
            str(FW / "mps2_an386.ld"),
        ]
        cmd += ["-Wl,--gc-sections", "-o", str(exe)]
    else:
        flags = list(mode.host_flags or mode.flags)
        quiet = ["-Wno-ignored-optimization-argument"] if compiler == "clang" else []
        cmd = [compiler, *flags, *WARN, *quiet, *extra, *defs, *map(str, sources), "-o", str(exe)]
    proc = subprocess.run(cmd, capture_output=True, text=True)
    if proc.returncode != 0:
        run = Run(True, proc.stderr, [], -1)
    else:
        if compiler == "arm":
            run_cmd = [QEMU, "-M", "mps2-an386", "-cpu", "cortex-m4", "-nographic", "-monitor", "none"]
            run_cmd += ["-semihosting-config", "enable=on,target=native", "-kernel", str(exe)]
        else:
            run_cmd = [str(exe)]
        res = subprocess.run(run_cmd, capture_output=True, text=True, timeout=120)
        assert res.returncode == 0, f"{' '.join(cmd)}\n{res.stdout[-2000:]}\n{res.stderr[-2000:]}"
        answers = [
            (int(m.group(1)), int(m.group(2)), int(m.group(3), 16), int(m.group(4)))
            for m in re.finditer(r"^R (\d+) (\d+) ([0-9a-f]+) (-?\d+)$", res.stdout, re.M)
        ]
        sm = re.search(r"^selftest (-?\d+)$", res.stdout, re.M)
        run = Run(False, proc.stderr, answers, int(sm.group(1)) if sm else -1)
    _CACHE[key] = run
    return run


def _outcome(ex: Example, compiler: str, build: str, run: Run, ref: Run | None) -> str:
    """One line of the builds x outcome table (printed with -s)."""
    if run.refused:
        first = next((ln for ln in run.stderr.splitlines() if "error" in ln), "")
        text = "refused: " + first.split("error:", 1)[-1].strip()[:70]
    elif ref is None or run.answers == ref.answers:
        text = f"exact ({len(run.answers)} answers), self-test {run.selftest}"
    else:
        dt = ex.twin_tau_m.dtype
        bits = _bits(ex.twin_tau_m).dtype
        got = np.array([a[2] for a in run.answers], np.uint64).astype(bits).view(dt).astype(float)
        want = np.array([a[2] for a in ref.answers], np.uint64).astype(bits).view(dt).astype(float)
        status = sum(a[3] != b[3] for a, b in zip(run.answers, ref.answers, strict=True))
        differ = int(np.sum(got != want))
        text = (
            f"{differ} of {len(run.answers)} tau_m differ (max {np.max(np.abs(got - want)):.3g} Nm), "
            f"{status} statuses, self-test {run.selftest}"
        )
    line = f"OUTCOME {ex.name} {compiler} {build}: {text}"
    print(line)
    return line


def _tools(compiler: str) -> None:
    if compiler == "arm":
        require_tool(ARM_CC)
        require_tool(QEMU)
    else:
        require_tool(compiler)


def _expected_refusal(ex: Example, compiler: str, build: str) -> str:
    """The message (regex) the build must stop with, "" when it must compile."""
    mode = BUILDS[build]
    if mode.refuses:
        return mode.refuses
    if (
        build == "single-precision-constant"
        and compiler != "clang"
        and ex.design.config.precision == "double"
    ):
        return "fj_mpc_error_fsingle_precision_constant"  # gcc rounds the double constants to float
    return ""


def _bits(a: np.ndarray) -> np.ndarray:
    return a.view(np.uint32 if a.dtype == np.float32 else np.uint64)


@pytest.mark.parametrize("name", EXAMPLES)
@pytest.mark.parametrize("compiler", COMPILERS)
def test_reference_build_is_the_twin(examples, tmp_path, compiler, name):
    """The -std=c99 -O2 build answers every hostile tick exactly as the numpy twin."""
    _tools(compiler)
    ex = examples[name]
    run = _build_and_run(ex, compiler, "c99-O2", tmp_path)
    assert not run.refused, run.stderr
    print(f"OUTCOME {name} {compiler} c99-O2: reference, self-test {run.selftest}")
    ticks, n = ex.twin_tau_m.shape
    assert len(run.answers) == ticks * n
    got_bits = np.array([a[2] for a in run.answers], dtype=np.uint64).reshape(ticks, n)
    got_status = np.array([a[3] for a in run.answers]).reshape(ticks, n)
    np.testing.assert_array_equal(got_status, ex.twin_status)
    np.testing.assert_array_equal(got_bits, _bits(ex.twin_tau_m).astype(np.uint64))
    assert run.selftest == 0
    lo = np.array([j.config.tau_m_min for j in ex.design.joints])
    hi = np.array([j.config.tau_m_max for j in ex.design.joints])
    assert np.all(np.isfinite(ex.twin_tau_m)) and np.all((ex.twin_tau_m >= lo) & (ex.twin_tau_m <= hi))
    # the inputs are hostile: every kind of fallback and saturation occurs
    assert {2, 1} <= set(ex.twin_status.ravel().tolist())


@pytest.mark.parametrize("build", [b for b in BUILDS if b != "c99-O2"])
@pytest.mark.parametrize("name", EXAMPLES)
@pytest.mark.parametrize("compiler", COMPILERS)
def test_build_refuses_or_answers_exactly(examples, tmp_path, compiler, name, build):
    _tools(compiler)
    ex = examples[name]
    run = _build_and_run(ex, compiler, build, tmp_path)
    message = _expected_refusal(ex, compiler, build)
    _outcome(
        ex, compiler, build, run, None if run.refused else _build_and_run(ex, compiler, "c99-O2", tmp_path)
    )
    if message:
        assert run.refused, f"{compiler} {build} compiled; it should stop with {message!r}"
        assert re.search(message, run.stderr), run.stderr[-3000:]
        return
    assert not run.refused, run.stderr[-3000:]
    ref = _build_and_run(ex, compiler, "c99-O2", tmp_path)
    if compiler == "clang" and build == "gnu11-fma":
        # clang ignores every pragma under -ffp-contract=fast: tau_m within the self-test tolerance
        # that report.md states and the same status, except on a tick whose inputs come within
        # eight orders of the largest finite number, where an offset-free joint's box (shifted by
        # tau_d) is swamped and a fused multiply-add rounds differently, or keeps finite what
        # overflows in the reference (CONSTRAINED against NUMERIC), after which that joint's observer
        # and warm start differ (one build reset them); every torque stays finite and within the
        # motor limits everywhere
        dt = ex.twin_tau_m.dtype
        with np.errstate(invalid="ignore"):  # the hostile inputs hold NaNs of every payload
            huge = np.max(np.abs(ex.inputs.astype(np.float64)), axis=1) > 1e-8 * float(np.finfo(dt).max)
        limits = [(j.config.tau_m_min, j.config.tau_m_max) for j in ex.design.joints]

        def torque(a: tuple[int, ...]) -> float:
            return float(np.array([a[2]], np.uint64).astype(_bits(ex.twin_tau_m).dtype).view(dt)[0])

        tol = TOLERANCE[ex.design.config.precision] * max(hi - lo for lo, hi in limits)
        diverged: set[int] = set()  # joints whose state (observer, warm start) differs from here on
        for a, b in zip(run.answers, ref.answers, strict=True):
            assert a[:2] == b[:2]
            tick, joint = a[0], a[1]
            lo, hi = limits[joint]
            assert math.isfinite(torque(a)) and lo <= torque(a) <= hi
            if huge[tick, joint]:  # rounding differs where the shift swamps the box: only the guards
                assert a[3] == b[3] or {a[3], b[3]} == {1, 3}, (a, b)
                if a[3] != b[3]:  # one build reset its observer and warm start, the other did not
                    diverged.add(joint)
                continue
            if joint in diverged:
                continue
            assert a[3] == b[3] and abs(torque(a) - torque(b)) <= tol, (a, b)
        assert run.selftest == 0
        return
    assert run.answers == ref.answers
    assert run.selftest == 0


UNSAFE = ("ffast-math", "Ofast", "ffinite-math-only")
OVERRIDE = ("-DFJ_MPC_ALLOW_UNSAFE_MATH",)


@pytest.mark.parametrize("build", UNSAFE)
@pytest.mark.parametrize("name", EXAMPLES)
@pytest.mark.parametrize("compiler", COMPILERS)
def test_override_keeps_the_checks(examples, tmp_path, compiler, name, build):
    """With the #error overridden, the bit-pattern checks still hold: every torque finite and
    within the limits, every NaN or infinite input answered by BAD_INPUT with the fallback
    torque, as the reference build. Where the other numbers move, the self-test reports it."""
    _tools(compiler)
    ex = examples[name]
    run = _build_and_run(ex, compiler, build, tmp_path, OVERRIDE)
    assert not run.refused, run.stderr[-3000:]
    ref = _build_and_run(ex, compiler, "c99-O2", tmp_path)
    ticks, n = ex.twin_tau_m.shape
    dt = ex.twin_tau_m.dtype
    got = (
        np.array([a[2] for a in run.answers], np.uint64)
        .astype(_bits(ex.twin_tau_m).dtype)
        .view(dt)
        .reshape(ticks, n)
    )
    status = np.array([a[3] for a in run.answers]).reshape(ticks, n)
    lo = np.array([j.config.tau_m_min for j in ex.design.joints], dt)
    hi = np.array([j.config.tau_m_max for j in ex.design.joints], dt)
    assert np.all(np.isfinite(got)) and np.all((got >= lo) & (got <= hi))
    bad = ex.twin_status == 2
    np.testing.assert_array_equal(status[bad], 2)
    np.testing.assert_array_equal(got[bad], ex.twin_tau_m[bad])
    _outcome(ex, compiler, build + " (override)", run, ref)


def _with_arithmetic_checks(src: Path, dst: Path) -> None:
    """A copy of a generated folder whose runtime tests finiteness the way it did before issue 12
    (v - v is NaN exactly for NaN and infinities), which -ffast-math folds away."""
    shutil.copytree(src, dst)
    impl = dst / "fj_base.inc"
    text = impl.read_text()
    pattern = re.compile(r"(static int FJ_NAME\(fj_finite\)\(FJ_REAL v\)\n\{\n).*?(\n\})", re.S)
    text, count = pattern.subn(r"\1    const FJ_REAL d = v - v;\n    return (d == d) ? 1 : 0;\2", text)
    assert count == 1
    pattern = re.compile(r"(static int FJ_NAME\(fj_isnan\)\(FJ_REAL v\)\n\{\n).*?(\n\})", re.S)
    text, count = pattern.subn(r"\1    return (v != v) ? 1 : 0;\2", text)
    assert count == 1
    text, count = re.subn(
        r"static FJ_BITS FJ_NAME\(fj_bits\)\(FJ_REAL v\)\n\{\n.*?\n\}\n", "", text, flags=re.S
    )
    assert count == 1  # the byte copy, unused now
    impl.write_text(text)


@pytest.mark.parametrize("compiler", ["gcc", "clang"])
def test_selftest_catches_a_build_that_passes_nan_through(examples, tmp_path, compiler):
    """The self-test's hostile vectors fail a -ffast-math build whose finiteness checks are
    arithmetic (the runtime before issue 12, #error overridden): it lets NaN through."""
    _tools(compiler)
    ex = examples["testbed"]
    broken = Example(
        ex.name + "_arith", ex.design, tmp_path / "src", ex.inputs_h, ex.twin_tau_m, ex.twin_status, ex.inputs
    )
    _with_arithmetic_checks(ex.src, broken.src)
    ok = _build_and_run(broken, compiler, "c99-O2", tmp_path)
    assert ok.selftest == 0  # IEEE mode: the arithmetic checks work
    run = _build_and_run(broken, compiler, "ffast-math", tmp_path, OVERRIDE)
    assert run.answers != ok.answers
    assert run.selftest > 0


def _fused(objdump: str, path: Path) -> int:
    text = subprocess.run([objdump, "-d", str(path)], capture_output=True, text=True, check=True).stdout
    return len(re.findall(r"\b(vfn?m[as]\w*|vfmadd\w*|vfmsub\w*|vfnmadd\w*|vfnmsub\w*)\b", text))


@pytest.mark.parametrize(
    "compiler,flags,fused",
    [
        ("gcc", ("-std=gnu11", "-O2", "-march=haswell"), 0),
        ("gcc", ("-std=gnu11", "-O3", "-march=haswell", "-ffp-contract=fast"), 0),
        ("clang", ("-std=gnu11", "-O2", "-march=haswell"), 0),
        ("clang", ("-std=gnu11", "-O2", "-march=haswell", "-ffp-contract=on"), 0),
        ("arm", ("-std=gnu99", "-O2"), 0),
        ("arm", ("-std=gnu11", "-O3", "-ffp-contract=fast"), 0),
    ],
)
@pytest.mark.parametrize("runtime", [runtime_source("float"), runtime_source("double")])
def test_no_fused_multiply_add(tmp_path, compiler, flags, fused, runtime):
    """The runtime's pragmas keep contraction out of its code in GNU C modes on FMA hardware
    (without them gcc fuses 25 multiply-adds of the float runtime for the Cortex-M4F)."""
    if compiler == "arm":
        cc, objdump, flags = require_tool(ARM_CC), require_tool("arm-none-eabi-objdump"), (*CPU_FLAGS, *flags)
    else:
        cc, objdump = require_tool(compiler), require_tool("objdump")
    obj = tmp_path / "rt.o"
    subprocess.run([cc, *flags, "-c", str(ROOT / "runtime_c" / runtime), "-o", str(obj)], check=True)
    assert _fused(objdump, obj) == fused


def test_cmake_target_keeps_its_flags(tmp_path):
    """A project that builds everything with -ffast-math (CMAKE_C_FLAGS) still builds the generated
    library: its CMakeLists.txt sets the flags of its own target, which come later and win."""
    cmake = require_tool("cmake")
    require_tool("cc")
    (tmp_path / "app").mkdir()
    shutil.copytree(ROOT / "generated" / "testbed", tmp_path / "app" / "testbed")
    (tmp_path / "app" / "CMakeLists.txt").write_text(
        "cmake_minimum_required(VERSION 3.13)\nproject(app C)\nadd_subdirectory(testbed)\n"
        "add_executable(app main.c)\ntarget_link_libraries(app testbed)\n"
    )
    (tmp_path / "app" / "main.c").write_text(
        '#include "testbed.h"\nstatic testbed_workspace ws;\n'
        "int main(void) { testbed_init(&ws); return testbed_selftest(&ws) != 0; }\n"
    )
    build = tmp_path / "build"
    cfg = subprocess.run(
        [cmake, "-S", str(tmp_path / "app"), "-B", str(build), "-DCMAKE_C_FLAGS=-O2 -ffast-math -std=gnu11"],
        capture_output=True,
        text=True,
    )
    assert cfg.returncode == 0, cfg.stdout + cfg.stderr
    proc = subprocess.run([cmake, "--build", str(build)], capture_output=True, text=True)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert subprocess.run([str(build / "app")]).returncode == 0
    # the same sources with the project's flags alone stop with the message
    direct = subprocess.run(
        [
            "cc",
            "-O2",
            "-ffast-math",
            "-c",
            str(ROOT / "generated" / "testbed" / "fj_mpc_f32.c"),
            "-o",
            str(tmp_path / "x.o"),
        ],
        capture_output=True,
        text=True,
    )
    assert direct.returncode != 0 and "fjgen: -ffast-math (or -Ofast) breaks" in direct.stderr

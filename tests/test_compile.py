"""The generated C builds cleanly with gcc and clang, as C99 and as C++, in both precisions,
and a standalone program linked through the generated CMakeLists gives the cffi results."""

from __future__ import annotations

import subprocess
from pathlib import Path

import numpy as np
import pytest
from conftest import example_dict, require_tool, with_precision

import fjgen

WARNINGS = ["-Wall", "-Wextra", "-Wpedantic", "-Wconversion", "-Wshadow", "-Werror"]
LANGS = {
    "c": ["-x", "c", "-std=c99"],
    "c++": ["-x", "c++", "-std=c++20"],
}
COMPILERS = {("gcc", "c"): "gcc", ("gcc", "c++"): "g++", ("clang", "c"): "clang", ("clang", "c++"): "clang++"}


def _compile_all(outdir: Path, compiler: str, lang: str) -> None:
    exe = require_tool(compiler)
    for src in sorted(outdir.glob("*.c")):
        cmd = [
            exe,
            *LANGS[lang],
            *WARNINGS,
            "-O2",
            "-I",
            str(outdir),
            "-c",
            str(src),
            "-o",
            str(src.with_suffix(".o")),
        ]
        proc = subprocess.run(cmd, capture_output=True, text=True)
        assert proc.returncode == 0, f"{' '.join(cmd)}\n{proc.stderr}"
        assert proc.stderr == "", proc.stderr


@pytest.mark.parametrize("family", ["gcc", "clang"])
@pytest.mark.parametrize("lang", ["c", "c++"])
@pytest.mark.parametrize("precision", ["float", "double"])
@pytest.mark.parametrize("name", ["paper_sim", "testbed", "arm7", "arm7_active_set"])
def test_strict_compile(tmp_path, family, lang, precision, name):
    out = tmp_path / "gen"
    if name == "arm7_active_set":
        data = with_precision(example_dict("arm7"), precision, method="active_set")
    else:
        data = with_precision(example_dict(name), precision)
    fjgen.generate(data, out)
    _compile_all(out, COMPILERS[(family, lang)], lang)


def test_no_dependency_beyond_libc(tmp_path):
    """The generated sources include nothing but their own headers (not even libm); the objects
    need only each other and what a compiler may emit for plain loops (memset, memcpy, memmove)."""
    out = tmp_path / "gen"
    paths = fjgen.generate(example_dict("arm7"), out)
    for p in paths:
        if p.suffix in (".c", ".h", ".inc"):
            for line in p.read_text().splitlines():
                if line.startswith("#include"):
                    # own headers, or freestanding C standard headers (no libm, no stdio)
                    assert '"' in line or line.split()[1] in ("<stddef.h>", "<stdint.h>"), f"{p.name}: {line}"
    nm = require_tool("nm")
    _compile_all(out, "gcc", "c")
    defined: set[str] = set()
    undefined: set[str] = set()
    for obj in out.glob("*.o"):
        for flag, into in (("--defined-only", defined), ("-u", undefined)):
            text = subprocess.run([nm, flag, str(obj)], capture_output=True, text=True, check=True).stdout
            into.update(line.split()[-1] for line in text.splitlines() if line.strip())
    assert undefined - defined <= {"memset", "memcpy", "memmove"}, undefined - defined


HARNESS = r"""
#include <stdio.h>
#include "testbed.h"
int main(void)
{
    static testbed_workspace ws;
    testbed_input in;
    testbed_output out;
    int k;
    testbed_init(&ws);
    for (k = 0; k < 200; ++k) {
        in.tau[0] = (testbed_real)(0.5 * k);
        in.tau_dot[0] = (testbed_real)(100 - k);
        in.tau_d[0] = (testbed_real)(k < 100 ? 90 : -20);
        in.tau_d_dot[0] = (testbed_real)0;
        in.a_q_hat[0] = (testbed_real)(k % 7);
        testbed_step(&ws, &in, &out);
        printf("%.9g %d\n", (double)out.tau_m[0], out.status[0]);
    }
    return 0;
}
"""


def test_cmake_firmware_style_build_matches_cffi(tmp_path, build):
    """Link the generated library through its CMakeLists into a program, as a firmware would."""
    cmake = require_tool("cmake")
    data = example_dict("testbed")
    gen = tmp_path / "testbed"
    fjgen.generate(data, gen)
    app = tmp_path / "app"
    app.mkdir()
    (app / "main.c").write_text(HARNESS)
    (app / "CMakeLists.txt").write_text(
        "cmake_minimum_required(VERSION 3.13)\nproject(app C)\n"
        f"add_subdirectory({gen} testbed)\nadd_executable(app main.c)\ntarget_link_libraries(app testbed)\n"
    )
    bdir = tmp_path / "b"
    subprocess.run(
        [cmake, "-S", str(app), "-B", str(bdir), "-DCMAKE_BUILD_TYPE=Release"],
        check=True,
        capture_output=True,
    )
    subprocess.run([cmake, "--build", str(bdir)], check=True, capture_output=True)
    lines = subprocess.run([str(bdir / "app")], check=True, capture_output=True, text=True).stdout.split("\n")
    ctl = build(data)
    for k in range(200):
        res = ctl.step(0.5 * k, 100 - k, 90 if k < 100 else -20, 0.0, k % 7)
        tau_m, status = lines[k].split()
        assert np.float32(tau_m) == res.tau_m[0] and int(status) == res.status[0], k


def _kinds_build(tmp_path: Path, kinds: dict[str, int]) -> tuple[subprocess.CompletedProcess, int]:
    """Compile generated/testbed (explicit law) with its fj_mpc_kinds.h replaced by ``kinds``:
    the result of compiling the controller's source, and the text size of the runtime object."""
    import shutil

    src = tmp_path / "src"
    shutil.copytree(Path(__file__).resolve().parent.parent / "generated" / "testbed", src)
    (src / "fj_mpc_kinds.h").write_text(
        "#ifndef FJ_MPC_KINDS_H\n#define FJ_MPC_KINDS_H\n"
        + "".join(f"#define {k} {v}\n" for k, v in kinds.items())
        + "#endif\n"
    )
    ctl = subprocess.run(
        ["gcc", "-std=c99", "-O2", "-c", str(src / "testbed.c"), "-o", str(tmp_path / "t.o")],
        capture_output=True,
        text=True,
    )
    subprocess.run(
        [
            "gcc",
            "-std=c99",
            "-O2",
            "-Wall",
            "-Wextra",
            "-Werror",
            "-c",
            str(src / "fj_mpc_f32.c"),
            "-o",
            str(tmp_path / "r.o"),
        ],
        check=True,
        capture_output=True,
        text=True,
    )
    size = subprocess.run(["size", str(tmp_path / "r.o")], check=True, capture_output=True, text=True).stdout
    return ctl, int(size.splitlines()[1].split()[0])


def test_build_compiles_only_the_kinds_its_joints_use(tmp_path):
    """The testbed's joint uses the explicit law: its fj_mpc_kinds.h leaves the fast gradient and
    the active-set step out, which makes the runtime object smaller than one with every kind; a
    kinds header without the explicit law stops the controller's build with the #error."""
    require_tool("gcc")
    kinds = (Path(__file__).resolve().parent.parent / "generated" / "testbed" / "fj_mpc_kinds.h").read_text()
    assert "#define FJ_WITH_FAST_GRADIENT 0" in kinds and "#define FJ_WITH_ACTIVE_SET 0" in kinds
    assert "#define FJ_WITH_EXPLICIT 1" in kinds
    own, own_size = _kinds_build(
        tmp_path / "own", {"FJ_WITH_FAST_GRADIENT": 0, "FJ_WITH_ACTIVE_SET": 0, "FJ_WITH_EXPLICIT": 1}
    )
    assert own.returncode == 0, own.stderr
    full, full_size = _kinds_build(
        tmp_path / "all", {"FJ_WITH_FAST_GRADIENT": 1, "FJ_WITH_ACTIVE_SET": 1, "FJ_WITH_EXPLICIT": 1}
    )
    assert full.returncode == 0, full.stderr
    assert own_size < full_size - 500, (own_size, full_size)
    none, _ = _kinds_build(
        tmp_path / "none", {"FJ_WITH_FAST_GRADIENT": 1, "FJ_WITH_ACTIVE_SET": 1, "FJ_WITH_EXPLICIT": 0}
    )
    assert (
        none.returncode != 0
        and "leaves out a solver kind this controller uses (FJ_WITH_EXPLICIT)" in none.stderr
    )

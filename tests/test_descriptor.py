"""The joint descriptor is defined once (fjgen.descriptor): the committed C struct is what that
definition writes, its layout is the one report.json counts (checked by the compilers themselves),
and the generated initialisers name every member once, in order."""

from __future__ import annotations

import re
import shutil
import subprocess

import pytest
from conftest import EXAMPLES, ROOT, require_tool

import fjgen
from fjgen import descriptor
from fjgen.resources import runtime_files


def test_committed_struct_is_the_definition():
    """runtime_c/fj_descriptor.inc is exactly what ``python -m fjgen.descriptor`` writes: after a
    change to the definition, rewrite it (the command is in the file's first comment)."""
    committed = (ROOT / "runtime_c" / "fj_descriptor.inc").read_text(encoding="utf-8")
    assert committed == descriptor.c_struct(), (
        "run: python -m fjgen.descriptor --out runtime_c/fj_descriptor.inc"
    )
    assert "fj_descriptor.inc" in runtime_files()
    assert '#include "fj_descriptor.inc"' in (ROOT / "runtime_c" / "fj_mpc_decl.inc").read_text()


def test_command_writes_the_struct(tmp_path):
    out = tmp_path / "d.inc"
    assert descriptor.main(["--out", str(out)]) == 0
    assert out.read_text(encoding="utf-8") == descriptor.c_struct()


def _layout_program(real: str, suffix: str, real_bytes: int, pointer_bytes: int) -> str:
    """A C file whose array sizes are negative unless every offset and the size of
    fj_joint_<suffix> are those of :func:`descriptor.layout`."""
    fields, size = descriptor.layout(real_bytes, pointer_bytes)
    lines = ["#include <stddef.h>", '#include "fj_mpc.h"']
    for name, offset, n in fields:
        lines.append(
            f"typedef char at_{name}[(offsetof(fj_joint_{suffix}, {name}) == {offset}u && "
            f"sizeof(((fj_joint_{suffix} *)0)->{name}) == {n}u) ? 1 : -1];"
        )
    lines.append(f"typedef char size_of_joint[(sizeof(fj_joint_{suffix}) == {size}u) ? 1 : -1];")
    return "\n".join(lines) + "\n"


@pytest.mark.parametrize("precision", ["float", "double"])
def test_layout_matches_the_compilers(tmp_path, precision):
    """The offsets, member sizes and sizeof that fjgen.descriptor.layout gives are the compiler's:
    on the host (LP64, gcc) and, when the cross compiler is installed, on the Cortex-M4F (ILP32,
    the size report.json states as const_descriptor_bytes_ilp32)."""
    suffix, real_bytes = ("f32", 4) if precision == "float" else ("f64", 8)
    src = tmp_path / "layout.c"
    src.write_text(_layout_program(precision, suffix, real_bytes, 8))
    gcc = require_tool("gcc")
    run = subprocess.run(
        [gcc, "-std=c99", "-c", "-I", str(ROOT / "runtime_c"), str(src), "-o", str(tmp_path / "h.o")],
        capture_output=True,
        text=True,
    )
    assert run.returncode == 0, run.stderr
    arm = shutil.which("arm-none-eabi-gcc")
    if arm is not None:
        src.write_text(_layout_program(precision, suffix, real_bytes, 4))
        run = subprocess.run(
            [
                arm,
                "-mcpu=cortex-m4",
                "-mthumb",
                "-std=c99",
                "-c",
                "-I",
                str(ROOT / "runtime_c"),
                str(src),
                "-o",
                str(tmp_path / "a.o"),
            ],
            capture_output=True,
            text=True,
        )
        assert run.returncode == 0, run.stderr
    assert descriptor.ilp32_bytes(real_bytes) == descriptor.layout(real_bytes)[1]


def test_layout_check_can_fail(tmp_path):
    """A layout one byte off is refused by the compiler (so the test above can fail)."""
    text = _layout_program("float", "f32", 4, 8).replace("== 0u", "== 1u", 1)
    src = tmp_path / "bad.c"
    src.write_text(text)
    run = subprocess.run(
        [
            require_tool("gcc"),
            "-std=c99",
            "-c",
            "-I",
            str(ROOT / "runtime_c"),
            str(src),
            "-o",
            str(tmp_path / "b.o"),
        ],
        capture_output=True,
        text=True,
    )
    assert run.returncode != 0 and "at_n_moves" in run.stderr


def test_generated_initialiser_names_every_member_in_order(tmp_path):
    """The generated source initialises each member of the definition once, in its order, with
    the values the design gives (a few checked against the design directly)."""
    design = fjgen.design(fjgen.load_config(EXAMPLES / "testbed_gearbox.yaml"))
    gen = tmp_path / "gen"
    from fjgen.emit import generate_design

    generate_design(design, gen)
    text = (gen / "testbed_gearbox.c").read_text()
    body = text[text.index("testbed_gearbox_joints[TESTBED_GEARBOX_NUM_JOINTS] = {") :]
    body = body[: body.index("};")]
    members = re.findall(r"^\s+\.(\w+) = (.+),$", body, re.M)
    assert [m for m, _ in members] == [f.name for f in descriptor.FIELDS] * len(design.joints)
    values = dict(members)
    t = design.joints[0].tables
    assert values["n_moves"] == str(design.joints[0].moves)
    assert values["sc_count"] == str(t.sc_count) and t.sc_count > 0
    assert t.method == "active_set" and values["method"] == "FJ_METHOD_ACTIVE_SET"
    assert values["sc_rows"] == "testbed_gearbox_j1_sc_rows"
    assert values["xp_planes"] == "NULL"

"""The runtime's file list (fjgen.resources.runtime_files) is the tree's, and its functions stay short."""

from __future__ import annotations

import ast
import re

from conftest import ROOT

from fjgen.resources import runtime_files, runtime_headers, runtime_source

RUNTIME = ROOT / "runtime_c"
#: Longest function allowed in the runtime and in its numpy twin [lines, signature to closing brace].
MAX_LINES = 150


def _includes(path):
    return re.findall(r'^#include "([^"]+)"', path.read_text(), re.M)


def test_list_is_the_runtime_folder():
    """Every file of runtime_c/ is listed (fj_mpc_kinds.h there is the all-kinds copy; fjgen writes
    each controller its own), and every listed file exists."""
    on_disk = {p.name for p in RUNTIME.iterdir() if p.is_file()}
    assert on_disk - {"fj_mpc_kinds.h"} == set(runtime_files())
    assert set(runtime_files("float")) == set(runtime_headers()) | {runtime_source("float")}
    assert set(runtime_files("double")) == set(runtime_headers()) | {runtime_source("double")}


def test_list_is_what_the_sources_include():
    """The headers and .inc files of the list are exactly those the two sources reach through
    their includes (so a file split off or added is listed, or the copy next to a controller lacks it)."""
    for precision in ("float", "double"):
        seen: set[str] = set()
        todo = [runtime_source(precision)]
        while todo:
            name = todo.pop()
            for inc in _includes(RUNTIME / name):
                if inc not in seen and (RUNTIME / inc).is_file():
                    seen.add(inc)
                    todo.append(inc)
        assert seen - {"fj_mpc_kinds.h"} == set(runtime_headers()), precision


def _c_functions(text: str) -> dict[str, int]:
    out = {}
    start = None
    lines = text.split("\n")
    for i, line in enumerate(lines):
        if re.match(r"^(static |int |void )", line) and "(" in line and not line.rstrip().endswith(";"):
            start = i
        if line == "}" and start is not None:
            name = re.search(r"FJ_NAME\((\w+)\)", lines[start])
            out[name.group(1) if name else lines[start]] = i - start + 1
            start = None
    return out


def test_no_long_function_in_the_runtime_or_its_twin():
    sizes = {}
    for p in sorted(RUNTIME.glob("*.inc")):
        sizes.update({f"{p.name}:{k}": v for k, v in _c_functions(p.read_text()).items()})
    assert any(k.endswith("fj_state_das") for k in sizes) and any(k.endswith("fj_box_das") for k in sizes)
    twin = ROOT / "codegen" / "fjgen" / "solvers" / "twin.py"
    for node in ast.walk(ast.parse(twin.read_text())):
        if isinstance(node, ast.FunctionDef):
            sizes[f"twin.py:{node.name}"] = node.end_lineno - node.lineno + 1
    assert "twin.py:state_das" in sizes
    long = {k: v for k, v in sizes.items() if v > MAX_LINES}
    assert not long, long

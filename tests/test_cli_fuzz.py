"""Property test of the command line over arbitrary YAML documents: `fjgen --config FILE -o DIR`
never lets an exception escape (no traceback), exits 0 or 2, on 2 prints exactly one stderr line
starting with "fjgen: error: ", and never leaves a partial output folder: after a success the
folder holds exactly the files its manifest lists, after a failure the previous content is
untouched byte for byte. Runs `fjgen.cli.main` in-process."""

from __future__ import annotations

import copy
from pathlib import Path
from typing import Any

import pytest
import yaml
from conftest import example_dict
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st
from hypothesis.errors import InvalidArgument

from fjgen import cli
from fjgen.emit import MANIFEST

#: A one-joint config that designs in about a second (no explicit law to search).
SMALL: dict[str, Any] = {
    "name": "small",
    "precision": "float",
    "control_rate_hz": 1000,
    "mpc": {
        "reference": "mnr",
        "prediction_dt": 0.005,
        "horizon": 4,
        "moves": 4,
        "q_tau": 500.0,
        "q_tau_dot": 0.0,
        "r": 1.0e-3,
    },
    "solver": {"method": "active_set"},
    "joints": [
        {"name": "j1", "motor_inertia": 1.6, "stiffness": 600.0, "link_inertia": 2.0, "tau_m_max": 200.0}
    ],
}

TRICKY_STRINGS = st.sampled_from(
    [
        "nan",
        "NaN",
        ".nan",
        "inf",
        "-inf",
        ".inf",
        "-.Inf",
        "1e999",
        "-1e999",
        "0x10",
        "1_000",
        "",
        " ",
        "null",
        "~",
        "yes",
        "no",
        "on",
        "é",
        "名前",
        "j\u00e91",
        "\u202e",
        "a\x00b",
        "x" * 300,
        "active_set",
        "fast_gradient",
        "explicit",
        "auto",
        "mcr",
        "mnr",
        "float",
        "double",
    ]
)
SCALARS = st.one_of(
    st.none(),
    st.booleans(),
    st.integers(),
    st.integers(min_value=10**30, max_value=10**400),
    st.floats(allow_nan=True, allow_infinity=True),
    st.sampled_from([0, -1, 1, 1e-300, 1e300, 5e-324, 2**63, -(2**63)]),
    st.text(max_size=20),
    TRICKY_STRINGS,
)
VALUES = st.recursive(
    SCALARS,
    lambda inner: st.one_of(
        st.lists(inner, max_size=4),
        st.dictionaries(st.one_of(st.text(max_size=8), TRICKY_STRINGS), inner, max_size=4),
    ),
    max_leaves=20,
)
KEYS = st.sampled_from(
    [
        "name",
        "precision",
        "control_rate_hz",
        "mpc",
        "solver",
        "joints",
        "simulation",
        "horizon",
        "moves",
        "q_tau",
        "q_tau_dot",
        "r",
        "prediction_dt",
        "reference",
        "method",
        "iterations",
        "motor_inertia",
        "stiffness",
        "link_inertia",
        "tau_m_max",
        "tau_m_min",
        "extra",
        "Name",
        "jionts",
    ]
)


def _paths(data: Any, prefix: tuple = ()) -> list[tuple]:
    """Every path (keys and list indices) into a nested config, the root included."""
    out = [prefix]
    if isinstance(data, dict):
        for k, v in data.items():
            out += _paths(v, (*prefix, k))
    elif isinstance(data, list):
        for i, v in enumerate(data):
            out += _paths(v, (*prefix, i))
    return out


@st.composite
def mutated(draw: st.DrawFn) -> Any:
    """An example config (or the small one) with a few values replaced, keys dropped or added."""
    base = draw(st.sampled_from(["small", "testbed", "paper_sim", "arm7", "testbed_explicit"]))
    data = copy.deepcopy(SMALL) if base == "small" else example_dict(base)
    for _ in range(draw(st.integers(1, 3))):
        paths = [p for p in _paths(data) if p]
        if not paths:
            break
        path = draw(st.sampled_from(paths))
        parent = data
        for k in path[:-1]:
            parent = parent[k]
        op = draw(st.sampled_from(["replace", "drop", "add", "nest"]))
        if op == "replace":
            parent[path[-1]] = draw(VALUES)
        elif op == "drop":
            del parent[path[-1]]
        elif op == "add" and isinstance(parent, dict):
            parent[draw(KEYS)] = draw(VALUES)
        elif op == "nest":
            value = parent[path[-1]]
            for _ in range(draw(st.integers(1, 60))):
                value = [value] if draw(st.booleans()) else {"x": value}
            parent[path[-1]] = value
    return data


@st.composite
def small_valid(draw: st.DrawFn) -> Any:
    """The small config with in-range changes (some still invalid: moves > horizon, say), so the
    success path is exercised too."""
    data = copy.deepcopy(SMALL)
    data["mpc"]["horizon"] = draw(st.integers(1, 6))
    data["mpc"]["moves"] = draw(st.integers(1, 6))
    data["mpc"]["q_tau"] = draw(st.floats(1.0, 1e4))
    data["mpc"]["r"] = draw(st.floats(1e-5, 1.0))
    data["solver"] = {"method": draw(st.sampled_from(["active_set", "fast_gradient"]))}
    data["precision"] = draw(st.sampled_from(["float", "double"]))
    data["name"] = draw(st.sampled_from(["small", "s_2", "Small", "_s", "2s", "s-x", "é", "int", "step"]))
    data["joints"][0]["name"] = draw(st.sampled_from(["j1", "J_1", "joint", "名前", "j 1", "", "j1j1j1j1"]))
    return data


def _dump(data: Any) -> str:
    try:
        return yaml.safe_dump(data, allow_unicode=True, sort_keys=False)
    except (yaml.YAMLError, ValueError, RecursionError):
        return repr(data)


DOCUMENTS = st.one_of(
    mutated().map(_dump),
    small_valid().map(_dump),
    VALUES.map(_dump),
    st.text(max_size=200),  # whatever text: tabs, unbalanced brackets, anchors, directives
    st.builds(lambda n: "[" * n + "]" * n, st.integers(1, 5000)),
    st.builds(lambda n: "a: " * n + "1", st.integers(1, 3000)),
)


def _snapshot(folder: Path) -> dict[str, bytes] | None:
    if not folder.exists():
        return None
    return {p.name: p.read_bytes() for p in folder.iterdir()}


def _run(tmp: Path, text: str, capsys: pytest.CaptureFixture[str]) -> None:
    cfg = tmp / "c.yaml"
    cfg.write_text(text, encoding="utf-8", errors="surrogatepass")
    out = tmp / "out"
    before = _snapshot(out)
    capsys.readouterr()
    rc = cli.main(["--config", str(cfg), "-o", str(out), "-q"])  # an exception fails the test
    err = capsys.readouterr().err
    assert rc in (0, 2), (rc, err)
    try:
        event(f"exit {rc}")  # the statistics of the property test
    except InvalidArgument:  # called outside it (test_property_can_fail)
        pass
    if rc == 2:
        lines = err.splitlines()
        assert len(lines) == 1 and lines[0].startswith("fjgen: error: "), err
        assert "Traceback" not in err
        assert _snapshot(out) == before
    else:
        assert all(line.startswith("fjgen: warning: ") for line in err.splitlines()), err
        listed = set((out / MANIFEST).read_text(encoding="utf-8").split())
        assert {p.name for p in out.iterdir()} == listed | {MANIFEST}
    assert not [p.name for p in tmp.iterdir() if p.name.startswith(".out.")]  # no staging left behind


@settings(
    max_examples=200,
    deadline=None,
    suppress_health_check=[
        HealthCheck.function_scoped_fixture,
        HealthCheck.too_slow,
        HealthCheck.data_too_large,
    ],
)
@given(text=DOCUMENTS)
def test_cli_never_tracebacks_nor_writes_partial_output(tmp_path_factory, capsys, text):
    tmp = tmp_path_factory.mktemp("cli")
    # a previous generation's folder: fjgen may replace it, never half of it
    prev = tmp / "out"
    prev.mkdir()
    (prev / "old.c").write_text("/* previous */\n")
    (prev / MANIFEST).write_text("old.c\n")
    _run(tmp, text, capsys)


def test_property_can_fail(tmp_path, capsys, monkeypatch):
    """The checks catch an escaping exception and a half-written folder."""

    def boom(*_: Any, **__: Any) -> None:
        raise ValueError("internal")

    monkeypatch.setattr(cli, "load_config", boom)
    with pytest.raises(ValueError):
        _run(tmp_path, _dump(SMALL), capsys)
    monkeypatch.undo()

    def half(design: Any, outdir: Any, force: bool = False) -> list[Path]:
        Path(outdir).mkdir(exist_ok=True)
        (Path(outdir) / "small.h").write_text("/* half */\n")
        return []

    monkeypatch.setattr(cli, "generate_design", half)
    (tmp_path / "out").mkdir()
    (tmp_path / "out" / MANIFEST).write_text("old.c\n")
    with pytest.raises(AssertionError):
        _run(tmp_path, _dump(SMALL), capsys)


@pytest.mark.parametrize("text", ['"\\r":\n', '"a\\nb": 1\n', 'name: "x\\u2028y"\n'])
def test_control_characters_stay_on_one_line(tmp_path, capsys, text):
    """A key or value holding a line break (found by the property test: a key "\\r") gives the
    usual one-line error, the character escaped."""
    _run(tmp_path, text, capsys)

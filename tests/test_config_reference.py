"""docs/config-reference.md is generated from the schema the validator uses, and the two agree:
the committed page equals the generator's output, every documented key is accepted, and in
every section a key the schema does not document is refused."""

from __future__ import annotations

import copy
import re
from pathlib import Path
from typing import Any

import pytest
from conftest import EXAMPLES, example_dict

import fjgen
from fjgen import config_reference
from fjgen.config import ConfigError
from fjgen.config_schema import ALIASES, KEYS, keys_of, sections

DOC = Path(__file__).resolve().parent.parent / "docs" / "config-reference.md"


def test_committed_reference_is_the_generated_one():
    assert DOC.read_text() == config_reference.render(), "run: make config-reference"


def test_generator_writes_the_page(tmp_path):
    out = tmp_path / "ref.md"
    assert config_reference.main(["--out", str(out)]) == 0
    text = out.read_text()
    for k in KEYS:
        assert f"| `{k.path}` |" in text
    assert len(KEYS) == len({k.path for k in KEYS})  # a key documented once


def _base() -> dict[str, Any]:
    """The testbed with every optional section present, so each section can take a probe key."""
    data = example_dict("testbed")
    data["mpc"]["constraints"] = {"tau": [-80.0, 80.0]}
    data["observer"] = {"bandwidth_hz": 20.0}
    data["safety"] = {"fallback": "zero"}
    data["joints"][0].update(mpc={}, plant={}, safety={})
    data["simulation"]["sensors"]["torque"] = {}
    return data


def _node(data: dict[str, Any], section: str) -> dict[str, Any]:
    node: Any = data
    for seg in section.split(".") if section else ():
        # a section the base leaves out is added empty (its key check comes before its required keys)
        node = node["joints"][0] if seg == "joints[]" else node.setdefault(seg, {})
    return node


def _error(data: dict[str, Any]) -> str:
    try:
        fjgen.load_config(data)
    except ConfigError as exc:
        return str(exc)
    return ""


SECTIONS = [*sections(), *ALIASES]


@pytest.mark.parametrize("section", SECTIONS)
def test_every_section_accepts_exactly_its_documented_keys(section):
    base = _base()
    if section == "mpc.design":  # a design request replaces the written weights
        for key in ("prediction_dt", "q_tau", "q_tau_dot"):
            base["mpc"].pop(key)
        base["mpc"]["design"] = {"bandwidth_hz": 20.0}
    assert _error(base) == ""
    documented = keys_of(section)
    assert documented
    for key in documented:  # a documented key may have a bad value here, but it is never unknown
        data = copy.deepcopy(base)
        node = _node(data, section)
        node.setdefault(key, node.get(key, 1.0))
        assert "unknown key" not in _error(data), (section, key)
    data = copy.deepcopy(base)
    _node(data, section)["undocumented_key"] = 1.0
    where = section.replace("joints[]", "joints[0]")
    assert _error(data).startswith(f"{where + '.' if where else ''}undocumented_key: unknown key")


@pytest.mark.parametrize("name", sorted(p.stem for p in EXAMPLES.glob("*.yaml")))
def test_every_key_of_the_examples_is_documented(name):
    def walk(node: Any, path: str) -> Any:
        if isinstance(node, dict):
            for k, v in node.items():
                p = f"{path}.{k}" if path else k
                section = path
                for alias, target in ALIASES.items():
                    if section == alias:
                        section = target
                assert k in keys_of(section), p
                if isinstance(v, dict):
                    yield from walk(v, p)
                elif isinstance(v, list) and v and isinstance(v[0], dict):
                    for item in v:
                        yield from walk(item, f"{p}[]")
                yield p

    assert list(walk(example_dict(name), ""))


def _default_value(path: str, text: str) -> Any:
    """A documented default as a value, or None when it is not a plain one (``required``, another
    key's value, a formula)."""
    if text in ("true", "false"):
        return text == "true"
    try:
        return float(text)
    except ValueError:
        pass
    word = re.fullmatch(r"`([a-z_]+)`", text)
    section = path.rsplit(".", 1)[0] if "." in path else ""
    if word and word.group(1) not in keys_of(section):
        return word.group(1)
    return None


def test_documented_defaults_are_the_validators() -> None:
    """Every plain default on the page is what a config that leaves the key out gets (the keys of
    mpc.design from a config that asks for a design)."""
    cfg = fjgen.load_config(
        {
            "name": "minimal",
            "control_rate_hz": 1000,
            "mpc": {"prediction_dt": 0.005, "horizon": 10, "q_tau": 500.0, "r": 1e-3},
            "joints": [{"name": "j1", "motor_inertia": 1.6, "stiffness": 600.0, "link_inertia": 2.0,
                        "tau_m_max": 200.0}],  # fmt: skip
            "simulation": {"sensors": {"torque": {}}},
        }
    )
    designed = fjgen.load_config(
        {
            "name": "designed",
            "control_rate_hz": 1000,
            "mpc": {"design": {"bandwidth_hz": 20.0}},
            "joints": [{"name": "j1", "motor_inertia": 1.6, "stiffness": 600.0, "link_inertia": 2.0,
                        "tau_m_max": 200.0}],  # fmt: skip
        }
    )
    checked = []
    for k in KEYS:
        want = _default_value(k.path, k.default)
        if want is None or k.path.startswith("mpc.constraints."):  # words there are stored otherwise
            continue
        if k.path == "solver.iterations":  # `auto` is stored as None: chosen offline
            want = None
        segs = k.path.split(".")
        node: Any = designed if k.path.startswith("mpc.design.") else cfg
        if segs[0] in ("mpc", "safety"):
            node = getattr(node.joints[0], segs[0])
            segs = segs[1:]
        elif segs[0] == "joints[]":
            node = node.joints[0]
            segs = segs[1:]
        for seg in segs:
            node = getattr(node, seg)
        assert node == want, (k.path, node, want)
        checked.append(k.path)
    assert len(checked) >= 30, checked

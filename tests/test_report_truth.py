"""What report.md and the config loader tell the user is true: the macros report.md names exist
in the generated header, counts are in the right number, a YAML syntax error names its line."""

from __future__ import annotations

import re

import pytest
from conftest import example_dict

import fjgen
from fjgen.config import ConfigError
from fjgen.design import design
from fjgen.emit import render


@pytest.fixture(scope="module")
def files() -> dict[str, str]:
    """The gearbox example with one bounded prediction step and a fixed active-set budget (a
    quick design), rendered."""
    data = example_dict("testbed_gearbox")
    data["mpc"]["constraints"]["steps"] = [3]
    data["solver"] = {"method": "active_set", "iterations": 20}
    return render(design(fjgen.load_config(data)))


def test_every_macro_report_md_names_is_defined_in_the_header(files: dict[str, str]) -> None:
    report = next(v for k, v in files.items() if k.endswith("report.md"))
    headers = "\n".join(v for k, v in files.items() if k.endswith(".h"))
    prefix = re.search(r"#define ([A-Z0-9_]+)_NUM_JOINTS ", headers)
    assert prefix is not None
    named = set(re.findall(rf"\b{prefix.group(1)}_[A-Z0-9_]*[A-Z0-9]\b", report))
    assert any("STATUS_STATE_BOUND_RELAXED" in m for m in named)  # the one issue 21 found misnamed
    defined = set(re.findall(r"#define ([A-Z0-9_]+)", headers))
    assert named <= defined, sorted(named - defined)


def test_one_bounded_prediction_is_singular(files: dict[str, str]) -> None:
    report = next(v for k, v in files.items() if k.endswith("report.md"))
    assert "(1 bounded prediction)" in report and "1 bounded predictions" not in report


@pytest.mark.parametrize(
    "text,line,words",
    [
        # a key without its ':' is noticed by the parser only on the next line
        ("name: x\nprecision float\ncontrol_rate_hz: 3000\n", 2, "could not find expected ':'"),
        ("name: x\n\n# comment\nprecision float\n\ncontrol_rate_hz: 3000\n", 4, "could not find expected"),
        ("name: x\n  bad: 1\n", 2, "mapping values are not allowed here"),
        ("a: 1\n\tb: 2\n", 2, "cannot start any token"),
    ],
)
def test_yaml_syntax_error_names_its_line(tmp_path, text: str, line: int, words: str) -> None:
    path = tmp_path / "bad.yaml"
    path.write_text(text)
    with pytest.raises(ConfigError) as info:
        fjgen.load_config(path)
    msg = str(info.value)
    assert f"not valid YAML at line {line}: " in msg and words in msg and "\n" not in msg, msg


def test_state_row_budget_is_labelled_sampled(files: dict[str, str]) -> None:
    """The state-row active set has no certificate: report.md says its budget is sampled."""
    report = next(v for k, v in files.items() if k.endswith("report.md"))
    assert "| budget and bound | sampled on the analysed instances" in report
    assert "certified for every input" not in report

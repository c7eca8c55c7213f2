"""Real time on the drive (issue 22): the ``target:`` section, report.json's ``timing`` object and
the verdict, recomputed here from the report's own per-joint bounds and the cpu table."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import pytest
import yaml
from conftest import EXAMPLES, example_dict

from fjgen.config import ConfigError
from fjgen.cpus import CPUS
from fjgen.design import design
from fjgen.emit import report_data
from fjgen.tune import load_config


def _cli(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "fjgen.cli", *args], capture_output=True, text=True)


def _write(tmp_path: Path, data: dict) -> Path:
    p = tmp_path / "cfg.yaml"
    p.write_text(yaml.safe_dump(data))
    return p


@pytest.mark.parametrize(
    ("target", "key", "words"),
    [
        ({"cpu": "cortex-m4"}, "target.cpu", "must be one of cortex-m4f, cortex-m7, cortex-m33"),
        ({"clock_hz": 1000}, "target.clock_hz", "within 1e6..2e9"),
        ({"period_share": 1.5}, "target.period_share", "(0, 1]"),
        ({"period_share": 0}, "target.period_share", "> 0"),
        ({"cycles_per_instruction": 20}, "target.cycles_per_instruction", "0.25..10"),
        ({"clock": 1e8}, "target.clock", "did you mean 'clock_hz'"),
        ("m4", "target", "mapping"),
    ],
)
def test_bad_target_is_one_line(target, key, words):
    data = example_dict("testbed")
    data["target"] = target
    with pytest.raises(ConfigError) as err:
        load_config(data)
    text = str(err.value)
    assert text.startswith(key) and words in text and "\n" not in text


def test_default_target_keeps_the_hash():
    """A config without ``target:`` hashes as before the section existed (the committed headers)."""
    data = example_dict("testbed")
    plain = load_config(data).digest()
    data["target"] = {"cpu": "cortex-m4f", "clock_hz": 168e6, "period_share": 0.5}
    assert load_config(data).digest() == plain
    assert plain in (EXAMPLES.parent / "generated" / "testbed" / "testbed.h").read_text()
    data["target"] = {"cpu": "cortex-m33"}
    assert load_config(data).digest() != plain


def _expected(report: dict, cpu: str, precision: str, clock: float, cpi: float, share: float) -> dict:
    """The timing object from the report's own per-joint M4F bounds and the cpu table."""
    scale = CPUS[cpu].model_scale.get(precision)
    per = [j["solver"]["m4_instructions_bound_estimate"] for j in report["joints"]]
    counts = [None if scale is None else math.ceil(n * scale) for n in per]
    period = 1.0 / report["control_rate_hz"]
    total = None if None in counts else sum(counts)
    seconds = None if total is None else total * cpi / clock
    return {
        "counts": counts,
        "instructions": total,
        "seconds": seconds,
        "fits": seconds is not None and seconds <= share * period,
        "joint_fits": [c is not None and c * cpi / clock <= share * period / len(per) for c in counts],
    }


@pytest.mark.parametrize("name", ["testbed", "arm7", "paper_sim"])
@pytest.mark.parametrize(
    "target", [{}, {"cpu": "cortex-m7", "clock_hz": 216e6}, {"cpu": "cortex-m33", "period_share": 0.2}]
)
def test_timing_matches_an_independent_sum(name, target):
    data = example_dict(name)
    data["target"] = target
    cfg = load_config(data)
    report = report_data(design(cfg))
    tm = report["timing"]
    t = cfg.target
    want = _expected(report, t.cpu, cfg.precision, t.clock_hz, t.cycles_per_instruction, t.period_share)
    assert tm["cpu"] == t.cpu and tm["clock_hz"] == t.clock_hz and tm["period_share"] == t.period_share
    assert tm["period_s"] == pytest.approx(1.0 / cfg.control_rate_hz, rel=1e-15)
    assert tm["instructions"] == want["instructions"]
    assert [j["instructions"] for j in tm["joints"]] == want["counts"]
    assert [j["fits"] for j in tm["joints"]] == want["joint_fits"]
    assert [j["name"] for j in tm["joints"]] == [j.name for j in cfg.joints]
    assert [j["method"] for j in tm["joints"]] == [j["solver"]["method"] for j in report["joints"]]
    assert tm["fits"] == want["fits"]
    if want["seconds"] is None:
        assert tm["seconds"] is None and tm["share"] is None and not tm["certified"]
    else:
        assert tm["seconds"] == pytest.approx(want["seconds"], rel=1e-12)
        assert tm["share"] == pytest.approx(want["seconds"] * cfg.control_rate_hz, rel=1e-12)
    for j in tm["joints"]:  # the explicit law and the fast gradient method hold for every input
        if j["method"] in ("explicit", "fast_gradient") and j["instructions"] is not None:
            assert j["certified"]


def test_slow_clock_warns_with_what_would_fit_and_strict_refuses(tmp_path):
    """The testbed's explicit law on a 2 MHz clock: one warning line with the factor and the rate
    and clock that would fit (checked: at that rate the step fits, a little above it does not);
    --strict: exit 2, nothing written."""
    data = example_dict("testbed")
    data["target"] = {"clock_hz": 2e6}
    cfg = _write(tmp_path, data)
    proc = _cli("--config", str(cfg), "-o", str(tmp_path / "w"))
    assert proc.returncode == 0, proc.stderr
    (line,) = [ln for ln in proc.stderr.splitlines() if "timing:" in ln]
    assert line.startswith("fjgen: warning: timing: the step takes up to ")
    report = json.loads((tmp_path / "w" / "report.json").read_text())
    tm = report["timing"]
    assert not tm["fits"] and f"{tm['seconds'] / (0.5 / 3000):.2f}x the 50 % allowed" in line
    rate = float(line.split("control_rate_hz at most ")[1].split(";")[0])
    assert tm["instructions"] * 1.25 / 2e6 <= 0.5 / rate * (1 + 1e-4)
    assert tm["instructions"] * 1.25 / 2e6 > 0.5 / (rate * 1.01)
    clock = float(line.split("clock_hz at least ")[1].split(" MHz")[0]) * 1e6
    assert tm["instructions"] * 1.25 / clock == pytest.approx(0.5 / 3000, rel=1e-3)
    md = (tmp_path / "w" / "report.md").read_text()
    assert "- warning: timing: the step takes up to" in md and "| **whole step** |" in md
    proc = _cli("--config", str(cfg), "-o", str(tmp_path / "s"), "--strict")
    assert proc.returncode == 2 and not (tmp_path / "s").exists()
    assert "fjgen: error: timing: " in proc.stderr


def test_double_without_a_double_fpu_has_no_certified_figure():
    """paper_sim in double on the M4F: no model (software floating point), the step does not fit,
    and the advice names float (with its share) and any cpu whose FPU does double precision."""
    data = example_dict("paper_sim")
    data["target"] = {"cpu": "cortex-m4f"}
    des = design(load_config(data))
    tm = report_data(des)["timing"]
    assert tm["instructions"] is None and not tm["fits"] and not tm["certified"]
    assert any(a.startswith("precision float (") for a in tm["advice"])
    for name, cpu in CPUS.items():
        if cpu.model_scale.get("double") is not None:
            assert any(a.startswith(f"target.cpu {name}") for a in tm["advice"]) or name == "cortex-m4f"

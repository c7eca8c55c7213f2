"""Helpers for the measurement scripts (make bench, make firmware, make fuzz): state the machine
and replace one marked section of BENCHMARKS.md, leaving the others as they are."""

from __future__ import annotations

import os
import platform
import re
from pathlib import Path

from fjgen import Config, load_config


def machine() -> str:
    """CPU model and core count of this machine."""
    model = platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                model = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return f"{model}, {os.cpu_count()} cores"


def update_section(path: Path, name: str, lines: list[str]) -> None:
    """Write ``lines`` between ``<!-- name:begin -->`` and ``<!-- name:end -->`` in ``path``."""
    begin, end = f"<!-- {name}:begin -->", f"<!-- {name}:end -->"
    section = "\n".join([begin, *lines, end])
    text = path.read_text() if path.exists() else "# Benchmarks\n"
    if begin in text:
        text = re.sub(re.escape(begin) + ".*?" + re.escape(end), lambda _: section, text, flags=re.S)
    else:
        text = text.rstrip() + "\n\n" + section + "\n"
    path.write_text(text)


def example_config(examples: Path, name: str) -> Config:
    """``examples/<name>.yaml``; ``NAME:METHOD`` switches it to that solver method (budget chosen
    offline; ``NAME:METHOD:BUDGET`` fixes it), renamed ``NAME_METHOD[_BUDGET]``; a suffix
    ``@float`` or ``@double`` changes the precision (name suffixed likewise)."""
    import yaml

    name, _, precision = name.partition("@")
    base, _, rest = name.partition(":")
    method, _, budget = rest.partition(":")
    data = yaml.safe_load((examples / f"{base}.yaml").read_text())
    if method:
        data["name"] = "_".join(filter(None, (base, method, budget)))
        data["solver"] = {"method": method}
        if budget:
            data["solver"]["iterations"] = int(budget)
    if precision:
        data["precision"] = precision
        data["name"] = f"{data['name']}_{precision}"
    return load_config(data)

"""Helpers for the measurement scripts (make bench, make firmware, make fuzz): state the machine
and replace one marked section of BENCHMARKS.md, leaving the others as they are, stamped with the
commit and the hashes of the committed outputs it measured."""

from __future__ import annotations

import hashlib
import os
import platform
import re
import subprocess
from collections.abc import Sequence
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


#: The committed output each section's figures were measured on (``generated/<example>``).
ROOT = Path(__file__).resolve().parents[2]
GENERATED = ROOT / "generated"
#: The first line of a stamped section: the commit of the code and a hash per measured output.
MEASURED = re.compile(r"<!-- measured: commit=(?P<commit>\S+)(?P<outputs>(?: \S+=[0-9a-f]{64})*) -->")


def base_example(spec: str) -> str:
    """The example a config spec of :func:`example_config` derives from: ``testbed:active_set@double``
    is measured on what ``examples/testbed.yaml`` generates."""
    return spec.partition("@")[0].partition(":")[0]


def output_hash(example: str, generated: Path = GENERATED) -> str:
    """SHA-256 of the committed output ``generated/<example>``: every file's name and bytes, in order."""
    folder = generated / example
    if not folder.is_dir():
        raise FileNotFoundError(f"{folder}: no committed output for {example!r} (run `make generate`)")
    h = hashlib.sha256()
    for f in sorted(p for p in folder.rglob("*") if p.is_file()):
        h.update(f.relative_to(folder).as_posix().encode() + b"\0" + f.read_bytes() + b"\0")
    return h.hexdigest()


def commit() -> str:
    """The commit of the code that measured (``-dirty`` when the tree differs from it)."""
    def git(*args: str) -> str:
        return subprocess.run(["git", *args], cwd=ROOT, capture_output=True, text=True, check=True).stdout

    try:
        head = git("rev-parse", "HEAD").strip()
        dirty = git("status", "--porcelain", "--untracked-files=no").strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown"
    return head + ("-dirty" if dirty else "")


def output_hashes(examples: Sequence[str], generated: Path = GENERATED) -> dict[str, str]:
    """``generated/<base>`` -> :func:`output_hash` for the base example of each config spec; an
    example without committed output (``testbed_gravity``) counts by its YAML,
    ``examples/<base>.yaml`` -> SHA-256 of the file."""
    out = {}
    for b in sorted({base_example(e) for e in examples}):
        if (generated / b).is_dir():
            out[f"generated/{b}"] = output_hash(b, generated)
        else:
            yaml_file = generated.parent / "examples" / f"{b}.yaml"
            out[f"examples/{b}.yaml"] = hashlib.sha256(yaml_file.read_bytes()).hexdigest()
    return out


def measured_line(examples: Sequence[str], generated: Path = GENERATED) -> str:
    """The stamp of a section that measured ``examples`` (config specs; each counts as its base
    example's committed output, :func:`output_hashes`)."""
    outputs = "".join(f" {k}={v}" for k, v in output_hashes(examples, generated).items())
    return f"<!-- measured: commit={commit()}{outputs} -->"


def update_section(path: Path, name: str, lines: list[str], measured: Sequence[str]) -> None:
    """Write ``lines`` between ``<!-- name:begin -->`` and ``<!-- name:end -->`` in ``path``, stamped
    first with the commit and the hashes of the committed outputs of ``measured`` (the examples the
    section measured, :func:`measured_line`; ``tests/test_benchmarks_current.py`` checks them)."""
    begin, end = f"<!-- {name}:begin -->", f"<!-- {name}:end -->"
    section = "\n".join([begin, measured_line(measured), *lines, end])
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

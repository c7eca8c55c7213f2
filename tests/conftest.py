"""Shared fixtures: example configs, compiled controllers (cached per session), compilers."""

from __future__ import annotations

import copy
import os
import shutil
import tempfile
from pathlib import Path
from typing import Any

import pytest
import yaml

import fjgen

ROOT = Path(__file__).resolve().parents[1]
EXAMPLES = ROOT / "examples"
EXAMPLE_NAMES = ("paper_sim", "testbed", "arm7")


def example_dict(name: str) -> dict[str, Any]:
    """An example config as plain data, to modify in a test."""
    return copy.deepcopy(yaml.safe_load((EXAMPLES / f"{name}.yaml").read_text()))


def with_precision(data: dict[str, Any], precision: str, **solver: Any) -> dict[str, Any]:
    """``data`` in ``precision``; solver settings given replace the example's (a budget without a
    method is a fast gradient budget, as in a config file)."""
    out = copy.deepcopy(data)
    out["precision"] = precision
    out["name"] = f"{out['name']}_{precision}"
    if solver:
        out["solver"] = {k: v for k, v in out.get("solver", {}).items() if k not in ("method", "iterations")}
        out["solver"].update(solver)
    return out


@pytest.fixture(scope="session")
def build_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return tmp_path_factory.mktemp("cffi")


@pytest.fixture(scope="session")
def build(build_dir: Path):
    """``build(config_mapping)``: compile a controller once per distinct config."""
    cache: dict[str, Any] = {}

    def _build(data: dict[str, Any]):
        cfg = fjgen.load_config(data)
        key = cfg.digest()
        if key not in cache:
            cache[key] = fjgen.build(cfg, build_dir)
        ctl = cache[key]
        ctl.reset()
        return ctl

    return _build


def missing_system_tool(reason: str) -> None:
    """A system tool a test needs is absent: skip with the reason on a developer's machine, but
    fail under CI, where .ci/run installs every such tool, so a skip there means a broken install."""
    if os.environ.get("CI"):
        pytest.fail(f"CI: {reason} (.ci/run should have installed it)")
    pytest.skip(reason)


def require_tool(name: str) -> str:
    path = shutil.which(name)
    if path is None:
        missing_system_tool(f"{name} is not installed; .ci/run installs it with apt-get")
    assert path is not None
    return path


#: The design and build cache (fjgen.cache) of this test session only, never the user's: set at
#: import, before any test is collected, and inherited by the fjgen processes the tests start.
_CACHE_DIR = tempfile.mkdtemp(prefix="fjgen-test-cache-")
os.environ["FJGEN_CACHE_DIR"] = _CACHE_DIR


def pytest_unconfigure(config: pytest.Config) -> None:
    shutil.rmtree(_CACHE_DIR, ignore_errors=True)

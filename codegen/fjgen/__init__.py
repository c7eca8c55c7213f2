"""fjgen: MPC joint-torque controllers for elastic joints, generated as dependency-free C.

The pipeline (one module per stage)::

    load_config -> design -> generate -> build
    config.py     model.py, qp.py,       emit.py    cffi_build.py
                  solvers/ (reference, tables, cost, explicit, analysis, twin)
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from ._version import __version__
from .config import Config, ConfigError
from .design import Design, JointDesign, design
from .tune import config_from_mapping, load_config


def generate(
    config: Config | str | os.PathLike[str] | Mapping[str, Any],
    outdir: str | os.PathLike[str],
    force: bool = False,
) -> list[Path]:
    """Generate the C sources and reports of ``config`` into ``outdir``; return the paths written."""
    from .emit import generate_design

    cfg = config if isinstance(config, Config) else load_config(config)  # type: ignore[arg-type]
    return generate_design(design(cfg), outdir, force=force)


def build(
    config: Config | str | os.PathLike[str] | Mapping[str, Any], workdir: str | os.PathLike[str]
) -> Any:
    """Generate and compile ``config`` with cffi in ``workdir``.

    Returns a :class:`~fjgen.cffi_build.Controller`.
    """
    from .sim.build import build_with_loop

    cfg = config if isinstance(config, Config) else load_config(config)  # type: ignore[arg-type]
    return build_with_loop(cfg, Path(workdir))


__all__ = [
    "Config",
    "ConfigError",
    "config_from_mapping",
    "Design",
    "JointDesign",
    "build",
    "design",
    "generate",
    "load_config",
    "__version__",
]

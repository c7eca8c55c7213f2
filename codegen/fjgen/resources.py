"""Where the Jinja templates and the hand-written C runtime live.

In a wheel they are package data (``fjgen/_templates``, ``fjgen/_runtime_c``); in a source
checkout they are the top-level ``templates/`` and ``runtime_c/`` folders.
"""

from __future__ import annotations

from pathlib import Path

_HERE = Path(__file__).resolve().parent


def resource_dir(name: str) -> Path:
    """Folder ``templates`` or ``runtime_c``, installed or in the checkout."""
    for candidate in (_HERE / f"_{name}", _HERE.parent.parent / name):
        if candidate.is_dir():
            return candidate
    raise FileNotFoundError(f"fjgen installation is incomplete: no '{name}' folder next to {_HERE}")

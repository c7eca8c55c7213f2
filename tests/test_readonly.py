"""Read-only means read-only: every numpy array reachable from a design, views' owners included,
refuses writes (a cached design is shared by every caller of the process)."""

from __future__ import annotations

from dataclasses import fields, is_dataclass
from typing import Any

import numpy as np
import pytest
from conftest import EXAMPLES

import fjgen

ALL_EXAMPLES = sorted(p.stem for p in EXAMPLES.glob("*.yaml"))
#: designs of minutes on a clean cache (seven explicit laws): not in the fast lane (make check)
_SLOW = {"arm7", "paper_sim"}


def reachable_arrays(obj: Any, path: str, out: dict[int, tuple[str, np.ndarray]], seen: set[int]) -> None:
    """Every ndarray reachable from ``obj`` with the first path that reaches it: dataclass fields,
    tuples, lists, dict values, the attributes of any object with a ``__dict__``, and each array's
    ``.base`` chain."""
    if id(obj) in seen or obj is None or isinstance(obj, str | bytes | int | float | bool | type):
        return
    seen.add(id(obj))
    if isinstance(obj, np.ndarray):
        out.setdefault(id(obj), (path, obj))
        reachable_arrays(obj.base, f"{path}.base", out, seen)
    elif isinstance(obj, tuple | list):
        for i, item in enumerate(obj):
            reachable_arrays(item, f"{path}[{i}]", out, seen)
    elif isinstance(obj, dict):
        for key, item in obj.items():
            reachable_arrays(item, f"{path}[{key!r}]", out, seen)
    elif is_dataclass(obj):
        for f in fields(obj):
            reachable_arrays(getattr(obj, f.name), f"{path}.{f.name}", out, seen)
    elif hasattr(obj, "__dict__") and not callable(obj):
        for key, item in vars(obj).items():
            reachable_arrays(item, f"{path}.{key}", out, seen)


def test_the_walk_finds_a_writable_base() -> None:
    """The walk reaches a view's owner, the case the design's freezing missed (a reshape view)."""
    owner = np.zeros(6)
    view = owner.reshape(2, 3)
    view.flags.writeable = False
    found: dict[int, tuple[str, np.ndarray]] = {}
    reachable_arrays({"t": (view,)}, "x", found, set())
    assert [p for p, a in found.values() if a.flags.writeable] == ["x['t'][0].base"]


@pytest.mark.parametrize(
    "name", [pytest.param(n, marks=pytest.mark.slow) if n in _SLOW else n for n in ALL_EXAMPLES]
)
def test_every_array_of_a_design_is_read_only(name: str) -> None:
    des = fjgen.design(fjgen.load_config(EXAMPLES / f"{name}.yaml"))
    found: dict[int, tuple[str, np.ndarray]] = {}
    reachable_arrays(des, "design", found, set())
    assert len(found) > 20  # the tables, the law, the vectors: the walk sees the design
    writable = sorted(p for p, a in found.values() if a.flags.writeable)
    assert not writable, f"{name}: writable arrays in the design: {writable[:10]}"
    with pytest.raises(ValueError):
        next(a for _, a in found.values() if a.size).flat[0] = 0.0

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


#: The runtime's sources by precision: each is one translation unit that includes the others.
_RUNTIME_SOURCE = {"float": "fj_mpc_f32.c", "double": "fj_mpc_f64.c"}
#: The runtime's headers and the files its sources include, in include order: the shared helpers,
#: one file per solver kind (each compiled when its FJ_WITH_* of fj_mpc_kinds.h is 1), the step.
_RUNTIME_COMMON = (
    "fj_mpc.h",
    "fj_mpc_decl.inc",
    "fj_descriptor.inc",
    "fj_base.inc",
    "fj_explicit.inc",
    "fj_das.inc",
    "fj_das_rows.inc",
    "fj_fgm.inc",
    "fj_step.inc",
)


def runtime_source(precision: str) -> str:
    """The runtime source compiled for ``precision`` ('float' or 'double'): its one C file."""
    return _RUNTIME_SOURCE[precision]


def runtime_files(precision: str | None = None) -> tuple[str, ...]:
    """The hand-written runtime files a generated controller is copied with (runtime_c/; the
    generated fj_mpc_kinds.h comes with the controller): the headers and included files, then the
    source of ``precision``, or both sources for None. The one list everything that copies,
    compiles or measures the runtime takes."""
    sources = tuple(_RUNTIME_SOURCE.values()) if precision is None else (_RUNTIME_SOURCE[precision],)
    return _RUNTIME_COMMON + sources


def runtime_headers() -> tuple[str, ...]:
    """The runtime files a build includes but does not compile (headers and ``.inc`` files)."""
    return _RUNTIME_COMMON

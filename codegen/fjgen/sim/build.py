"""The simulator's C build: the closed loop in C (``fjsim.c``, :mod:`fjgen.sim.fast`), compiled
into a controller's host module as a :class:`~fjgen.cffi_build.HostAddon`, or alone for the
feedback-linearisation loops. Simulation code, not part of the generated output."""

from __future__ import annotations

import functools
import hashlib
import re
import sys
from pathlib import Path
from typing import Any

from ..cffi_build import HOST_CFLAGS, Controller, HostAddon, build_controller, load_once
from ..config import Config
from ..design import ProgressFn

_SIM_CDEF = re.compile(r"/\* fjsim:cdef-begin \*/\n(.*)/\* fjsim:cdef-end \*/", re.S)

#: Where the closed loop in C lives, and its files.
SIM_DIR = Path(__file__).resolve().parent
SIM_SOURCES = ("fjsim.h", "fjsim.c")

#: What follows the controller's header in its module: the loop calls this controller's step
#: directly (fjsim.c).
_PREAMBLE = '#define FJS_CTL(x) {prefix}_##x\n#define FJS_HAS_OBSERVER {observer}\n#include "fjsim.c"\n'


def _sources() -> dict[str, str]:
    return {name: (SIM_DIR / name).read_text() for name in SIM_SOURCES}


def _sim_cdef(header: str) -> str:
    match = _SIM_CDEF.search(header)
    if match is None:
        raise ValueError("fjsim.h has no fjsim:cdef block")
    return match.group(1)


@functools.lru_cache(maxsize=1)
def loop_addon() -> HostAddon:
    """The closed loop in C as an addon of a controller's module."""
    sources = _sources()
    return HostAddon(_sim_cdef(sources["fjsim.h"]), _PREAMBLE, SIM_DIR, tuple(sorted(sources.items())))


def build_with_loop(
    config: Config, workdir: Path, compiler_args: tuple[str, ...] = (), progress: ProgressFn | None = None
) -> Controller:
    """:func:`fjgen.cffi_build.build_controller` with the closed loop in C in the same module (what
    :class:`fjgen.sim.controllers.MpcController` loads; one module per controller and process)."""
    return build_controller(config, workdir, compiler_args, progress, addon=loop_addon())


def build_loop(workdir: Path) -> Any:
    """The closed loop in C without a generated controller (feedback linearisation only): a cffi
    module with ``fjs_run``, content-addressed by its sources like a controller's."""
    sim = _sources()
    tag = hashlib.sha256(
        "\0".join(f"{k}\0{v}" for k, v in sorted(sim.items())).encode() + repr(HOST_CFLAGS).encode()
    ).hexdigest()[:12]
    modname = f"_fjgen_fjsim_{tag}"
    if modname in sys.modules:
        return sys.modules[modname]
    workdir = Path(workdir).resolve()

    def compile_module() -> str:
        import cffi

        ffi = cffi.FFI()
        ffi.cdef(_sim_cdef(sim["fjsim.h"]))
        ffi.set_source(
            modname,
            '#include "fjsim.c"\n',
            libraries=["m"],
            include_dirs=[str(SIM_DIR)],
            extra_compile_args=list(HOST_CFLAGS),
        )
        return str(ffi.compile(tmpdir=str(workdir / f"build_fjsim_{tag}"), verbose=False))

    return load_once(modname, workdir, compile_module)

"""Stage 6: compile the generated C with cffi and wrap it for Python (tests, simulation, HIL).

The cffi declarations are the block of the generated header between the ``fjgen:cdef`` markers,
so Python and C cannot drift apart. Inputs and outputs are numpy views onto the C structs, in
the controller's own precision.
"""

from __future__ import annotations

import fcntl
import functools
import hashlib
import importlib.util
import os
import re
import shutil
import subprocess
import sys
import sysconfig
import tempfile
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from . import cache
from .config import Config
from .design import Design, ProgressFn, controller_part, design
from .emit import render, write_files
from .resources import runtime_source

#: Flags for the host build: ISO C (no FMA contraction, so the numpy twin matches bit for bit).
HOST_CFLAGS = ("-std=c99", "-O2", "-ffp-contract=off")


_CDEF = re.compile(r"/\* fjgen:cdef-begin \*/\n(.*)/\* fjgen:cdef-end \*/", re.S)


@dataclass(frozen=True)
class HostAddon:
    """C compiled into a controller's host module beside the generated sources (not part of the
    generated output): the closed loop in C of :mod:`fjgen.sim` (``fjgen.sim.build``) is one.

    ``preamble`` follows the controller's ``#include``, with ``{prefix}`` (the config's name) and
    ``{observer}`` (1 when the step reads ``theta_dot``) filled in; ``sources`` (name -> text) go
    into the module's content hash.
    """

    cdef: str
    preamble: str
    include_dir: Path
    sources: tuple[tuple[str, str], ...]


#: Module loaded in this process for each controller (config less its simulation settings),
#: compiler arguments and addon: a sweep's runs of one controller render and hash its sources once.
_LOADED: dict[tuple[Config, tuple[str, ...], HostAddon | None], str] = {}


@dataclass(frozen=True)
class StepResult:
    """Outputs of one control tick, one entry per joint."""

    tau_m: np.ndarray
    u: np.ndarray
    iterations: np.ndarray
    status: np.ndarray
    tau_f_hat: np.ndarray  #: the observer's estimate (zeros without an observer)


class Controller:
    """A generated controller compiled into this process.

    ``step`` and ``solve_qp`` call the C entry points; every array is in the controller's
    precision (``dtype``).
    """

    def __init__(self, module: Any, des: Design):
        self.design = des
        self.ffi = module.ffi
        self.lib = module.lib
        self.dtype = des.dtype
        prefix = des.config.name
        self.num_joints = len(des.joints)
        self._step = getattr(self.lib, f"{prefix}_step")
        self._init = getattr(self.lib, f"{prefix}_init")
        self._solve = getattr(self.lib, f"{prefix}_solve_qp")
        self._ws = self.ffi.new(f"{prefix}_workspace *")
        self._in = self.ffi.new(f"{prefix}_input *")
        self._out = self.ffi.new(f"{prefix}_output *")
        n = self.num_joints
        self.input_fields = des.input_fields
        self._inputs = np.frombuffer(self.ffi.buffer(self._in), dtype=self.dtype).reshape(
            len(self.input_fields), n
        )
        self._tau_f_hat = (
            np.frombuffer(self.ffi.buffer(self._out.tau_f_hat), dtype=self.dtype)
            if des.has_observer
            else np.zeros(n, self.dtype)
        )
        self._tau_m = np.frombuffer(self.ffi.buffer(self._out.tau_m), dtype=self.dtype)
        self._u = np.frombuffer(self.ffi.buffer(self._out.u), dtype=self.dtype)
        self._iters = np.frombuffer(self.ffi.buffer(self._out.iterations), dtype=np.intc)
        self._status = np.frombuffer(self.ffi.buffer(self._out.status), dtype=np.intc)
        self._x = self.ffi.new(f"{prefix}_real[2]")
        self._xd = self.ffi.new(f"{prefix}_real[2]")
        self._u_out = self.ffi.new(f"{prefix}_real[{des.max_moves}]")
        self._u_view = np.frombuffer(self.ffi.buffer(self._u_out), dtype=self.dtype)
        self._n_iter = self.ffi.new("int *")
        #: the workspace as the closed loop in C takes it (``fjs_run``)
        self.workspace_ptr = self.ffi.cast("void *", self._ws)
        self.reset()

    @property
    def workspace_bytes(self) -> int:
        return int(self.ffi.sizeof(self._ws[0]))

    def reset(self) -> None:
        """Clear the warm start of every joint (``<name>_init``)."""
        self._init(self._ws)

    def step(
        self,
        tau: Any,
        tau_dot: Any,
        tau_d: Any,
        tau_d_dot: Any = 0.0,
        a_q_hat: Any = 0.0,
        theta_dot: Any = 0.0,
    ) -> StepResult:
        """One control tick of all joints; each argument is a scalar or one value per joint.

        ``theta_dot`` (motor velocity) is read only by a controller with an observer.
        """
        self.step_views(tau, tau_dot, tau_d, tau_d_dot, a_q_hat, theta_dot)
        return StepResult(
            self._tau_m.copy(),
            self._u.copy(),
            self._iters.copy(),
            self._status.copy(),
            self._tau_f_hat.copy(),
        )

    def step_views(
        self,
        tau: Any,
        tau_dot: Any,
        tau_d: Any,
        tau_d_dot: Any = 0.0,
        a_q_hat: Any = 0.0,
        theta_dot: Any = 0.0,
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Like :meth:`step`, but returns views of the output struct (tau_m, u, iterations,
        status) that the next call overwrites: for tight loops that copy what they keep."""
        inputs = self._inputs
        inputs[0] = tau
        inputs[1] = tau_dot
        inputs[2] = tau_d
        inputs[3] = tau_d_dot
        inputs[4] = a_q_hat
        if self.design.has_observer:
            inputs[5] = theta_dot
        self._step(self._ws, self._in, self._out)
        return self._tau_m, self._u, self._iters, self._status

    def solve_qp_full(
        self, x: Any, x_d: Any, u_min: float, u_max: float, joint: int = 0
    ) -> tuple[np.ndarray, int, int]:
        """Cold-started raw QP of one joint: (move vector, iterations used, status)."""
        if not 0 <= joint < self.num_joints:
            raise IndexError(f"joint must be in [0, {self.num_joints - 1}], got {joint}")
        xs = np.asarray(x, dtype=self.dtype).reshape(2)
        xds = np.asarray(x_d, dtype=self.dtype).reshape(2)
        self._x[0], self._x[1] = xs[0], xs[1]
        self._xd[0], self._xd[1] = xds[0], xds[1]
        status = int(self._solve(self._ws, joint, self._x, self._xd, u_min, u_max, self._u_out, self._n_iter))
        moves = self.design.joints[joint].moves
        return self._u_view[:moves].copy(), int(self._n_iter[0]), status

    def solve_qp(self, x: Any, x_d: Any, u_min: float, u_max: float, joint: int = 0) -> np.ndarray:
        """Whole move vector of the cold-started QP of one joint (``<name>_solve_qp``)."""
        u, _, status = self.solve_qp_full(x, x_d, u_min, u_max, joint)
        if status == 4:
            raise ValueError(f"solve_qp: bounds must be finite with u_min <= u_max, got [{u_min}, {u_max}]")
        return u


def cdef_of(header_text: str) -> str:
    """The cffi declarations: the marked block of the generated header."""
    match = _CDEF.search(header_text)
    if match is None:
        raise ValueError("generated header has no fjgen:cdef block")
    return match.group(1)


def build_controller(
    config: Config,
    workdir: Path,
    compiler_args: tuple[str, ...] = (),
    progress: ProgressFn | None = None,
    addon: HostAddon | None = None,
) -> Controller:
    """Generate ``config`` into ``workdir/src``, compile it with cffi and load it.

    Content-addressed: the module name carries a hash of the generated sources and compiler
    arguments, and a build already in ``workdir`` (by this or another process) or in the disk
    cache (:mod:`fjgen.cache`, with the compiler's identity in its key) is loaded, not compiled
    again. ``progress`` is told about the design and the compilation; ``addon`` is compiled into the
    module beside the controller.
    """
    des = design(config, progress)
    loaded = _LOADED.get((controller_part(config), compiler_args, addon))
    if loaded is not None and loaded in sys.modules:  # neither render nor hash again
        return Controller(sys.modules[loaded], des)
    files = render(des)
    prefix = config.name
    extra = dict(addon.sources) if addon is not None else {}
    tag = hashlib.sha256(
        "\0".join(f"{k}\0{v}" for k, v in sorted({**files, **extra}.items())).encode()
        + repr(HOST_CFLAGS + compiler_args).encode()
    ).hexdigest()[:12]
    modname = f"_fjgen_{prefix}_{tag}"
    workdir = Path(workdir).resolve()
    srcdir = workdir / f"src_{prefix}_{tag}"
    _LOADED[(controller_part(config), compiler_args, addon)] = modname
    if modname in sys.modules:
        return Controller(sys.modules[modname], des)

    def compile_module() -> str:
        if progress is not None:
            progress(f"{prefix}: compiling the controller")
        return _compile(
            config, files, modname, srcdir, workdir / f"build_{prefix}_{tag}", compiler_args, addon
        )

    return Controller(load_once(modname, workdir, compile_module), des)


@functools.lru_cache(maxsize=8)
def _compiler_version(cc: str) -> str:
    try:
        out = subprocess.run(
            [*cc.split()[:1], "--version"], capture_output=True, text=True, timeout=30, check=False
        ).stdout
    except (OSError, subprocess.SubprocessError):
        return ""
    return out.splitlines()[0] if out else ""


def compiler_identity() -> tuple[str, ...]:
    """What a compiled module depends on besides its sources and flags: the C compiler (the
    command setuptools runs, ``$CC`` or Python's, the first line of its ``--version``, and
    ``$CFLAGS``), cffi's version, the Python ABI."""
    import cffi

    cc = os.environ.get("CC") or str(sysconfig.get_config_var("CC") or "cc")
    suffix = str(sysconfig.get_config_var("EXT_SUFFIX") or "")
    flags = os.environ.get("CFLAGS", "")
    return (cc, _compiler_version(cc), flags, cffi.__version__, sys.version, suffix, sys.platform)


def _from_cache(entry: Path | None, workdir: Path, modname: str) -> str | None:
    """Copy a cached build of ``modname`` into ``workdir``; its path there, or None."""
    if entry is None or not entry.is_file():
        return None
    target = workdir / f"{modname}{sysconfig.get_config_var('EXT_SUFFIX') or '.so'}"
    try:
        fd, tmp = tempfile.mkstemp(prefix=f".{modname}.", dir=workdir)
        os.close(fd)
        shutil.copyfile(entry, tmp)
        os.chmod(tmp, 0o755)
        os.replace(tmp, target)
    except OSError:
        return None
    cache.touch(entry)
    return str(target)


def load_once(modname: str, workdir: Path, compile_module: Callable[[], str]) -> Any:
    """Load the extension ``modname`` from ``workdir``, compiling it first when it is neither
    there nor in the disk cache (:mod:`fjgen.cache`; a fresh build is added to it).

    Built once per folder: processes sharing ``workdir`` (the workers of a sweep) load the first
    one's build; the lock keeps two of them from compiling into the same folder at once.
    """
    ready = workdir / f"{modname}.{sys.implementation.cache_tag}.ready"
    workdir.mkdir(parents=True, exist_ok=True)
    with open(workdir / f"{modname}.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        built = ready.read_text() if ready.exists() else None
        if built is None or not Path(built).exists():
            name = cache.key("build", modname, compiler_identity())
            entry = cache.entry("build", name + str(sysconfig.get_config_var("EXT_SUFFIX") or ".so"))
            built = _from_cache(entry, workdir, modname)
            if built is None:
                built = compile_module()
                if entry is not None:
                    cache.store_bytes(entry, Path(built))
            tmp = ready.with_suffix(".tmp")
            tmp.write_text(built)
            tmp.replace(ready)
    spec = importlib.util.spec_from_file_location(modname, built)
    if spec is None or spec.loader is None:
        raise ImportError(f"cannot load the compiled module {built}")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    sys.modules[modname] = module
    return module


def _compile(
    config: Config,
    files: dict[str, str],
    modname: str,
    srcdir: Path,
    builddir: Path,
    compiler_args: tuple[str, ...],
    addon: HostAddon | None = None,
) -> str:
    """Write the sources into ``srcdir`` and compile the extension module; its path."""
    import cffi

    prefix = config.name
    write_files(files, srcdir, force=True)

    ffi = cffi.FFI()
    ffi.cdef(cdef_of(files[f"{prefix}.h"]))
    preamble = f'#include "{prefix}.h"\n'
    include_dirs = [str(srcdir)]
    if addon is not None:
        ffi.cdef(addon.cdef)
        observer = 1 if "theta_dot" in design(config).input_fields else 0
        preamble += addon.preamble.format(prefix=prefix, observer=observer)
        include_dirs.append(str(addon.include_dir))
    ffi.set_source(
        modname,
        preamble,
        libraries=["m"],
        sources=[
            str(srcdir / f"{prefix}.c"),
            str(srcdir / runtime_source(config.precision)),
            str(srcdir / f"{prefix}_selftest.c"),
        ],
        include_dirs=include_dirs,
        extra_compile_args=list(HOST_CFLAGS) + list(compiler_args),
    )
    return str(ffi.compile(tmpdir=str(builddir), verbose=False))

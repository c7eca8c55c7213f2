"""A cache on disk for the two costly steps: the offline design and the host build of a controller.

Entries are content-addressed: a design by the full normalized controller config, fjgen's own
code (:func:`code_digest`: the package's Python files, templates and C runtime, so an edit during
development is a new key although the version string stays) and the numpy and scipy versions; a
build by the rendered sources, the compiler flags and the compiler. Equal keys give equal
outputs, byte for byte, so a hit changes nothing but the time.

Location: ``--cache-dir DIR`` of the commands that design, else the environment variable
``FJGEN_CACHE_DIR`` (``off`` or empty: no cache), else ``$XDG_CACHE_HOME/fjgen`` (default
``~/.cache/fjgen``). Bounded: after each write the least recently used entries (a hit counts as
a use) go until the cache holds at most ``FJGEN_CACHE_MAX_BYTES`` bytes (default 1 GiB).

Safe when several processes fill it at once: an entry is written to a temporary file in its own
folder and renamed into place (``os.replace``), so a reader sees a whole entry or none; a
missing, truncated or foreign entry is ignored and recomputed. Nothing here ever makes a command
fail: an unwritable cache folder only costs the time it would have saved. Entries are pickles
and shared libraries that fjgen loads: the folder is trusted as the user's own files are.
"""

from __future__ import annotations

import contextlib
import functools
import hashlib
import json
import os
import pickle
import tempfile
import types
from collections.abc import Iterator
from pathlib import Path
from typing import Any

#: The environment variable that moves (a folder) or disables (``off`` or empty) the cache.
ENV_DIR = "FJGEN_CACHE_DIR"
#: The environment variable with the size bound in bytes.
ENV_MAX_BYTES = "FJGEN_CACHE_MAX_BYTES"
DEFAULT_MAX_BYTES = 1 << 30
#: Bumped when the layout or the pickled types change: older entries are then never read.
FORMAT = 1
_OFF = ("", "off")


def location() -> Path | None:
    """The cache folder now in effect (see the module docstring), or None when it is off."""
    env = os.environ.get(ENV_DIR)
    if env is not None:
        return None if env.strip().lower() in _OFF else Path(env).expanduser().resolve()
    xdg = os.environ.get("XDG_CACHE_HOME")
    base = Path(xdg).expanduser() if xdg and Path(xdg).is_absolute() else Path.home() / ".cache"
    return base / "fjgen"


def max_bytes() -> int:
    """The size bound: ``FJGEN_CACHE_MAX_BYTES`` when it is a whole number, else 1 GiB."""
    try:
        return max(0, int(os.environ.get(ENV_MAX_BYTES, DEFAULT_MAX_BYTES)))
    except ValueError:
        return DEFAULT_MAX_BYTES


@contextlib.contextmanager
def configured(directory: str | os.PathLike[str] | None, disabled: bool) -> Iterator[None]:
    """The cache as the options ``--cache-dir DIR`` and ``--no-cache`` ask, for the duration of a
    command: set through :data:`ENV_DIR`, so the worker processes a command starts see it too,
    and restored afterwards (a command run in-process, as the tests do, leaves nothing behind)."""
    if directory is None and not disabled:
        yield
        return
    before = os.environ.get(ENV_DIR)
    os.environ[ENV_DIR] = "off" if disabled else str(Path(directory or ".").expanduser().resolve())
    try:
        yield
    finally:
        if before is None:
            os.environ.pop(ENV_DIR, None)
        else:
            os.environ[ENV_DIR] = before


def _package_files() -> list[Path]:
    from .resources import resource_dir

    here = Path(__file__).resolve().parent
    files = [p for p in here.rglob("*") if p.suffix in (".py", ".c", ".h") and "__pycache__" not in p.parts]
    for name in ("templates", "runtime_c"):
        files += [p for p in resource_dir(name).iterdir() if p.is_file()]
    return sorted(set(files))


@functools.lru_cache(maxsize=1)
def code_digest() -> str:
    """SHA-256 over fjgen's Python files, the Jinja templates and the C runtime (names and
    contents): what the outputs depend on besides the config."""
    h = hashlib.sha256()
    for p in _package_files():
        h.update(p.name.encode() + b"\0" + p.read_bytes() + b"\0")
    return h.hexdigest()


def key(*parts: Any) -> str:
    """The hex SHA-256 of ``parts`` (JSON-serialisable) with :data:`FORMAT` and :func:`code_digest`."""
    text = json.dumps([FORMAT, code_digest(), *parts], sort_keys=True, separators=(",", ":"), default=repr)
    return hashlib.sha256(text.encode("utf-8")).hexdigest()


def entry(kind: str, name: str) -> Path | None:
    """The path of an entry (``kind``: its sub-folder), or None with the cache off."""
    root = location()
    return None if root is None else root / f"v{FORMAT}" / kind / name


def touch(path: Path) -> None:
    """Mark an entry as used now (the eviction order); a vanished entry is no error."""
    with contextlib.suppress(OSError):
        os.utime(path)


def store_bytes(path: Path, data: bytes | Path) -> bool:
    """Write ``data`` (bytes, or a file to copy) to ``path`` atomically, then bound the cache;
    False when that was not possible (the cache stays as it was)."""
    tmp = None
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=".tmp-", dir=path.parent)
        with os.fdopen(fd, "wb") as fh:
            if isinstance(data, Path):
                with open(data, "rb") as src:
                    while chunk := src.read(1 << 20):
                        fh.write(chunk)
            else:
                fh.write(data)
        if isinstance(data, Path):
            os.chmod(tmp, data.stat().st_mode & 0o777)
        os.replace(tmp, path)
    except OSError:
        if tmp is not None:
            with contextlib.suppress(OSError):
                os.unlink(tmp)
        return False
    root = location()
    if root is not None:
        evict(root, max_bytes(), keep=path)
    return True


def evict(root: Path, limit: int, keep: Path | None = None) -> int:
    """Delete the least recently used files under ``root`` until at most ``limit`` bytes remain
    (``keep``, the entry just written, goes last); the bytes freed. Files another process deletes
    meanwhile are skipped."""
    found = []
    for dirpath, _, names in os.walk(root):
        for n in names:
            p = Path(dirpath, n)
            try:
                st = p.stat()
            except OSError:
                continue
            found.append((p == keep, st.st_mtime_ns, st.st_size, p))
    total = sum(f[2] for f in found)
    freed = 0
    for _, _, size, p in sorted(found):
        if total <= limit:
            break
        with contextlib.suppress(OSError):
            p.unlink()
            freed += size
        total -= size
    return freed


class _Pickler(pickle.Pickler):
    """Pickles the read-only mappings of a design (``types.MappingProxyType``) as their items."""

    def reducer_override(self, obj: Any) -> Any:
        if isinstance(obj, types.MappingProxyType):
            return _mapping_proxy, (dict(obj),)
        return NotImplemented


def _mapping_proxy(items: dict[str, Any]) -> types.MappingProxyType[str, Any]:
    return types.MappingProxyType(items)


def dumps(obj: Any) -> bytes:
    """``obj`` pickled, with the key it belongs to checked by :func:`loads`."""
    import io

    buf = io.BytesIO()
    _Pickler(buf, protocol=pickle.HIGHEST_PROTOCOL).dump(obj)
    return buf.getvalue()


def load_object(path: Path | None, name: str) -> Any | None:
    """The object pickled at ``path`` as ``(FORMAT, name, obj)``, or None when there is none or it
    is unreadable (truncated, of another format or key): the caller then recomputes."""
    if path is None:
        return None
    try:
        data = path.read_bytes()
    except OSError:
        return None
    try:
        fmt, stored, obj = pickle.loads(data)  # noqa: S301 - the user's own cache folder
    except Exception:
        return None
    if fmt != FORMAT or stored != name:
        return None
    touch(path)
    return obj


def store_object(path: Path | None, name: str, obj: Any) -> bool:
    """Pickle ``obj`` to ``path`` as ``(FORMAT, name, obj)`` (see :func:`load_object`)."""
    if path is None:
        return False
    try:
        data = dumps((FORMAT, name, obj))
    except Exception:  # an object that cannot be pickled is simply not cached
        return False
    return store_bytes(path, data)

"""Reproducible output: the committed generated/ is what the generator writes today, byte for
byte; two runs agree; every emitted constant parses back to the exact numpy value."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest
from conftest import EXAMPLE_NAMES, EXAMPLES, ROOT, example_dict, with_precision

import fjgen
from fjgen.emit import MANIFEST, c_real, render


@pytest.mark.parametrize("name", (*EXAMPLE_NAMES, "testbed_gearbox", "testbed_gearbox_explicit", "sea"))
def test_committed_output_is_current(tmp_path, name):
    """`make generate` output is committed: regenerating must not change a byte."""
    committed = ROOT / "generated" / name
    fresh = tmp_path / name
    fjgen.generate(EXAMPLES / f"{name}.yaml", fresh)
    names = sorted(p.name for p in fresh.iterdir())
    assert sorted(p.name for p in committed.iterdir()) == names, "run `make generate` and commit"
    for n in names:
        assert (committed / n).read_bytes() == (fresh / n).read_bytes(), f"{name}/{n}: run `make generate`"


def clear_every_cache(monkeypatch: pytest.MonkeyPatch, cache_dir: Path) -> None:
    """Forget everything fjgen keeps between designs: the design memo of this process, the explicit
    partitions of this process, every ``functools`` cache of the package's modules, and the disk
    cache (a fresh, empty ``FJGEN_CACHE_DIR``)."""
    import importlib
    import sys

    from fjgen.solvers import explicit, explicit_rows

    design_module = importlib.import_module("fjgen.design")  # fjgen.design is also the function

    with design_module._MEMO_LOCK:
        design_module._MEMO.clear()
    explicit._CACHE.clear()
    explicit_rows._DONE.clear()
    explicit_rows._FAILED.clear()
    for name, module in list(sys.modules.items()):
        if name == "fjgen" or name.startswith("fjgen."):
            for value in list(vars(module).values()):
                if callable(getattr(value, "cache_clear", None)) and not isinstance(value, type):
                    value.cache_clear()
    cache_dir.mkdir()
    monkeypatch.setenv("FJGEN_CACHE_DIR", str(cache_dir))


def test_two_runs_identical(tmp_path, monkeypatch):
    """Two designs computed independently render to the same bytes: before each, every cache is
    cleared (:func:`clear_every_cache`), so the offline analysis, the explicit partition, the tables
    and the report run twice; and a third from the memo renders the same."""
    from fjgen.solvers import explicit

    # the testbed: auto partitions its explicit law and weighs the active set and the fast
    # gradient on the way (arm7's seven joints did the same seven times, in minutes)
    cfg = fjgen.load_config(example_dict("testbed"))
    clear_every_cache(monkeypatch, tmp_path / "cache1")
    first = fjgen.design(cfg)
    assert explicit._CACHE, "the testbed (auto) partitions its explicit law: the cache cleared here matters"
    assert any((tmp_path / "cache1").rglob("*")), "the first design went through the (fresh) disk cache"
    clear_every_cache(monkeypatch, tmp_path / "cache2")
    second = fjgen.design(cfg)
    assert first is not second
    assert first.joints[0].tables.hs is not second.joints[0].tables.hs  # nothing shared
    files = render(first)
    assert files == render(second)
    assert files == render(fjgen.design(cfg))


def test_header_has_version_and_hash(tmp_path):
    cfg = fjgen.load_config(example_dict("testbed"))
    files = render(fjgen.design(cfg))
    for name in ("testbed.h", "testbed.c", "CMakeLists.txt"):
        assert f"fjgen {fjgen.__version__} from config {cfg.digest()}" in files[name]
    other = example_dict("testbed")
    other["mpc"]["r"] = 2e-3
    assert fjgen.load_config(other).digest() != cfg.digest()


_ARRAY = re.compile(r"static const \w+_real (\w+)\[(\d+)\] = \{(.*?)\};", re.S)


@pytest.mark.parametrize("precision", ["float", "double"])
def test_constants_round_trip_bit_exact(precision):
    """Parse the tables back out of the C source; each equals the numpy table bit for bit."""
    data = with_precision(example_dict("arm7"), precision)
    des = fjgen.design(fjgen.load_config(data))
    src = render(des)[f"{des.config.name}.c"]
    dtype = des.dtype
    found = {}
    for name, size, body in _ARRAY.findall(src):
        toks = [t.strip() for t in body.replace("\n", " ").split(",") if t.strip()]
        assert len(toks) == int(size)
        found[name] = np.array([dtype.type(t.rstrip("f")) for t in toks], dtype)
    checked = 0
    for jd in des.joints:
        t = jd.tables
        kinds = {"active_set": ("hinv",), "explicit": ("hinv", "xp_planes", "xp_grads", "xp_offsets")}
        own = kinds.get(t.method, ("shift",))
        for key in ("gx", "ux", "hs") + own + (() if t.natural else ("gr", "ur")):
            emitted = found[f"{des.config.name}_{jd.config.name}_{key}"]
            expect = getattr(t, key).reshape(-1)
            assert emitted.tobytes() == expect.tobytes(), key
            checked += 1
    assert checked >= 4 * len(des.joints)


@pytest.mark.parametrize(
    "value", [0.0, -0.0, 1.0, 1e-25, -3.4e38, 1e-45, 2.0**-1074, 0.1, 1 / 3, 123456789.0]
)
def test_c_real_round_trips(value):
    d = c_real(value, "double")
    assert float(d) == value and ("." in d or "e" in d)
    f = c_real(value, "float")
    assert f.endswith("f") and np.float32(f[:-1]) == np.float32(value)


def test_manifest_lists_every_file(tmp_path):
    """generate returns the paths it wrote: every file of the output folder but the manifest,
    each holding exactly what render gives; the manifest lists the same names."""
    out = tmp_path / "o"
    paths = fjgen.generate(example_dict("testbed"), out)
    listed = (out / MANIFEST).read_text().split()
    assert sorted(listed) == sorted(p.name for p in paths)
    assert {"testbed.h", "testbed.c", "CMakeLists.txt", "sources.txt", "report.json", "report.md"} <= set(
        listed
    )
    assert sorted(Path(p) for p in paths) == sorted(p for p in out.iterdir() if p.name != MANIFEST)
    files = render(fjgen.design(fjgen.load_config(example_dict("testbed"))))
    assert set(files) == set(listed)
    for p in paths:
        assert Path(p).read_bytes() == files[Path(p).name].encode("utf-8"), p

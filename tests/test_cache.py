"""The design and build cache on disk (fjgen.cache) and the progress lines (fjgen.progress)."""

from __future__ import annotations

import io
import multiprocessing
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml
from conftest import EXAMPLES, example_dict

import fjgen
from fjgen import cache, cli
from fjgen.progress import Progress

design_module = sys.modules["fjgen.design"]


def quick_config(tmp_path: Path, name: str = "quick") -> Path:
    """The testbed with a fixed fast-gradient budget: designed in a second."""
    data = example_dict("testbed")
    data["name"] = name
    data["solver"] = {"method": "fast_gradient", "iterations": 30}
    path = tmp_path / f"{name}.yaml"
    path.write_text(yaml.safe_dump(data))
    return path


def folder(path: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in sorted(path.iterdir())}


def test_outputs_identical_with_and_without_cache(tmp_path, monkeypatch):
    """Generate into a fresh cache (a miss, filling it), again from it (a hit: the design is not
    computed, shown by a design step that fails), and with --no-cache: the three folders are
    equal byte for byte."""
    cfg = str(quick_config(tmp_path))
    store = tmp_path / "cache"
    design_module._MEMO.clear()
    assert cli.main(["--config", cfg, "-o", str(tmp_path / "a"), "--cache-dir", str(store), "-q"]) == 0
    entries = list((store / f"v{cache.FORMAT}" / "design").iterdir())
    assert len(entries) == 1 and entries[0].suffix == ".pickle"

    def fail(*_: object, **__: object) -> None:
        raise AssertionError("designed again despite the cache")

    design_module._MEMO.clear()
    with monkeypatch.context() as m:
        m.setattr(design_module, "design_joint", fail)
        assert cli.main(["--config", cfg, "-o", str(tmp_path / "b"), "--cache-dir", str(store), "-q"]) == 0
        design_module._MEMO.clear()
        with pytest.raises(AssertionError, match="despite the cache"):
            cli.main(["--config", cfg, "-o", str(tmp_path / "x"), "--no-cache", "-q"])
    design_module._MEMO.clear()
    assert cli.main(["--config", cfg, "-o", str(tmp_path / "c"), "--no-cache", "-q"]) == 0
    assert folder(tmp_path / "a") == folder(tmp_path / "b") == folder(tmp_path / "c")
    assert os.environ["FJGEN_CACHE_DIR"] != str(store)  # the option did not outlive the command


def test_corrupt_or_foreign_entry_is_recomputed(tmp_path, monkeypatch):
    """A truncated pickle, garbage, or an entry of another key: the design is computed again,
    equal to the original, and the entry is rewritten whole."""
    monkeypatch.setenv(cache.ENV_DIR, str(tmp_path / "c"))
    cfg = fjgen.load_config(quick_config(tmp_path))
    design_module._MEMO.clear()
    first = fjgen.design(cfg)
    name = design_module.disk_key(design_module.controller_part(cfg))
    path = cache.entry("design", f"{name}.pickle")
    assert path is not None and path.is_file()
    good = path.read_bytes()
    for bad in (good[: len(good) // 2], b"not a pickle", cache.dumps((cache.FORMAT, "other", first))):
        path.write_bytes(bad)
        assert cache.load_object(path, name) is None
        design_module._MEMO.clear()
        again = fjgen.design(cfg)
        assert again is not first
        np.testing.assert_array_equal(again.joints[0].tables.hs, first.joints[0].tables.hs)
        assert fjgen.emit.render(again) == fjgen.emit.render(first)
        loaded = cache.load_object(path, name)
        assert isinstance(loaded, fjgen.Design) and loaded.config == design_module.controller_part(cfg)


def _fill(path: str, name: str, seed: int, rounds: int) -> None:
    payload = np.random.default_rng(seed).normal(size=200_000)  # 1.6 MB: many writes of a page each
    for _ in range(rounds):
        assert cache.store_object(Path(path), name, (seed, payload))


def test_concurrent_fill_leaves_a_valid_entry(tmp_path, monkeypatch):
    """Two processes write the same key over and over while this one reads it: every read is
    nothing or a whole entry of one writer, and a whole entry remains; no temporary file stays."""
    monkeypatch.setenv(cache.ENV_DIR, str(tmp_path / "c"))
    path = cache.entry("design", "same.pickle")
    assert path is not None
    ctx = multiprocessing.get_context("spawn")
    procs = [ctx.Process(target=_fill, args=(str(path), "same", seed, 20)) for seed in (1, 2)]
    for p in procs:
        p.start()
    expected = {s: np.random.default_rng(s).normal(size=200_000) for s in (1, 2)}
    seen = 0
    while any(p.is_alive() for p in procs):
        got = cache.load_object(path, "same")
        if got is not None:
            np.testing.assert_array_equal(got[1], expected[got[0]])
            seen += 1
    for p in procs:
        p.join()
        assert p.exitcode == 0
    got = cache.load_object(path, "same")
    assert got is not None and got[0] in (1, 2)
    np.testing.assert_array_equal(got[1], expected[got[0]])
    assert [p.name for p in path.parent.iterdir()] == ["same.pickle"]


def test_size_bound_evicts_least_recently_used(tmp_path, monkeypatch):
    """With a bound of 3000 bytes and entries of 1000: a write evicts the least recently used
    (by use, not age: a read marks an entry as used), the total stays within the bound."""
    monkeypatch.setenv(cache.ENV_DIR, str(tmp_path / "c"))
    monkeypatch.setenv(cache.ENV_MAX_BYTES, "3000")
    paths = [cache.entry("build", f"e{i}") for i in range(3)]
    for i, p in enumerate(paths):
        assert p is not None and cache.store_bytes(p, bytes([i]) * 1000)
        os.utime(p, ns=(10**9 * (i + 1), 10**9 * (i + 1)))  # e0 oldest, e2 newest
    assert paths[0] is not None and paths[0].read_bytes() == b"\0" * 1000
    cache.touch(paths[0])  # e0 used now: e1 is the least recently used
    new = cache.entry("build", "e3")
    assert new is not None and cache.store_bytes(new, b"3" * 1000)
    left = sorted(p.name for p in new.parent.iterdir())
    assert left == ["e0", "e2", "e3"]
    assert sum(p.stat().st_size for p in new.parent.iterdir()) <= 3000
    # an entry larger than the bound is written and then goes itself, never the bound exceeded
    big = cache.entry("design", "big")
    assert big is not None and cache.store_bytes(big, b"x" * 5000)
    total = sum(p.stat().st_size for p in (tmp_path / "c").rglob("*") if p.is_file())
    assert total <= 3000


def test_location_from_environment(tmp_path, monkeypatch):
    monkeypatch.delenv(cache.ENV_DIR, raising=False)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    assert cache.location() == tmp_path / "xdg" / "fjgen"
    monkeypatch.delenv("XDG_CACHE_HOME")
    monkeypatch.setenv("HOME", str(tmp_path / "home"))
    assert cache.location() == tmp_path / "home" / ".cache" / "fjgen"
    for off in ("off", "OFF", ""):
        monkeypatch.setenv(cache.ENV_DIR, off)
        assert cache.location() is None and cache.entry("design", "x") is None
    monkeypatch.chdir(tmp_path)
    monkeypatch.setenv(cache.ENV_DIR, "rel")
    assert cache.location() == tmp_path / "rel"  # relative to the current directory
    with cache.configured("elsewhere", False):
        assert cache.location() == tmp_path / "elsewhere"
        with cache.configured(None, True):
            assert cache.location() is None
        assert cache.location() == tmp_path / "elsewhere"
    assert os.environ[cache.ENV_DIR] == "rel"
    monkeypatch.setenv(cache.ENV_MAX_BYTES, "12")
    assert cache.max_bytes() == 12
    monkeypatch.setenv(cache.ENV_MAX_BYTES, "lots")
    assert cache.max_bytes() == cache.DEFAULT_MAX_BYTES


def test_code_digest_covers_templates_and_runtime():
    names = {p.name for p in cache._package_files()}
    assert {"design.py", "cache.py", "source.c.j2", "fj_das_rows.inc", "fjsim.c"} <= names


SIM_SCRIPT = """
import sys
import fjgen.cffi_build as cb
import fjgen.design as d
from fjgen.cli import main

if sys.argv[1] == "hit":
    def fail(*a, **k):
        raise AssertionError("recomputed: " + sys.argv[1])
    d.design_joint = fail
    cb._compile = fail
sys.exit(main(["simulate", "--config", sys.argv[2], "--duration", "0.05", "--csv", sys.argv[3], "-q"]))
"""


def test_second_simulate_uses_the_cached_design_and_build(tmp_path):
    """``fjgen simulate`` twice on one config in fresh processes: the second neither designs nor
    compiles (both fail there) and writes the same trajectory."""
    cfg = str(quick_config(tmp_path))
    env = {**os.environ, cache.ENV_DIR: str(tmp_path / "c")}
    csv = {}
    for mode in ("fill", "hit"):
        csv[mode] = tmp_path / f"{mode}.csv"
        proc = subprocess.run(
            [sys.executable, "-c", SIM_SCRIPT, mode, cfg, str(csv[mode])],
            capture_output=True,
            text=True,
            env=env,
        )
        assert proc.returncode == 0, proc.stderr
    assert csv["fill"].read_text() == csv["hit"].read_text()
    assert len(list((tmp_path / "c" / f"v{cache.FORMAT}" / "build").iterdir())) == 1


def test_design_reports_progress(tmp_path, monkeypatch):
    """The design tells its callback each long step, per joint (a fresh computation: the
    partitions this process already made are out of sight, whatever ran before)."""
    from fjgen.solvers import explicit

    monkeypatch.setattr(explicit, "_CACHE", {})
    cfg = fjgen.load_config(EXAMPLES / "testbed_explicit.yaml")
    said: list[str] = []
    fjgen.design.__wrapped__(design_module.controller_part(cfg), said.append)
    label = f"{cfg.name}: joint 1/1 ({cfg.joints[0].name})"
    assert said[0] == f"{label}: solver analysis"
    assert f"{label}: explicit law: partition" in said
    assert any(s.startswith(f"{label}: explicit law: search tree over ") for s in said)


class _Tty(io.StringIO):
    def isatty(self) -> bool:
        return True


def test_progress_terminal_and_log():
    """On a terminal: each message replaces the line (\\r, padded over a longer one; a running
    count at most every tty_interval), close clears it. In a log: nothing in the first seconds,
    then each new step as a line and a running count at most every log_interval seconds.
    Disabled (-q): nothing."""
    now = [0.0]
    tty = _Tty()
    p = Progress(stream=tty, clock=lambda: now[0])
    p("partition, 50 regions so far")
    now[0] += 0.01
    p("partition, 100 regions so far")  # the same step's count, too soon: dropped
    now[0] += 0.01
    p("tree")  # a new step: at once
    p.close()
    first = "fjgen: partition, 50 regions so far"
    pad = " " * (len(first) - len("fjgen: tree"))
    assert tty.getvalue() == f"\r{first}\rfjgen: tree{pad}\r{' ' * len(first)}\r"

    log = io.StringIO()
    now[0] = 0.0
    p = Progress(stream=log, clock=lambda: now[0])
    p("partition, 50 regions so far")  # within log_after: quiet
    for t, text in (
        (4, "partition, 100 regions so far"),
        (5, "partition, 150 regions so far"),
        (6, "search tree"),
        (15, "partition, 200 regions so far"),
        (16, "partition, 250 regions so far"),
    ):
        now[0] = t
        p(text)
    assert log.getvalue().splitlines() == [
        "fjgen: partition, 100 regions so far (4 s)",
        "fjgen: search tree (6 s)",
        "fjgen: partition, 200 regions so far (15 s)",
    ]
    quiet = _Tty()
    p = Progress(enabled=False, stream=quiet)
    p("x")
    p.close()
    assert quiet.getvalue() == ""


@pytest.mark.parametrize("command", [[], ["simulate"], ["sweep"]])
def test_cache_options_on_every_command_that_designs(command, capsys):
    with pytest.raises(SystemExit) as done:
        cli.main([*command, "--help"])
    assert done.value.code == 0
    text = capsys.readouterr().out
    assert "--cache-dir DIR" in text and "--no-cache" in text

"""The wheel carries templates/ and runtime_c/: install it into a clean venv outside the repo
and generate there; the output equals the checkout's byte for byte."""

from __future__ import annotations

import subprocess
import sys
import venv

import pytest
from conftest import EXAMPLES, ROOT

pytestmark = pytest.mark.wheel


def test_wheel_in_clean_venv(tmp_path):
    wheels = tmp_path / "wheels"
    subprocess.run(
        [
            sys.executable,
            "-m",
            "pip",
            "wheel",
            "--no-deps",
            "--no-build-isolation",
            "-q",
            "-w",
            str(wheels),
            str(ROOT),
        ],
        check=True,
        capture_output=True,
        cwd=tmp_path,
    )
    (wheel,) = wheels.glob("fjgen-*.whl")
    env_dir = tmp_path / "venv"
    venv.EnvBuilder(with_pip=True).create(env_dir)
    py = env_dir / "bin" / "python"
    subprocess.run(
        [str(py), "-m", "pip", "install", "-q", str(wheel)], check=True, capture_output=True, cwd=tmp_path
    )
    work = tmp_path / "elsewhere"
    work.mkdir()
    cfg = work / "testbed.yaml"
    cfg.write_text((EXAMPLES / "testbed.yaml").read_text())
    proc = subprocess.run(
        [str(env_dir / "bin" / "fjgen"), "--config", str(cfg), "-o", "out"],
        cwd=work,
        capture_output=True,
        text=True,
    )
    assert proc.returncode == 0, proc.stderr
    where = subprocess.run(
        [str(py), "-c", "import fjgen; print(fjgen.__file__)"],
        cwd=work,
        capture_output=True,
        text=True,
        check=True,
    ).stdout
    assert str(ROOT) not in where and "site-packages" in where
    # the simulation ships too: a short closed loop through cffi from the installed wheel
    sim = subprocess.run(
        [
            str(env_dir / "bin" / "fjgen"),
            "simulate",
            "--config",
            str(cfg),
            "--duration",
            "0.01",
            "--workdir",
            str(work / "w"),
        ],
        cwd=work,
        capture_output=True,
        text=True,
    )
    assert sim.returncode == 0 and "rise_time" in sim.stdout, sim.stderr
    committed = ROOT / "generated" / "testbed"
    for f in committed.iterdir():
        assert (work / "out" / f.name).read_bytes() == f.read_bytes(), f.name
    # without the sweep extra (this venv has only the core dependencies), fjgen sweep says in one
    # line what to install
    swp = subprocess.run(
        [
            str(env_dir / "bin" / "fjgen"),
            "sweep",
            "--config",
            str(cfg),
            "--vary",
            "mpc.q_tau=100,200",
            "--out",
            "r",
        ],
        cwd=work,
        capture_output=True,
        text=True,
    )
    assert swp.returncode == 2 and swp.stderr == (
        "fjgen: error: fjgen sweep needs dask, which is not installed: "
        "pip install 'fjgen[sweep]' (dask, distributed, pyarrow)\n"
    ), swp.stderr

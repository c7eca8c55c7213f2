"""fjgen sweep: the --vary grammar, the grid against runs made by hand, the same sweep serially,
on a LocalCluster of two worker processes and on a scheduler and worker started by the `dask`
command line, resume, failed runs as rows, the missing-extra message."""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml

from fjgen import cli
from fjgen.sim import simulate
from fjgen.sim.metrics import metrics
from fjgen.studies import sweep as sw
from fjgen.tune import config_from_mapping

pytestmark = pytest.mark.sweep

pytest.importorskip("distributed")
pytest.importorskip("pyarrow")

BASE: dict[str, Any] = {
    "name": "sw",
    "precision": "double",
    "control_rate_hz": 1000,
    "mpc": {"reference": "mnr", "prediction_dt": 0.005, "horizon": 10, "moves": 5, "q_tau": 500.0, "r": 1e-3},
    "solver": {"method": "fast_gradient", "iterations": 30},
    "joints": [
        {"name": "j1", "motor_inertia": 1.6, "stiffness": 600.0, "link_inertia": 2.0, "tau_m_max": 200.0}
    ],
    "simulation": {"duration": 0.3, "derivatives": "model", "q_d": 1.0, "k_d": 200.0},
}
#: 3 x 2 levels (q_tau = 0 with q_tau_dot = 0 is a config error: 4 failed rows), 1 scenario,
#: 2 controllers: 12 runs, 2 distinct generated controllers.
VARY = ("mpc.q_tau=0,250,500", "joints.*.plant.stiffness=-20%,+20%")
SCENARIOS = ("step",)
CONTROLLERS = ("mnr", "fbl-sat")


@pytest.fixture(scope="module")
def config_file(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("sweepcfg") / "sw.yaml"
    path.write_text(yaml.safe_dump(BASE))
    return path


def _axes() -> list[sw.Vary]:
    return [sw.parse_vary(v) for v in VARY]


def _run(config_file: Path, out: Path, cache: Path, **kw: Any) -> sw.SweepResult:
    kw.setdefault("progress", False)
    kw.setdefault("plots", False)
    return sw.sweep(config_file, _axes(), SCENARIOS, CONTROLLERS, out, cache=str(cache), **kw)


@pytest.fixture(scope="module")
def serial(config_file: Path, tmp_path_factory: pytest.TempPathFactory) -> tuple[sw.SweepResult, Path]:
    out = tmp_path_factory.mktemp("serial")
    return _run(config_file, out, tmp_path_factory.mktemp("cache_serial"), engine="serial", plots=True), out


def _nan_safe(d: dict[str, Any]) -> dict[str, Any]:
    return {k: "nan" if isinstance(v, float) and math.isnan(v) else v for k, v in d.items()}


def _key(rows: list[dict[str, Any]]) -> list[tuple[Any, ...]]:
    """Everything of a row but its wall times, comparable with == (NaN as a string)."""
    cols = [c for c in sw.columns(_axes()) if c != "seconds" and c not in sw.COSTS]
    return [
        tuple("nan" if isinstance(r[c], float) and math.isnan(r[c]) else r[c] for c in cols) for r in rows
    ]


# -- grammar ---------------------------------------------------------------------------------


def test_vary_grammar() -> None:
    log = sw.parse_vary("mpc.q_tau=100:1000:log:5")
    assert [lv.value for lv in log.levels] == pytest.approx(100 * 10 ** (np.arange(5) / 4), rel=1e-12)
    assert log.levels[0].value == 100 and log.levels[-1].value == 1000 and not log.relative
    lin = sw.parse_vary("simulation.k_d=100:200:3")
    assert [lv.value for lv in lin.levels] == [100, 150, 200]
    pct = sw.parse_vary("joints.*.plant.stiffness=-20%:+20%:5")
    assert pct.relative and pct.column == "joints.*.plant.stiffness [%]"
    assert [lv.label for lv in pct.levels] == [-20, -10, 0, 10, 20]
    assert [lv.value for lv in pct.levels] == pytest.approx([0.8, 0.9, 1.0, 1.1, 1.2], rel=1e-15)
    assert pct.is_plant
    words = sw.parse_vary("joints.j1.mpc.reference=mcr,mnr")
    assert [lv.value for lv in words.levels] == ["mcr", "mnr"]
    ints = sw.parse_vary("mpc.horizon=10,20")
    assert [type(lv.value) for lv in ints.levels] == [int, int]
    one = sw.parse_vary("simulation.sensors.torque_noise=0.5")
    assert [lv.value for lv in one.levels] == [0.5]


@pytest.mark.parametrize(
    ("spec", "message"),
    [
        ("mpc.q_tau", "must be KEY=SPEC"),
        ("mpc.q_tua=1,2", "unknown key 'q_tua' in mpc; did you mean 'q_tau'?"),
        ("mpcc.q_tau=1,2", "no config section 'mpcc'"),
        (
            "joints.*.plant.stifness=1,2",
            "unknown key 'stifness' in joints.SEL.plant; did you mean 'stiffness'",
        ),
        ("joints.stiffness=1,2", "a joint key is joints.SEL.KEY"),
        ("joints.J-1.stiffness=1,2", "joint selector must be *, an index or a joint name"),
        ("mpc.q_tau=", "no levels after '='"),
        ("mpc.q_tau=1:10", "a range is A:B:COUNT or A:B:lin|log:COUNT, got '1:10'"),
        ("mpc.q_tau=1:10:1", "the point count must be an integer >= 2"),
        ("mpc.q_tau=1:10:2.5", "the point count must be an integer >= 2"),
        ("mpc.q_tau=1:10:cubic:4", "range scale must be lin or log, got 'cubic'"),
        ("mpc.q_tau=0:10:log:4", "a log range needs ends > 0"),
        ("joints.*.stiffness=-100%:10%:log:3", "a log range needs percentages above -100%"),
        ("mpc.q_tau=1:10%:3", "both range ends must be percentages or both numbers"),
        ("mpc.q_tau=a:10:3", "range ends must be numbers or percentages, got 'a'"),
        ("mpc.q_tau=1:2:3:4:5", "a range is A:B:COUNT or A:B:lin|log:COUNT"),
        ("mpc.q_tau=1,,2", "empty item in the list"),
        ("mpc.q_tau=1,5%", "a list is all percentages or all absolute levels"),
        ("mpc.q_tau=1,1", "a level is given twice"),
        ("mpc.q_tau=1,(2)", "list items are numbers, percentages or words, got '(2)'"),
        ("mpc.q_tau=1:2:5000", "at most 1000 levels"),
        ("mpc.blocking=1,2", "unknown key 'blocking' in mpc"),
    ],
)
def test_bad_vary_specs(spec: str, message: str) -> None:
    with pytest.raises(sw.SweepError) as err:
        sw.parse_vary(spec)
    assert message in str(err.value) and "\n" not in str(err.value)


@pytest.mark.parametrize(
    ("specs", "message"),
    [
        (["joints.3.plant.stiffness=1,2"], "joint index 3 out of range, the config has 1 joints"),
        (["joints.j9.plant.stiffness=1,2"], "no joint named 'j9'; joints: j1"),
        (["joints.*.plant.stiffness=1,2", "joints.j1.plant.stiffness=3"], "sets the same key as --vary"),
        (
            ["simulation.fbl.k_tau=-10%,10%"],
            "a percentage needs a number in the config to scale, it has nothing",
        ),
    ],
)
def test_axes_checked_against_the_config(config_file: Path, specs: list[str], message: str) -> None:
    axes = [sw.parse_vary(s) for s in specs]
    with pytest.raises(sw.SweepError, match="^--vary ") as err:
        sw.sweep(config_file, axes, SCENARIOS, CONTROLLERS, config_file.parent / "never", engine="serial")
    assert message in str(err.value)
    assert not (config_file.parent / "never").exists()


def test_joint_override_of_a_top_level_mpc_key(tmp_path: Path) -> None:
    data = json.loads(json.dumps(BASE))
    data["joints"][0]["mpc"] = {"q_tau": 100.0}
    path = tmp_path / "c.yaml"
    path.write_text(yaml.safe_dump(data))
    with pytest.raises(
        sw.SweepError, match=r"joints\[0\]\.mpc\.q_tau overrides it there; vary joints\.\*\.mpc"
    ):
        sw.sweep(
            path, [sw.parse_vary("mpc.q_tau=1,2")], SCENARIOS, CONTROLLERS, tmp_path / "o", engine="serial"
        )


def test_cli_bad_spec_is_one_line(
    config_file: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    argv = ["sweep", "--config", str(config_file), "--vary", "mpc.q_tau=1:10:cubic:4", "--out", str(tmp_path)]
    assert cli.main(argv) == 2
    err = capsys.readouterr().err
    assert (
        err == "fjgen: error: --vary 'mpc.q_tau=1:10:cubic:4': range scale must be lin or log, got 'cubic'\n"
    )
    assert (
        cli.main(["sweep", "--config", str(config_file), "--controller", "mnr,pid", "--out", str(tmp_path)])
        == 2
    )
    assert "--controller: 'pid' is not one of mpc, mcr, mnr, fbl, fbl-sat" in capsys.readouterr().err


def test_help_lists_sweep(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit):
        cli.main(["--help"])
    assert "  sweep " in capsys.readouterr().out


def test_missing_extra(
    config_file: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    monkeypatch.setitem(sys.modules, "distributed", None)  # import distributed now raises ImportError
    argv = ["sweep", "--config", str(config_file), "--vary", VARY[0], "--out", str(tmp_path / "o")]
    assert cli.main(argv) == 2
    assert capsys.readouterr().err == (
        "fjgen: error: fjgen sweep needs distributed, which is not installed: "
        "pip install 'fjgen[sweep]' (dask, distributed, pyarrow)\n"
    )


# -- the serial sweep against runs made by hand ------------------------------------------------


def test_grid_matches_runs_by_hand(serial: tuple[sw.SweepResult, Path]) -> None:
    res, out = serial
    rows = res.rows
    assert len(rows) == 12 and res.ran == 12
    # plan order: axes outermost (q_tau, then stiffness), then controller
    assert [(r["mpc.q_tau"], r["joints.*.plant.stiffness [%]"], r["controller"]) for r in rows[:4]] == [
        (0, -20, "mnr"),
        (0, -20, "fbl-sat"),
        (0, 20, "mnr"),
        (0, 20, "fbl-sat"),
    ]
    bad = [r for r in rows if r["mpc.q_tau"] == 0]
    assert {r["status"] for r in bad} == {"config_error"}
    assert {r["reason"] for r in bad} == {"mpc.q_tau: q_tau and q_tau_dot must not both be 0"}
    assert all(r["status"] == "ok" for r in rows if r["mpc.q_tau"] != 0)
    # one combination by hand: q_tau = 250, plant stiffness 600 * 1.2, the controller nominal
    data = json.loads(json.dumps(BASE))
    data["mpc"]["q_tau"] = 250
    data["joints"][0]["plant"] = {"stiffness": 720.0}
    cfg = config_from_mapping(data)
    for ctl in CONTROLLERS:
        row = next(
            r
            for r in rows
            if r["mpc.q_tau"] == 250 and r["joints.*.plant.stiffness [%]"] == 20 and r["controller"] == ctl
        )
        m = metrics(simulate(cfg, "step", ctl, None, out / "hand"))
        assert _nan_safe({k: row[k] for k in sw.METRICS}) == _nan_safe(m)  # the same code: bit-equal
    # the mismatch axis keeps the controller: one hash per q_tau level, that of the nominal model
    mnr = [r for r in rows if r["controller"] == "mnr" and r["status"] == "ok"]
    hashes = {r["mpc.q_tau"]: set() for r in mnr}
    for r in mnr:
        hashes[r["mpc.q_tau"]].add(r["controller_hash"])
    assert all(len(h) == 1 for h in hashes.values()) and len({*hashes[250], *hashes[500]}) == 2
    nominal = sw.controller_config(config_from_mapping({**data, "joints": BASE["joints"]}), "mnr")
    assert hashes[250] == {nominal.digest()}
    # plant stiffness changes the run: -20 % and +20 % differ
    r250 = [r["torque_error_rms"] for r in mnr if r["mpc.q_tau"] == 250]
    assert r250[0] != r250[1]
    assert all(r["m4_instructions"] > 0 for r in mnr)
    assert all(math.isnan(r["m4_instructions"]) for r in rows if r["controller"] == "fbl-sat")


def test_outputs(serial: tuple[sw.SweepResult, Path]) -> None:
    import pyarrow.parquet as pq

    res, out = serial
    table = pq.read_table(out / "runs.parquet").to_pylist()
    assert _key(table) == _key(res.rows)
    lines = (out / "runs.csv").read_text().splitlines()
    assert lines[0].split(",")[:8] == [
        "run_id",
        "status",
        "verdict",
        "reason",
        "scenario",
        "controller",
        "mpc.q_tau",
        "joints.*.plant.stiffness [%]",
    ]
    assert len(lines) == 13
    page = (out / "index.html").read_text()
    for name in ("pareto.png", "heatmap.png", "stability_joints_all_plant_stiffness.png"):
        assert (out / name).stat().st_size > 5000 and f"src='{name}'" in page
    assert "12 runs: 8 ok, 0 unstable, 4 config_error, 0 error" in page
    for ctl in CONTROLLERS:  # the best run of each controller, found here by hand
        ok = [r for r in res.rows if r["controller"] == ctl and r["status"] == "ok"]
        best = min(ok, key=lambda r: r["torque_error_rms"])
        cells = ["step", ctl, str(best["mpc.q_tau"]), str(best["joints.*.plant.stiffness [%]"])]
        assert (
            "<tr>" + "".join(f"<td>{c}</td>" for c in cells) + f"<td>{best['torque_error_rms']:.4g}</td>"
            in page
        )


def test_pareto_front() -> None:
    from fjgen.studies.sweep_plots import pareto_front

    pts = [(1.0, 5.0), (2.0, 3.0), (2.5, 4.0), (3.0, 1.0), (0.5, 9.0), (4.0, 1.0)]
    brute = sorted(p for p in pts if not any(q != p and q[0] <= p[0] and q[1] <= p[1] for q in pts))
    assert pareto_front(pts) == brute == [(0.5, 9.0), (1.0, 5.0), (2.0, 3.0), (3.0, 1.0)]


# -- failures are rows ------------------------------------------------------------------------


def test_unstable_and_error_rows(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    cfg_path = tmp_path / "u.yaml"
    data = json.loads(json.dumps(BASE))
    data["simulation"]["duration"] = 1.0
    cfg_path.write_text(yaml.safe_dump(data))
    axes = [
        sw.parse_vary("joints.*.plant.stiffness=+1000%"),
        sw.parse_vary("joints.*.plant.motor_inertia=0%,+1000%"),
    ]
    res = sw.sweep(
        cfg_path, axes, ["step"], ["fbl"], tmp_path / "o", engine="serial", progress=False, plots=False
    )
    assert [r["status"] for r in res.rows] == ["ok", "unstable"]
    assert res.rows[1]["reason"].startswith("unstable: |q| reached ") and not res.rows[1]["bounded"]

    def boom(*args: Any, **kw: Any) -> None:
        raise RuntimeError("plant exploded\nsecond line")

    monkeypatch.setattr("fjgen.sim.simulate", boom)
    res = sw.sweep(
        cfg_path, axes[:1], ["step"], ["fbl"], tmp_path / "o2", engine="serial", progress=False, plots=False
    )
    assert [(r["status"], r["reason"]) for r in res.rows] == [("error", "RuntimeError: plant exploded")]


# -- resume ------------------------------------------------------------------------------------


def test_resume_redoes_nothing_finished(
    config_file: Path, serial: tuple[sw.SweepResult, Path], tmp_path: Path
) -> None:
    res, out = serial
    lines = (out / sw.PART_FILE).read_text().splitlines()
    assert len(lines) == 12
    # an interrupted sweep: 7 finished rows, then a line cut short by the kill
    (tmp_path / sw.PART_FILE).write_text("\n".join(lines[:7]) + "\n" + lines[7][:40])
    asked: list[str] = []

    def runner(todo: list[sw.RunSpec]) -> Any:
        asked.extend(s.run_id for s in todo)
        return sw.run_serial(todo, str(tmp_path / "cache"))

    again = _run(config_file, tmp_path, tmp_path / "cache", runner=runner)
    finished = {json.loads(line)["run_id"] for line in lines[:7]}
    assert sorted(asked) == sorted({r["run_id"] for r in res.rows} - finished) and len(asked) == 5
    assert again.ran == 5
    assert _key(again.rows) == _key(res.rows)
    assert len(sw.read_part(tmp_path / sw.PART_FILE)) == 12
    # a third sweep finds everything done
    asked.clear()
    third = _run(config_file, tmp_path, tmp_path / "cache", runner=runner)
    assert asked == [] and third.ran == 0 and _key(third.rows) == _key(res.rows)


# -- Dask ---------------------------------------------------------------------------------------


def test_local_cluster_equals_serial(
    config_file: Path, serial: tuple[sw.SweepResult, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    cache = tmp_path / "cache"
    started = time.perf_counter()
    res = _run(config_file, tmp_path / "out", cache, engine="dask", workers=2, progress=True)
    elapsed = time.perf_counter() - started
    assert _key(res.rows) == _key(serial[0].rows)  # deterministic runs: bit-equal metrics
    # two distinct generated controllers, each compiled once for 4 runs on 2 processes, and the
    # closed loop without a controller (fbl-sat's runs) once
    # each module once in the folder: compiled there, or copied from the design and build cache
    # (fjgen.cache) when an earlier test of the session built it
    assert len(list(cache.glob("*.ready"))) == 3
    assert len(list(cache.glob("build_sw_*"))) <= 2 and len(list(cache.glob("build_fjsim_*"))) <= 1
    err = capsys.readouterr().err
    assert "sweep: 12/12 runs (100 %), 4 failed" in err and "ETA" in err
    print(
        f"LocalCluster of 2 workers: {res.ran} runs in {elapsed:.1f} s with start-up, "
        f"{res.ran / res.seconds:.2f} runs/s",
        file=sys.stderr,
    )


@pytest.fixture()
def dask_cli_cluster(tmp_path: Path) -> Any:
    """A scheduler and one worker started by the `dask` command line; torn down afterwards."""
    dask = Path(sys.executable).parent / "dask"
    sched_file = tmp_path / "scheduler.json"
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    procs: list[subprocess.Popen[bytes]] = []
    log = open(tmp_path / "dask.log", "wb")  # noqa: SIM115
    try:
        procs.append(
            subprocess.Popen(
                [
                    str(dask),
                    "scheduler",
                    "--host",
                    "127.0.0.1",
                    "--port",
                    "0",
                    "--no-dashboard",
                    "--scheduler-file",
                    str(sched_file),
                ],
                stdout=log,
                stderr=subprocess.STDOUT,
                env=env,
                start_new_session=True,
            )
        )
        deadline = time.monotonic() + 60
        while not sched_file.exists() or not sched_file.read_text().strip():
            if time.monotonic() > deadline or procs[0].poll() is not None:
                raise RuntimeError("dask scheduler did not start: " + (tmp_path / "dask.log").read_text())
            time.sleep(0.2)
        address = json.loads(sched_file.read_text())["address"]
        procs.append(
            subprocess.Popen(
                [
                    str(dask),
                    "worker",
                    address,
                    "--nthreads",
                    "1",
                    "--nworkers",
                    "1",
                    "--no-dashboard",
                    "--local-directory",
                    str(tmp_path / "worker"),
                ],
                stdout=log,
                stderr=subprocess.STDOUT,
                env=env,
                start_new_session=True,
            )
        )
        from distributed import Client

        with Client(address, timeout="30s") as client:
            client.wait_for_workers(1, timeout=60)
        yield address
    finally:
        for p in reversed(procs):
            if p.poll() is None:
                os.killpg(p.pid, signal.SIGTERM)
        for p in reversed(procs):
            try:
                p.wait(timeout=20)
            except subprocess.TimeoutExpired:
                os.killpg(p.pid, signal.SIGKILL)
                p.wait(timeout=10)
        log.close()


def test_dask_cli_cluster_equals_serial(
    config_file: Path, serial: tuple[sw.SweepResult, Path], tmp_path: Path, dask_cli_cluster: str
) -> None:
    argv = [
        "sweep",
        "--config",
        str(config_file),
        *(a for v in VARY for a in ("--vary", v)),
        "--scenario",
        ",".join(SCENARIOS),
        "--controller",
        ",".join(CONTROLLERS),
        "--out",
        str(tmp_path / "out"),
        "--scheduler",
        dask_cli_cluster,
        "--cache",
        str(tmp_path / "cache"),
        "--no-plots",
        "-q",
    ]
    assert cli.main(argv) == 0
    import pyarrow.parquet as pq

    rows = pq.read_table(tmp_path / "out" / "runs.parquet").to_pylist()
    assert _key(rows) == _key(serial[0].rows)
    # the two controllers and the controller-less closed loop (fbl-sat), each built once
    # (compiled there, or copied from the design and build cache that earlier tests filled)
    cache = tmp_path / "cache"
    assert len(list(cache.glob("*.ready"))) == 3
    assert len(list(cache.glob("build_sw_*"))) <= 2 and len(list(cache.glob("build_fjsim_*"))) <= 1


def test_unreachable_scheduler(
    config_file: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(sw, "CONNECT_TIMEOUT", "2s")
    argv = [
        "sweep",
        "--config",
        str(config_file),
        "--vary",
        VARY[1],
        "--out",
        str(tmp_path / "o"),
        "--scheduler",
        "tcp://127.0.0.1:9",
        "-q",
    ]
    assert cli.main(argv) == 2
    err = capsys.readouterr().err
    assert (
        err.startswith("fjgen: error: --scheduler tcp://127.0.0.1:9: cannot connect") and err.count("\n") == 1
    )


def test_interrupted_cli_sweep_resumes(config_file: Path, tmp_path: Path) -> None:
    """SIGINT to a running `fjgen sweep` midway: exit 130 and a one-line hint; the same command
    again runs only the runs that were not finished. (120 runs, so that the signal, sent once three
    are stored, lands midway however fast the machine is.)"""
    out = tmp_path / "out"
    argv = [str(Path(sys.executable).parent / "fjgen"), "sweep", "--config", str(config_file),
            "--vary", "simulation.k_d=100:300:120", "--controller", "fbl", "--duration", "1.0",
            "--serial", "--no-plots", "--out", str(out)]  # fmt: skip
    proc = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    part = out / sw.PART_FILE
    deadline = time.monotonic() + 120
    while not (part.exists() and len(part.read_text().splitlines()) >= 3):
        assert proc.poll() is None and time.monotonic() < deadline, proc.communicate()
        time.sleep(0.05)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130
    assert err.splitlines()[-1] == (
        f"fjgen: sweep interrupted; the finished runs are in {part}, the same command resumes"
    )
    finished = sw.read_part(part)
    assert 3 <= len(finished) < 120
    again = subprocess.run(argv, capture_output=True, text=True, timeout=300)
    assert again.returncode == 0, again.stderr
    assert f"sweep: resuming, {len(finished)} of 120 runs already in" in again.stderr
    assert f"; {120 - len(finished)} ran now" in again.stdout
    rows = sw.read_part(part)
    assert len(rows) == 120 and all(rows[k] == v for k, v in finished.items())


def test_a_build_that_fails_is_a_row(config_file: Path, tmp_path: Path) -> None:
    """A build that fails never raises out of the run (on Dask it would be lost to the engine):
    the run stores the failure as its row."""
    blocker = tmp_path / "not_a_folder"
    blocker.write_text("")
    # a controller no other test loads into this process (a loaded one needs no build folder)
    axes = [sw.parse_vary("mpc.r=0.00123")]
    spec = sw.plan(yaml.safe_load(config_file.read_text()), axes, ["step"], ["mnr"], None)[0]
    row = sw.run_task(spec, str(blocker))
    assert row["status"] == "error" and row["reason"].startswith("FileExistsError: ")


# -- the ETA, the verdicts, the cost summary, the Pareto colour scale ------------------------


class _FakeClock:
    def __init__(self) -> None:
        self.now = 100.0

    def __call__(self) -> float:
        return self.now


def test_eta_from_the_runs_measured_so_far() -> None:
    """50 runs of one controller: the first pays a 30 s design and build and 0.5 s of closed
    loop, the others 0.5 s each. The ETA after the first run is the 49 runs left at 0.5 s
    (scaled by wall time over work: 1 here), not 49 times the first run's 30.5 s."""
    import io

    clock = _FakeClock()
    prog = sw.Progress(50, stream=io.StringIO(), controllers={"c1"}, clock=clock)
    assert prog.eta() is None
    clock.now += 30.5
    prog.update(False, {"controller_hash": "c1", "design_seconds": 20.0, "build_seconds": 10.0,
                        "run_seconds": 0.5})  # fmt: skip
    assert prog.eta() == pytest.approx(49 * 0.5)
    assert "ETA 0:24" in prog.line()  # 24.5 s, rounded half to even
    # two workers: the next two runs end 0.5 s of wall time later; wall / work = 31 / 31.5
    clock.now += 0.5
    for _ in range(2):
        prog.update(False, {"controller_hash": "c1", "design_seconds": 0.0, "build_seconds": 0.0,
                            "run_seconds": 0.5})  # fmt: skip
    assert prog.eta() == pytest.approx(31.0 * 47 * 0.5 / 31.5)


def test_eta_counts_the_controllers_not_met_yet() -> None:
    import io

    clock = _FakeClock()
    prog = sw.Progress(4, stream=io.StringIO(), controllers={"a", "b"}, clock=clock)
    clock.now += 12.0
    prog.update(False, {"controller_hash": "a", "design_seconds": 9.0, "build_seconds": 2.0,
                        "run_seconds": 1.0})  # fmt: skip
    # left: 3 runs at 1 s and controller b at 11 s; wall per work 12 / 12
    assert prog.eta() == pytest.approx(3 * 1.0 + 11.0)
    prog.done = prog.total
    assert prog.eta() == 0.0


def test_eta_prices_a_controller_by_its_kind() -> None:
    """MNR designs measured at 10 s, one MCR at 100 s: a pending MCR is priced at 100 s, a
    pending MNR at 10 s (not at the mean of all, 40 s)."""
    import io

    clock = _FakeClock()
    kinds = {"n1": "mnr", "n2": "mnr", "c1": "mcr", "n3": "mnr", "c2": "mcr"}
    prog = sw.Progress(5, stream=io.StringIO(), controllers=kinds, clock=clock)
    for key, paid in (("n1", 10.0), ("n2", 10.0), ("c1", 100.0)):
        clock.now += paid + 1.0
        prog.update(False, {"controller_hash": key, "design_seconds": paid, "build_seconds": 0.0,
                            "run_seconds": 1.0})  # fmt: skip
    assert prog.eta() == pytest.approx(2 * 1.0 + 10.0 + 100.0)


def _row(**kw: Any) -> dict[str, Any]:
    row = {"status": "ok", "static_torque_error": 0.01, "torque_error_rms": 0.5, "tau_bound_excess": math.nan}
    row.update(kw)
    return row


def test_verdicts_against_the_stated_criteria() -> None:
    crit = sw.Criteria(static_error=1.0, rms_error=5.0, bound_tolerance=0.01)
    assert sw.verdict(_row(), crit) == "ok"
    assert sw.verdict(_row(torque_error_rms=10.0), crit) == "rms_error"  # the contact runs of issue 21
    assert sw.verdict(_row(static_torque_error=-1.5), crit) == "static_error"
    assert sw.verdict(_row(tau_bound_excess=0.05), crit) == "tau_over_bound"
    assert sw.verdict(_row(tau_bound_excess=0.005), crit) == "ok"
    assert sw.verdict(_row(static_torque_error=2.0, torque_error_rms=6.0), crit) == "static_error, rms_error"
    assert sw.verdict(_row(status="unstable", torque_error_rms=math.nan), crit) == "unstable"
    assert sw.verdict(_row(status="config_error"), crit) == "config_error"
    # the bound excess: the joint torque against mpc.constraints.tau, as a fraction of the bound
    assert sw.tau_bound_excess(np.array([-10.0, 84.0, 20.0]), (-80.0, 80.0)) == pytest.approx(0.05)
    assert sw.tau_bound_excess(np.array([-88.0, 0.0]), (-80.0, 80.0)) == pytest.approx(0.1)
    assert sw.tau_bound_excess(np.array([-79.0, 79.0]), (-80.0, 80.0)) == 0.0


def test_serial_sweep_rows_have_verdicts_and_costs(serial: tuple[sw.SweepResult, Path]) -> None:
    res, out = serial
    page = (out / "index.html").read_text()
    for line in sw.Criteria().lines():
        assert html_escape(line) in page
    for r in res.rows:
        assert r["verdict"] == sw.verdict(r)
        if r["status"] == "ok":
            assert r["run_seconds"] > 0 and r["design_seconds"] >= 0 and r["build_seconds"] >= 0
    mnr = [r for r in res.rows if r["controller"] == "mnr" and r["status"] == "ok"]
    # each distinct controller paid its design once in this process: one run per hash has a cost
    for h in {r["controller_hash"] for r in mnr}:
        paid = [r for r in mnr if r["controller_hash"] == h and r["design_seconds"] > 0.05]
        assert len(paid) <= 1
    lines = dict((line[0], line) for line in sw.cost_summary(res.rows))
    assert lines["mnr"][1] == "2" and lines["mnr"][4] == str(len(mnr))
    assert "What the runs cost" in page


def html_escape(text: str) -> str:
    import html

    return html.escape(text)


def test_pareto_colour_scale_of_one_value(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """Every run costs 785 instructions: no colour bar (it would span an invented 710-860), the
    value in the legend instead."""
    import matplotlib.figure

    from fjgen.studies import sweep_plots

    assert sweep_plots.cost_norm([785.0, 785.0]) is None and sweep_plots.cost_norm([]) is None
    norm = sweep_plots.cost_norm([700.0, 785.0, 900.0])
    assert norm is not None and (norm.vmin, norm.vmax) == (700.0, 900.0)
    bars: list[Any] = []
    real = matplotlib.figure.Figure.colorbar
    monkeypatch.setattr(
        matplotlib.figure.Figure, "colorbar", lambda self, *a, **k: bars.append(a) or real(self, *a, **k)
    )
    rows = [{"status": "ok", "scenario": "step", "torque_error_rms": 1.0 + i, "tau_m_noise_rms": 0.1 * i,
             "m4_instructions": 785.0} for i in range(3)]  # fmt: skip
    assert sweep_plots.pareto(rows, tmp_path) == "pareto.png"
    assert bars == []
    rows[0]["m4_instructions"] = 700.0
    sweep_plots.pareto(rows, tmp_path)
    assert len(bars) == 1


def test_contact_static_error_over_the_hold_before_the_release(tmp_path: Path) -> None:
    """A contact row's static error is the one fjgen simulate states: the mean of tau - tau_d
    over the last 10 % of the hold at the base torque before the release."""
    from fjgen.sim.metrics import static_window, torque_summary

    data = json.loads(json.dumps(BASE))
    data["simulation"]["contact"] = {"rise_time": 0.1, "release_time": 0.2, "base_torque": 20.0,
                                     "peak_torque": 60.0}  # fmt: skip
    spec = sw.plan(data, [], ["contact"], ["mnr"], 0.3)[0]
    row = sw.run_task(spec, str(tmp_path / "cache"))
    assert row["status"] == "ok", row["reason"]
    tr = simulate(config_from_mapping(data), "contact", "mnr", 0.3, tmp_path / "cache")
    assert static_window(tr, (0.1, 0.2)) == pytest.approx((0.19, 0.2))
    want = torque_summary(tr, 0, (0.19, 0.2))["static_error"]
    assert row["static_torque_error"] == want != metrics(tr)["static_torque_error"]


def test_law_only_where_the_controller_varies() -> None:
    """--solver law takes the active set only where the sweep varies the controller and auto chooses."""
    q_tau = sw.parse_vary("mpc.q_tau=100,200")
    plant = sw.parse_vary("joints.*.plant.stiffness=300,400")
    k_d = sw.parse_vary("simulation.k_d=50,100")
    auto = config_from_mapping(yaml.safe_load(Path("examples/testbed.yaml").read_text()))
    fixed = config_from_mapping(yaml.safe_load(Path("examples/paper_sim.yaml").read_text()))
    assert sw.law_only(auto, [q_tau], ["mpc"], "law")
    assert sw.law_only(auto, [plant], ["mnr", "mcr"], "law")  # two controllers
    assert not sw.law_only(auto, [plant, k_d], ["mpc", "fbl"], "law")  # one controller: as generated
    assert not sw.law_only(auto, [q_tau], ["mpc"], "configured")
    assert fixed.solver.method == "auto" or not sw.law_only(fixed, [q_tau], ["mpc"], "law")
    raw = yaml.safe_load(Path("examples/testbed.yaml").read_text())
    specs = sw.plan(raw, [q_tau], ["step"], ["mnr"], 0.1, "law")
    assert {config_from_mapping(s.data).solver.method for s in specs} == {"active_set"}
    specs = sw.plan(raw, [q_tau], ["step"], ["mnr"], 0.1, "configured")
    assert {config_from_mapping(s.data).solver.method for s in specs} == {"auto"}


def test_law_only_simulates_the_same_law() -> None:
    """The active set and the explicit law solve the same QP: in double the closed loops through a
    step with active bounds agree to 1e-9 Nm on the explicit example (M = 5). (In float the two
    kinds differ per tick by their rounding, which the encoders' quantisation can amplify in the
    closed loop: the sweep's metrics, not its ticks, are what they share there.)"""
    raw = yaml.safe_load(Path("examples/testbed_explicit.yaml").read_text())
    raw["simulation"]["q_d"] = 2.0  # a step large enough for active bounds
    raw["precision"] = "double"
    explicit = config_from_mapping({**raw, "solver": {"method": "explicit"}})
    active = config_from_mapping({**raw, "solver": {"method": "active_set"}})
    a = simulate(explicit, "step", "mpc", 0.3)
    b = simulate(active, "step", "mpc", 0.3)
    assert np.count_nonzero(a.status == 1) > 10  # CONSTRAINED ticks: bounds active in the QP
    assert np.max(np.abs(a.tau_m - b.tau_m)) < 1e-9

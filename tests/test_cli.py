"""The fjgen command: exit codes, one-line errors naming key, value and what is allowed."""

from __future__ import annotations

import json
import re
import subprocess
import sys
from pathlib import Path

import pytest
import yaml
from conftest import EXAMPLES, example_dict


def run(*args: str, cwd: Path | None = None) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "fjgen.cli", *args], capture_output=True, text=True, cwd=cwd)


def write(tmp_path: Path, data) -> Path:
    p = tmp_path / "cfg.yaml"
    p.write_text(yaml.safe_dump(data) if not isinstance(data, str) else data)
    return p


def test_generates_example(tmp_path):
    proc = run("--config", str(EXAMPLES / "testbed.yaml"), "-o", str(tmp_path / "out"))
    assert proc.returncode == 0, proc.stderr
    report = json.loads((tmp_path / "out" / "report.json").read_text())
    j = report["joints"][0]
    for key in (
        "A_d",
        "B_d",
        "H_condition",
        "K_x",
        "K_c",
        "k_tau",
        "k_tau_dot",
        "K_tau_table2",
        "D_tau_table2",
        "K_tau_equivalent",
        "D_tau_equivalent",
        "step_size",
        "momentum",
        "iterations",
        "const_bytes",
    ):
        assert key in j, key
    assert report["workspace_bytes"] > 0 and report["const_table_bytes"] > 0
    assert "## Joint 0: `j1`" in (tmp_path / "out" / "report.md").read_text()
    # the testbed's loop passes every closed-loop check: no warning, the table in report.md
    assert "warning" not in proc.stderr, proc.stderr
    assert j["closed_loop"]["warnings"] == [] and j["closed_loop"]["stable"]
    assert "| static gain tau/tau_d at rest |" in (tmp_path / "out" / "report.md").read_text()


def _error(tmp_path, data, *extra):
    proc = run("--config", str(write(tmp_path, data)), "-o", str(tmp_path / "out"), *extra)
    assert proc.returncode == 2, proc.stdout + proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("fjgen: error: "), proc.stderr
    assert "Traceback" not in proc.stderr
    assert not (tmp_path / "out").exists()
    return lines[0]


def test_negative_stiffness(tmp_path):
    data = example_dict("testbed")
    data["joints"][0]["stiffness"] = -3.0
    assert _error(tmp_path, data) == "fjgen: error: joints[0].stiffness: must be > 0, got -3.0"


def test_unknown_key_suggests(tmp_path):
    data = example_dict("testbed")
    data["joints"][0]["stifness"] = 374.0
    msg = _error(tmp_path, data)
    assert "joints[0].stifness" in msg and "did you mean 'stiffness'" in msg
    data = example_dict("testbed")
    data["mpc"]["horizn"] = 10
    assert "did you mean 'horizon'" in _error(tmp_path, data)


@pytest.mark.parametrize(
    "mutate,key,expect",
    [
        (lambda d: d.update(name="int"), "name", "keyword"),
        (lambda d: d.update(name='x; system("rm")'), "name", "[a-z][a-z0-9_]*"),
        (lambda d: d.update(precision="half"), "precision", "'float' or 'double'"),
        (lambda d: d["mpc"].update(moves=3), "mpc.moves", "multiple"),
        (lambda d: d["mpc"].update(horizon="10"), "mpc.horizon", "integer"),
        (lambda d: d["mpc"].update(r=0), "mpc.r", "> 0"),
        (lambda d: d["mpc"].update(q_tau=float("nan")), "mpc.q_tau", "finite"),
        (lambda d: d["joints"][0].update(motor_inertia=True), "joints[0].motor_inertia", "number"),
        (lambda d: d["joints"][0].update(tau_m_min=200.0), "joints[0].tau_m_min", "< tau_m_max"),
        (lambda d: d["joints"].append(dict(d["joints"][0])), "joints[1].name", "duplicate"),
        (lambda d: d["mpc"].update(prediction_dt=1e-4), "mpc.prediction_dt", "control period"),
        (
            lambda d: d["mpc"].update(blocking=[1, 2], moves=None) or d["mpc"].pop("moves"),
            "mpc.blocking",
            "sum to",
        ),
        (lambda d: d["solver"].update(iterations=0), "solver.iterations", "integer in"),
        (lambda d: d["solver"].update(iterations=25), "solver.iterations", "needs solver.method"),
        (lambda d: d["solver"].update(method="newton"), "solver.method", "'active_set' or 'explicit'"),
        (lambda d: d.pop("joints"), "joints", "required"),
    ],
)
def test_bad_values(tmp_path, mutate, key, expect):
    data = example_dict("testbed")
    mutate(data)
    msg = _error(tmp_path, data)
    assert msg.startswith(f"fjgen: error: {key}: ") and expect in msg, msg


@pytest.mark.parametrize(
    "text,expect", [("", "empty"), ("- a\n- b\n", "mapping"), ("a: [1,\n", "not valid YAML")]
)
def test_bad_files(tmp_path, text, expect):
    assert expect in _error(tmp_path, text)


def test_missing_file(tmp_path):
    proc = run("--config", str(tmp_path / "nope.yaml"))
    assert proc.returncode == 2 and "no such file" in proc.stderr and "Traceback" not in proc.stderr


def test_refuses_foreign_output_folder(tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    (out / "notes.txt").write_text("mine")
    cfg = str(EXAMPLES / "testbed.yaml")
    proc = run("--config", cfg, "-o", str(out))
    assert proc.returncode == 2 and "--force" in proc.stderr
    assert (out / "notes.txt").read_text() == "mine" and len(list(out.iterdir())) == 1
    # its own output it replaces without --force
    out2 = tmp_path / "out2"
    assert run("--config", cfg, "-o", str(out2)).returncode == 0
    assert run("--config", cfg, "-o", str(out2)).returncode == 0


def test_strict_turns_accuracy_warning_into_error(tmp_path):
    data = example_dict("testbed")
    data["solver"] = {"iterations": 5}
    proc = run("--config", str(write(tmp_path, data)), "-o", str(tmp_path / "w"))
    assert proc.returncode == 0 and "warning" in proc.stderr and "first-move error" in proc.stderr
    proc = run("--config", str(write(tmp_path, data)), "-o", str(tmp_path / "s"), "--strict")
    assert proc.returncode == 2 and not (tmp_path / "s").exists()


def _sea(tmp_path: Path, **joint) -> Path:
    """Issue 20's datasheet series-elastic joint with the testbed example's weights."""
    data = example_dict("testbed")
    data.update(name="sea", precision="double", control_rate_hz=4000)
    data["solver"] = {"method": "fast_gradient", "iterations": 50}
    data["joints"] = [
        {"name": "sea", "motor_inertia": 0.15, "stiffness": 1200.0, "link_inertia": 0.8, "tau_m_max": 40.0}
        | joint
    ]
    return write(tmp_path, data)


def test_closed_loop_warning_and_strict(tmp_path):
    """The SEA joint's law inverts a constant torque command: a one-line warning naming the joint
    and the static gain, in report.md too; --strict makes it an error, exit 2, nothing written."""
    cfg = _sea(tmp_path)
    proc = run("--config", str(cfg), "-o", str(tmp_path / "w"))
    assert proc.returncode == 0, proc.stderr
    (line,) = [ln for ln in proc.stderr.splitlines() if "static gain" in ln]
    assert line.startswith("fjgen: warning: joints[0] (sea): ") and "-0.769" in line and "offset_free" in line
    md = (tmp_path / "w" / "report.md").read_text()
    assert "| static gain tau/tau_d at rest | -0.7692 |" in md and "- warning: joints[0] (sea)" in md
    proc = run("--config", str(cfg), "-o", str(tmp_path / "s"), "--strict")
    assert proc.returncode == 2 and not (tmp_path / "s").exists()
    assert proc.stderr.startswith("fjgen: error: joints[0] (sea): ") and "-0.769" in proc.stderr
    assert sorted(p.name for p in tmp_path.iterdir()) == ["cfg.yaml", "w"]


def test_unit_warning_and_strict(tmp_path):
    """Stiffness in Nm/deg: a one-line warning naming the slip; --strict stops before the design."""
    cfg = _sea(tmp_path, stiffness=1200.0 / 57.3, motor_inertia=1.5)
    proc = run("--config", str(cfg), "-o", str(tmp_path / "s"), "--strict")
    assert proc.returncode == 2 and not (tmp_path / "s").exists(), proc.stderr
    lines = proc.stderr.splitlines()
    assert len(lines) == 1 and lines[0].startswith("fjgen: error: joints[0] (sea): natural frequency")
    assert "Nm/deg" in lines[0]
    proc = run("--config", str(cfg), "-o", str(tmp_path / "w"))
    assert proc.returncode == 0 and (tmp_path / "w" / "report.md").is_file(), proc.stderr
    assert proc.stderr.startswith("fjgen: warning: joints[0] (sea): natural frequency")


def test_simulate_exits_3_when_the_run_leaves_its_bounds(tmp_path):
    """The SEA joint's step runs away (its torque loop inverts the outer loop's command): the
    summary and the torque line print, then one error line, exit 3."""
    proc = run("simulate", "--config", str(_sea(tmp_path)), "--workdir", str(tmp_path / "b"))
    assert proc.returncode == 3, proc.stdout + proc.stderr
    err = proc.stderr.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("fjgen: error: the run left its bounds"), proc.stderr
    assert "joint sea: q reached -19.3 rad" in err[0]
    assert "bounded: False" in proc.stdout and "final_q: -19.3" in proc.stdout
    (summary,) = [ln for ln in proc.stdout.splitlines() if ln.startswith("joint sea: ")]
    for what in ("peak joint torque", "static error", "largest tracking error"):
        assert what in summary


def test_simulate_torque_summary_against_the_trajectory(tmp_path):
    """The printed peak torque, static error (mean of e over the last 10 % of the run) and largest
    tracking error are those of the run's CSV (to its 10 digits)."""
    import numpy as np

    csv = tmp_path / "run.csv"
    args = ("--config", str(EXAMPLES / "testbed.yaml"), "--duration", "0.2", "--workdir", str(tmp_path / "b"))
    proc = run("simulate", *args, "--csv", str(csv))
    assert proc.returncode == 0, proc.stderr
    data = np.loadtxt(csv, delimiter=",", skiprows=1)
    header = csv.read_text().splitlines()[0].split(",")
    tau, e, t = (data[:, header.index(k)] for k in ("tau", "e", "t"))
    (line,) = [ln for ln in proc.stdout.splitlines() if ln.startswith("joint j1: ")]
    pattern = r"peak joint torque (\S+) Nm, static error (\S+) Nm .*largest tracking error (\S+) Nm"
    found = re.search(pattern, line)
    assert found, line
    peak, static, largest = (float(v) for v in found.groups())
    assert peak == pytest.approx(tau[np.argmax(np.abs(tau))], rel=1e-5)
    assert static == pytest.approx(e[t >= 0.18 - 1e-9].mean(), rel=1e-5, abs=1e-9)
    assert largest == pytest.approx(np.abs(e).max(), rel=1e-5)
    assert "over t in [0.18, 0.2) s, the last 10 % of the run" in line


# ---- the rest of the config cases of the input-validation issue -----------------------------


def test_not_utf8(tmp_path):
    p = tmp_path / "cfg.yaml"
    p.write_bytes(b"name: \xff\xfe\n")
    proc = run("--config", str(p), "-o", str(tmp_path / "out"))
    assert proc.returncode == 2 and "not UTF-8" in proc.stderr and len(proc.stderr.splitlines()) == 1


@pytest.mark.parametrize("make", ["dir", "notdir"])
def test_unreadable(tmp_path, make):
    if make == "dir":
        target = tmp_path / "adir.yaml"
        target.mkdir()
        expect = "is a directory"
    else:
        (tmp_path / "file").write_text("x")
        target = tmp_path / "file" / "cfg.yaml"  # a path through a regular file cannot be opened
        expect = "cannot read"
    proc = run("--config", str(target), "-o", str(tmp_path / "out"))
    assert proc.returncode == 2 and expect in proc.stderr and "Traceback" not in proc.stderr


@pytest.mark.parametrize(
    "text,key,expect",
    [
        ("control_rate_hz: '600'", "control_rate_hz", "must be a number, got '600'"),
        ("control_rate_hz: [600]", "control_rate_hz", "must be a number, got a list"),
        ("control_rate_hz: .inf", "control_rate_hz", "finite"),
        ("control_rate_hz: 0", "control_rate_hz", "> 0"),
        ("mpc: {prediction_dt: .nan}", "mpc.prediction_dt", "finite"),
        ("mpc: {prediction_dt: -0.01}", "mpc.prediction_dt", "> 0"),
        ("mpc: {q_tau: -1.0}", "mpc.q_tau", ">= 0"),
        ("mpc: {q_tau: 0.0, q_tau_dot: 0.0}", "mpc.q_tau", "not both be 0"),
        ("mpc: {horizon: 500}", "mpc.horizon", "tables would need"),
        ("mpc: {moves: 4}", "mpc.moves", "multiple"),
        ("solver: {iterations: 100000}", "solver.iterations", "multiply-adds"),
        ("solver: {warm_start: 1}", "solver.warm_start", "true or false"),
        ("name: strx", "name", "reserved"),
        ("name: 'a\\nb'", "name", "[a-z][a-z0-9_]*"),
        ("name: 'x */ int y; /*'", "name", "[a-z][a-z0-9_]*"),
        ("name: _x", "name", "[a-z][a-z0-9_]*"),
        ("name: fj_mpc", "name", "reserved for the runtime"),
        ("name: class", "name", "keyword"),
    ],
)
def test_bad_top_level_values(tmp_path, text, key, expect):
    """Each case patches the testbed config with one YAML line (merged over the defaults)."""
    base = example_dict("testbed")
    patch = yaml.safe_load(text)
    for k, v in patch.items():
        if isinstance(v, dict):
            base[k].update(v)
        else:
            base[k] = v
    msg = _error(tmp_path, base)
    assert msg.startswith(f"fjgen: error: {key}: ") and expect in msg, msg


@pytest.mark.parametrize(
    "field,value,expect",
    [
        ("motor_inertia", 0.0, "> 0"),
        ("link_inertia", -1.0, "> 0"),
        ("stiffness", ".inf", "finite"),
        ("name", "max", "collide"),
        ("name", "J1", "[a-z][a-z0-9_]*"),
        ("tau_m_min", 100.0, "< tau_m_max"),
        ("mpc", {"horizn": 3}, "did you mean 'horizon'"),
    ],
)
def test_bad_joint_values(tmp_path, field, value, expect):
    base = example_dict("testbed")
    base["joints"][0][field] = float("inf") if value == ".inf" else value
    msg = _error(tmp_path, base)
    assert "joints[0]" in msg and expect in msg, msg


def test_alias_bomb_refused_quickly(tmp_path):
    lines = ["a0: &a0 [x, x, x, x, x, x, x, x, x]"]
    lines += [f"a{i}: &a{i} [" + ", ".join([f"*a{i - 1}"] * 9) + "]" for i in range(1, 12)]
    msg = _error(tmp_path, "\n".join(lines) + "\n")
    assert "aliases are not allowed" in msg


def test_huge_and_deep_documents_refused(tmp_path):
    assert "at most" in _error(tmp_path, "name: x\n" + "# padding\n" * 200_000)
    assert "nested too deeply" in _error(tmp_path, "[" * 5000 + "]" * 5000)


def test_failed_generation_leaves_previous_output(tmp_path):
    """Atomic output: a failure while writing leaves the old folder as it was, and no debris."""
    from fjgen.emit import write_files

    out = tmp_path / "out"
    assert run("--config", str(EXAMPLES / "testbed.yaml"), "-o", str(out)).returncode == 0
    before = {p.name: p.read_bytes() for p in out.iterdir()}
    with pytest.raises(OSError):
        write_files({"testbed.h": "new", "no/such/dir.c": "x"}, out)
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out"]


def test_condition_warning():
    from fjgen import design, load_config
    from fjgen.cli import design_warnings

    data = example_dict("paper_sim")
    data["mpc"]["r"] = 1e-9
    data["precision"] = "float"
    msgs = design_warnings(design(load_config(data)))
    assert any("condition number" in m and "raise r" in m for m in msgs)


@pytest.mark.slow
def test_simulate_default_runs_the_configured_controller(tmp_path):
    """``fjgen simulate`` without --controller runs arm7 as generated (five MNR joints, two MCR):
    the CSV's motor torques are those of the twin of that controller (to the CSV's 10 digits),
    and ``--controller mnr`` gives other torques on the two MCR joints."""
    import numpy as np

    import fjgen
    from fjgen.sim import simulate

    cfg = fjgen.load_config(EXAMPLES / "arm7.yaml")
    csv = {}
    for name, extra in (("default", ()), ("mnr", ("--controller", "mnr"))):
        csv[name] = tmp_path / f"{name}.csv"
        proc = run(
            "simulate",
            "--config",
            str(EXAMPLES / "arm7.yaml"),
            "--duration",
            "0.05",
            "--csv",
            str(csv[name]),
            "--workdir",
            str(tmp_path / "w"),
            *extra,
        )
        assert proc.returncode == 0, proc.stderr
    twin = simulate(cfg, "step", "mpc", duration=0.05, backend="twin")
    cols = {}
    for name, path in csv.items():
        lines = [ln for ln in path.read_text().splitlines() if not ln.startswith("#")]
        header = lines[0].split(",")
        data = np.loadtxt(lines[1:], delimiter=",")
        cols[name] = data[:, [header.index(f"tau_m_{j.name}") for j in cfg.joints]]
    assert cols["default"].shape == twin.tau_m.shape == (150, 7)
    np.testing.assert_allclose(cols["default"], twin.tau_m, rtol=1e-9, atol=1e-12)
    np.testing.assert_array_equal(cols["mnr"][:, :5], cols["default"][:, :5])
    assert np.abs(cols["mnr"][:, 5:] - cols["default"][:, 5:]).max(axis=0).min() > 1.0


def test_help_lists_every_subcommand():
    """``fjgen --help`` names each subcommand main() dispatches on; each answers its own --help."""
    from fjgen.cli import SUBCOMMANDS

    assert set(SUBCOMMANDS) == {"generate", "simulate", "tune", "sweep"}  # the words main() dispatches on
    top = run("--help")
    assert top.returncode == 0, top.stderr
    assert "fjgen simulate" in top.stdout  # in the usage line
    listed = [line.split()[0] for line in top.stdout.split("subcommands:", 1)[1].strip().splitlines()]
    assert listed == list(SUBCOMMANDS)
    sim = run("simulate", "--help")
    assert sim.returncode == 0 and sim.stdout.startswith("usage: fjgen simulate")
    tune = run("tune", "--help")
    assert tune.returncode == 0 and tune.stdout.startswith("usage: fjgen tune")
    assert "{mpc,mcr,mnr,fbl,fbl-sat}" in sim.stdout and "mpc (default)" in sim.stdout
    gen = run("generate", "--help")
    assert gen.returncode == 0 and "--measure-target" in gen.stdout
    swp = run("sweep", "--help")
    assert swp.returncode == 0 and swp.stdout.startswith("usage: fjgen sweep")
    assert "the --vary grammar" in swp.stdout and "--scheduler ADDR" in swp.stdout


def _quick(tmp_path: Path) -> Path:
    """The testbed with a fixed fast-gradient budget: designed in a second."""
    data = example_dict("testbed")
    data["solver"] = {"method": "fast_gradient", "iterations": 30}
    return write(tmp_path, data)


def test_force_keeps_files_fjgen_did_not_write(tmp_path):
    """--force replaces fjgen's own files and keeps the user's (content, mode, subfolders); the
    refusal without it says so; a file of the user's with the name of one fjgen writes is refused
    even with --force."""
    import stat

    cfg = str(_quick(tmp_path))
    out = tmp_path / "out"
    (out / "sub" / "deeper").mkdir(parents=True)
    (out / "main.c").write_text("int main(void) { return 0; }\n")
    (out / "main.c").chmod(0o750)
    (out / "notes.txt").write_text("mine")
    (out / "sub" / "deeper" / "x.bin").write_bytes(b"\x00\x01")
    (out / "sub").chmod(0o700)

    def mine() -> dict[str, tuple[bytes | None, int]]:
        paths = [out / "main.c", out / "notes.txt", out / "sub", out / "sub" / "deeper" / "x.bin"]
        return {
            str(p.relative_to(out)): (p.read_bytes() if p.is_file() else None, stat.S_IMODE(p.stat().st_mode))
            for p in paths
        }

    before = mine()
    proc = run("--config", cfg, "-o", str(out))
    assert proc.returncode == 2 and "--force" in proc.stderr and "keep these" in proc.stderr
    assert mine() == before and len(list(out.iterdir())) == 3
    for _ in range(2):  # into the folder, then over fjgen's own files there
        proc = run("--config", cfg, "-o", str(out), "--force")
        assert proc.returncode == 0, proc.stderr
        assert mine() == before
        listed = set((out / ".fjgen-manifest").read_text().split())
        assert "testbed.c" in listed and not listed & {"main.c", "notes.txt", "sub"}
        assert {p.name for p in out.iterdir()} == listed | {".fjgen-manifest", "main.c", "notes.txt", "sub"}
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".out.")]
    # a name clash: the user's report.md would be overwritten
    other = tmp_path / "other"
    other.mkdir()
    (other / "report.md").write_text("my report")
    proc = run("--config", cfg, "-o", str(other), "--force")
    assert proc.returncode == 2 and "report.md" in proc.stderr and "would overwrite" in proc.stderr
    assert [p.name for p in other.iterdir()] == ["report.md"]
    assert (other / "report.md").read_text() == "my report"


def test_every_refusal_comes_before_the_design(tmp_path, monkeypatch, capsys):
    """A foreign output folder, a bad config and a missing --measure-target toolchain are refused
    (exit 2, one line) before any design work: the design here fails if it is reached."""
    from fjgen import cli, target

    def no_design(*_: object, **__: object) -> None:
        raise AssertionError("the design ran before the refusal")

    monkeypatch.setattr(cli, "design", no_design)
    cfg = str(_quick(tmp_path))
    out = tmp_path / "out"
    out.mkdir()
    (out / "notes.txt").write_text("mine")
    assert cli.main(["--config", cfg, "-o", str(out)]) == 2
    assert "did not write (notes.txt)" in capsys.readouterr().err
    (tmp_path / "bad.yaml").write_text("name: x\n")
    assert cli.main(["--config", str(tmp_path / "bad.yaml"), "-o", str(tmp_path / "new")]) == 2
    assert capsys.readouterr().err.startswith("fjgen: error: ")
    monkeypatch.setattr(target, "missing_tools", lambda: ["qemu-system-arm"])
    assert cli.main(["--config", cfg, "-o", str(tmp_path / "new"), "--measure-target"]) == 2
    assert "--measure-target needs qemu-system-arm" in capsys.readouterr().err
    assert cli.main(["simulate", "--config", cfg, "--csv", str(tmp_path / "no" / "such.csv")]) == 2
    assert "--csv" in capsys.readouterr().err
    assert not (tmp_path / "new").exists()
    with pytest.raises(AssertionError, match="before the refusal"):  # the same calls do reach it
        cli.main(["--config", cfg, "-o", str(tmp_path / "new")])


def _arm_tools() -> None:
    from conftest import missing_system_tool

    from fjgen import target

    missing = target.missing_tools()
    if missing:
        missing_system_tool(f"not run: {', '.join(missing)} missing; install with: {target.INSTALL_HINT}")


def test_measure_target_with_a_relative_output(tmp_path):
    """--measure-target with -o relative to the current directory (the compiler runs elsewhere)."""
    _arm_tools()
    cfg = _quick(tmp_path)
    proc = run("--config", cfg.name, "-o", "rel/out", "--measure-target", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    fig = json.loads((tmp_path / "rel" / "out" / "report.json").read_text())["target_cortex_m4f"]
    assert fig["max_tau_m_deviation_from_host"] == 0.0 and fig["flash_bytes"] > 0


def test_failing_compiler_shows_its_own_messages(tmp_path, monkeypatch, capsys):
    """A compiler failure: its own error lines, one per problem, after the tool and exit status
    (not its command line). Host gcc on a file with two errors; then the target build through
    the command line, with a flag that makes arm-none-eabi-gcc fail."""
    from conftest import require_tool

    from fjgen import cli, target

    gcc = require_tool("gcc")
    src = tmp_path / "bad.c"
    src.write_text("int f(void) { return undeclared_a; }\nint g(void) { return undeclared_b; }\n")
    with pytest.raises(target.ToolError) as info:
        target._run([gcc, "-c", str(src), "-o", str(tmp_path / "bad.o")])
    lines = info.value.problems()
    assert lines[0] == "gcc failed (exit status 1):"
    assert len(lines) == 3 and "undeclared_a" in lines[1] and "undeclared_b" in lines[2]
    assert all("error" in ln for ln in lines[1:])

    _arm_tools()
    monkeypatch.setattr(target, "CFLAGS", [*target.CFLAGS, "-include", "no_such_header_fjgen.h"])
    rc = cli.main(["--config", str(_quick(tmp_path)), "-o", str(tmp_path / "out"), "--measure-target", "-q"])
    err = [ln for ln in capsys.readouterr().err.splitlines() if not ln.startswith("fjgen: warning: ")]
    assert rc == 1
    assert err[0] == "fjgen: error: --measure-target: arm-none-eabi-gcc failed (exit status 1):"
    assert len(err) >= 2 and all("no_such_header_fjgen.h" in ln and "error" in ln for ln in err[1:])


@pytest.mark.parametrize("precision", ["float", "double"])
def test_output_names_are_the_rendered_files(tmp_path, precision):
    """The names the early folder check uses (no rendering) are those the write then writes."""
    import fjgen
    from fjgen.emit import output_names, render

    data = yaml.safe_load(_quick(tmp_path).read_text())
    data["precision"] = precision
    cfg = fjgen.load_config(data)
    names = output_names(cfg)
    assert sorted(names) == sorted(render(fjgen.design(cfg))) and len(set(names)) == len(names)

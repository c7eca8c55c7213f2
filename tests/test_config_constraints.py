"""``mpc.constraints``: the state bounds of issue 14 (SPEC section 11) as read from a config."""

from __future__ import annotations

import math
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest
import yaml
from conftest import EXAMPLE_NAMES, EXAMPLES, ROOT, example_dict

from fjgen.config import ConfigError, StateConstraints
from fjgen.tune import load_config

BOUNDS: dict[str, Any] = {
    "tau": [-80.0, 80.0],
    "tau_dot": [-4000.0, 4000.0],
    "steps": "all",
    "weight": "auto",
}


def _with(bounds: Any, **solver: Any) -> dict[str, Any]:
    """The testbed with ``mpc.constraints = bounds`` (and the solver settings given)."""
    data = example_dict("testbed")
    data["mpc"]["constraints"] = bounds
    if solver:
        data["solver"] = solver
    return data


def _two_joints(default: Any, own: Any, **mpc: Any) -> dict[str, Any]:
    """The testbed with a second joint ``j2`` whose ``mpc:`` holds ``constraints: own`` (unless
    ``own`` is ``...``) and the other keys given."""
    data = example_dict("testbed")
    if default is not ...:
        data["mpc"]["constraints"] = default
    j2 = dict(data["joints"][0], name="j2", mpc=dict(mpc))
    if own is not ...:
        j2["mpc"]["constraints"] = own
    data["joints"].append(j2)
    return data


def test_full_block_reads_into_the_dataclass():
    cfg = load_config(_with(BOUNDS))
    assert cfg.joints[0].mpc.constraints == StateConstraints(
        tau=(-80.0, 80.0), tau_dot=(-4000.0, 4000.0), steps=tuple(range(1, 11)), weight=None
    )


def test_yaml_text_as_in_the_readme(tmp_path: Path):
    """The block exactly as a user writes it in a file (YAML 1.2 floats, ``all``, ``auto``)."""
    text = (
        (EXAMPLES / "testbed.yaml")
        .read_text()
        .replace(
            "  r: 1.0e-3\n",
            "  r: 1.0e-3\n  constraints:\n    tau: [-80.0, 80.0]\n    steps: [3, 1, 2]\n    weight: 1.0e5\n",
        )
    )
    path = tmp_path / "bounded.yaml"
    path.write_text(text)
    sc = load_config(path).joints[0].mpc.constraints
    assert sc == StateConstraints(tau=(-80.0, 80.0), tau_dot=None, steps=(1, 2, 3), weight=1.0e5)


@pytest.mark.parametrize(
    "bounds, expect",
    [
        ({"tau": [-80, 80]}, StateConstraints((-80.0, 80.0), None, tuple(range(1, 11)), None)),
        (
            {"tau_dot": [-4000, 4000], "steps": [10, 1]},
            StateConstraints(None, (-4000.0, 4000.0), (1, 10), None),
        ),
        (
            {"tau": [-1e-3, 250.0], "weight": 3},
            StateConstraints((-1e-3, 250.0), None, tuple(range(1, 11)), 3.0),
        ),
        (
            {"tau": [-80, 80], "tau_dot": None},
            StateConstraints((-80.0, 80.0), None, tuple(range(1, 11)), None),
        ),
        ({"tau": [-80, 80], "steps": [5.0]}, StateConstraints((-80.0, 80.0), None, (5,), None)),
    ],
)
def test_partial_blocks(bounds, expect):
    """Either bound may be left out; ``steps`` defaults to all, ``weight`` to auto; steps come sorted."""
    sc = load_config(_with(bounds)).joints[0].mpc.constraints
    assert sc == expect
    assert all(type(v) is float for pair in (sc.tau, sc.tau_dot) if pair for v in pair)
    assert all(type(s) is int for s in sc.steps)


def test_no_block_means_none_and_the_old_digest():
    """Configs without ``constraints`` hash exactly as before the key existed: the digest of each
    example is the one in the header of its committed generated code."""
    for name in EXAMPLE_NAMES:
        cfg = load_config(EXAMPLES / f"{name}.yaml")
        assert all(j.mpc.constraints is None for j in cfg.joints)
        header = (ROOT / "generated" / name / f"{name}.h").read_text()
        assert f"from config {cfg.digest()}." in header, name
        assert "constraints" not in str(cfg.normalized())


def test_digest_covers_the_bounds():
    plain = load_config(example_dict("testbed")).digest()
    digests = {
        load_config(_with(b)).digest()
        for b in (
            BOUNDS,
            {"tau": [-80.0, 80.0]},
            {"tau": [-80.0, 79.0]},
            {"tau": [-80.0, 80.0], "steps": [1]},
            {"tau": [-80.0, 80.0], "weight": 1e5},
        )
    }
    assert len(digests) == 5 and plain not in digests
    # "all" and the list of every step are the same controller, so the same digest
    assert load_config(_with({"tau": [-80, 80], "steps": list(range(10, 0, -1))})).digest() == (
        load_config(_with({"tau": [-80, 80]})).digest()
    )


def test_joint_gives_only_steps():
    """A joint's ``constraints`` merge key by key over the defaults' (here only ``steps``)."""
    cfg = load_config(_two_joints({"tau": [-80, 80], "weight": 10.0}, {"steps": [2, 4]}))
    j1, j2 = (j.mpc.constraints for j in cfg.joints)
    assert j1 == StateConstraints((-80.0, 80.0), None, tuple(range(1, 11)), 10.0)
    assert j2 == StateConstraints((-80.0, 80.0), None, (2, 4), 10.0)


def test_joint_overrides_and_drops():
    cfg = load_config(_two_joints({"tau": [-80, 80]}, {"tau": None, "tau_dot": [-10, 10]}))
    assert cfg.joints[1].mpc.constraints == StateConstraints(None, (-10.0, 10.0), tuple(range(1, 11)), None)
    cfg = load_config(_two_joints(BOUNDS, None))
    assert cfg.joints[0].mpc.constraints is not None and cfg.joints[1].mpc.constraints is None
    cfg = load_config(_two_joints(..., {"tau": [-50, 60]}))
    assert cfg.joints[0].mpc.constraints is None
    assert cfg.joints[1].mpc.constraints == StateConstraints((-50.0, 60.0), None, tuple(range(1, 11)), None)


def test_steps_all_follows_the_joints_horizon():
    cfg = load_config(_two_joints(BOUNDS, ..., horizon=5, moves=5))
    assert cfg.joints[0].mpc.constraints.steps == tuple(range(1, 11))
    assert cfg.joints[1].mpc.constraints.steps == (1, 2, 3, 4, 5)


@pytest.mark.parametrize("method", ["active_set", "explicit", "auto"])
def test_kinds_that_take_the_bounds(method):
    assert load_config(_with(BOUNDS, method=method)).joints[0].mpc.constraints is not None


BAD = [
    (_with(["tau"]), "mpc.constraints", "must be a mapping"),
    (_with({"tau": [-80, 80], "tua_dot": [-1, 1]}), "mpc.constraints.tua_dot", "did you mean 'tau_dot'"),
    (_with({"tau": [-80, 80], "hard": True}), "mpc.constraints.hard", "allowed: tau, tau_dot, steps, weight"),
    (_with({"tau": 80}), "mpc.constraints.tau", "list [min, max] of two numbers in Nm"),
    (_with({"tau": [-80, 0, 80]}), "mpc.constraints.tau", "list [min, max]"),
    (_with({"tau_dot": "4000"}), "mpc.constraints.tau_dot", "two numbers in Nm/s"),
    (_with({"tau": ["-80", 80]}), "mpc.constraints.tau[0]", "must be a number"),
    (_with({"tau": [-80, True]}), "mpc.constraints.tau[1]", "must be a number"),
    (_with({"tau": [80, -80]}), "mpc.constraints.tau", "min must be < max, got [80.0, -80.0]"),
    (_with({"tau": [5, 5]}), "mpc.constraints.tau", "min must be < max"),
    (_with({"tau": [-80, math.nan]}), "mpc.constraints.tau[1]", "must be finite"),
    (_with({"tau_dot": [-math.inf, 4000]}), "mpc.constraints.tau_dot[0]", "must be finite"),
    (_with({"tau": [10.0, 80.0]}), "mpc.constraints.tau", "must contain 0 strictly inside"),
    (_with({"tau": [-80.0, -10.0]}), "mpc.constraints.tau", "must contain 0 strictly inside"),
    (_with({"tau_dot": [0.0, 4000.0]}), "mpc.constraints.tau_dot", "must contain 0 strictly inside"),
    (_with({}), "mpc.constraints", "give tau, tau_dot or both"),
    (_with({"tau": None, "steps": "all"}), "mpc.constraints", "neither is bounded"),
    (_with({"tau": [-80, 80], "steps": [0]}), "mpc.constraints.steps[0]", "integer in [1, 10], got 0"),
    (_with({"tau": [-80, 80], "steps": [1, 11]}), "mpc.constraints.steps[1]", "integer in [1, 10], got 11"),
    (_with({"tau": [-80, 80], "steps": [1, 2.5]}), "mpc.constraints.steps[1]", "integer in [1, 10]"),
    (_with({"tau": [-80, 80], "steps": [3, 1, 3]}), "mpc.constraints.steps[2]", "step 3 is listed twice"),
    (_with({"tau": [-80, 80], "steps": []}), "mpc.constraints.steps", "non-empty list"),
    (_with({"tau": [-80, 80], "steps": "first"}), "mpc.constraints.steps", "'all' or a list"),
    (_with({"tau": [-80, 80], "steps": 3}), "mpc.constraints.steps", "'all' or a list"),
    (_with({"tau": [-80, 80], "weight": 0}), "mpc.constraints.weight", "must be > 0"),
    (_with({"tau": [-80, 80], "weight": -1.0}), "mpc.constraints.weight", "must be > 0"),
    (_with({"tau": [-80, 80], "weight": math.inf}), "mpc.constraints.weight", "must be finite"),
    (_with({"tau": [-80, 80], "weight": math.nan}), "mpc.constraints.weight", "must be finite"),
    (_with({"tau": [-80, 80], "weight": "large"}), "mpc.constraints.weight", "'auto' or a number > 0"),
    (_with({"tau": [-80, 80], "weight": True}), "mpc.constraints.weight", "must be a number"),
    (
        _with(BOUNDS, method="fast_gradient"),
        "solver.method",
        "the fast gradient kind takes no state constraints; use active_set or auto (joint 'j1' has",
    ),
    (
        _with(BOUNDS, iterations=40),
        "solver.iterations",
        "a budget without solver.method means fast_gradient; the fast gradient kind takes no state",
    ),
    (
        _two_joints(None, {"tau": [-80, 80], "steps": [6]}, horizon=5, moves=5),
        "joints[1].mpc.constraints.steps[0]",
        "integer in [1, 5], got 6",
    ),
    (_two_joints({"tau": [-80, 80]}, {"tau": [1, 2]}), "joints[1].mpc.constraints.tau", "0 strictly inside"),
    (_two_joints({"tau": [-80, 80], "steps": [7]}, {"weight": 0}), "joints[1].mpc.constraints.weight", "> 0"),
    (_two_joints({"tau": [-80, 80]}, {"tau": None}), "joints[1].mpc.constraints", "give tau, tau_dot"),
    (_two_joints(..., {"tua": [-80, 80]}), "joints[1].mpc.constraints.tua", "did you mean 'tau'"),
    # a default's steps are checked against each joint's own horizon
    (
        _two_joints({"tau": [-80, 80], "steps": [8]}, ..., horizon=5, moves=5),
        "mpc.constraints.steps[0]",
        "[1, 5]",
    ),
    (
        _two_joints({"tau": [-80, 80]}, ..., constraint={}),
        "joints[1].mpc.constraint",
        "did you mean 'constraints'",
    ),
]


@pytest.mark.parametrize("data, key, expect", BAD, ids=[f"{i}:{k}" for i, (_, k, _) in enumerate(BAD)])
def test_bad_values(data, key, expect):
    """Each mistake is one line naming the key, what is wrong and what is allowed."""
    with pytest.raises(ConfigError) as info:
        load_config(data)
    msg = str(info.value)
    assert info.value.key == key, msg
    assert msg.startswith(f"{key}: ") and expect in msg and "\n" not in msg, msg


def test_cli_reports_a_bad_bound(tmp_path: Path):
    """Through the command line: exit status 2 and the one line."""
    path = tmp_path / "bad.yaml"
    path.write_text(yaml.safe_dump(_with({"tau": [10.0, 80.0]})))
    run = subprocess.run(
        [sys.executable, "-m", "fjgen.cli", "--config", str(path), "-o", str(tmp_path / "out")],
        capture_output=True,
        text=True,
        check=False,
    )
    assert run.returncode == 2
    assert run.stderr.strip().splitlines() == [
        "fjgen: error: mpc.constraints.tau: must contain 0 strictly inside (the model at rest and "
        "unloaded has 0 there, so the bound could never be met), got [10.0, 80.0]"
    ]

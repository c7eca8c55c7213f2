"""``fjgen sweep``: every combination of varied config keys, scenarios and controllers in closed
loop with the generated C, on Dask, into one table with plots and a summary page.

    fjgen sweep --config joint.yaml --vary KEY=SPEC [--vary ...] [--scenario step,contact]
                [--controller mnr,mcr,fbl-sat] [--duration S] --out DIR
                [--workers N | --scheduler tcp://host:8786 | --serial] [--cache DIR]

The --vary grammar (one axis per --vary; the grid is their product):

    KEY   := SEG ('.' SEG)*        a config key as written in the YAML, e.g. mpc.q_tau,
                                   joints.*.plant.stiffness, simulation.sensors.torque_noise
             joints.SEL.REST       SEL is '*' (every joint, one axis: each joint gets the same
                                   level), a joint index (0, 1, ...) or a joint name
    SPEC  := A ':' B ':' COUNT               COUNT points from A to B, linear, both ends included
           | A ':' B ':' ('lin'|'log') ':' COUNT   linear or logarithmic (log: A, B > 0)
           | ITEM (',' ITEM)*                explicit levels (a single ITEM is one level)
    A, B  := a number, or a percentage (-20%, +20%, 5%): both ends the same kind
    ITEM  := a number, a percentage, or a word (reference=mcr,mnr; solver.method=...)

A percentage is relative to the value the key has in the config (for ``joints.*`` keys each
joint's own value; an unset plant key is the controller model's value, its default); the
level is that value times (1 + p/100). Levels of an integer key must be integers.

Plant and model: ``joints[i].motor_inertia``, ``stiffness``, ``link_inertia`` are the model
the controller is designed on, and the simulated plant's too unless ``joints[i].plant`` sets
them; ``joints[i].plant.*`` are the simulated plant only. Varying ``joints.*.plant.stiffness``
therefore keeps the controller nominal (one build per controller for the whole mismatch
axis) and changes only the simulated joint; varying ``joints.*.stiffness`` changes both.

Runs are content-addressed: the run id hashes the run's validated config, scenario, controller,
duration and fjgen version. Each finished run is appended to ``DIR/runs.part.jsonl`` at once; a
second sweep into the same folder skips the runs found there, so an interrupted sweep resumes.
A run that fails (config error for that combination, unstable, an exception) is a row with its
status and reason. Runs lost to the engine (a worker that died) are rows too, but are not
stored, so the next sweep into the folder tries them again.

Controllers are designed and built once per distinct generated code: the first run of each
distinct controller designs it and compiles it into a cache folder shared by the workers of a
machine (``--cache``; default a folder in the worker's temp directory; cffi_build's
content-addressed build), and the controller's other runs are then sent to that worker, whose
process holds the design and the loaded module. Each row says what its run paid (design, build,
closed loop: the ``*_seconds`` columns), and the summary says it per distinct controller.
On a cluster of several machines each machine compiles each
controller it runs once, into its own cache folder (the path must be writable there); the
workers need fjgen installed at the same version.
"""

from __future__ import annotations

import argparse
import copy
import csv
import hashlib
import html
import itertools
import json
import math
import os
import re
import sys
import tempfile
import time
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from .._version import __version__
from ..config import (
    _CONTACT_KEYS,
    _DESIGN_KEYS,
    _JOINT_KEYS,
    _MPC_DEFAULTS,
    _MPC_KEYS,
    _PLANT_KEYS,
    _SENSOR_KEYS,
    _SIM_KEYS,
    _SOLVER_KEYS,
    _TORQUE_SENSOR_KEYS,
    Config,
    ConfigError,
)
from ..tune import config_from_mapping, load_config
from .vary import Level, SweepError, Vary, _tidy

#: The --vary grammar and the plant/model rule, for ``fjgen sweep --help``.
VARY_HELP = (
    __doc__.split("The --vary grammar", 1)[1]
    .split("Runs are content-addressed", 1)[0]
    .join(("the --vary grammar", ""))
)
#: What to install when the sweep's engine is missing.
INSTALL_HINT = "pip install 'fjgen[sweep]' (dask, distributed, pyarrow)"
#: Most levels one --vary may give, and most runs one sweep may have.
MAX_LEVELS = 1000
MAX_RUNS = 1_000_000
PART_FILE = "runs.part.jsonl"
#: How long to try to reach a --scheduler before giving up.
CONNECT_TIMEOUT = "15s"
#: Metrics columns of every row (fjgen.sim.metrics, joint 0), in table order.
METRICS = (
    "rise_time",
    "overshoot_q_percent",
    "settling_time",
    "torque_error_overshoot",
    "torque_error_peak",
    "torque_error_rms",
    "time_in_saturation",
    "tau_m_peak",
    "tau_m_noise_rms",
    "final_q",
    "peak_tau",
    "static_torque_error",
    "tau_d_rms",
    "bounded",
)
STATUSES = ("ok", "unstable", "config_error", "error")
#: What a run spent, in seconds: the design of its controller and its build (render, compile or
#: load; 0 when this process had it already: each distinct controller is paid for once per
#: process), and the closed loop itself. ``seconds`` is the whole run.
COSTS = ("design_seconds", "build_seconds", "run_seconds")


@dataclass(frozen=True)
class Criteria:
    """What the ``verdict`` column judges a finished run by (joint 0): it is ``ok`` only when
    none of these applies, else the names of those that do, comma-separated."""

    #: ``static_error``: |mean of e over the last 10 % of the run (contact: of the hold at the base
    #: torque before the release, as ``fjgen simulate`` states it)| above this [Nm]
    static_error: float = 1.0
    #: ``rms_error``: RMS of e = tau - tau_d over the run above this [Nm]
    rms_error: float = 5.0
    #: ``tau_over_bound``: the joint torque left the bound of mpc.constraints by more than this
    #: fraction of the bound (the bound is soft: the relaxation may cross it)
    bound_tolerance: float = 0.01

    def lines(self) -> list[str]:
        """The criteria in words (index.html, the summary line)."""
        return [
            "unstable: |q| ran away (above 10 x max(1, |q_d|)) or the state left the floating-point range",
            "static_error: |mean of e = tau - tau_d over the last 10 % of the run (contact: of the hold "
            f"at the base torque before the release)| > {self.static_error:g} Nm",
            f"rms_error: RMS of e over the run > {self.rms_error:g} Nm",
            "tau_over_bound: the joint torque tau left the bound mpc.constraints.tau (when configured) "
            f"by more than {100 * self.bound_tolerance:g} % of it",
            "ok: none of these; config_error / error: the run did not finish (see reason)",
        ]


def verdict(row: Mapping[str, Any], criteria: Criteria = Criteria()) -> str:
    """The ``verdict`` of a row: ``ok``, or what :class:`Criteria` finds wrong with it."""
    status = row.get("status")
    if status != "ok":
        return str(status)
    bad = []

    def num(key: str) -> float:
        v = row.get(key)
        return float(v) if isinstance(v, (int, float)) and not isinstance(v, bool) else math.nan

    if abs(num("static_torque_error")) > criteria.static_error:
        bad.append("static_error")
    if num("torque_error_rms") > criteria.rms_error:
        bad.append("rms_error")
    if num("tau_bound_excess") > criteria.bound_tolerance:
        bad.append("tau_over_bound")
    return ", ".join(bad) or "ok"

_SCALAR_SIM_KEYS = tuple(
    k for k in _SIM_KEYS if k not in ("fbl", "sensors", "contact", "link_lengths", "link_masses")
)
#: Config keys a --vary may name: path (joint selector removed) -> allowed leaves.
_SCHEMA: dict[tuple[str, ...], tuple[str, ...]] = {
    (): ("precision", "control_rate_hz"),
    ("mpc",): tuple(k for k in _MPC_KEYS if k != "blocking"),
    ("solver",): _SOLVER_KEYS,
    ("observer",): ("bandwidth_hz",),
    ("joints",): tuple(k for k in _JOINT_KEYS if k not in ("name", "mpc", "plant", "safety")),
    ("mpc", "design"): _DESIGN_KEYS,
    ("joints", "mpc"): tuple(k for k in _MPC_KEYS if k != "blocking"),
    ("joints", "mpc", "design"): _DESIGN_KEYS,
    ("joints", "plant"): _PLANT_KEYS,
    ("simulation",): _SCALAR_SIM_KEYS,
    ("simulation", "fbl"): ("k_tau", "d_tau"),
    ("simulation", "sensors"): tuple(k for k in _SENSOR_KEYS if k != "torque"),
    ("simulation", "sensors", "torque"): _TORQUE_SENSOR_KEYS,
    ("simulation", "contact"): _CONTACT_KEYS,
}
_SEG = re.compile(r"[a-z_][a-z0-9_]*\Z")
_NUMBER = re.compile(r"[+-]?(\d+\.?\d*|\.\d+)([eE][+-]?\d+)?\Z")


# --------------------------------------------------------------------------------------------
# the --vary grammar


def _number_or_percent(text: str, spec: str) -> tuple[float, bool] | None:
    """(value, is_percent) of a number or percentage, None for anything else."""
    t = text.strip()
    pct = t.endswith("%")
    body = t[:-1].strip() if pct else t
    if not _NUMBER.match(body):
        return None
    x = float(body)
    if not math.isfinite(x):
        return None
    return x, pct


def parse_vary(text: str) -> Vary:
    """Parse one ``KEY=SPEC``; a :class:`SweepError` (one line) for anything malformed."""
    where = f"--vary {text!r}"
    if "=" not in text:
        raise SweepError(f"{where}: must be KEY=SPEC, e.g. mpc.q_tau=100:1000:log:5")
    key, spec = (s.strip() for s in text.split("=", 1))
    path = tuple(key.split("."))
    _check_key(path, where)
    if not spec:
        raise SweepError(f"{where}: no levels after '='")
    if ":" in spec:
        levels = _range(spec, where)
    else:
        levels = _list(spec, where)
    if len(levels) > MAX_LEVELS:
        raise SweepError(f"{where}: at most {MAX_LEVELS} levels, got {len(levels)}")
    return Vary(key, path, tuple(levels))


def _check_key(path: tuple[str, ...], where: str) -> None:
    if any(not seg for seg in path):
        raise SweepError(f"{where}: empty segment in the key")
    parent: tuple[str, ...]
    if path[0] == "joints":
        if len(path) < 3:
            raise SweepError(f"{where}: a joint key is joints.SEL.KEY (SEL: *, an index or a name)")
        sel = path[1]
        if sel != "*" and not sel.isdigit() and not _SEG.match(sel):
            raise SweepError(f"{where}: joint selector must be *, an index or a joint name, got {sel!r}")
        parent, leaf = ("joints", *path[2:-1]), path[-1]
    else:
        parent, leaf = path[:-1], path[-1]
    for seg in (*parent, leaf):
        if not _SEG.match(seg):
            raise SweepError(f"{where}: key segments are [a-z_][a-z0-9_]*, got {seg!r}")
    if parent not in _SCHEMA:
        known = sorted(".".join(p) for p in _SCHEMA if p)
        shown = ".".join(parent).replace("joints", "joints.SEL", 1)
        raise SweepError(f"{where}: no config section {shown!r}; sections: {', '.join(known)}")
    allowed = _SCHEMA[parent]
    if leaf not in allowed:
        import difflib

        close = difflib.get_close_matches(leaf, allowed, n=1, cutoff=0.5)
        hint = f"did you mean {close[0]!r}?" if close else f"allowed: {', '.join(allowed)}"
        section = ".".join(parent).replace("joints", "joints.SEL", 1) or "the top level"
        raise SweepError(f"{where}: unknown key {leaf!r} in {section}; {hint}")


def _count(text: str, where: str) -> int:
    if not text.strip().isdigit() or int(text) < 2:
        raise SweepError(f"{where}: the point count must be an integer >= 2, got {text.strip()!r}")
    return int(text)


def _range(spec: str, where: str) -> list[Level]:
    parts = spec.split(":")
    if len(parts) == 3:
        a_s, b_s, n_s = parts
        scale = "lin"
    elif len(parts) == 4:
        a_s, b_s, scale, n_s = parts
        scale = scale.strip()
        if scale not in ("lin", "log"):
            raise SweepError(f"{where}: range scale must be lin or log, got {scale!r}")
    else:
        raise SweepError(f"{where}: a range is A:B:COUNT or A:B:lin|log:COUNT, got {spec!r}")
    a, b = _number_or_percent(a_s, spec), _number_or_percent(b_s, spec)
    for text, parsed in ((a_s, a), (b_s, b)):
        if parsed is None:
            raise SweepError(f"{where}: range ends must be numbers or percentages, got {text.strip()!r}")
    assert a is not None and b is not None
    if a[1] != b[1]:
        raise SweepError(f"{where}: both range ends must be percentages or both numbers")
    n = _count(n_s, where)
    if n > MAX_LEVELS:
        raise SweepError(f"{where}: at most {MAX_LEVELS} levels, got {n}")
    pct = a[1]
    lo, hi = (1 + a[0] / 100, 1 + b[0] / 100) if pct else (a[0], b[0])
    if scale == "log":
        if not (lo > 0 and hi > 0):
            what = "percentages above -100%" if pct else "ends > 0"
            raise SweepError(f"{where}: a log range needs {what}, got {a_s.strip()} and {b_s.strip()}")
        values = np.geomspace(lo, hi, n)
    else:
        values = np.linspace(lo, hi, n)
    if pct:
        return [Level(float(v), True, _tidy(100 * (v - 1))) for v in values]
    return [Level(_tidy(v), False, _tidy(v)) for v in values]


def _list(spec: str, where: str) -> list[Level]:
    levels: list[Level] = []
    kinds = set()
    for item in spec.split(","):
        t = item.strip()
        if not t:
            raise SweepError(f"{where}: empty item in the list {spec!r}")
        parsed = _number_or_percent(t, spec)
        if parsed is None:
            if not re.fullmatch(r"[A-Za-z_][A-Za-z0-9_.-]*", t):
                raise SweepError(f"{where}: list items are numbers, percentages or words, got {t!r}")
            value: Any = {"true": True, "false": False}.get(t, t)
            levels.append(Level(value, False, t))
            kinds.add("abs")
        elif parsed[1]:
            levels.append(Level(1 + parsed[0] / 100, True, _tidy(parsed[0])))
            kinds.add("pct")
        else:
            x: Any = int(t) if re.fullmatch(r"[+-]?\d+", t) else parsed[0]
            levels.append(Level(x, False, x))
            kinds.add("abs")
    if len(kinds) > 1:
        raise SweepError(f"{where}: a list is all percentages or all absolute levels, got {spec!r}")
    labels = [lv.label for lv in levels]
    if len(set(map(repr, labels))) != len(labels):
        raise SweepError(f"{where}: a level is given twice in {spec!r}")
    return levels


# --------------------------------------------------------------------------------------------
# applying levels to the config


def _joint_indices(raw: Mapping[str, Any], sel: str, where: str) -> list[int]:
    joints = raw.get("joints") or []
    if sel == "*":
        return list(range(len(joints)))
    if sel.isdigit():
        if int(sel) >= len(joints):
            raise SweepError(f"{where}: joint index {sel} out of range, the config has {len(joints)} joints")
        return [int(sel)]
    names = [j.get("name") if isinstance(j, Mapping) else None for j in joints]
    if sel not in names:
        raise SweepError(f"{where}: no joint named {sel!r}; joints: {', '.join(map(str, names))}")
    return [names.index(sel)]


def _expand(vary: Vary, raw: Mapping[str, Any]) -> list[tuple[Any, ...]]:
    """The concrete paths into the raw config one axis sets (one per selected joint)."""
    if vary.path[0] != "joints":
        return [vary.path]
    idx = _joint_indices(raw, vary.path[1], f"--vary {vary.key}")
    return [("joints", i, *vary.path[2:]) for i in idx]


def _base_value(raw: Mapping[str, Any], cfg: Config, path: tuple[Any, ...]) -> Any:
    """The value a concrete key has in the config: as written, else its effective default."""
    node: Any = raw
    for seg in path:
        if isinstance(node, Mapping) and seg in node:
            node = node[seg]
        elif isinstance(node, list) and isinstance(seg, int):
            node = node[seg]
        else:
            break
    else:
        return node
    head = path[0]
    if head == "joints":
        joint = cfg.joints[path[1]]
        if path[2] == "plant":
            return getattr(joint.plant, path[3])
        if path[2] == "mpc":
            return joint.mpc.moves if path[3] == "moves" else getattr(joint.mpc, path[3])
        return getattr(joint, path[2])
    if head == "mpc":
        return _MPC_DEFAULTS.get(path[1])
    if head == "solver":
        return getattr(cfg.solver, path[1])
    if head == "observer":
        return cfg.observer_bandwidth_hz
    if head == "simulation":
        sim = cfg.simulation
        if path[1] == "fbl":
            return getattr(sim, f"fbl_{path[2]}")
        if path[1] == "sensors" and len(path) == 4:
            assert sim is not None
            sensor = sim.sensors.torque
            return None if sensor is None else getattr(sensor, path[3])
        if path[1] in ("sensors", "contact"):
            return getattr(getattr(sim, path[1]), path[2])
        return getattr(sim, path[1])
    return None


def _set(data: dict[str, Any], path: tuple[Any, ...], value: Any) -> None:
    node: Any = data
    for seg in path[:-1]:
        if isinstance(node, list):
            node = node[seg]
            continue
        if not isinstance(node.get(seg), (dict, list)):
            node[seg] = {}
        node = node[seg]
    node[path[-1]] = value


def check_axes(axes: Sequence[Vary], raw: Mapping[str, Any], cfg: Config) -> None:
    """Errors in the axes that no level could fix: duplicate or overlapping keys, bad joint
    selectors, percentages of unset keys, top-level mpc keys every joint overrides."""
    seen: dict[tuple[Any, ...], str] = {}
    for ax in axes:
        for path in _expand(ax, raw):
            if path in seen:
                raise SweepError(f"--vary {ax.key}: sets the same key as --vary {seen[path]}")
            seen[path] = ax.key
            if ax.relative:
                base = _base_value(raw, cfg, path)
                ax.levels[0].resolve(base, ax.key)
        if ax.path[0] == "mpc":
            joints = raw.get("joints") or []
            over = [
                i
                for i, j in enumerate(joints)
                if isinstance(j, Mapping) and isinstance(j.get("mpc"), Mapping) and ax.path[1] in j["mpc"]
            ]
            if over:
                raise SweepError(
                    f"--vary {ax.key}: joints[{over[0]}].mpc.{ax.path[1]} overrides it there; "
                    f"vary joints.*.mpc.{ax.path[1]} instead"
                )


def apply_levels(
    raw: Mapping[str, Any], cfg: Config, axes: Sequence[Vary], levels: Sequence[Level]
) -> dict[str, Any]:
    """The raw config with each axis at its level."""
    data = copy.deepcopy(dict(raw))
    for ax, lv in zip(axes, levels, strict=True):
        for path in _expand(ax, raw):
            _set(data, path, lv.resolve(_base_value(raw, cfg, path), ax.key))
    return data


# --------------------------------------------------------------------------------------------
# runs


@dataclass(frozen=True)
class RunSpec:
    """Everything a worker needs for one closed-loop run (plain data, cheap to send)."""

    run_id: str
    data: dict[str, Any]  #: the raw config with the levels applied
    scenario: str
    controller: str
    duration: float | None
    labels: tuple[tuple[str, Any], ...]  #: (column, level) of every axis


def _canonical(obj: Any) -> str:
    return json.dumps(obj, sort_keys=True, separators=(",", ":"), default=str)


def run_id(data: Mapping[str, Any], scenario: str, controller: str, duration: float | None) -> str:
    """Content address of a run: its validated config (or, if invalid, the raw one) and setup."""
    try:
        content: Any = asdict(config_from_mapping(data))
    except ConfigError:
        content = {"invalid": data}
    text = _canonical(
        {
            "config": content,
            "scenario": scenario,
            "controller": controller,
            "duration": duration,
            "fjgen": __version__,
        }
    )
    return hashlib.sha256(text.encode()).hexdigest()[:20]


#: ``--solver`` of a sweep: ``law`` solves each varied controller's QP with the active set (the
#: solution map the explicit law tabulates, without its partition), ``configured`` builds the kind
#: ``fjgen generate`` would choose.
SOLVER_MODES = ("law", "configured")
#: Top-level sections whose keys change the generated controller.
_CONTROLLER_SECTIONS = ("mpc", "solver", "observer", "safety", "precision", "control_rate_hz")


def varies_controller(axes: Sequence[Vary], controllers: Sequence[str]) -> bool:
    """Whether the sweep has more than one generated controller: an axis on a controller key, or
    more than one of the MPC controllers."""
    mpcs = {c for c in controllers if c in ("mpc", "mcr", "mnr")}
    keys = any(
        a.path[0] in _CONTROLLER_SECTIONS or (a.path[0] == "joints" and not a.is_plant) for a in axes
    )
    return keys or len(mpcs) > 1


def law_only(cfg: Config, axes: Sequence[Vary], controllers: Sequence[str], solver: str) -> bool:
    """Whether the runs solve their QPs with the active set instead of the kind ``auto`` chooses:
    ``solver == "law"``, the config leaves the kind to ``auto``, and the sweep varies the controller.
    The closed loop depends on the QP's solution only, which both kinds compute exactly (to the
    rounding of the precision); what ``auto`` adds is the explicit law's partition and certificate,
    most of a controller's design time."""
    return solver == "law" and cfg.solver.method == "auto" and varies_controller(axes, controllers)


def plan(
    raw: Mapping[str, Any],
    axes: Sequence[Vary],
    scenarios: Sequence[str],
    controllers: Sequence[str],
    duration: float | None,
    solver: str = "configured",
) -> list[RunSpec]:
    """Every combination, axes outermost (in the order given), then scenario, then controller;
    with :func:`law_only` each combination's ``solver.method`` is ``active_set``."""
    cfg = config_from_mapping(raw)
    check_axes(axes, raw, cfg)
    active_set = law_only(cfg, axes, controllers, solver)
    total = math.prod(len(a.levels) for a in axes) * len(scenarios) * len(controllers)
    if total > MAX_RUNS:
        raise SweepError(f"the sweep has {total} runs, at most {MAX_RUNS}; give fewer levels")
    out = []
    for combo in itertools.product(*(a.levels for a in axes)):
        data = apply_levels(raw, cfg, axes, combo)
        if active_set:
            data = {**data, "solver": {**(data.get("solver") or {}), "method": "active_set"}}
        labels = tuple((a.column, lv.label) for a, lv in zip(axes, combo, strict=True))
        for sc in scenarios:
            for ctl in controllers:
                out.append(RunSpec(run_id(data, sc, ctl, duration), data, sc, ctl, duration, labels))
    return out


def controller_config(cfg: Config, controller: str) -> Config | None:
    """The config the generated controller of a run is built from (None for FBL): what
    :class:`fjgen.sim.controllers.MpcController` builds."""
    if controller == "mpc":
        return cfg
    if controller in ("mcr", "mnr"):
        joints = tuple(replace(j, mpc=replace(j.mpc, reference=controller)) for j in cfg.joints)
        return replace(cfg, name=f"{cfg.name}_{controller}", joints=joints)
    return None


def default_cache() -> Path:
    """The build cache of a worker when --cache is not given: in its machine's temp folder."""
    return Path(tempfile.gettempdir()) / f"fjgen-controllers-{os.getuid()}"


def design_for_sweep(cc: Config) -> Any:
    """The design of the controller a run simulates (cached in this process)."""
    from ..design import design

    return design(cc)


def build_for_sweep(cc: Config, workdir: Path) -> Any:
    """The controller a run simulates, compiled into ``workdir`` or loaded from there."""
    from ..sim.build import build_with_loop

    return build_with_loop(cc, workdir)


def m4_cost(cc: Config) -> float:
    """Cortex-M4F instructions of the costliest tick of all joints, as report.json estimates
    them (certified for the explicit law)."""
    from ..design import design
    from ..emit import report_data

    rep = report_data(design(cc))
    return float(sum(j["solver"]["m4_instructions_costliest_tick_estimate"] for j in rep["joints"]))


def _one_line(exc: BaseException) -> str:
    text = str(exc).strip().splitlines()
    return f"{type(exc).__name__}: {text[0] if text else ''}".rstrip(": ")


def tau_bound_excess(tau: np.ndarray, bound: tuple[float, float]) -> float:
    """How far the joint torque left ``bound`` = (lo, hi), as a fraction of the bound on that
    side (0 within it)."""
    lo, hi = bound
    over = max(float(np.max(tau)) - hi, 0.0) / abs(hi)
    under = max(lo - float(np.min(tau)), 0.0) / abs(lo)
    return max(over, under)


def run_task(
    spec: RunSpec,
    cache: str | None,
    _built: Any = None,
    check: Callable[[Any], str | None] | None = None,
) -> dict[str, Any]:
    """One closed-loop run; never raises: failures are rows with their status and reason.

    ``check``: a further stability test of a bounded run (a module-level function, so a worker
    can unpickle it): given the :class:`fjgen.sim.closed_loop.Trajectory`, the reason the run
    counts as unstable, or None (see :mod:`fjgen.studies.robustness`).
    """
    import warnings

    started = time.perf_counter()
    row: dict[str, Any] = {
        "run_id": spec.run_id,
        "status": "ok",
        "reason": "",
        "scenario": spec.scenario,
        "controller": spec.controller,
        **dict(spec.labels),
        **{k: (False if k == "bounded" else math.nan) for k in METRICS},
        "tau_bound_excess": math.nan,
        "m4_instructions": math.nan,
        "controller_hash": "",
        **{k: math.nan for k in COSTS},
        "seconds": math.nan,
    }
    try:
        cfg = config_from_mapping(spec.data)
    except ConfigError as exc:
        row.update(status="config_error", reason=str(exc))
        return row
    try:
        from ..sim import simulate
        from ..sim.metrics import metrics, static_window, torque_summary

        workdir = Path(cache) if cache else default_cache()
        cc = controller_config(cfg, spec.controller)
        row.update(design_seconds=0.0, build_seconds=0.0)
        if cc is not None:
            row["controller_hash"] = cc.digest()
            # the design and the build, timed apart (simulate below finds both in this process)
            t0 = time.perf_counter()
            with warnings.catch_warnings(), np.errstate(all="ignore"):
                warnings.simplefilter("ignore", RuntimeWarning)
                design_for_sweep(cc)
            t1 = time.perf_counter()
            build_for_sweep(cc, workdir)
            row.update(design_seconds=t1 - t0, build_seconds=time.perf_counter() - t1)
            row["m4_instructions"] = m4_cost(cc)
        bound = cfg.joints[0].mpc.constraints
        t2 = time.perf_counter()
        with warnings.catch_warnings(), np.errstate(all="ignore"):
            warnings.simplefilter("ignore", RuntimeWarning)
            tr = simulate(cfg, spec.scenario, spec.controller, spec.duration, workdir)
            m = metrics(tr)
        row["run_seconds"] = time.perf_counter() - t2
        row.update({k: (bool(m[k]) if k == "bounded" else float(m[k])) for k in METRICS})
        if spec.scenario == "contact" and cfg.simulation is not None:
            # as fjgen simulate states it: over the hold at the base torque before the release
            c = cfg.simulation.contact
            window = static_window(tr, (c.rise_time, c.release_time))
            row["static_torque_error"] = float(torque_summary(tr, 0, window)["static_error"])
        if bound is not None and bound.tau is not None:
            row["tau_bound_excess"] = tau_bound_excess(tr.tau[:, 0], bound.tau)
        finite = bool(np.all(np.isfinite(tr.tau)) and np.all(np.isfinite(tr.q)))
        if not (m["bounded"] and finite):
            peak = float(np.nanmax(np.abs(tr.q))) if np.any(np.isfinite(tr.q)) else math.inf
            row.update(
                status="unstable",
                reason=f"unstable: |q| reached {peak:.3g} rad (bounded below 10 x max(1, |q_d|))"
                if finite
                else "unstable: the state left the floating-point range",
            )
        elif check is not None:
            why = check(tr)
            if why:
                row.update(status="unstable", reason=f"unstable: {why}")
    except ConfigError as exc:
        row.update(status="config_error", reason=str(exc))
    except Exception as exc:  # a failed run is a row, never a crashed sweep
        row.update(status="error", reason=_one_line(exc))
    row["seconds"] = time.perf_counter() - started
    return row


# --------------------------------------------------------------------------------------------
# the part file: finished runs, one JSON line each


def read_part(path: Path) -> dict[str, dict[str, Any]]:
    """Finished rows by run id; a line cut short by an interruption is ignored."""
    rows: dict[str, dict[str, Any]] = {}
    if not path.exists():
        return rows
    for line in path.read_text().splitlines():
        try:
            row = json.loads(line)
        except json.JSONDecodeError:
            continue
        if isinstance(row, dict) and "run_id" in row:
            rows[row["run_id"]] = row
    return rows


class PartWriter:
    """Appends each finished row to the part file and syncs it, so a kill loses at most the
    line being written."""

    def __init__(self, path: Path):
        path.parent.mkdir(parents=True, exist_ok=True)
        if path.exists() and path.stat().st_size:
            with open(path, "rb") as f:  # a line cut short: start on a fresh one
                f.seek(-1, os.SEEK_END)
                cut = f.read(1) != b"\n"
        else:
            cut = False
        self._f = open(path, "a")  # noqa: SIM115 - closed in close()
        if cut:
            self._f.write("\n")

    def write(self, row: Mapping[str, Any]) -> None:
        self._f.write(json.dumps(row, separators=(",", ":")) + "\n")
        self._f.flush()
        os.fsync(self._f.fileno())

    def close(self) -> None:
        self._f.close()


# --------------------------------------------------------------------------------------------
# progress


class Progress:
    """``sweep: 12/40 runs (30 %), 1 failed, 2.1 runs/s, ETA 0:13`` on stderr: rewritten in
    place on a terminal, a line every 10 % (and at the end) otherwise.

    The ETA comes from the runs measured so far, split by what they paid for: each distinct
    controller is designed and built once (``design_seconds + build_seconds`` of the first row
    that met it), each run then costs its ``run_seconds``. The remaining work is the runs left
    times their mean run cost plus the controllers not met yet at the mean cost of those of their
    kind (``--controller``: an MCR design costs more than an MNR one) met so far, or of all; it is
    turned into wall time by the ratio of the wall time so far to the work measured so far
    (which accounts for the workers running in parallel). So a sweep whose first run paid a
    30 s build is not predicted to pay it again for each of the runs that share that build.
    ``clock`` is the time source (a fake one in tests).
    """

    def __init__(
        self,
        total: int,
        done: int = 0,
        stream: Any = None,
        *,
        controllers: Mapping[str, str] | Iterable[str] = (),
        clock: Callable[[], float] = time.monotonic,
    ):
        self.total, self.done, self.failed = total, done, 0
        self.start_done = done
        self.stream = stream if stream is not None else sys.stderr
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self.clock = clock
        self.started = clock()
        self._last_decile = -1
        #: controllers the runs still to do need: controller hash -> its kind (mnr, mcr, ...)
        self.pending_controllers = (
            dict(controllers) if isinstance(controllers, Mapping) else dict.fromkeys(controllers, "")
        )
        self.controller_seconds: list[float] = []
        self.kind_seconds: dict[str, list[float]] = {}
        self.run_seconds: list[float] = []
        self.work = 0.0  #: every second the rows measured (runs, designs and builds)

    def eta(self) -> float | None:
        """Seconds left by the cost model above; None before anything was measured."""
        left = self.total - self.done
        if left <= 0:
            return 0.0
        if not self.run_seconds:
            return None
        elapsed = self.clock() - self.started
        work_done = self.work
        if not (work_done > 0 and elapsed > 0):
            return None
        mean_ctl = float(np.mean(self.controller_seconds)) if self.controller_seconds else 0.0
        work_left = left * float(np.mean(self.run_seconds)) + sum(
            float(np.mean(self.kind_seconds[kind])) if kind in self.kind_seconds else mean_ctl
            for kind in self.pending_controllers.values()
        )
        return elapsed * work_left / work_done

    def line(self) -> str:
        elapsed = self.clock() - self.started
        new = self.done - self.start_done
        rate = new / elapsed if elapsed > 0 else 0.0
        eta = self.eta()
        pct = 100.0 * self.done / self.total if self.total else 100.0
        return (
            f"sweep: {self.done}/{self.total} runs ({pct:.0f} %), {self.failed} failed, "
            f"{rate:.2f} runs/s, ETA {'?' if eta is None else _clock(eta)}"
        )

    def update(self, failed: bool, row: Mapping[str, Any] | None = None) -> None:
        """Count one finished run; ``row`` (its costs, :func:`run_task`) feeds the ETA."""
        self.done += 1
        self.failed += int(failed)
        if row is not None:
            self._measure(row)
        decile = int(10 * self.done / max(1, self.total))
        if self.tty:
            print(
                "\r" + self.line(), end="\n" if self.done == self.total else "", file=self.stream, flush=True
            )
        elif decile != self._last_decile or self.done == self.total:
            self._last_decile = decile
            print(self.line(), file=self.stream, flush=True)

    def _measure(self, row: Mapping[str, Any]) -> None:
        def sec(key: str) -> float:
            v = row.get(key)
            return float(v) if isinstance(v, (int, float)) and math.isfinite(v) else 0.0

        run = sec("run_seconds")
        if not run and "run_seconds" not in row:  # a row without the split: all of it is the run
            run = sec("seconds")
        self.run_seconds.append(run)
        paid = sec("design_seconds") + sec("build_seconds")
        self.work += run + paid
        key = row.get("controller_hash") or ""
        if key in self.pending_controllers:
            kind = self.pending_controllers.pop(key)
            self.controller_seconds.append(paid)
            self.kind_seconds.setdefault(kind, []).append(paid)


def _clock(seconds: float) -> str:
    s = int(round(seconds))
    h, rem = divmod(s, 3600)
    return f"{h}:{rem // 60:02d}:{rem % 60:02d}" if h else f"{rem // 60}:{rem % 60:02d}"


# --------------------------------------------------------------------------------------------
# engines


def require_engine(serial: bool = False) -> None:
    """A :class:`SweepError` naming the extra to install when the engine is missing."""
    mods = ("pyarrow",) if serial else ("dask", "distributed", "pyarrow")
    for mod in mods:
        try:
            __import__(mod)
        except ImportError as exc:
            raise SweepError(f"fjgen sweep needs {mod}, which is not installed: {INSTALL_HINT}") from exc


def _build_key(spec: RunSpec) -> str | None:
    try:
        cc = controller_config(config_from_mapping(spec.data), spec.controller)
    except ConfigError:
        return None
    return cc.digest() if cc is not None else None


#: What runs one :class:`RunSpec`: ``task(spec, cache, built)`` -> row (:func:`run_task`).
Task = Callable[..., dict[str, Any]]


def run_serial(todo: Sequence[RunSpec], cache: str | None, task: Task = run_task) -> Iterator[dict[str, Any]]:
    """The runs one after the other in this process (no Dask)."""
    for spec in todo:
        yield task(spec, cache)


def run_dask(
    todo: Sequence[RunSpec],
    cache: str | None,
    scheduler: str | None = None,
    workers: int | None = None,
    task: Task = run_task,
) -> Iterator[dict[str, Any]]:
    """The runs on a Dask cluster: a LocalCluster of ``workers`` processes, or the scheduler at
    ``scheduler``. The first run of each distinct controller builds it; its other runs wait for
    that one and go to its worker. ``task``
    runs one spec (picklable: a module-level function or a ``functools.partial`` of one)."""
    import logging

    from distributed import Client, LocalCluster, as_completed

    cluster = None
    if scheduler is None:
        n = workers or os.cpu_count() or 1
        cluster = LocalCluster(
            n_workers=n,
            threads_per_worker=1,
            processes=True,
            dashboard_address=None,
            silence_logs=logging.ERROR,
        )
        client = Client(cluster)
    else:
        try:
            client = Client(scheduler, timeout=CONNECT_TIMEOUT)
        except (OSError, TimeoutError) as exc:
            raise SweepError(f"--scheduler {scheduler}: cannot connect ({_one_line(exc)})") from exc
        if not client.scheduler_info().get("workers"):
            print(f"sweep: the scheduler at {scheduler} has no workers yet; waiting", file=sys.stderr)
    try:
        # The first run of each distinct controller designs and builds it; the controller's other
        # runs wait for it and are then sent to the worker that ran it, whose process has the
        # design and the module already (loosely: an idle worker may still take one, and then
        # pays for the controller once itself). So each run's row says what it paid.
        waiting: dict[str, list[RunSpec]] = {}
        first_of: dict[Any, str] = {}
        futures: dict[Any, RunSpec] = {}
        pending = as_completed()
        for spec in todo:
            bkey = _build_key(spec)
            if bkey is not None and bkey in waiting:
                waiting[bkey].append(spec)
                continue
            fut = client.submit(task, spec, cache, None, key=f"run-{spec.run_id}", pure=False)
            futures[fut] = spec
            pending.add(fut)
            if bkey is not None:
                waiting[bkey] = []
                first_of[fut] = bkey
        for fut in pending:
            if fut in first_of:
                where = sorted(client.who_has([fut]).get(fut.key, ()))
                for spec in waiting.pop(first_of[fut]):
                    run = client.submit(
                        task, spec, cache, None, key=f"run-{spec.run_id}", pure=False,
                        workers=where or None, allow_other_workers=True,
                    )  # fmt: skip
                    futures[run] = spec
                    pending.add(run)
            spec = futures[fut]
            try:
                yield fut.result()
            except Exception as exc:  # the engine lost the run
                row = run_task_failed(spec, exc)
                yield row
    finally:
        client.close()
        if cluster is not None:
            cluster.close()


def run_task_failed(spec: RunSpec, exc: BaseException) -> dict[str, Any]:
    """The row of a run the engine could not finish (not stored: a resume tries it again)."""
    row = {
        "run_id": spec.run_id,
        "status": "error",
        "reason": f"engine: {_one_line(exc)}",
        "scenario": spec.scenario,
        "controller": spec.controller,
        **dict(spec.labels),
        **{k: (False if k == "bounded" else math.nan) for k in METRICS},
        "tau_bound_excess": math.nan,
        "m4_instructions": math.nan,
        "controller_hash": "",
        **{k: math.nan for k in COSTS},
        "seconds": math.nan,
        "_transient": True,
    }
    return row


# --------------------------------------------------------------------------------------------
# the whole sweep


@dataclass
class SweepResult:
    rows: list[dict[str, Any]]  #: one per run, in plan order
    ran: int  #: runs executed now (the others were found in the part file)
    seconds: float  #: wall time of the runs executed now
    paths: list[Path]
    law_only: bool = False  #: the runs solved their QPs with the active set (:func:`law_only`)


def sweep(
    config_path: str | Path,
    axes: Sequence[Vary],
    scenarios: Sequence[str],
    controllers: Sequence[str],
    out: str | Path,
    *,
    duration: float | None = None,
    engine: str = "dask",
    scheduler: str | None = None,
    workers: int | None = None,
    cache: str | None = None,
    progress: bool = True,
    plots: bool = True,
    stream: Any = None,
    runner: Callable[[Sequence[RunSpec]], Iterable[dict[str, Any]]] | None = None,
    task: Task = run_task,
    criteria: Criteria = Criteria(),
    solver: str = "configured",
) -> SweepResult:
    """Run the sweep into ``out`` (table, plots, index.html); resumes from ``out``'s part file.

    ``task`` runs one spec on the engine (default :func:`run_task`); a study that judges runs
    by its own criterion passes ``functools.partial(run_task, check=...)``. The part file keys
    runs by their content address alone, so give such a study a folder of its own."""
    require_engine(serial=engine == "serial")
    raw = _raw_config(config_path)
    base = load_config(config_path)  # the base config must be valid itself
    specs = plan(raw, axes, scenarios, controllers, duration, solver)
    out = Path(out)
    part = out / PART_FILE
    done = read_part(part)
    todo = [s for s in specs if s.run_id not in done]
    unique_todo = list({s.run_id: s for s in todo}.values())
    total = len({s.run_id for s in specs})
    pending = {key: s.controller for s in unique_todo if (key := _build_key(s)) is not None}
    prog = Progress(total, total - len(unique_todo), stream, controllers=pending)
    if progress and done:
        print(f"sweep: resuming, {prog.done} of {prog.total} runs already in {part}", file=prog.stream)
    writer = PartWriter(part)
    fresh: dict[str, dict[str, Any]] = {}
    started = time.perf_counter()
    if runner is not None:
        results: Iterable[dict[str, Any]] = runner(unique_todo)
    elif engine == "serial":
        results = run_serial(unique_todo, cache, task)
    else:
        results = run_dask(unique_todo, cache, scheduler, workers, task)  # a generator: starts in the loop
    try:
        for row in results:
            transient = row.pop("_transient", False)
            if not transient:
                writer.write(row)
            fresh[row["run_id"]] = row
            if progress:
                prog.update(row["status"] != "ok", row)
    finally:
        writer.close()
        close = getattr(results, "close", None)
        if close is not None:  # an interrupted generator: shut its cluster down now
            close()
    seconds = time.perf_counter() - started
    allrows = {**done, **fresh}
    rows = [_with_labels(allrows[s.run_id], s) for s in specs]
    for r in rows:  # judged now, so a resumed sweep judges its old runs by today's criteria
        r["verdict"] = verdict(r, criteria)
    meta = _meta(config_path, axes, scenarios, controllers)
    paths = write_outputs(rows, axes, out, plots=plots, meta=meta, criteria=criteria)
    return SweepResult(rows, len(fresh), seconds, paths, law_only(base, axes, controllers, solver))


def _with_labels(row: Mapping[str, Any], spec: RunSpec) -> dict[str, Any]:
    """A stored row under this sweep's own columns (the same run may carry other axes' labels
    when it was finished by a sweep over other keys)."""
    base = {k: v for k, v in row.items() if k in _fixed_columns()}
    return {**base, "scenario": spec.scenario, "controller": spec.controller, **dict(spec.labels)}


def _fixed_columns() -> tuple[str, ...]:
    return (
        "run_id", "status", "verdict", "reason", *METRICS, "tau_bound_excess", "m4_instructions",
        "controller_hash", *COSTS, "seconds",
    )  # fmt: skip


def columns(axes: Sequence[Vary]) -> list[str]:
    """Table columns in order."""
    return [
        "run_id",
        "status",
        "verdict",
        "reason",
        "scenario",
        "controller",
        *(a.column for a in axes),
        *METRICS,
        "tau_bound_excess",
        "m4_instructions",
        "controller_hash",
        *COSTS,
        "seconds",
    ]


def _raw_config(path: str | Path) -> dict[str, Any]:
    try:
        data = yaml.safe_load(Path(path).read_text())
    except OSError as exc:
        raise SweepError(f"--config {path}: cannot read ({exc.strerror})") from exc
    except yaml.YAMLError as exc:
        raise SweepError(f"--config {path}: not valid YAML ({str(exc).splitlines()[0]})") from exc
    if not isinstance(data, dict):
        raise SweepError(f"--config {path}: must be a mapping")
    return data


def _meta(
    config_path: Any, axes: Sequence[Vary], scenarios: Sequence[str], controllers: Sequence[str]
) -> dict:
    return {
        "config": str(config_path),
        "vary": [f"{a.key} ({len(a.levels)} levels)" for a in axes],
        "scenarios": list(scenarios),
        "controllers": list(controllers),
    }


# --------------------------------------------------------------------------------------------
# outputs: table, plots, index.html


def _column_values(rows: Sequence[Mapping[str, Any]], col: str) -> list[Any]:
    vals = [r.get(col) for r in rows]
    kinds = {type(v) for v in vals if v is not None}
    if kinds and kinds <= {int, float} and float in kinds:
        return [float(v) if v is not None else None for v in vals]
    if len(kinds) > 1:  # mixed levels (words and numbers): as text
        return [None if v is None else str(v) for v in vals]
    return vals


def write_table(rows: Sequence[Mapping[str, Any]], axes: Sequence[Vary], out: Path) -> list[Path]:
    """``runs.parquet`` (pyarrow) and ``runs.csv``: one row per run, columns :func:`columns`."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    cols = columns(axes)
    table = pa.table({c: _column_values(rows, c) for c in cols})
    pq.write_table(table, out / "runs.parquet")
    with open(out / "runs.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(cols)
        for r in rows:
            w.writerow(["" if r.get(c) is None else _csv_cell(r.get(c)) for c in cols])
    return [out / "runs.parquet", out / "runs.csv"]


def _csv_cell(v: Any) -> Any:
    return repr(v) if isinstance(v, float) else v


def write_outputs(
    rows: Sequence[Mapping[str, Any]],
    axes: Sequence[Vary],
    out: Path,
    plots: bool = True,
    meta: dict | None = None,
    criteria: Criteria = Criteria(),
) -> list[Path]:
    out.mkdir(parents=True, exist_ok=True)
    paths = write_table(rows, axes, out)
    figures: list[tuple[str, str]] = []
    notes: list[str] = []
    if plots:
        try:
            from . import sweep_plots
        except ImportError:
            notes.append("no plots: matplotlib is not installed (pip install 'fjgen[plot]')")
        else:
            figures, more = sweep_plots.plot_all(rows, axes, out)
            notes.extend(more)
    paths.append(write_index(rows, axes, out, figures, notes, meta or {}, criteria))
    return paths + [out / name for name, _ in figures]


def verdict_counts(rows: Sequence[Mapping[str, Any]]) -> dict[str, int]:
    """How many rows have each verdict, ``ok`` first, then by count."""
    counts: dict[str, int] = {}
    for r in rows:
        v = str(r.get("verdict") or r["status"])
        counts[v] = counts.get(v, 0) + 1
    return dict(sorted(counts.items(), key=lambda kv: (kv[0] != "ok", -kv[1], kv[0])))


COST_HEADER = ("controller", "distinct controllers", "design s", "build s", "runs", "run s (mean)")


def cost_summary(rows: Sequence[Mapping[str, Any]]) -> list[tuple[str, ...]]:
    """One line per controller kind: how many distinct controllers, the design and build seconds
    each paid the first time (mean over them), how many runs, their mean closed-loop seconds."""
    out: list[tuple[str, ...]] = []
    for ctl in dict.fromkeys(r["controller"] for r in rows):
        sub = [r for r in rows if r["controller"] == ctl and _finite(r.get("run_seconds"))]
        if not sub:
            continue
        first: dict[str, Mapping[str, Any]] = {}
        for r in sub:  # the run that paid for its controller: the costliest of that controller
            key = str(r.get("controller_hash") or "")
            paid = float(r.get("design_seconds") or 0.0) + float(r.get("build_seconds") or 0.0)
            if key not in first or paid > float(first[key].get("design_seconds") or 0.0) + float(
                first[key].get("build_seconds") or 0.0
            ):
                first[key] = r
        n = len([k for k in first if k])
        design_s = [float(r.get("design_seconds") or 0.0) for k, r in first.items() if k]
        build_s = [float(r.get("build_seconds") or 0.0) for k, r in first.items() if k]
        out.append(
            (
                str(ctl),
                str(n) if n else "- (no generated C)",
                f"{np.mean(design_s):.3g}" if design_s else "-",
                f"{np.mean(build_s):.3g}" if build_s else "-",
                str(len(sub)),
                f"{np.mean([float(r['run_seconds']) for r in sub]):.3g}",
            )
        )
    return out


def _finite(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def _best_runs(rows: Sequence[Mapping[str, Any]]) -> list[Mapping[str, Any]]:
    """The finished run of least RMS torque error of each (scenario, controller), in order."""
    best: dict[tuple[str, str], Mapping[str, Any]] = {}
    for r in rows:
        if r["status"] != "ok" or not math.isfinite(r["torque_error_rms"]):
            continue
        key = (r["scenario"], r["controller"])
        if key not in best or r["torque_error_rms"] < best[key]["torque_error_rms"]:
            best[key] = r
    return list(best.values())


def write_index(
    rows: Sequence[Mapping[str, Any]],
    axes: Sequence[Vary],
    out: Path,
    figures: Sequence[tuple[str, str]],
    notes: Sequence[str],
    meta: Mapping[str, Any],
    criteria: Criteria = Criteria(),
) -> Path:
    """``index.html``: what was swept, run counts by status and verdict with the criteria, what
    the runs cost, the figures, the runs that are not ok."""
    esc = html.escape
    counts = {s: sum(r["status"] == s for r in rows) for s in STATUSES}
    parts = [
        "<!doctype html><html><head><meta charset='utf-8'><title>fjgen sweep</title>",
        "<style>body{font-family:sans-serif;max-width:70em;margin:2em auto}table{border-collapse:collapse}"
        "td,th{border:1px solid #ccc;padding:2px 6px;font-size:90%}img{max-width:100%}</style></head><body>",
        f"<h1>fjgen sweep: {esc(str(meta.get('config', '')))}</h1>",
        "<p>"
        + "<br>".join(
            esc(f"{k}: {', '.join(map(str, v)) if isinstance(v, list) else v}") for k, v in meta.items()
        )
        + "</p>",
        f"<p>{len(rows)} runs: " + ", ".join(f"{n} {s}" for s, n in counts.items()) + ". "
        "Table: <a href='runs.parquet'>runs.parquet</a>, <a href='runs.csv'>runs.csv</a> "
        "(metrics of joint 0; m4_instructions: Cortex-M4F instructions of the costliest tick, "
        "from the controller's report).</p>",
    ]
    verdicts = verdict_counts(rows)
    parts.append(
        "<h2>Verdicts</h2><p>"
        + ", ".join(f"{n} {esc(v)}" for v, n in verdicts.items())
        + ". A run is <b>ok</b> only when no criterion applies (joint 0):</p><ul>"
        + "".join(f"<li>{esc(line)}</li>" for line in criteria.lines())
        + "</ul>"
    )
    costs = cost_summary(rows)
    if costs:
        parts.append(
            "<h2>What the runs cost</h2><p>Seconds per distinct controller (design, build) and per "
            "run (closed loop), as measured by the runs of this folder; a controller is designed and "
            "built once per worker process and shared by its runs.</p><table><tr>"
            + "".join(f"<th>{esc(h)}</th>" for h in COST_HEADER)
            + "</tr>"
            + "".join("<tr>" + "".join(f"<td>{esc(c)}</td>" for c in line) + "</tr>" for line in costs)
            + "</table>"
        )
    for note in notes:
        parts.append(f"<p><em>{esc(note)}</em></p>")
    best = _best_runs(rows)
    if best:
        shown = ("scenario", "controller", *(a.column for a in axes), "torque_error_rms", "tau_m_noise_rms",
                 "m4_instructions")  # fmt: skip
        parts.append(
            "<h2>Lowest RMS torque error per scenario and controller</h2><table><tr>"
            + "".join(f"<th>{esc(c)}</th>" for c in shown)
            + "</tr>"
        )
        for r in best:
            cells = [f"{r[c]:.4g}" if isinstance(r[c], float) else str(r[c]) for c in shown]
            parts.append("<tr>" + "".join(f"<td>{esc(c)}</td>" for c in cells) + "</tr>")
        parts.append("</table>")
    for name, caption in figures:
        parts.append(f"<h2>{esc(caption)}</h2><img src='{esc(name)}' alt='{esc(caption)}'>")
    failed = [r for r in rows if r.get("verdict", r["status"]) != "ok"]
    if failed:
        parts.append(
            f"<h2>Runs that are not ok ({len(failed)})</h2><table><tr><th>status</th><th>verdict</th>"
            "<th>scenario</th><th>controller</th>"
            + "".join(f"<th>{esc(a.column)}</th>" for a in axes)
            + "<th>reason</th></tr>"
        )
        for r in failed[:500]:
            parts.append(
                "<tr>"
                + "".join(
                    f"<td>{esc(str(r.get(c)))}</td>"
                    for c in ("status", "verdict", "scenario", "controller", *(a.column for a in axes),
                              "reason")  # fmt: skip
                )
                + "</tr>"
            )
        parts.append("</table>")
    parts.append("</body></html>\n")
    path = out / "index.html"
    path.write_text("\n".join(parts))
    return path


# --------------------------------------------------------------------------------------------
# command line


def add_arguments(p: argparse.ArgumentParser) -> None:
    from ..sim import CONTROLLERS, SCENARIOS

    p.add_argument("--config", required=True, metavar="FILE")
    p.add_argument(
        "--vary",
        action="append",
        default=[],
        metavar="KEY=SPEC",
        help="a config key and its levels: A:B:COUNT, A:B:lin|log:COUNT, or a,b,c; A, B, a may be "
        "percentages of the config's value (-20%%); joints.*.KEY for every joint; repeatable",
    )
    p.add_argument("--scenario", default="step", help=f"comma-separated, from {', '.join(SCENARIOS)}")
    p.add_argument("--controller", default="mpc", help=f"comma-separated, from {', '.join(CONTROLLERS)}")
    p.add_argument("--duration", type=float, metavar="S", help="seconds per run (default: the config's)")
    p.add_argument("--out", required=True, metavar="DIR", help="results folder; a sweep into it resumes")
    eng = p.add_mutually_exclusive_group()
    eng.add_argument("--scheduler", metavar="ADDR", help="an existing Dask scheduler, tcp://host:8786")
    eng.add_argument("--serial", action="store_true", help="run in this process, without Dask")
    p.add_argument("--workers", type=int, metavar="N", help="LocalCluster worker processes (default: cores)")
    p.add_argument(
        "--cache",
        metavar="DIR",
        help="where workers build the controllers (default: fjgen-controllers-UID in each worker's "
        "temp folder)",
    )
    p.add_argument(
        "--max-static-error",
        type=float,
        default=Criteria.static_error,
        metavar="NM",
        help="verdict static_error above this |mean torque error| over the last 10%% of a run "
        "(default %(default)s Nm)",
    )
    p.add_argument(
        "--max-rms-error",
        type=float,
        default=Criteria.rms_error,
        metavar="NM",
        help="verdict rms_error above this RMS torque error (default %(default)s Nm)",
    )
    p.add_argument(
        "--solver",
        choices=SOLVER_MODES,
        default="law",
        help="law (default): where the sweep varies the controller and the config leaves solver.method "
        "to auto, each controller solves its QP with the active set, the exact solution the explicit "
        "law would tabulate, without the partition (most of a design's time; the m4 cost column is then "
        "the active set's); configured: the kind fjgen generate chooses",
    )
    p.add_argument("--no-plots", action="store_true", help="table and index.html only")
    p.add_argument("-q", "--quiet", action="store_true", help="no progress bar")


def _choices(text: str, allowed: Sequence[str], flag: str) -> list[str]:
    items = [s.strip() for s in text.split(",")]
    for s in items:
        if s not in allowed:
            raise SweepError(f"{flag}: {s!r} is not one of {', '.join(allowed)}")
    if len(set(items)) != len(items):
        raise SweepError(f"{flag}: {text!r} names one twice")
    return items


def main(args: argparse.Namespace) -> int:
    from ..sim import CONTROLLERS, SCENARIOS

    try:
        axes = [parse_vary(v) for v in args.vary]
        scenarios = _choices(args.scenario, SCENARIOS, "--scenario")
        controllers = _choices(args.controller, CONTROLLERS, "--controller")
        if args.duration is not None and not args.duration > 0:
            raise SweepError(f"--duration: must be > 0, got {args.duration}")
        if args.workers is not None and (args.workers < 1 or args.scheduler or args.serial):
            raise SweepError(
                "--workers: a positive count, for the LocalCluster only (not with --scheduler or --serial)"
            )
        limits = (("--max-static-error", args.max_static_error), ("--max-rms-error", args.max_rms_error))
        for flag, value in limits:
            if not (math.isfinite(value) and value > 0):
                raise SweepError(f"{flag}: must be a number > 0 [Nm], got {value}")
        criteria = Criteria(static_error=args.max_static_error, rms_error=args.max_rms_error)
        res = sweep(
            args.config,
            axes,
            scenarios,
            controllers,
            args.out,
            duration=args.duration,
            engine="serial" if args.serial else "dask",
            scheduler=args.scheduler,
            workers=args.workers,
            cache=args.cache,
            progress=not args.quiet,
            plots=not args.no_plots,
            criteria=criteria,
            solver=args.solver,
        )
    except (SweepError, ConfigError) as exc:
        print(f"fjgen: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(
            f"\nfjgen: sweep interrupted; the finished runs are in {Path(args.out) / PART_FILE}, "
            "the same command resumes",
            file=sys.stderr,
        )
        return 130
    counts = {s: sum(r["status"] == s for r in res.rows) for s in STATUSES}
    if not args.quiet:
        rate = f", {res.ran / res.seconds:.2f} runs/s" if res.ran and res.seconds > 0 else ""
        print(
            f"fjgen: {len(res.rows)} runs ({', '.join(f'{n} {s}' for s, n in counts.items())}); "
            f"{res.ran} ran now{rate}; wrote {Path(args.out) / 'index.html'}"
        )
        print(
            "fjgen: verdicts: " + ", ".join(f"{n} {v}" for v, n in verdict_counts(res.rows).items())
            + f" (static_error above {criteria.static_error:g} Nm, rms_error above {criteria.rms_error:g} Nm,"
            " "
            f"tau_over_bound beyond mpc.constraints.tau by {100 * criteria.bound_tolerance:g} %, unstable: "
            "runaway; see index.html)"
        )
        if res.law_only:
            print(
                "fjgen: the controllers solved their QPs with the active set (--solver law): the same "
                "law as the explicit kind that solver.method auto may choose, without its partition; "
                "--solver configured simulates exactly what fjgen generate builds"
            )
        for line in cost_summary(res.rows):
            ctl, n, d, b, runs, r = line
            print(f"fjgen: cost of {ctl}: {n} distinct controllers, design {d} s and build {b} s each; "
                  f"{runs} runs, {r} s each in closed loop")  # fmt: skip
    return 0

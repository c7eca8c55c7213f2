"""Zero static error in contact (SPEC section 12, the paper's open point of section 5.3): the
testbed's contact scenario with the paper's formulation and with ``mpc.offset_free``, MCR and MNR,
beside saturated FBL. Writes a section of docs/paper-reproduction.md.

Run alone (prints the section): ``python -m fjgen.studies.offset_study``.
"""

from __future__ import annotations

import argparse
import tempfile
from collections.abc import Callable, Mapping
from dataclasses import replace
from pathlib import Path

import numpy as np

from ..config import Config
from ..sim.closed_loop import Trajectory, simulate
from ..tune import load_config

ROOT = Path(__file__).resolve().parents[3]
#: The variants of the study: the paper's formulation (R u^2) and the offset-free one.
VARIANTS = ("paper", "offset_free")
#: The MPC reference models of the study; saturated FBL runs once, as the baseline.
MODELS = ("mcr", "mnr")
#: Window before the release over which the held torque is averaged [s].
HOLD_WINDOW = 0.05


def offset_free(config: Config, on: bool = True) -> Config:
    """``config`` with ``mpc.offset_free`` set to ``on`` for every joint."""
    joints = tuple(replace(j, mpc=replace(j.mpc, offset_free=on)) for j in config.joints)
    return replace(config, name=f"{config.name}_offset_free" if on else config.name, joints=joints)


def run(
    config: Config, workdir: Path, paper_runs: Mapping[str, Trajectory] | None = None
) -> dict[str, dict[str, Trajectory]]:
    """The contact runs: ``{"paper": {mcr, mnr, fbl-sat}, "offset_free": {mcr, mnr}}``.
    ``paper_runs``: the paper formulation's contact runs of ``config`` made already (the s6 study
    of :mod:`fjgen.studies.paper`), reused instead of run again."""
    out: dict[str, dict[str, Trajectory]] = {"paper": {}, "offset_free": {}}
    for c in (*MODELS, "fbl-sat"):
        if paper_runs is not None and c in paper_runs:
            out["paper"][c] = paper_runs[c]
        else:
            out["paper"][c] = simulate(config, "contact", c, workdir=workdir / f"of-paper-{c}")
    cfg = offset_free(config)
    for c in MODELS:
        out["offset_free"][c] = simulate(cfg, "contact", c, workdir=workdir / f"of-{c}")
    return out


def _at(tr: Trajectory, t: float, what: np.ndarray) -> float:
    return float(what[int(np.searchsorted(tr.t, t)), 0])


def measure(runs: Mapping[str, Mapping[str, Trajectory]], contact) -> dict[str, float]:
    """The study's numbers (``s8.<variant>.<controller>.<metric>``): the RMS torque error over the
    run, the torque at the end of the rise (t = rise_time, where tau_d is back at its base) and the
    torque held over the last :data:`HOLD_WINDOW` s before the release, each beside tau_d there."""
    out: dict[str, float] = {
        "s8.rise_time": float(contact.rise_time),
        "s8.release_time": float(contact.release_time),
        "s8.hold_window": HOLD_WINDOW,
    }
    for variant, by in runs.items():
        for c, tr in by.items():
            pre = f"s8.{variant}.{c}"
            w = (tr.t >= contact.release_time - HOLD_WINDOW) & (tr.t < contact.release_time)
            out[f"{pre}.error_rms"] = float(np.sqrt(np.mean(tr.e[:, 0] ** 2)))
            out[f"{pre}.tau_rise_end"] = _at(tr, contact.rise_time, tr.tau)
            out[f"{pre}.tau_d_rise_end"] = _at(tr, contact.rise_time, tr.tau_d)
            out[f"{pre}.tau_held"] = float(np.mean(tr.tau[w, 0]))
            out[f"{pre}.tau_d_held"] = float(np.mean(tr.tau_d[w, 0]))
    return out


def section(n: Mapping[str, float], fmt: Callable[[float], str]) -> list[str]:
    """The markdown of the section, from the numbers alone (a table of five columns, so
    :func:`fjgen.studies.paper.read_numbers` does not read it)."""
    label = {"fbl-sat": "saturated FBL", "mcr": "MCR", "mnr": "MNR"}
    rows = []
    for variant, cs in (("paper", ("fbl-sat", *MODELS)), ("offset_free", MODELS)):
        for c in cs:
            pre = f"s8.{variant}.{c}"
            name = label[c] if c == "fbl-sat" else f"{label[c]}, {variant.replace('_', '-')}"
            held = n[f"{pre}.tau_held"] / n[f"{pre}.tau_d_held"] - 1.0
            rows.append(
                f"| {name} | {fmt(n[f'{pre}.error_rms'])} | {fmt(n[f'{pre}.tau_rise_end'])} "
                f"(tau_d {fmt(n[f'{pre}.tau_d_rise_end'])}) | {fmt(n[f'{pre}.tau_held'])} "
                f"(tau_d {fmt(n[f'{pre}.tau_d_held'])}) | {100 * held:+.3g} % |"
            )
    return [
        "## Zero static error in contact (`mpc.offset_free`)",
        "",
        "The paper's cost weighs R u^2, so at rest a constant reference is held only to "
        "k_tau / (1 + k_tau) of itself; in contact this is its observation that MNR applies less "
        "torque than required. `mpc.offset_free: true` (SPEC section 12) weighs R (u - tau_d)^2 about "
        "the steady state that holds the reference instead, so the static gain is 1 whatever the "
        "weights. The testbed's contact scenario as above, with and without it "
        "(`fjgen.studies.offset_study`):",
        "",
        f"| controller | RMS error [Nm] | tau at the end of the rise, t = {fmt(n['s8.rise_time'])} s [Nm] "
        f"| tau held before the release (last {fmt(1e3 * n['s8.hold_window'])} ms) [Nm] "
        "| held vs tau_d |",
        "|---|---|---|---|---|",
        *rows,
        "",
        "The RMS error covers the whole run, including the stretch where the reference exceeds "
        "what the motor can hold (every controller saturates there), so it moves less than the "
        "held torque does. The paper's examples (`examples/*.yaml`) keep the paper's formulation, "
        "so the reproduction above stays the paper's.",
        "",
    ]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.parse_args()
    config = load_config(ROOT / "examples" / "testbed.yaml")
    assert config.simulation is not None
    with tempfile.TemporaryDirectory(prefix="fjgen-offset-") as tmp:
        runs = run(config, Path(tmp))
    numbers = measure(runs, config.simulation.contact)
    print("\n".join(section(numbers, lambda v: f"{v:.4g}")))
    for k, v in sorted(numbers.items()):
        print(f"{k} = {v!r}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

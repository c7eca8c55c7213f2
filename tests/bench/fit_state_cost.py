"""Fit the Cortex-M4F cost model of the state-row active set (``cost._M4_STATE``) to QEMU counts.

Builds the testbed with three kinds of state bounds (80 Nm on all ten steps, on steps 1-3, a
300 Nm/s rate bound on all steps), replays random, near-bound and closed-loop ticks on the
emulated Cortex-M4F (``-icount``: exact instruction counts), takes the twin's trace of each
constrained tick, fits instructions per multiply-add and per occurrence of each piece of work by
non-negative least squares (the step outside the solver, ``cost._M4_STEP``, taken off first),
and scales the fit up so that no calibration tick exceeds it. Prints the table to paste into
``codegen/fjgen/solvers/cost.py``. Needs arm-none-eabi-gcc and qemu-system-arm.

    .venv/bin/python tests/bench/fit_state_cost.py [--workdir build/fit_state]
"""

from __future__ import annotations

import argparse
import copy
import math
import sys
from pathlib import Path

import numpy as np
import yaml
from scipy.optimize import nnls

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT / "codegen"))

import fjgen  # noqa: E402
from fjgen.sim import simulate  # noqa: E402
from fjgen.solvers import analysis, instances, twin  # noqa: E402
from fjgen.solvers import cost as m4  # noqa: E402
from fjgen.target import build_and_run_target  # noqa: E402

CASES = (
    ("tau_all", {"tau": [-80.0, 80.0], "steps": "all"}, "contact"),
    ("tau_3", {"tau": [-80.0, 80.0], "steps": [1, 2, 3]}, "contact"),
    ("rate_all", {"tau_dot": [-300.0, 300.0], "steps": "all"}, "step"),
)


def traces(t, joint, ticks: np.ndarray) -> list[list[tuple[str, int, int, int]] | None]:
    """The twin's trace of each tick that runs the solver (None on the fast path)."""
    dt = t.dtype
    lo, hi = twin.input_bounds(dt, joint.tau_m_min, joint.tau_m_max, ticks[:, 4])
    out: list[list[tuple[str, int, int, int]] | None] = []
    for i, row in enumerate(ticks):
        x = row[0:2].astype(dt)
        xd = row[2:4].astype(dt)
        unc = twin.affine(t.ux, t.ur, x, xd, t.natural)
        if np.all((unc >= lo[i]) & (unc <= hi[i])) and twin.state_rows_met(t, x, lo[i], hi[i], unc):
            out.append(None)
            continue
        g = twin.affine(t.gx, t.gr, x, xd, t.natural)
        trace: list[tuple[str, int, int, int]] = []
        twin.state_das(t, lo[i], hi[i], unc, x, g, trace)
        out.append(trace)
    return out


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--workdir", type=Path, default=ROOT / "build" / "fit_state")
    args = ap.parse_args()
    base = yaml.safe_load((ROOT / "examples" / "testbed.yaml").read_text())
    kinds = m4.STATE_PIECES
    feats: list[np.ndarray] = []
    counts: list[float] = []
    for name, bounds, scenario in CASES:
        data = copy.deepcopy(base)
        data["name"] = f"testbed_fit_{name}"
        data["mpc"]["constraints"] = bounds
        cfg = fjgen.load_config(data)
        des = fjgen.design(cfg)
        jd = des.joints[0]
        rec: list[np.ndarray] = []
        simulate(cfg, scenario, "mpc", record=rec)
        loop = np.stack(rec)[::5, :, 0]
        ticks = np.concatenate(
            [instances.random_inputs(des, 300, 11)[:, :, 0], analysis.state_inputs(jd.config), loop]
        )
        r = build_and_run_target(cfg, args.workdir / name, instances=ticks[:, :, None])
        assert r.passed and r.instances is not None and r.instances["max_dev"] == 0.0, r.output[-2000:]
        m, rows = jd.moves, jd.tables.sc_count
        for c, trace in zip(r.instances["counts"], traces(jd.tables, jd.config, ticks), strict=True):
            if trace is None:
                continue
            f = np.zeros(2 * len(kinds))
            for kind, nf, nb, k in trace:
                i = kinds.index(kind)
                f[2 * i] += m4.state_macs(kind, nf, nb, k, m, rows)
                f[2 * i + 1] += 1
            feats.append(f)
            counts.append(float(c) - m4._M4_STEP)
        print(f"{name}: {sum(t is not None for t in traces(jd.tables, jd.config, ticks))} constrained ticks")
    x = np.array(feats)
    y = np.array(counts)
    coef, _ = nnls(x, y)
    scale = float(np.max(y / (x @ coef)))
    coef = coef * scale
    fit = x @ coef
    print(f"{len(y)} ticks; scaled by {scale:.3f}; the fit then overestimates by at most "
          f"{100 * float(np.max(fit / y - 1)):.0f} %")
    print("_M4_STATE = {")
    for i, kind in enumerate(kinds):
        per_mac = math.ceil(coef[2 * i] * 100) / 100
        per_event = math.ceil(coef[2 * i + 1] * 100) / 100
        print(f'    "{kind}": ({per_mac:.2f}, {per_event:.2f}),')
    print("}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

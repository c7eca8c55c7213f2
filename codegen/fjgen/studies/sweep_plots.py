"""Figures of ``fjgen sweep`` (matplotlib, the ``plot`` extra): the Pareto front of torque error
against motor-torque noise coloured by Cortex-M4F cost, heat maps over two varied keys, and
stability over the plant-mismatch range."""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from .vary import Vary  # noqa: E402


def _ok(rows: Sequence[Mapping[str, Any]]) -> list[Mapping[str, Any]]:
    return [
        r
        for r in rows
        if r["status"] == "ok"
        and math.isfinite(r["torque_error_rms"])
        and math.isfinite(r["tau_m_noise_rms"])
    ]


def pareto_front(points: Sequence[tuple[float, float]]) -> list[tuple[float, float]]:
    """The points no other point beats in both coordinates (both minimised), by x."""
    front: list[tuple[float, float]] = []
    for x, y in sorted(points):
        if not front or y < front[-1][1]:
            front.append((x, y))
    return front


def cost_norm(costs: Sequence[float]) -> matplotlib.colors.Normalize | None:
    """The colour scale of the Pareto plot's costs: from the least to the largest; None when
    there is nothing to span (no cost, or every run costs the same: a colour bar would then
    invent a range around the one value)."""
    if not costs or min(costs) == max(costs):
        return None
    return matplotlib.colors.Normalize(min(costs), max(costs))


def pareto(rows: Sequence[Mapping[str, Any]], out: Path) -> str | None:
    ok = _ok(rows)
    if not ok:
        return None
    scenarios = list(dict.fromkeys(r["scenario"] for r in rows))
    fig, axs = plt.subplots(1, len(scenarios), figsize=(5.5 * len(scenarios), 4.2), squeeze=False)
    costs = [r["m4_instructions"] for r in ok if math.isfinite(r["m4_instructions"])]
    norm = cost_norm(costs)
    single = f"Cortex-M4F: {costs[0]:.6g} instructions, every run" if costs and norm is None else None
    sc = None
    for ax, scen in zip(axs[0], scenarios, strict=True):
        sub = [r for r in ok if r["scenario"] == scen]
        mpc = [r for r in sub if math.isfinite(r["m4_instructions"])]
        other = [r for r in sub if not math.isfinite(r["m4_instructions"])]
        if mpc and norm is not None:
            sc = ax.scatter(
                [r["tau_m_noise_rms"] for r in mpc],
                [r["torque_error_rms"] for r in mpc],
                c=[r["m4_instructions"] for r in mpc],
                cmap="viridis",
                norm=norm,
                s=22,
            )
        elif mpc:  # one cost for every run: no colour scale to span, the value in the legend
            ax.scatter(
                [r["tau_m_noise_rms"] for r in mpc],
                [r["torque_error_rms"] for r in mpc],
                color="C0",
                s=22,
                label=single,
            )
        if other:
            ax.scatter(
                [r["tau_m_noise_rms"] for r in other],
                [r["torque_error_rms"] for r in other],
                marker="x",
                color="0.5",
                s=22,
                label="FBL (no M4F cost)",
            )
        if other or (mpc and single):
            ax.legend(loc="best", fontsize=8)
        front = pareto_front([(r["tau_m_noise_rms"], r["torque_error_rms"]) for r in sub])
        if front:
            ax.step(*zip(*front, strict=True), where="post", color="C3", lw=1.2)
        ax.set_title(f"{scen}: Pareto front (red)")
        ax.set_xlabel("motor-torque noise, rms [Nm]")
        ax.set_ylabel("torque error, rms [Nm]")
        ax.grid(alpha=0.3)
    if sc is not None:
        fig.colorbar(sc, ax=axs[0].tolist(), label="Cortex-M4F instructions, costliest tick")
    name = "pareto.png"
    fig.savefig(out / name, dpi=110, bbox_inches="tight")
    plt.close(fig)
    return name


def _levels(rows: Sequence[Mapping[str, Any]], col: str) -> list[Any]:
    return list(dict.fromkeys(r[col] for r in rows))


def heatmaps(rows: Sequence[Mapping[str, Any]], a: Vary, b: Vary, out: Path) -> str:
    """RMS torque error over two varied keys per scenario and controller (the mean over the
    other keys' levels; blank where a run failed)."""
    groups = list(dict.fromkeys((r["scenario"], r["controller"]) for r in rows))
    xs, ys = _levels(rows, b.column), _levels(rows, a.column)
    ncol = min(3, len(groups))
    nrow = math.ceil(len(groups) / ncol)
    fig, axs = plt.subplots(nrow, ncol, figsize=(4.6 * ncol, 3.8 * nrow), squeeze=False)
    for ax in axs.flat[len(groups) :]:
        ax.axis("off")
    for ax, (scen, ctl) in zip(axs.flat, groups, strict=False):
        grid = [[math.nan] * len(xs) for _ in ys]
        for i, yv in enumerate(ys):
            for j, xv in enumerate(xs):
                vals = [
                    r["torque_error_rms"]
                    for r in rows
                    if r["scenario"] == scen
                    and r["controller"] == ctl
                    and r[a.column] == yv
                    and r[b.column] == xv
                    and r["status"] == "ok"
                ]
                if vals:
                    grid[i][j] = sum(vals) / len(vals)
        im = ax.imshow(grid, origin="lower", aspect="auto", cmap="magma_r")
        ax.set_xticks(
            range(len(xs)),
            [f"{v:.3g}" if isinstance(v, float) else str(v) for v in xs],
            rotation=45,
            fontsize=7,
        )
        ax.set_yticks(
            range(len(ys)), [f"{v:.3g}" if isinstance(v, float) else str(v) for v in ys], fontsize=7
        )
        ax.set_xlabel(b.column, fontsize=8)
        ax.set_ylabel(a.column, fontsize=8)
        ax.set_title(f"{scen}, {ctl}", fontsize=9)
        fig.colorbar(im, ax=ax, label="torque error rms [Nm]")
    fig.tight_layout()
    name = "heatmap.png"
    fig.savefig(out / name, dpi=110)
    plt.close(fig)
    return name


def stability(rows: Sequence[Mapping[str, Any]], ax_key: Vary, out: Path) -> str:
    """Share of stable runs and median RMS torque error over one plant-mismatch key, per
    scenario and controller."""
    levels = _levels(rows, ax_key.column)
    groups = list(dict.fromkeys((r["scenario"], r["controller"]) for r in rows))
    fig, (top, bot) = plt.subplots(2, 1, figsize=(6.5, 6), sharex=True)
    x = list(range(len(levels)))
    for scen, ctl in groups:
        share, med = [], []
        for lv in levels:
            sub = [
                r for r in rows if r["scenario"] == scen and r["controller"] == ctl and r[ax_key.column] == lv
            ]
            ran = [r for r in sub if r["status"] in ("ok", "unstable")]
            share.append(sum(r["status"] == "ok" for r in ran) / len(ran) if ran else math.nan)
            errs = sorted(r["torque_error_rms"] for r in ran if r["status"] == "ok")
            med.append(errs[len(errs) // 2] if errs else math.nan)
        top.plot(x, share, marker="o", label=f"{scen}, {ctl}")
        bot.plot(x, med, marker="o", label=f"{scen}, {ctl}")
    top.set_ylabel("stable share of runs")
    top.set_ylim(-0.05, 1.05)
    bot.set_ylabel("median torque error rms [Nm]")
    bot.set_xticks(x, [f"{v:.3g}" if isinstance(v, float) else str(v) for v in levels])
    bot.set_xlabel(ax_key.column)
    top.legend(fontsize=8)
    for a in (top, bot):
        a.grid(alpha=0.3)
    fig.tight_layout()
    name = f"stability_{_slug(ax_key.key)}.png"
    fig.savefig(out / name, dpi=110)
    plt.close(fig)
    return name


def _slug(key: str) -> str:
    return key.replace("*", "all").replace(".", "_")


def plot_all(
    rows: Sequence[Mapping[str, Any]], axes: Sequence[Vary], out: Path
) -> tuple[list[tuple[str, str]], list[str]]:
    """(file, caption) of every figure written, and notes on those that could not be drawn."""
    figs: list[tuple[str, str]] = []
    notes: list[str] = []
    name = pareto(rows, out)
    if name:
        figs.append((name, "RMS torque error against motor-torque noise, coloured by Cortex-M4F cost"))
    else:
        notes.append("no Pareto front: no run finished")
    if len(axes) >= 2:
        a, b = axes[0], axes[1]
        figs.append(
            (
                heatmaps(rows, a, b, out),
                f"RMS torque error over {a.key} and {b.key}"
                + (" (mean over the other keys)" if len(axes) > 2 else ""),
            )
        )
    else:
        notes.append("no heat map: it needs two varied keys")
    plant = [a for a in axes if a.is_plant]
    for a in plant:
        figs.append((stability(rows, a, out), f"Stability and RMS torque error over {a.key}"))
    if not plant:
        notes.append("no stability plot: no joints.*.plant.* key was varied")
    return figs, notes

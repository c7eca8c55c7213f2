"""Stage 7: the ``fjgen`` command line.

    fjgen [generate] --config joint.yaml [-o DIR] [--force] [--strict] [--measure-target]
    fjgen simulate --config joint.yaml [--scenario S] [--controller C] [--csv FILE] [--plot PNG]
    fjgen sweep --config joint.yaml --vary KEY=SPEC ... --out DIR (see fjgen/sweep.py)

Exit status 0 on success, 2 for a bad config or an output folder it will not touch (one line on
stderr, never a traceback), 1 for an unexpected internal error.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from pathlib import Path

from . import __version__
from .config import ConfigError, load_config
from .design import Design, design
from .emit import OutputError, generate_design
from .solvers.analysis import ACCURACY_TARGET

#: First-move accuracy the fixed budget should reach (the solver issue's targets) [Nm].
#: Condition number of H above which rounding the tables alone costs digits that matter.
CONDITION_LIMIT = {"float": 1e6, "double": 1e12}


#: The subcommands and what each does; ``generate`` is the default when none is given.
SUBCOMMANDS = {
    "generate": "write the C controller, its tests and reports for a config (the default)",
    "simulate": "run the generated controller (or FBL) in closed loop; see fjgen simulate --help",
    "sweep": "closed-loop runs over varied config keys, scenarios and controllers on Dask; "
    "see fjgen sweep --help",
}


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="fjgen",
        usage="fjgen [generate] --config FILE [options]\n       fjgen simulate --config FILE [options]"
        "\n       fjgen sweep --config FILE --vary KEY=SPEC --out DIR [options]",
        description="Generate a dependency-free C MPC joint-torque controller from a joint config.",
        epilog="subcommands:\n" + "\n".join(f"  {name:<10} {text}" for name, text in SUBCOMMANDS.items()),
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--version", action="version", version=f"fjgen {__version__}")
    p.add_argument("--config", required=True, metavar="FILE", help="joint configuration (YAML)")
    p.add_argument(
        "-o",
        "--output",
        metavar="DIR",
        help="output folder (default: generated/<name>); replaced atomically",
    )
    p.add_argument("--force", action="store_true", help="replace an output folder that holds other files")
    p.add_argument("--strict", action="store_true", help="treat design warnings as errors")
    p.add_argument(
        "--measure-target",
        action="store_true",
        help="also build for a Cortex-M4F, run on QEMU and add flash, stack and instructions per step "
        "to report.md/json (needs arm-none-eabi-gcc, newlib, qemu-system-arm)",
    )
    p.add_argument("-q", "--quiet", action="store_true", help="print only warnings and errors")
    return p


def design_warnings(des: Design) -> list[str]:
    """Consequences of a numerically poor design, one line each."""
    target = ACCURACY_TARGET[des.config.precision]
    out = []
    limit = CONDITION_LIMIT[des.config.precision]
    for i, jd in enumerate(des.joints):
        cond = jd.fgm.condition_number
        if cond > limit:
            out.append(
                f"joints[{i}] ({jd.config.name}): H has condition number {cond:.3g} (limit {limit:g} in "
                f"{des.config.precision}); rounding the tables alone may change the solution noticeably: "
                f"raise r or lower the horizon"
            )
        err = jd.accuracy.worst_first_move_error
        if err > target:
            out.append(
                f"joints[{i}] ({jd.config.name}): the {jd.solver.method} budget of {jd.tables.iterations} "
                "leaves a "
                f"worst-case first-move error of {err:.3g} Nm when a bound is active (target {target:g} Nm "
                f"in {des.config.precision}); the motor torque may then deviate from the MPC optimum"
                + (
                    "; raise solver.iterations, or drop it and let fjgen choose (solver.method: auto)"
                    if jd.solver.method == "fast_gradient"
                    else "; raise solver.iterations"
                )
            )
    return out


def _simulate_parser() -> argparse.ArgumentParser:
    from .sim import CONTROLLERS, SCENARIOS

    p = argparse.ArgumentParser(
        prog="fjgen simulate", description="Run the generated controller in closed loop."
    )
    p.add_argument("--config", required=True, metavar="FILE")
    p.add_argument("--scenario", choices=SCENARIOS, default="step")
    p.add_argument(
        "--controller",
        choices=CONTROLLERS,
        default="mpc",
        help="mpc (default): the controller fjgen generates for the config, each joint with its configured "
        "reference; mcr, mnr: the generated MPC with that reference for every joint; fbl, fbl-sat: "
        "feedback linearisation, nominal or saturated",
    )
    p.add_argument("--duration", type=float, metavar="S", help="seconds (default: simulation.duration)")
    p.add_argument(
        "--csv",
        metavar="FILE",
        help="write one row per control tick; # lines after the column names say what each column "
        "means and that tau_m lags u by one tick when simulation.delay_ticks is 1",
    )
    p.add_argument("--plot", metavar="PNG", help="write a figure of q, tau, tau_m and e")
    p.add_argument(
        "--workdir", metavar="DIR", help="where the controller is compiled (default: a temp folder)"
    )
    return p


def simulate_main(argv: list[str]) -> int:
    args = _simulate_parser().parse_args(argv)
    try:
        cfg = load_config(args.config)
        if args.duration is not None and not args.duration > 0:
            raise ConfigError("--duration", f"must be > 0, got {args.duration}")
    except ConfigError as exc:
        print(f"fjgen: error: {exc}", file=sys.stderr)
        return 2
    from .sim import simulate
    from .sim.closed_loop import print_progress
    from .sim.metrics import metrics

    long_run = (args.duration or (cfg.simulation.duration if cfg.simulation else 1.0)) >= 1.0
    tr = simulate(
        cfg,
        args.scenario,
        args.controller,
        args.duration,
        args.workdir,
        progress=print_progress if long_run and sys.stderr.isatty() else None,
    )
    if args.csv:
        tr.to_csv(args.csv)
    if args.plot:
        from .sim.plots import overview

        try:
            overview(tr, args.plot)
        except RuntimeError as exc:
            print(f"fjgen: error: {exc}", file=sys.stderr)
            return 2
    for key, value in metrics(tr).items():
        print(f"{key}: {value:.6g}" if isinstance(value, float) else f"{key}: {value}")
    return 0


def sweep_main(argv: list[str]) -> int:
    from . import sweep

    p = argparse.ArgumentParser(
        prog="fjgen sweep",
        description="Run every combination of varied config keys, scenarios and controllers in closed "
        "loop with the generated C, on Dask; a table (Parquet, CSV), plots and DIR/index.html.",
        epilog=sweep.VARY_HELP,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    sweep.add_arguments(p)
    return sweep.main(p.parse_args(argv))


def main(argv: Sequence[str] | None = None) -> int:
    args_list = list(sys.argv[1:] if argv is None else argv)
    if args_list[:1] == ["simulate"]:
        return simulate_main(args_list[1:])
    if args_list[:1] == ["sweep"]:
        return sweep_main(args_list[1:])
    if args_list[:1] == ["generate"]:
        args_list = args_list[1:]
    parser = _parser()
    args = parser.parse_args(args_list)
    try:
        cfg = load_config(args.config)
        des = design(cfg)
        warnings = design_warnings(des)
        for w in warnings:
            print(f"fjgen: {'error' if args.strict else 'warning'}: {w}", file=sys.stderr)
        if warnings and args.strict:
            return 2
        outdir = Path(args.output) if args.output else Path("generated") / cfg.name
        paths = generate_design(des, outdir, force=args.force)
    except ConfigError as exc:
        print(f"fjgen: error: {exc}", file=sys.stderr)
        return 2
    except OutputError as exc:
        print(f"fjgen: error: {exc}", file=sys.stderr)
        return 2
    if args.measure_target:
        import tempfile

        from . import target

        missing = target.missing_tools()
        if missing:
            print(
                f"fjgen: error: --measure-target needs {', '.join(missing)}; install: {target.INSTALL_HINT}",
                file=sys.stderr,
            )
            return 2
        with tempfile.TemporaryDirectory(prefix="fjgen-target-") as tmp:
            try:
                r = target.add_to_report(cfg, outdir, Path(tmp))
            except RuntimeError as exc:
                print(f"fjgen: error: {str(exc).splitlines()[0]}", file=sys.stderr)
                return 1
        if not args.quiet:
            print(
                f"fjgen: Cortex-M4F: {r.instr_max} instructions per step at most, flash {r.flash} B, "
                f"stack {r.stack} B (added to report.md)"
            )
    if not args.quiet:
        print(f"fjgen: wrote {len(paths)} files for '{cfg.name}' to {outdir}")
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())

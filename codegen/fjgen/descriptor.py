"""The joint descriptor ``fj_joint_f32`` / ``fj_joint_f64``, defined once.

:data:`FIELDS` lists the members of the C struct in order, each with its C type, its comment and
where the generated source takes its value from (the joint's :class:`~fjgen.solvers.tables.
SolverTables`, its design or config, or the name of one of its constant tables). From it come:

- the C struct, ``runtime_c/fj_descriptor.inc`` (:func:`c_struct`), written by
  ``python -m fjgen.descriptor --out runtime_c/fj_descriptor.inc`` and committed (a test fails when
  the file differs from what this module writes);
- the designated initialiser of each joint that ``source.c.j2`` places (:func:`initialiser`);
- the size of the struct on a 32-bit target, for report.json (:func:`ilp32_bytes`).
"""

from __future__ import annotations

import argparse
import textwrap
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from .config import Config
    from .design import JointDesign

#: C type of each field kind, in one precision of the runtime (FJ_REAL float or double).
C_TYPES = {
    "int": "int",
    "real": "FJ_REAL",
    "table": "const FJ_REAL *",
    "words": "const uint32_t *",
    "bytes": "const uint8_t *",
}

@dataclass(frozen=True)
class Source:
    """What the value of a field is taken from, for one joint of one generated controller."""

    jd: JointDesign
    config: Config
    #: name of each constant table of the joint in the generated source (gx, hinv, xp_nodes, ...)
    refs: Mapping[str, str]
    #: an exact C literal of a real in the controller's precision (``emit.c_real``)
    real: Callable[[Any], str]
    #: the joint's solver kind (:func:`fjgen.solvers.kinds.kind_of_tables`): its FJ_METHOD_* macro
    #: and whether it warm-starts
    kind: Any

    def table(self, key: str, absent: str | None = None) -> str:
        """The name of table ``key``; else that of ``absent`` (a table the C code never reads
        for this joint, so any valid pointer does), or NULL."""
        if key in self.refs:
            return self.refs[key]
        return self.refs[absent] if absent is not None else "NULL"


@dataclass(frozen=True)
class Field:
    """One member of the descriptor."""

    name: str
    kind: str  #: a key of :data:`C_TYPES`
    doc: str
    value: Callable[[Source], Any]  #: the C initialiser of the member for one joint

    @property
    def ctype(self) -> str:
        return C_TYPES[self.kind]


def _flag(v: Any) -> int:
    return 1 if v else 0


#: The members of fj_joint, in order.
FIELDS: tuple[Field, ...] = (
    Field("n_moves", "int", "M, number of free moves (1..FJ_MAX_MOVES)", lambda s: s.jd.moves),
    Field(
        "iterations",
        "int",
        "fixed budget: fast gradient iterations, or active-set changes",
        lambda s: s.jd.tables.iterations,
    ),
    Field(
        "natural_reference",
        "int",
        "1: MNR (gradient from x - x_d), 0: MCR",
        lambda s: _flag(s.jd.tables.natural),
    ),
    Field(
        "uses_tau_d_dot",
        "int",
        "0 when tau_d' has no influence (MCR with Q_tau_dot = 0)",
        lambda s: _flag(s.jd.uses_tau_d_dot),
    ),
    Field(
        "warm_start",
        "int",
        "1: start from the shifted previous solution, 0: from zero",
        lambda s: _flag(s.config.solver.warm_start and s.kind.warm_starts),
    ),
    Field("tau_m_min", "real", "motor torque limits [Nm]", lambda s: s.real(s.jd.config.tau_m_min)),
    Field("tau_m_max", "real", "", lambda s: s.real(s.jd.config.tau_m_max)),
    Field("beta", "real", "momentum", lambda s: s.real(s.jd.tables.beta)),
    Field("gx", "table", "M x 2", lambda s: s.table("gx", "ux")),
    Field("gr", "table", "M x 2 (unused for MNR)", lambda s: s.table("gr", "ux")),
    Field("ux", "table", "M x 2", lambda s: s.table("ux")),
    Field("ur", "table", "M x 2 (unused for MNR)", lambda s: s.table("ur", "ux")),
    Field("hs", "table", "M x M: I - 2H/L (fast gradient) or 2H (active set)", lambda s: s.table("hs", "ux")),
    Field("shift", "table", "M x M", lambda s: s.table("shift", "ux")),
    Field(
        "dob_gain",
        "real",
        "disturbance observer gain L = 2 pi bandwidth [1/s]; 0: no observer",
        lambda s: s.real(s.jd.observer_gain),
    ),
    Field("dt", "real", "control period [s]", lambda s: s.real(s.config.control_period)),
    Field(
        "motor_inertia",
        "real",
        "B [kg m^2], for the observer's momentum",
        lambda s: s.real(s.jd.config.motor_inertia),
    ),
    Field(
        "method",
        "int",
        "FJ_METHOD_FAST_GRADIENT, FJ_METHOD_ACTIVE_SET or FJ_METHOD_EXPLICIT",
        lambda s: s.kind.method_macro,
    ),
    Field("hinv", "table", "M x M, (2H)^-1 (active set and explicit law)", lambda s: s.table("hinv")),
    Field(
        "tol",
        "real",
        "active set: bound violation treated as zero [Nm]",
        lambda s: s.real(s.jd.tables.tol if s.jd.tables.tol is not None else 0.0),
    ),
    Field(
        "selection",
        "int",
        "active set: bound to add, 0 largest violation, 1 largest dual gain",
        lambda s: s.jd.tables.selection,
    ),
    Field(
        "hinv1",
        "table",
        "active set: M blocks of M x M, (2H)^-1 with move k at its bound; or NULL",
        lambda s: s.table("hinv1"),
    ),
    Field(
        "refine",
        "int",
        "active set: 1 to refine the free moves once from the gradient",
        lambda s: _flag(s.jd.tables.refine),
    ),
    Field(
        "xp_dim",
        "int",
        "explicit law: length d of theta (3 MNR, 4 or 5 MCR or state rows); 0: none",
        lambda s: s.jd.tables.xp_dim,
    ),
    Field(
        "xp_root",
        "int",
        "explicit law: code of the first node (a code >= xp_node_count is a leaf)",
        lambda s: s.jd.tables.xp_root,
    ),
    Field("xp_depth", "int", "explicit law: most comparisons on any path", lambda s: s.jd.tables.xp_depth),
    Field(
        "xp_free_law",
        "int",
        "explicit law: the law of the unconstrained region, -1: none",
        lambda s: s.jd.tables.xp_free_law,
    ),
    Field(
        "xp_relaxed_law",
        "int",
        "explicit law: laws from this one on are the relaxation's (state rows)",
        lambda s: s.jd.tables.xp_relaxed_law,
    ),
    Field(
        "xp_node_count",
        "int",
        "explicit law: nodes; code c >= xp_node_count is the leaf of law c - xp_node_count",
        lambda s: s.jd.tables.xp_node_count,
    ),
    Field(
        "xp_node_words",
        "int",
        "explicit law: 32-bit words per node, 1, or 2 (one 64-bit word, high word first)",
        lambda s: s.jd.tables.xp_node_words,
    ),
    Field(
        "xp_zero_planes",
        "int",
        "explicit law: planes [0, xp_zero_planes) compare with 0, the others with 1",
        lambda s: s.jd.tables.xp_zero_planes,
    ),
    Field(
        "xp_child_bits",
        "int",
        "explicit law: width b of a child code in a node word",
        lambda s: s.jd.tables.xp_child_bits,
    ),
    Field(
        "xp_grad_bytes",
        "int",
        "explicit law: bytes of one gradient index in xp_law_grad (1, or 2 past 256 gradients)",
        lambda s: s.jd.tables.xp_grad_bytes,
    ),
    Field(
        "xp_planes",
        "table",
        "explicit law: planes x d, plane k: p . theta <= 0 or 1 (see xp_zero_planes)",
        lambda s: s.table("xp_planes"),
    ),
    Field(
        "xp_nodes",
        "words",
        "explicit law: one word per node (xp_node_words): plane << 2b | code if true << b | code if false",
        lambda s: s.table("xp_nodes"),
    ),
    Field(
        "xp_grads",
        "table",
        "explicit law: the distinct law gradients, d reals each",
        lambda s: s.table("xp_grads"),
    ),
    Field(
        "xp_offsets",
        "table",
        "explicit law: one real per law, its offset: v_0 = xp_grads[g] . theta + xp_offsets[law]",
        lambda s: s.table("xp_offsets"),
    ),
    Field(
        "xp_law_grad",
        "bytes",
        "explicit law: per law the index g of its gradient, xp_grad_bytes bytes, low byte first",
        lambda s: s.table("xp_law_grad"),
    ),
    Field(
        "xp_half",
        "table",
        "explicit law, symmetric limits: d reals; theta with half . theta > 0 is mirrored to -theta "
        "and v_0 negated (the tree covers one half); or NULL",
        lambda s: s.table("xp_half"),
    ),
    Field(
        "sc_count",
        "int",
        "state rows (bounded predictions, SPEC section 11); 0: none (active set and explicit law)",
        lambda s: s.jd.tables.sc_count,
    ),
    Field(
        "sc_weight",
        "real",
        "state rows: weight w of the shared slack sigma in the relaxation",
        lambda s: s.real(s.jd.tables.sc_weight),
    ),
    Field(
        "sc_rho2",
        "real",
        "state rows: 2 rho, the Hessian entry of sigma",
        lambda s: s.real(s.jd.tables.sc_rho2),
    ),
    Field("sc_inv_rho2", "real", "state rows: 1 / (2 rho)", lambda s: s.real(s.jd.tables.sc_inv_rho2)),
    Field(
        "sc_rtol",
        "real",
        "state rows: H n . n below sc_rtol times n' A^-1 n counts as zero",
        lambda s: s.real(s.jd.tables.sc_rtol),
    ),
    Field(
        "sc_rows",
        "table",
        "state rows: sc_count x M, the prediction's move coefficients, unit norm",
        lambda s: s.table("sc_rows"),
    ),
    Field(
        "sc_data",
        "table",
        "state rows: sc_count x FJ_SC_DATA: fx (2), lo, hi, scale, n'A^-1 n (phases 1, 2)",
        lambda s: s.table("sc_data"),
    ),
    Field(
        "fallback_hold",
        "int",
        "fallback policy (fj_mpc_fallback): bad ticks that keep the last valid tau_m; 0: zero at once",
        lambda s: s.jd.config.safety.hold_ticks,
    ),
    Field(
        "fallback_ramp",
        "int",
        "fallback policy: bad ticks of the linear ramp to zero after the hold",
        lambda s: s.jd.config.safety.ramp_ticks,
    ),
    Field(
        "offset_free",
        "int",
        "1: offset-free QP (SPEC section 12): the moves are u - tau_d, the bounds' shift a - tau_d, "
        "gr/ur hold the maps in those coordinates; 0: the paper's",
        lambda s: _flag(s.jd.tables.offset_free),
    ),
    Field(
        "sc_td",
        "table",
        "state rows of an offset-free joint: sc_count reals, the tau_d coefficient of each "
        "normalised prediction; NULL otherwise",
        lambda s: s.table("sc_td"),
    ),
)


def initialiser(source: Source) -> list[tuple[str, str]]:
    """The designated initialiser of one joint's descriptor: (member, C value) in member order."""
    return [(f.name, str(f.value(source))) for f in FIELDS]


def layout(real_bytes: int, pointer_bytes: int = 4) -> tuple[list[tuple[str, int, int]], int]:
    """((member, offset, size) in order, sizeof) of the struct on a target with 4-byte int, each
    member aligned to its size and the struct to its largest member: ILP32 (AAPCS) by default,
    LP64 with ``pointer_bytes`` 8."""
    size = {"int": 4, "real": real_bytes, **dict.fromkeys(("table", "words", "bytes"), pointer_bytes)}
    out = []
    offset = 0
    for f in FIELDS:
        n = size[f.kind]
        offset = -(-offset // n) * n
        out.append((f.name, offset, n))
        offset += n
    align = max(size[f.kind] for f in FIELDS)
    return out, -(-offset // align) * align


def ilp32_bytes(real_bytes: int) -> int:
    """sizeof(fj_joint) on a 32-bit target (200 bytes for float, 248 for double)."""
    return layout(real_bytes)[1]


HEADER = """\
/* fj_descriptor.inc: the joint descriptor of one precision of the fjgen runtime. Written by
 * `python -m fjgen.descriptor --out runtime_c/fj_descriptor.inc` from codegen/fjgen/descriptor.py,
 * the one definition of the descriptor (the generated initialisers and the sizes in report.json
 * come from it too): do not edit, change that module and rewrite (tests/test_descriptor.py
 * compares). Included by fj_mpc_decl.inc with FJ_REAL and FJ_NAME(name) defined. No include guard. */

/** Constant description of one joint's controller; all tables are row-major. */
typedef struct {
"""


def c_struct() -> str:
    """The text of runtime_c/fj_descriptor.inc: the C struct of :data:`FIELDS`."""
    lines = [HEADER]
    for f in FIELDS:
        decl = f"    {f.ctype}{'' if f.ctype.endswith('*') else ' '}{f.name};"
        if not f.doc:
            lines.append(decl + "\n")
            continue
        pad = max(len(decl) + 1, 28)
        width = 110 - pad - len("/**< ") - len(" */")
        parts = textwrap.wrap(f.doc, width)
        text = f"{decl:<{pad}}/**< " + f"\n{' ' * (pad + 5)}".join(parts) + " */"
        lines.append(text + "\n")
    lines.append("} FJ_NAME(fj_joint);\n")
    return "".join(lines)


def main(argv: list[str] | None = None) -> int:
    """``python -m fjgen.descriptor --out FILE``: write the C struct (to stdout without --out)."""
    parser = argparse.ArgumentParser(prog="python -m fjgen.descriptor", description=main.__doc__)
    parser.add_argument("--out", type=Path, help="file to write, e.g. runtime_c/fj_descriptor.inc")
    args = parser.parse_args(argv)
    text = c_struct()
    if args.out is None:
        print(text, end="")
    else:
        args.out.write_text(text, encoding="utf-8")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

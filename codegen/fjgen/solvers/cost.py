"""The Cortex-M4F cost model of each solver kind (instructions, calibrated on QEMU -icount counts
of the generated code) and the multiply-adds of a tick."""

from __future__ import annotations

import math

from ..cpus import CPUS

#: The model's margin [%]: a bound that rests on the model (the active set's bound at its budget,
#: the fast gradient method's tick, the explicit law's certified worst case) is the model's
#: estimate times (1 + MODEL_MARGIN_PERCENT / 100), rounded up (:func:`certified`).
#: tests/test_firmware.py (test_cost_model_against_qemu) replays the costliest instances the
#: analysis finds for every float example on QEMU with -icount and fails if a measured count
#: exceeds an estimate times this factor. Measured (arm-none-eabi-gcc 12 -O2): counts up to 1.44 %
#: above the estimate (paper_sim in float, active set); the explicit law's estimate includes the
#: observer's update (:data:`_M4_OBSERVER`), the iterative kinds' do not (arm7 active set: 1.09 %
#: above). The model covers single-precision arithmetic on the FPU; a double config
#: runs in software floating point on the M4F and is outside it.
MODEL_MARGIN_PERCENT = 5


def certified(estimate: int) -> int:
    """A bound on the measured Cortex-M4F instructions from a model ``estimate``: the estimate
    with the margin :data:`MODEL_MARGIN_PERCENT` the QEMU test proves, rounded up."""
    return -(-estimate * (100 + MODEL_MARGIN_PERCENT) // 100)


def scale_hundredths(cpu: str, precision: str) -> int | None:
    """The cpu's measured ``model_scale[precision]`` (:data:`fjgen.cpus.CPUS`, two decimals) in
    hundredths; None where the cpu has no model for the precision (double in software floating
    point: the Cortex-M4F and the Cortex-M33).

    Raises
    ------
    ValueError
        For a cpu the table does not know.
    """
    if cpu not in CPUS:
        raise ValueError(f"cpu {cpu!r} unknown; allowed: {', '.join(CPUS)}")
    scale = CPUS[cpu].model_scale.get(precision)
    return None if scale is None else round(scale * 100)


def on_cpu(m4_instructions: int, cpu: str, precision: str, margin: bool = False) -> int | None:
    """Cortex-M4F single-precision instructions carried to ``cpu`` in ``precision``:
    ceil(n x s), with s the cpu's :func:`scale_hundredths` over 100, for a bound that already
    holds its margin (a certified M4F bound: the real-time verdict of :mod:`fjgen.timing`); with
    ``margin`` the model's margin is applied too, ceil(n x s x (1 + MODEL_MARGIN_PERCENT / 100)),
    the bound on a model estimate n that tests/test_firmware.py proves by replaying the costliest
    analysed ticks on the cpu's QEMU board. None where the cpu has no model for the precision,
    so nothing is certified there. Exact integer arithmetic."""
    hundredths = scale_hundredths(cpu, precision)
    if hundredths is None:
        return None
    if margin:
        return -(-m4_instructions * hundredths * (100 + MODEL_MARGIN_PERCENT) // 10000)
    return -(-m4_instructions * hundredths // 100)


def multiply_adds(
    moves: int,
    iterations: int,
    natural: bool,
    warm_start: bool,
    method: str = "fast_gradient",
    xp_depth: int = 0,
    xp_dim: int = 0,
    state_rows: int = 0,
) -> dict[str, int]:
    """Multiply-adds of one joint's tick in the C runtime, by path (counts of the loops; for the
    active set an upper bound per change, with every move active).

    ``fast``: the tick when the unconstrained optimum is inside the bounds; ``worst``: a tick with
    an active bound that uses the whole budget.
    """
    affine = (2 if natural else 4) * moves
    if method == "explicit":  # the walk: a dot product per node; the leaf's law
        return {"fast": xp_dim, "per_iteration": xp_dim, "worst": (xp_depth + 1) * xp_dim}
    if method == "active_set" and state_rows:
        # fj_state_das: the fast path also checks the rows; a change at its dearest (scans of the
        # box and of every row, a row's direction with all variables free, a bordering), n = M + 1
        n = moves + 1
        k = min(state_rows, n - 1)
        fast = affine + state_rows * (moves + 2)
        per_iteration = (
            state_macs("bscan", n, 0, k, moves, state_rows)
            + state_macs("rscan", n, state_rows, k, moves, state_rows)
            + state_macs("dir_row", n, 0, k, moves, state_rows)
            + state_macs("drop_bound", n, 0, k, moves, state_rows)
        )
        fixed = state_macs("pre", moves, 0, 0, moves, state_rows) + 2 * state_macs(
            "init", n, 0, 0, moves, state_rows
        )
        refine = state_macs("refine", n, 0, k, moves, state_rows)
        return {
            "fast": fast,
            "per_iteration": per_iteration,
            "worst": 2 * fast + fixed + refine + iterations * per_iteration,
        }
    if method == "active_set":
        # a change: multiplier rates |A||F|, the step |F|, then a downdate (|F|-1)^2 or a
        # bordering 2|F|^2 + |F|; at most 2 m^2 + 2 m. Then the gradient and one refinement, 2 m^2.
        per_iteration = 2 * moves * moves + 2 * moves
        fast = affine
        worst = 2 * fast + 2 * moves * moves + iterations * per_iteration
        return {"fast": fast, "per_iteration": per_iteration, "worst": worst}
    shift = moves * moves if warm_start else 0
    per_iteration = moves * moves + moves
    fast = shift + affine
    return {"fast": fast, "per_iteration": per_iteration, "worst": fast + affine + iterations * per_iteration}


# Cortex-M4F instruction estimates of the runtime's pieces (arm-none-eabi-gcc -O2, calibrated on
# QEMU -icount counts of the generated code; BENCHMARKS.md compares them with measurements).
_M4_STEP = 1250  # a constrained tick outside the solver: checks, both affine maps, clamp
_M4_FGM_ITER = (9, 14)  # per multiply-add, per move
_M4_DAS = {"select": 19, "row": 19, "elem": 11, "change": 125, "vector": 8}


def das_change_cost(kind: str, nf: int, na: int, selection: int) -> int:
    """Estimated Cortex-M4F instructions of one active-set change with ``nf`` free and ``na``
    active moves before it (the loops of ``fj_box_das``)."""
    c = _M4_DAS
    cost = c["change"] + c["vector"] * (nf + na) + na * (c["row"] + c["elem"] * nf)
    if kind == "add":
        cost += (c["select"] + (4 if selection else 0)) * nf
        cost += (nf - 1) * c["row"] + c["elem"] * (nf * (nf - 1)) // 2
    else:
        cost += nf * c["row"] + c["elem"] * (nf * nf + (nf * (nf + 1)) // 2)
    return cost


def das_tick_cost(
    trace: list[tuple[str, int, int]],
    moves: int,
    selection: int,
    first_table: bool = False,
    refine: bool = True,
) -> int:
    """Estimated instructions of a constrained tick whose changes are ``trace``, with the final
    refinement on the remaining free set (``refine``); ``first_table``: the first change reads
    its inverse from the table instead of downdating."""
    nf = trace[-1][1] - (1 if trace[-1][0] == "add" else -1) if trace else moves
    cost = _M4_STEP + sum(das_change_cost(k, f, a, selection) for k, f, a in trace)
    if refine:
        cost += nf * (_M4_DAS["row"] + _M4_DAS["elem"] * moves) + nf * (_M4_DAS["row"] + _M4_DAS["elem"] * nf)
    if first_table and trace and trace[0][0] == "add":
        f0 = trace[0][1]
        cost -= (f0 - 1) * _M4_DAS["row"] + _M4_DAS["elem"] * (f0 * (f0 - 1)) // 2
    return cost


def das_bound(moves: int, budget: int, selection: int) -> int:
    """Instructions a constrained tick cannot exceed at ``budget`` changes (each change at its
    most expensive split of the moves into free and active)."""
    worst = max(
        das_change_cost(kind, nf, moves - nf, selection)
        for kind in ("add", "drop")
        for nf in range(1, moves + 1)
    )
    refine = moves * (2 * _M4_DAS["row"] + 2 * _M4_DAS["elem"] * moves)
    return _M4_STEP + budget * worst + refine


def fgm_tick_cost(moves: int, iterations: int) -> int:
    """Estimated instructions of a constrained fast-gradient tick."""
    return _M4_STEP + iterations * (_M4_FGM_ITER[0] * moves * moves + _M4_FGM_ITER[1] * moves)


# The explicit law's step of one joint (fj_xp_eval inside fj_mpc_step_explicit): a fixed part
# (input checks, theta, the mirror test, the law and the clamp) and a part per node of the walk,
# each linear in the parameter length d. A node is 18 + 6 d instructions in the code
# arm-none-eabi-gcc 12 -O2 emits (read off its disassembly: the word's load and shifts, the first
# product, 6 per further product, the threshold select, compare and child select; both children
# cost the same, the selects are IT blocks); the mirror test is counted as one more node. The
# fixed part was set from the QEMU -icount count of testbed_explicit's deepest leaf (d = 3, depth
# 12: 703 instructions with the mirror, 235 + 13 x 36) plus 8, and raised by the 13 instructions
# the law's gradient index (its byte load, the width test) and the test of the node format add:
# the deepest leaf counts 738 before and 751 after, against the estimate 711 then and 724 now
# (3.7 % above, within MODEL_MARGIN_PERCENT); tests/test_explicit_c.py replays the deepest leaf
# and random instances on QEMU and fails if a count exceeds the certificate.
_M4_XP = {"base": 238, "base_dim": 6, "node": 18, "node_dim": 6}
#: More per node of the two-word format (a tree whose plane and codes do not fit 32 bits): the
#: second word's load and the 64-bit shifts. testbed_explicit forced into that format counts 900
#: on its deepest leaf, 149 more over its 12 nodes; 13 per node (the mirror counted as a node)
#: gives the estimate 893.
_M4_XP_WIDE_NODE = 13


#: The disturbance observer's update and the step's per-joint loop with it, per joint: arm7
#: (seven explicit joints with the observer) measured 5,760 on QEMU at its costliest row against
#: 5,469 without this term, 42 per joint; 48 is taken.
_M4_OBSERVER = 48


def explicit_tick_cost(depth: int, dim: int, observer: bool = False, node_words: int = 1) -> int:
    """Cortex-M4F instructions of one joint's explicit step whose walk visits ``depth`` nodes
    (``observer``: the joint's step also updates the disturbance observer; ``node_words`` 2: the
    tree's nodes are 64-bit words, :data:`_M4_XP_WIDE_NODE` more per node)."""
    c = _M4_XP
    fixed = c["base"] + c["base_dim"] * dim + (_M4_OBSERVER if observer else 0)
    node = c["node"] + c["node_dim"] * dim + (_M4_XP_WIDE_NODE if node_words == 2 else 0)
    return fixed + depth * node


def explicit_table_bytes(
    planes: int,
    nodes: int,
    laws: int,
    gradients: int,
    dim: int,
    real_bytes: int,
    index_bytes: int = 1,
    node_words: int = 1,
) -> int:
    """Flash of the explicit law's tables: planes and distinct law gradients of d reals each, per
    law one real (its offset) and ``index_bytes`` (the index of its gradient), nodes of
    ``node_words`` 32-bit words."""
    return ((planes + gradients) * dim + laws) * real_bytes + laws * index_bytes + nodes * 4 * node_words


#: The pieces of work of the state-row active set (``fj_state_das``) its twin's trace names.
STATE_PIECES = (
    "pre", "init", "bscan", "rscan", "dir_bound", "dir_row",
    "add_bound", "add_row", "drop_bound", "drop_row", "refine",
)

#: The state-row active set (``fj_state_das``): Cortex-M4F instructions per multiply-add of each
#: piece of work and per occurrence (:func:`state_macs`), fitted (non-negative least squares) to
#: QEMU -icount counts of 4,101 constrained testbed ticks (80 Nm on all ten steps and on steps
#: 1-3, a 300 Nm/s rate bound on all steps; random, near-bound and closed-loop ticks), the step
#: outside the solver (:data:`_M4_STEP`) taken off first, then scaled by 1.301 so that no
#: calibration tick exceeds it (the fit then overestimates by at most 43 %).
#: tests/bench/fit_state_cost.py reruns the fit and prints this table.
_M4_STATE = {
    "pre": (8.69, 0.00),
    "init": (4.21, 0.00),
    "bscan": (0.00, 0.00),
    "rscan": (10.95, 0.00),
    "dir_bound": (23.22, 42.52),
    "dir_row": (8.93, 1636.03),
    "add_bound": (5.83, 620.33),
    "add_row": (24.31, 0.00),
    "drop_bound": (9.53, 784.51),
    "drop_row": (7.18, 33.76),
    "refine": (0.00, 2770.40),
}


def state_macs(kind: str, nf: int, nb: int, k: int, moves: int, rows: int) -> int:
    """Multiply-adds (and comparable loop steps) of one piece of ``fj_state_das``'s work with
    ``nf`` free variables, ``nb`` active bounds and ``k`` active rows (for ``rscan`` ``nb`` is the
    rows evaluated, for ``init`` ``nf`` the variables), ``moves`` M, ``rows`` the state rows."""
    m = moves
    # the step of a direction: z = q - W rr with delta, the bounds' rates, the updates
    step = nf * (k + 1) + nb * (nf + k + 1) + nf + nb + k
    return {
        "pre": 2 * m * rows,
        "init": (nf * (nf + 1)) // 2 + nf + 2 * m + 1 + 2 * rows,
        "bscan": nf,
        "rscan": nb * (m + 2),
        "dir_bound": nf + 2 * k + k * k + step,
        "dir_row": nf + nf * nf + k * nf + k * k + step,
        "add_bound": 2 * nf + (nf * (nf + 1)) // 2 + nf * k + k * k,
        "add_row": nf + k * k + 2 * k,
        "drop_bound": 2 * nf + nf * nf + 2 * k * nf + (nf * (nf + 1)) // 2 + k + 2 * k * k,
        "drop_row": nf + 2 * k * k,
        "refine": nf * m + 2 * k * nf + k * (m + 2) + nf * nf + k * k,
    }[kind]


def _state_piece(kind: str, nf: int, nb: int, k: int, moves: int, rows: int) -> float:
    per_mac, per_event = _M4_STATE[kind]
    return per_mac * state_macs(kind, nf, nb, k, moves, rows) + per_event


def state_tick_cost(trace: list[tuple[str, int, int, int]], moves: int, rows: int) -> int:
    """Estimated Cortex-M4F instructions of a tick that runs the state-row active set, from the
    twin's trace (:func:`fjgen.solvers.twin.state_das`), the step outside the solver included."""
    total = float(_M4_STEP)
    for kind, nf, nb, k in trace:
        total += _state_piece(kind, nf, nb, k, moves, rows)
    return math.ceil(total)


def state_bound(moves: int, rows: int, budget: int) -> int:
    """Instructions no tick of the state-row active set exceeds at ``budget`` changes (model):
    the step outside the solver, the check, both phases' set-up, and every change at its
    costliest split of the n = M + 1 variables into free ones, bounds and rows (a scan of the
    box and of every row, a direction with the Schur factor, the dearest update), then a last
    scan and the refinement."""
    n = moves + 1

    def piece(kind: str, nf: int, nb: int, k: int) -> float:
        return _state_piece(kind, nf, nb, k, moves, rows)

    change = 0.0
    last = 0.0
    for nf in range(n + 1):
        for k in range(min(nf, rows) + 1):
            nb = n - nf
            scan = piece("bscan", nf, nb, k) + piece("rscan", nf, rows, k)
            direction = max(piece("dir_bound", nf, nb, k), piece("dir_row", nf, nb, k))
            update = max(piece(u, nf, nb, k) for u in ("add_bound", "add_row", "drop_bound", "drop_row"))
            change = max(change, scan + direction + update)
            last = max(last, scan + piece("refine", nf, nb, k))
    fixed = _M4_STEP + piece("pre", moves, 0, rows) + 2 * piece("init", n, 0, 0)
    return math.ceil(fixed + budget * change + last)

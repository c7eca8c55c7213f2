/**
 * @file fj_mpc.h
 * @brief fjgen runtime: box-constrained MPC step for one elastic joint.
 *
 * Hand-written, generic over the problem size: the generated code supplies the constant tables
 * of each joint in an fj_joint_f32 / fj_joint_f64 descriptor and the caller-owned buffers.
 * The runtime never allocates, keeps no state of its own and uses no libm.
 *
 * Numbers computed offline by fjgen (see report.md next to the generated code):
 *   gx, gr  gradient maps:                 G/L = gx x + gr x_d   (MNR: gx (x - x_d))
 *           (fast gradient: scaled by 1/L; active set: G itself)
 *   ux, ur  unconstrained move maps:       U*  = ux x + ur x_d   (MNR: ux (x - x_d))
 *   hs      fast gradient: iteration matrix I - 2H/L, beta the momentum, shift the warm-start
 *           map; active set: the QP Hessian 2H, with hinv = (2H)^-1.
 *   xp_*    explicit law: a binary search tree over hyperplanes of theta (each node one dot
 *           product and a compare), each leaf an affine first-move law v_0 = k . theta + k_0,
 *           the step clamps v_0 to the motor limits (SPEC section 10).
 *
 * Floating-point contract: IEEE single or double arithmetic, each product and sum rounded on its
 * own (no fused multiply-add), in the order of the numpy twin; the results are then bit for bit
 * those fjgen computed (report.md, the self-test vectors). What each build mode gets:
 *  - -O0..-O3, -Os, -std=c99/c11 or gnu99/gnu11 (gcc and clang), -fsingle-precision-constant
 *    for float: the contract holds. The runtime turns contraction into fma off for its own code
 *    (GNU C modes contract by default): gcc by its optimize pragma, clang by the STDC pragma.
 *  - clang -ffp-contract=fast: clang ignores every pragma and defines no macro for it, so it can
 *    be neither refused nor undone here; the guarantees below hold (they are checked on bit
 *    patterns), the numbers move by rounding (report.md states the tolerance). Build these
 *    files with -ffp-contract=on or off (the generated CMakeLists.txt does).
 *  - -ffast-math, -Ofast, -ffinite-math-only, and gcc's -fassociative-math, -freciprocal-math,
 *    -fno-signed-zeros: the build stops with an #error naming the flag. These modes reorder
 *    sums, replace divisions, flush denormals or assume that no NaN or infinity occurs, so the
 *    results are not the twin's and the overflow guard loses its meaning. Compile the generated
 *    files with their own flags (per-file or per-target options; the generated CMakeLists.txt
 *    sets them for its target) and keep -ffast-math for the rest of the firmware.
 *  - -fsingle-precision-constant with double: stops the build (fj_mpc_f64.c and the generated
 *    double source), since gcc would round every double table entry to float.
 * Defining FJ_MPC_ALLOW_UNSAFE_MATH skips the #error: only for tests of what breaks. Even then
 * the input and output checks hold, since they read bit patterns; the self-test tells whether
 * the numbers still do.
 * Guarantees of fj_mpc_step whatever it is fed: see the generated header.
 */
#ifndef FJ_MPC_H
#define FJ_MPC_H

#ifndef FJ_MPC_ALLOW_UNSAFE_MATH
#if defined(__FAST_MATH__)
#error "fjgen: -ffast-math (or -Ofast) breaks this controller's floating-point contract: compile the generated files without it (per-file flags; the generated CMakeLists.txt sets them), see fj_mpc.h"
#elif defined(__FINITE_MATH_ONLY__) && (__FINITE_MATH_ONLY__ != 0)
#error "fjgen: -ffinite-math-only breaks this controller's floating-point contract: compile the generated files with -fno-finite-math-only (per-file flags; the generated CMakeLists.txt sets them), see fj_mpc.h"
#elif defined(__ASSOCIATIVE_MATH__)
#error "fjgen: -fassociative-math breaks this controller's floating-point contract: compile the generated files with -fno-associative-math (per-file flags), see fj_mpc.h"
#elif defined(__RECIPROCAL_MATH__)
#error "fjgen: -freciprocal-math breaks this controller's floating-point contract: compile the generated files with -fno-reciprocal-math (per-file flags), see fj_mpc.h"
#elif defined(__NO_SIGNED_ZEROS__)
#error "fjgen: -fno-signed-zeros breaks this controller's floating-point contract: compile the generated files with -fsigned-zeros (per-file flags), see fj_mpc.h"
#endif
#endif

#include <stddef.h>
#include <stdint.h>
/* FJ_WITH_FAST_GRADIENT, FJ_WITH_ACTIVE_SET, FJ_WITH_EXPLICIT (0 or 1): the solver kinds this
 * build compiles, written by fjgen next to this file for the joints of its config. */
#include "fj_mpc_kinds.h"

/** Largest number of free moves the runtime handles (matches fjgen's MAX_MOVES). */
#define FJ_MAX_MOVES 50
/** Scratch length (in reals) of the fast gradient method for m moves: the constant term, the
 *  start point, the previous iterate and the moves (m each). Every kind starts with these 4 m. */
#define FJ_SCRATCH_LEN(m) (4 * (m))
/** Scratch length (in reals) of the box active-set method (fj_box_das, fj_das.inc): the 4 m of
 *  FJ_SCRATCH_LEN, then minv (m x m), uf, w, y and lam (m each). */
#define FJ_SCRATCH_LEN_AS(m) (FJ_SCRATCH_LEN(m) + ((m) * (m)) + (4 * (m)))
/** (m+1) x (m+1) blocks the state-row solver (fj_state_das, fj_das_rows.inc) carves after the
 *  4 m of FJ_SCRATCH_LEN: Minv, W, S^-1. */
#define FJ_SC_SCRATCH_BLOCKS 3
/** (m+1)-vectors it carves after those blocks: xs, z, q, nv, rr, rb, lb, lr (fj_das_rows.inc
 *  carves them by these index numbers, 0 .. FJ_SC_SCRATCH_VECTORS - 1). */
#define FJ_SC_SCRATCH_VECTORS 8
/** Working-set flags it keeps last: one per constraint, 2 m bounds, sigma >= 0, 2 s row sides. */
#define FJ_SC_SCRATCH_FLAGS(m, s) ((2 * (m)) + 1 + (2 * (s)))
/** Scratch length (in reals) of the active-set method with s state rows: the carve of
 *  fj_state_das, FJ_SCRATCH_LEN, the blocks, the vectors and the flags in this order. */
#define FJ_SCRATCH_LEN_SC(m, s) (FJ_SCRATCH_LEN(m) + (FJ_SC_SCRATCH_BLOCKS * ((m) + 1) * ((m) + 1)) + \
                                 (FJ_SC_SCRATCH_VECTORS * ((m) + 1)) + FJ_SC_SCRATCH_FLAGS(m, s))
/** Reals per state row in fj_joint.sc_data. */
#define FJ_SC_DATA 7
/** Solver kinds of fj_joint.method. */
#define FJ_METHOD_FAST_GRADIENT 0
#define FJ_METHOD_ACTIVE_SET 1
#define FJ_METHOD_EXPLICIT 2
/** Longest parameter of the explicit law: MCR (tau, tau', tau_d, tau_d', c). */
#define FJ_XP_MAX_DIM 5
/** Observer state length (in reals): primed, momentum0, integral, tau_f_hat, tau_m_prev, tau_prev. */
#define FJ_DOB_STATE_LEN 6

/** Unconstrained optimum inside the box: the returned moves are the exact QP solution. */
#define FJ_STATUS_UNCONSTRAINED 0
/** A bound is active: the solver ran (fast gradient: its full budget; active set: until no bound
 *  is violated, at most its budget of changes; explicit law: a law other than the unconstrained one). */
#define FJ_STATUS_CONSTRAINED 1
/** A used input was NaN or infinite: fallback torque, warm start cleared. */
#define FJ_STATUS_BAD_INPUT 2
/** An intermediate result overflowed: fallback torque, warm start cleared. */
#define FJ_STATUS_NUMERIC 3
/** fj_mpc_solve_cold: bounds not finite or u_min > u_max; nothing solved. Also a joint whose solver
 *  kind this build leaves out (fj_mpc_kinds.h): nothing solved, fallback torque. */
#define FJ_STATUS_BAD_ARGUMENT 4
/** A state bound (SPEC section 11) could not be met with the motor limits: the moves minimise the
 *  relaxed problem (bounds widened by one shared slack, weighed by sc_weight). */
#define FJ_STATUS_STATE_BOUND_RELAXED 5

#ifdef __cplusplus
extern "C" {
#endif

#define FJ_REAL float
#define FJ_NAME(name) name##_f32
#include "fj_mpc_decl.inc"
#undef FJ_REAL
#undef FJ_NAME

#define FJ_REAL double
#define FJ_NAME(name) name##_f64
#include "fj_mpc_decl.inc"
#undef FJ_REAL
#undef FJ_NAME

#ifdef __cplusplus
}
#endif

#endif /* FJ_MPC_H */

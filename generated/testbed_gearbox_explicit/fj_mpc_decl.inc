/* Declarations of one precision of the fjgen runtime. Included by fj_mpc.h twice, with
 * FJ_REAL (float, double) and FJ_NAME(name) (name_f32, name_f64) defined. No include guard. */

/* fj_joint: the constant description of one joint, written from codegen/fjgen/descriptor.py */
#include "fj_descriptor.inc"

/** Result of one control tick of one joint. */
typedef struct {
    FJ_REAL tau_m;          /**< motor torque, always finite and within [tau_m_min, tau_m_max] */
    FJ_REAL u;              /**< virtual input u = tau_m + a_q_hat before the final clamp (0 on fallback);
                                 absolute also for an offset-free joint (u~_0 + tau_d) */
    FJ_REAL tau_f_hat;      /**< motor-side disturbance estimate of the observer (0 without one) */
    int iterations;         /**< solver iterations used (0 on the exact fast path and for the explicit law) */
    int status;             /**< FJ_STATUS_* */
} FJ_NAME(fj_result);

/**
 * @brief Solve the box QP of one joint: exact fast path, else the fixed-budget solver.
 *
 * The QP exactly as the tables pose it: for an offset-free joint (offset_free, SPEC section 12)
 * that is the QP in the deviations u - tau_d, so lo, hi and u are deviations too (fj_mpc_step
 * shifts them; fj_mpc_solve_cold takes and returns absolute values).
 * @param[in]     jt       joint descriptor
 * @param[in]     x        measured state (tau, tau')
 * @param[in]     x_d      desired state (tau_d, tau_d')
 * @param[in]     lo,hi    bounds on every move, lo <= hi
 * @param[in,out] u        n_moves reals: start point in, solution out
 * @param[out]    scratch  reals as the joint's kind needs: FJ_SCRATCH_LEN(n_moves) for the fast
 *                         gradient, FJ_SCRATCH_LEN_AS(n_moves) for the active set and the explicit
 *                         law (whose solve_qp runs it), FJ_SCRATCH_LEN_SC(n_moves, sc_count) for a
 *                         joint with state rows; the generated header gives each joint's length
 *                         (PREFIX_<JOINT>_SCRATCH_LEN)
 * @param[out]    iterations  iterations used
 * @return FJ_STATUS_UNCONSTRAINED or FJ_STATUS_CONSTRAINED
 */
int FJ_NAME(fj_mpc_solve)(const FJ_NAME(fj_joint) *jt, const FJ_REAL x[2], const FJ_REAL x_d[2],
                          FJ_REAL lo, FJ_REAL hi, FJ_REAL *u, FJ_REAL *scratch, int *iterations);

/**
 * @brief Cold-started solve with argument checks (for tests and diagnostics).
 *
 * lo, hi bound the input u itself and the moves returned are u, for every joint: for an
 * offset-free one the QP is solved in u - tau_d (bounds lo - tau_d, hi - tau_d, then tau_d added
 * to every move), so the meaning is that of the paper's formulation.
 * @param[out] u  n_moves reals; zero on FJ_STATUS_BAD_ARGUMENT
 * @return FJ_STATUS_BAD_ARGUMENT when a bound is not finite or lo > hi (for an offset-free joint
 *         also when lo - tau_d or hi - tau_d is not), FJ_STATUS_NUMERIC (all moves 0) when a move
 *         overflowed, else as fj_mpc_solve
 */
int FJ_NAME(fj_mpc_solve_cold)(const FJ_NAME(fj_joint) *jt, const FJ_REAL x[2],
                               const FJ_REAL x_d[2], FJ_REAL lo, FJ_REAL hi, FJ_REAL *u,
                               FJ_REAL *scratch, int *iterations);

/**
 * @brief One control tick of one joint: observer, bounds from the motor limits, warm start,
 *        solve, clamp.
 *
 * With an observer (dob_gain > 0) the motor-side disturbance estimate tau_f_hat (a momentum
 * observer: tau_f_hat follows tau_f = B theta'' + tau - tau_m through a first-order low-pass of
 * bandwidth dob_gain) is added to a_q_hat, so the caller supplies only the coupling -B q''_hat.
 * u is bounded by [tau_m_min + a, tau_m_max + a] with a the total disturbance estimate (SPEC
 * section 2) and tau_m = u - a is clamped to the motor limits once more, so rounding cannot
 * leave them. An offset-free joint (offset_free) solves for u~ = u - tau_d: bounds
 * [tau_m_min + c, tau_m_max + c] with c = a - tau_d, tau_m = u~_0 - c, res->u = u~_0 + tau_d; its
 * warm start holds u~. Any NaN or infinite input that the controller uses gives FJ_STATUS_BAD_INPUT, and
 * an overflow inside gives FJ_STATUS_NUMERIC: in both cases tau_m is 0 clamped into the limits,
 * u is 0 and the warm start (and observer) state is cleared, so the next valid tick solves
 * normally. A generated step whose config holds the torque instead passes the result on to
 * fj_mpc_fallback.
 *
 * @param[in]     jt        joint descriptor
 * @param[in,out] u_warm    n_moves reals of warm-start state (zero after fj_mpc_reset)
 * @param[in,out] dob       FJ_DOB_STATE_LEN reals of observer state; NULL (or dob_gain 0): no observer
 * @param[out]    scratch   reals as fj_mpc_solve needs them (FJ_SCRATCH_LEN, _AS or _SC by kind;
 *                          PREFIX_<JOINT>_SCRATCH_LEN of the generated header); unused by the
 *                          explicit law's step
 * @param[in]     x         measured (tau, tau')
 * @param[in]     x_d       desired (tau_d, tau_d'); tau_d' ignored when !uses_tau_d_dot
 * @param[in]     a_q_hat   disturbance estimate of the pre-compensation, tau_m = u - a
 * @param[in]     theta_dot motor velocity [rad/s] (read only with an observer)
 * @param[out]    res       result
 */
void FJ_NAME(fj_mpc_step)(const FJ_NAME(fj_joint) *jt, FJ_REAL *u_warm, FJ_REAL *dob, FJ_REAL *scratch,
                          const FJ_REAL x[2], const FJ_REAL x_d[2], FJ_REAL a_q_hat,
                          FJ_REAL theta_dot, FJ_NAME(fj_result) *res);

/**
 * @brief Fallback torque policy, applied to the result of fj_mpc_step of the same tick.
 *
 * On a bad tick (status FJ_STATUS_BAD_INPUT or above) the k-th consecutive bad tick commands
 * the last valid tau_m for k <= fallback_hold, that torque times (hold + ramp - k) / ramp for
 * k <= hold + ramp, then 0; always clamped into [tau_m_min, tau_m_max]. u stays 0 and the status
 * is kept. A valid tick records its tau_m and ends the fault. With hold = ramp = 0 every bad tick
 * gets 0 clamped, as fj_mpc_step alone gives.
 *
 * @param[in]     jt         joint descriptor
 * @param[in,out] tau_hold   last valid motor torque (0 after reset)
 * @param[in,out] bad_ticks  consecutive bad ticks so far, saturating at hold + ramp + 1 (0 after reset)
 * @param[in,out] res        result of this tick's fj_mpc_step; tau_m replaced on a bad tick
 */
void FJ_NAME(fj_mpc_fallback)(const FJ_NAME(fj_joint) *jt, FJ_REAL *tau_hold, int *bad_ticks,
                              FJ_NAME(fj_result) *res);

/** @brief Clear the warm-start state of one joint. @param[out] u_warm n_moves reals */
void FJ_NAME(fj_mpc_reset)(const FJ_NAME(fj_joint) *jt, FJ_REAL *u_warm);

/** @brief Clear an observer state. @param[out] dob FJ_DOB_STATE_LEN reals */
void FJ_NAME(fj_dob_reset)(FJ_REAL *dob);

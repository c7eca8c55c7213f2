/* Declarations of one precision of the fjgen runtime. Included by fj_mpc.h twice, with
 * FJ_REAL (float, double) and FJ_NAME(name) (name_f32, name_f64) defined. No include guard. */

/** Constant description of one joint's controller; all tables are row-major. */
typedef struct {
    int n_moves;            /**< M, number of free moves (1..FJ_MAX_MOVES) */
    int iterations;         /**< fixed budget: fast gradient iterations, or active-set changes */
    int natural_reference;  /**< 1: MNR (gradient from x - x_d), 0: MCR */
    int uses_tau_d_dot;     /**< 0 when tau_d' has no influence (MCR with Q_tau_dot = 0) */
    int warm_start;         /**< 1: start from the shifted previous solution, 0: from zero */
    FJ_REAL tau_m_min;      /**< motor torque limits [Nm] */
    FJ_REAL tau_m_max;
    FJ_REAL beta;           /**< momentum */
    const FJ_REAL *gx;      /**< M x 2 */
    const FJ_REAL *gr;      /**< M x 2 (unused for MNR) */
    const FJ_REAL *ux;      /**< M x 2 */
    const FJ_REAL *ur;      /**< M x 2 (unused for MNR) */
    const FJ_REAL *hs;      /**< M x M: I - 2H/L (fast gradient) or 2H (active set) */
    const FJ_REAL *shift;   /**< M x M */
    FJ_REAL dob_gain;       /**< disturbance observer gain L = 2 pi bandwidth [1/s]; 0: no observer */
    FJ_REAL dt;             /**< control period [s] */
    FJ_REAL motor_inertia;  /**< B [kg m^2], for the observer's momentum */
    int method;             /**< FJ_METHOD_FAST_GRADIENT or FJ_METHOD_ACTIVE_SET */
    const FJ_REAL *hinv;    /**< M x M, (2H)^-1 (active set and explicit law) */
    FJ_REAL tol;            /**< active set: bound violation treated as zero [Nm] */
    int selection;          /**< active set: bound to add, 0 largest violation, 1 largest dual gain */
    const FJ_REAL *hinv1;   /**< active set: M blocks of M x M, (2H)^-1 with move k at its bound; or NULL */
    int refine;             /**< active set: 1 to refine the free moves once from the gradient */
    int xp_dim;             /**< explicit law: length d of theta (3 MNR, 4 or 5 MCR or state rows); 0: none */
    int xp_root;            /**< explicit law: code of the first node (a code >= xp_node_count is a leaf) */
    int xp_depth;           /**< explicit law: most comparisons on any path */
    int xp_free_law;        /**< explicit law: the law of the unconstrained region, -1: none */
    int xp_relaxed_law;     /**< explicit law: laws from this one on are the relaxation's (state rows) */
    int xp_node_count;      /**< explicit law: nodes; code c >= xp_node_count is the leaf of law c - xp_node_count */
    int xp_zero_planes;     /**< explicit law: planes [0, xp_zero_planes) compare with 0, the others with 1 */
    int xp_child_bits;      /**< explicit law: width b of a child code in a node word */
    const FJ_REAL *xp_planes; /**< explicit law: planes x d, plane k: p . theta <= 0 or 1 (see xp_zero_planes) */
    const uint32_t *xp_nodes; /**< explicit law: one word per node: plane << 2b | code if true << b | code if false */
    const FJ_REAL *xp_laws; /**< explicit law: laws x (d + 1), v_0 = k . theta + k_0 */
    const FJ_REAL *xp_half; /**< explicit law, symmetric limits: d reals; theta with half . theta > 0 is
                                 mirrored to -theta and v_0 negated (the tree covers one half); or NULL */
    int sc_count;           /**< state rows (bounded predictions, SPEC section 11); 0: none (active set and explicit law) */
    FJ_REAL sc_weight;      /**< state rows: weight w of the shared slack sigma in the relaxation */
    FJ_REAL sc_rho2;        /**< state rows: 2 rho, the Hessian entry of sigma */
    FJ_REAL sc_inv_rho2;    /**< state rows: 1 / (2 rho) */
    FJ_REAL sc_rtol;        /**< state rows: H n . n below sc_rtol times n' A^-1 n counts as zero */
    const FJ_REAL *sc_rows; /**< state rows: sc_count x M, the prediction's move coefficients, unit norm */
    const FJ_REAL *sc_data; /**< state rows: sc_count x FJ_SC_DATA: fx (2), lo, hi, scale, n'A^-1 n (phases 1, 2) */
    int fallback_hold;      /**< fallback policy (fj_mpc_fallback): bad ticks that keep the last valid tau_m; 0: zero at once */
    int fallback_ramp;      /**< fallback policy: bad ticks of the linear ramp to zero after the hold */
    int offset_free;        /**< 1: offset-free QP (SPEC section 12): the moves are u - tau_d, the bounds'
                                 shift a - tau_d, gr/ur hold the maps in those coordinates; 0: the paper's */
    const FJ_REAL *sc_td;   /**< state rows of an offset-free joint: sc_count reals, the tau_d coefficient
                                 of each normalised prediction; NULL otherwise */
} FJ_NAME(fj_joint);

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

/* fj_descriptor.inc: the joint descriptor of one precision of the fjgen runtime. Written by
 * `python -m fjgen.descriptor --out runtime_c/fj_descriptor.inc` from codegen/fjgen/descriptor.py,
 * the one definition of the descriptor (the generated initialisers and the sizes in report.json
 * come from it too): do not edit, change that module and rewrite (tests/test_descriptor.py
 * compares). Included by fj_mpc_decl.inc with FJ_REAL and FJ_NAME(name) defined. No include guard. */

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
    int method;             /**< FJ_METHOD_FAST_GRADIENT, FJ_METHOD_ACTIVE_SET or FJ_METHOD_EXPLICIT */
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
    int xp_node_count;      /**< explicit law: nodes; code c >= xp_node_count is the leaf of law c -
                                 xp_node_count */
    int xp_node_words;      /**< explicit law: 32-bit words per node, 1, or 2 (one 64-bit word, high word
                                 first) */
    int xp_zero_planes;     /**< explicit law: planes [0, xp_zero_planes) compare with 0, the others with 1 */
    int xp_child_bits;      /**< explicit law: width b of a child code in a node word */
    int xp_grad_bytes;      /**< explicit law: bytes of one gradient index in xp_law_grad (1, or 2 past 256
                                 gradients) */
    const FJ_REAL *xp_planes; /**< explicit law: planes x d, plane k: p . theta <= 0 or 1 (see
                                   xp_zero_planes) */
    const uint32_t *xp_nodes; /**< explicit law: one word per node (xp_node_words): plane << 2b | code if
                                   true << b | code if false */
    const FJ_REAL *xp_grads; /**< explicit law: the distinct law gradients, d reals each */
    const FJ_REAL *xp_offsets; /**< explicit law: one real per law, its offset: v_0 = xp_grads[g] . theta +
                                    xp_offsets[law] */
    const uint8_t *xp_law_grad; /**< explicit law: per law the index g of its gradient, xp_grad_bytes
                                     bytes, low byte first */
    const FJ_REAL *xp_half; /**< explicit law, symmetric limits: d reals; theta with half . theta > 0 is
                                 mirrored to -theta and v_0 negated (the tree covers one half); or NULL */
    int sc_count;           /**< state rows (bounded predictions, SPEC section 11); 0: none (active set and
                                 explicit law) */
    FJ_REAL sc_weight;      /**< state rows: weight w of the shared slack sigma in the relaxation */
    FJ_REAL sc_rho2;        /**< state rows: 2 rho, the Hessian entry of sigma */
    FJ_REAL sc_inv_rho2;    /**< state rows: 1 / (2 rho) */
    FJ_REAL sc_rtol;        /**< state rows: H n . n below sc_rtol times n' A^-1 n counts as zero */
    const FJ_REAL *sc_rows; /**< state rows: sc_count x M, the prediction's move coefficients, unit norm */
    const FJ_REAL *sc_data; /**< state rows: sc_count x FJ_SC_DATA: fx (2), lo, hi, scale, n'A^-1 n (phases
                                 1, 2) */
    int fallback_hold;      /**< fallback policy (fj_mpc_fallback): bad ticks that keep the last valid
                                 tau_m; 0: zero at once */
    int fallback_ramp;      /**< fallback policy: bad ticks of the linear ramp to zero after the hold */
    int offset_free;        /**< 1: offset-free QP (SPEC section 12): the moves are u - tau_d, the bounds'
                                 shift a - tau_d, gr/ur hold the maps in those coordinates; 0: the paper's */
    const FJ_REAL *sc_td;   /**< state rows of an offset-free joint: sc_count reals, the tau_d coefficient
                                 of each normalised prediction; NULL otherwise */
} FJ_NAME(fj_joint);

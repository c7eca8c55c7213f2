/* fj_step.inc: the entry points: the solve (fast path, then the joint's kind), the cold solve,
 * the step with the input and output guards, the disturbance observer and the fallback policy.
 * Included last, after the kinds. One precision of the fjgen runtime, included by fj_mpc_f32.c and
 * fj_mpc_f64.c (with FJ_REAL, FJ_BITS and FJ_NAME(name) defined) after fj_base.inc. No include guard. */

/* The solve of fj_mpc_solve (fj_mpc_decl.inc): the fast path, then the joint's kind. */
int FJ_NAME(fj_mpc_solve)(const FJ_NAME(fj_joint) *jt, const FJ_REAL x[2], const FJ_REAL x_d[2],
                          FJ_REAL lo, FJ_REAL hi, FJ_REAL *u, FJ_REAL *scratch, int *iterations)
{
    const int m = jt->n_moves;
    FJ_REAL *y = &scratch[m];
    int i;
    int inside = 1;
    int status;
#if (FJ_WITH_ACTIVE_SET || FJ_WITH_EXPLICIT) && FJ_WITH_STATE_ROWS
    FJ_REAL xo[3]; /* what the state rows read of the state (fj_sc_offset) */
    xo[0] = x[0];
    xo[1] = x[1];
    xo[2] = x_d[0];
#endif

    /* Fast path (SPEC section 5): the unconstrained optimum, exact when it lies in the box. */
    FJ_NAME(fj_affine)(jt, jt->ux, jt->ur, x, x_d, y);
    for (i = 0; i < m; ++i) {
        if (!((y[i] >= lo) && (y[i] <= hi))) {
            inside = 0;
        }
    }
#if (FJ_WITH_ACTIVE_SET || FJ_WITH_EXPLICIT) && FJ_WITH_STATE_ROWS
    for (i = 0; (i < (2 * jt->sc_count)) && (inside != 0); ++i) { /* and the state rows */
        if (!(FJ_NAME(fj_sc_slack)(jt, xo, lo, hi, y, 1, (2 * m) + 1 + i) >= -jt->tol)) {
            inside = 0;
        }
    }
#endif
    if (inside != 0) {
        for (i = 0; i < m; ++i) {
            u[i] = y[i];
        }
        *iterations = 0;
        status = FJ_STATUS_UNCONSTRAINED;
    }
#if (FJ_WITH_ACTIVE_SET || FJ_WITH_EXPLICIT) && FJ_WITH_STATE_ROWS
    else if (jt->sc_count > 0) { /* state rows: the general dual active-set method (fj_das_rows.inc) */
        status = FJ_NAME(fj_das_rows_solve)(jt, x, x_d, xo, lo, hi, u, scratch, iterations);
    }
#endif
#if FJ_WITH_ACTIVE_SET || FJ_WITH_EXPLICIT
    else if (jt->method != FJ_METHOD_FAST_GRADIENT) { /* active set, also solve_qp of the explicit law (fj_das.inc) */
        status = FJ_NAME(fj_das_solve)(jt, x, x_d, lo, hi, u, scratch, iterations);
    }
#endif
#if FJ_WITH_FAST_GRADIENT
    else if (jt->method == FJ_METHOD_FAST_GRADIENT) { /* fj_fgm.inc */
        status = FJ_NAME(fj_fgm_solve)(jt, x, x_d, lo, hi, u, scratch, iterations);
    }
#endif
    else { /* a kind this build leaves out (fj_mpc_kinds.h): nothing solved */
        for (i = 0; i < m; ++i) {
            u[i] = (FJ_REAL)0;
        }
        *iterations = 0;
        status = FJ_STATUS_BAD_ARGUMENT;
    }
    return status;
}

int FJ_NAME(fj_mpc_solve_cold)(const FJ_NAME(fj_joint) *jt, const FJ_REAL x[2],
                               const FJ_REAL x_d[2], FJ_REAL lo, FJ_REAL hi, FJ_REAL *u,
                               FJ_REAL *scratch, int *iterations)
{
    int i;
    int status = FJ_STATUS_BAD_ARGUMENT;
    FJ_REAL lo_s = lo;
    FJ_REAL hi_s = hi;
    for (i = 0; i < jt->n_moves; ++i) {
        u[i] = (FJ_REAL)0;
    }
    *iterations = 0;
    if (jt->offset_free != 0) { /* SPEC section 12: the QP is in the moves' deviations u - tau_d */
        lo_s = lo - x_d[0];
        hi_s = hi - x_d[0];
    }
    if ((FJ_NAME(fj_finite)(lo) != 0) && (FJ_NAME(fj_finite)(hi) != 0) && (lo <= hi) &&
        ((FJ_NAME(fj_finite)(lo_s) == 0) || (FJ_NAME(fj_finite)(hi_s) == 0))) {
        /* good bounds, but tau_d is not finite or shifts them past the range: no moves, as for
         * any other result that is not finite */
        status = FJ_STATUS_NUMERIC;
    } else if ((FJ_NAME(fj_finite)(lo) != 0) && (FJ_NAME(fj_finite)(hi) != 0) && (lo <= hi)) {
        status = FJ_NAME(fj_mpc_solve)(jt, x, x_d, lo_s, hi_s, u, scratch, iterations);
#if FJ_WITH_EXPLICIT
        if ((jt->method == FJ_METHOD_EXPLICIT) && (status != FJ_STATUS_BAD_ARGUMENT)) {
            /* bounds of the configured width: the first move from the law, the others stay the
             * active set's */
            const FJ_REAL c = lo_s - jt->tau_m_min;
            if ((c + jt->tau_m_max) == hi_s) {
                FJ_REAL v;
                (void)FJ_NAME(fj_xp_eval)(jt, x, x_d, c, &v);
                u[0] = FJ_NAME(fj_clip)(v, jt->tau_m_min, jt->tau_m_max) + c;
            }
        }
#endif
        if ((status != FJ_STATUS_BAD_ARGUMENT) && (jt->offset_free != 0)) {
            /* back to absolute moves; the shift by tau_d rounded the bounds, so a move on a bound
             * is put back onto the bound it meant (found by make fuzz: an ulp of |tau_d| past it) */
            for (i = 0; i < jt->n_moves; ++i) {
                const FJ_REAL v = u[i] + x_d[0];
                u[i] = (FJ_NAME(fj_finite)(v) != 0) ? FJ_NAME(fj_clip)(v, lo, hi) : v;
            }
        }
        if (status != FJ_STATUS_BAD_ARGUMENT) { /* an overflow (huge finite inputs): no moves */
            int finite = 1;
            for (i = 0; i < jt->n_moves; ++i) {
                finite &= FJ_NAME(fj_finite)(u[i]);
            }
            if (finite == 0) {
                for (i = 0; i < jt->n_moves; ++i) {
                    u[i] = (FJ_REAL)0;
                }
                status = FJ_STATUS_NUMERIC;
            }
        }
    } else { /* bounds not finite or crossed: zero moves, as set above */
        status = FJ_STATUS_BAD_ARGUMENT;
    }
    return status;
}

void FJ_NAME(fj_mpc_reset)(const FJ_NAME(fj_joint) *jt, FJ_REAL *u_warm)
{
    int i;
#ifdef FJ_CONSTANT_CHECK
    (void)sizeof(FJ_CONSTANT_CHECK); /* the compile-time check of fj_mpc_f64.c, in use */
#endif
    for (i = 0; i < jt->n_moves; ++i) {
        u_warm[i] = (FJ_REAL)0;
    }
}


#if FJ_WITH_FAST_GRADIENT || FJ_WITH_ACTIVE_SET
/* The step after the input check: bounds, warm start, solve, output guard. c is the shift of the
 * bounds (fj_mpc_step); the warm start is kept in the coordinates the QP is solved in. */
static void FJ_NAME(fj_mpc_step_valid)(const FJ_NAME(fj_joint) *jt, FJ_REAL *u_warm, FJ_REAL *scratch,
                                       const FJ_REAL x[2], const FJ_REAL x_d[2], FJ_REAL c,
                                       FJ_NAME(fj_result) *res)
{
    const int m = jt->n_moves;
    const FJ_REAL zero = (FJ_REAL)0;
    FJ_REAL *u = &scratch[3 * m];
    /* Input bounds from the motor limits and the pre-compensation (5): tau_m = u - c. */
    const FJ_REAL lo = jt->tau_m_min + c;
    const FJ_REAL hi = jt->tau_m_max + c;
    FJ_REAL tau_m;
    int finite;
    int i;
    int j;
    int iterations = 0;
    int status;

    /* Start point: the previous solution advanced by one control period, or zero. */
    for (i = 0; (i < m) && (jt->method == FJ_METHOD_FAST_GRADIENT); ++i) {
        FJ_REAL acc = zero;
        if (jt->warm_start != 0) {
            const FJ_REAL *row = &jt->shift[i * m];
            acc = row[0] * u_warm[0];
            for (j = 1; j < m; ++j) {
                acc += row[j] * u_warm[j];
            }
        }
        u[i] = acc;
    }

    status = FJ_NAME(fj_mpc_solve)(jt, x, x_d, lo, hi, u, scratch, &iterations);

    tau_m = u[0] - c;
    finite = FJ_NAME(fj_finite)(tau_m);
    for (i = 0; i < m; ++i) {
        finite &= FJ_NAME(fj_finite)(u[i]);
    }
    if (finite == 0) {
        FJ_NAME(fj_mpc_reset)(jt, u_warm);
        res->tau_m = FJ_NAME(fj_torque)(jt, zero);
        res->u = zero;
        res->iterations = iterations;
        res->status = FJ_STATUS_NUMERIC;
    } else {
        for (i = 0; (i < m) && (jt->warm_start != 0); ++i) { /* kept only where it is read */
            u_warm[i] = u[i];
        }
        res->tau_m = FJ_NAME(fj_torque)(jt, tau_m);
        res->u = u[0];
        if (jt->offset_free != 0) { /* the absolute input u = u~ + tau_d */
            res->u += x_d[0];
        }
        res->iterations = iterations;
        res->status = status;
    }
}

#endif

void FJ_NAME(fj_dob_reset)(FJ_REAL *dob)
{
    int i;
    for (i = 0; i < FJ_DOB_STATE_LEN; ++i) {
        dob[i] = (FJ_REAL)0;
    }
}

/* Momentum observer, explicit Euler: r_k = L (B theta'_k - p_0 - I_k),
 * I_k = I_{k-1} + dt (tau_m,k-1 - tau_k-1 + r_k-1). State: see FJ_DOB_STATE_LEN. */
static FJ_REAL FJ_NAME(fj_dob_update)(const FJ_NAME(fj_joint) *jt, FJ_REAL *dob, FJ_REAL theta_dot)
{
    const FJ_REAL momentum = jt->motor_inertia * theta_dot;
    if (dob[0] == (FJ_REAL)0) {
        dob[0] = (FJ_REAL)1;
        dob[1] = momentum;
        dob[2] = (FJ_REAL)0;
        dob[3] = (FJ_REAL)0;
    } else {
        dob[2] += jt->dt * ((dob[4] - dob[5]) + dob[3]);
        dob[3] = jt->dob_gain * ((momentum - dob[1]) - dob[2]);
    }
    return dob[3];
}

#if !FJ_WITH_EXPLICIT || !(FJ_WITH_FAST_GRADIENT || FJ_WITH_ACTIVE_SET)
/* A joint of a kind this build leaves out (fj_mpc_kinds.h; the generated source refuses to
 * compile such a mix): the fallback torque, status BAD_ARGUMENT. */
static void FJ_NAME(fj_mpc_step_absent)(const FJ_NAME(fj_joint) *jt, FJ_REAL *u_warm, FJ_NAME(fj_result) *res)
{
    FJ_NAME(fj_mpc_reset)(jt, u_warm);
    res->tau_m = FJ_NAME(fj_clip)((FJ_REAL)0, jt->tau_m_min, jt->tau_m_max);
    res->u = (FJ_REAL)0;
    res->iterations = 0;
    res->status = FJ_STATUS_BAD_ARGUMENT;
}
#endif

void FJ_NAME(fj_mpc_step)(const FJ_NAME(fj_joint) *jt, FJ_REAL *u_warm, FJ_REAL *dob, FJ_REAL *scratch,
                          const FJ_REAL x[2], const FJ_REAL x_d[2], FJ_REAL a_q_hat,
                          FJ_REAL theta_dot, FJ_NAME(fj_result) *res)
{
    int observer = 0;
    FJ_REAL xd[2];
    FJ_REAL tau_f_hat = (FJ_REAL)0;
    FJ_REAL c;
    int finite;

    if ((dob != NULL) && (jt->dob_gain > (FJ_REAL)0)) {
        observer = 1;
    }
    xd[0] = x_d[0];
    xd[1] = (jt->uses_tau_d_dot != 0) ? x_d[1] : (FJ_REAL)0;
    /* every used input checked on its bit pattern */
    finite = ((FJ_NAME(fj_finite)(x[0]) & FJ_NAME(fj_finite)(x[1])) & (FJ_NAME(fj_finite)(xd[0]) & FJ_NAME(fj_finite)(xd[1]))) &
             FJ_NAME(fj_finite)(a_q_hat);
    if (observer != 0) {
        finite &= FJ_NAME(fj_finite)(theta_dot);
    }
    if (finite == 0) {
        FJ_NAME(fj_mpc_reset)(jt, u_warm);
        res->tau_m = FJ_NAME(fj_torque)(jt, (FJ_REAL)0);
        res->u = (FJ_REAL)0;
        res->iterations = 0;
        res->status = FJ_STATUS_BAD_INPUT;
    } else {
        if (observer != 0) {
            tau_f_hat = FJ_NAME(fj_dob_update)(jt, dob, theta_dot);
        }
        /* the shift of the bounds, tau_m = u_0 - c (SPEC section 10); offset-free (section 12):
         * the moves are u - tau_d, so c - tau_d */
        c = a_q_hat + tau_f_hat;
        if (jt->offset_free != 0) {
            c = c - xd[0];
        }
        if (jt->method == FJ_METHOD_EXPLICIT) {
#if FJ_WITH_EXPLICIT
            FJ_NAME(fj_mpc_step_explicit)(jt, x, xd, c, res);
#else
            (void)scratch; /* only the iterative kinds use it */
            FJ_NAME(fj_mpc_step_absent)(jt, u_warm, res);
#endif
        } else {
#if FJ_WITH_FAST_GRADIENT || FJ_WITH_ACTIVE_SET
            FJ_NAME(fj_mpc_step_valid)(jt, u_warm, scratch, x, xd, c, res);
#else
            (void)scratch; /* only the iterative kinds use it */
            FJ_NAME(fj_mpc_step_absent)(jt, u_warm, res);
#endif
        }
    }
    if (observer != 0) {
        if (((res->status >= FJ_STATUS_BAD_INPUT) && (res->status <= FJ_STATUS_BAD_ARGUMENT)) ||
            (FJ_NAME(fj_finite)(tau_f_hat) == 0)) {
            FJ_NAME(fj_dob_reset)(dob);
            tau_f_hat = (FJ_REAL)0;
        } else {
            dob[4] = res->tau_m;  /* what the motor gets this tick */
            dob[5] = x[0];
        }
    }
    res->tau_f_hat = tau_f_hat;
}

void FJ_NAME(fj_mpc_fallback)(const FJ_NAME(fj_joint) *jt, FJ_REAL *tau_hold, int *bad_ticks,
                              FJ_NAME(fj_result) *res)
{
    const int hold = jt->fallback_hold;
    const int end = hold + jt->fallback_ramp;
    if ((res->status >= FJ_STATUS_BAD_INPUT) && (res->status <= FJ_STATUS_BAD_ARGUMENT)) { /* a bad tick */
        int k = end + 1;
        if (*bad_ticks <= end) {
            k = *bad_ticks + 1;
        }
        FJ_REAL t = (FJ_REAL)0;
        if (k <= hold) {
            t = *tau_hold;
        } else if (k <= end) { /* fallback_ramp > 0 here */
            const int left = end - k;
            t = *tau_hold * ((FJ_REAL)left / (FJ_REAL)jt->fallback_ramp);
        } else {
            /* past the ramp: 0 */
        }
        *bad_ticks = k;
        res->tau_m = FJ_NAME(fj_torque)(jt, t); /* clamped into this tick's limits */
    } else {
        *tau_hold = res->tau_m;
        *bad_ticks = 0;
    }
}

/* Implementation of one precision of the fjgen runtime. Included by fj_mpc_f32.c and
 * fj_mpc_f64.c with FJ_REAL and FJ_NAME(name) defined. The numpy twin of this code is
 * fjgen.solver_design.solve_twin: keep the two in the same operation order. */

/* 1 when v is neither NaN nor infinite (v - v is NaN exactly for those). */
static int FJ_NAME(fj_finite)(FJ_REAL v)
{
    const FJ_REAL d = v - v;
    return (d == d) ? 1 : 0;
}

static FJ_REAL FJ_NAME(fj_clip)(FJ_REAL v, FJ_REAL lo, FJ_REAL hi)
{
    return (v < lo) ? lo : ((v > hi) ? hi : v);
}

/* out = a x + r x_d, or a (x - x_d) for the natural reference; a, r are m x 2. */
static void FJ_NAME(fj_affine)(const FJ_NAME(fj_joint) *jt, const FJ_REAL *a, const FJ_REAL *r,
                               const FJ_REAL x[2], const FJ_REAL x_d[2], FJ_REAL *out)
{
    int i;
    const int m = jt->n_moves;
    if (jt->natural_reference != 0) {
        const FJ_REAL e0 = x[0] - x_d[0];
        const FJ_REAL e1 = x[1] - x_d[1];
        for (i = 0; i < m; ++i) {
            out[i] = (a[2 * i] * e0) + (a[(2 * i) + 1] * e1);
        }
    } else {
        for (i = 0; i < m; ++i) {
            out[i] = (((a[2 * i] * x[0]) + (a[(2 * i) + 1] * x[1])) + (r[2 * i] * x_d[0])) +
                     (r[(2 * i) + 1] * x_d[1]);
        }
    }
}

/* Dual active-set method (Goldfarb-Idnani) for min 1/2 u'(2H)u + f'u over the box, started at the
 * unconstrained optimum u (in: u*, out: solution). Each change adds the most violated bound or
 * drops a bound whose multiplier would turn negative; at most jt->iterations changes. The
 * inverse S^-1 of hinv restricted to the active set is kept by bordering and Schur downdates.
 * work: m x m block S^-1, then w, z, lam (m each), then act, order (m each, small integers).
 * Returns the number of changes made. */
static int FJ_NAME(fj_box_das)(const FJ_NAME(fj_joint) *jt, FJ_REAL lo, FJ_REAL hi, FJ_REAL *u,
                               FJ_REAL *work)
{
    const int m = jt->n_moves;
    const FJ_REAL *hinv = jt->hinv;
    const FJ_REAL zero = (FJ_REAL)0;
    FJ_REAL *sinv = &work[0];
    FJ_REAL *w = &work[m * m];
    FJ_REAL *z = &work[(m * m) + m];
    FJ_REAL *lam = &work[(m * m) + (2 * m)];
    FJ_REAL *act = &work[(m * m) + (3 * m)];   /* +1 upper, -1 lower, 0 free */
    FJ_REAL *order = &work[(m * m) + (4 * m)]; /* active indices, in S^-1 order */
    int changes = 0;
    int n_act = 0;
    int i;
    int a;
    int b;
    int searching = 1;

    for (i = 0; i < m; ++i) {
        act[i] = zero;
        lam[i] = zero;
    }
    while ((searching != 0) && (changes < jt->iterations)) {
        FJ_REAL best = jt->tol;
        FJ_REAL s = zero;
        FJ_REAL lam_p = zero;
        int p = -1;
        int adding = 1;
        for (i = 0; i < m; ++i) {
            if (act[i] == zero) {
                const FJ_REAL over = u[i] - hi;
                const FJ_REAL under = lo - u[i];
                if (over > best) {
                    best = over;
                    p = i;
                    s = (FJ_REAL)1;
                }
                if (under > best) {
                    best = under;
                    p = i;
                    s = (FJ_REAL)-1;
                }
            }
        }
        if (p < 0) {
            searching = 0;
        }
        while ((searching != 0) && (adding != 0) && (changes < jt->iterations)) {
            const FJ_REAL bound = (s > zero) ? hi : lo;
            FJ_REAL delta = hinv[(p * m) + p];
            for (a = 0; a < n_act; ++a) {
                FJ_REAL acc = zero;
                for (b = 0; b < n_act; ++b) {
                    acc += sinv[(a * m) + b] * hinv[((int)order[b] * m) + p];
                }
                w[a] = acc;
            }
            for (a = 0; a < n_act; ++a) {
                delta -= hinv[((int)order[a] * m) + p] * w[a];
            }
            if (!(delta > zero)) {
                searching = 0; /* numerically dependent: keep the current point */
            } else {
                FJ_REAL t1 = zero;
                FJ_REAL t2;
                FJ_REAL t;
                int blocking = -1;
                for (i = 0; i < m; ++i) {
                    FJ_REAL acc = hinv[(i * m) + p];
                    for (a = 0; a < n_act; ++a) {
                        acc -= hinv[(i * m) + (int)order[a]] * w[a];
                    }
                    z[i] = acc;
                }
                for (a = 0; a < n_act; ++a) {
                    const FJ_REAL r = (s * act[(int)order[a]]) * w[a];
                    if (r > zero) {
                        const FJ_REAL q = lam[(int)order[a]] / r;
                        if ((blocking < 0) || (q < t1)) {
                            t1 = q;
                            blocking = a;
                        }
                    }
                }
                t2 = (s * (u[p] - bound)) / delta;
                t = ((blocking < 0) || (t2 <= t1)) ? t2 : t1;
                for (i = 0; i < m; ++i) {
                    if (act[i] == zero) {
                        u[i] -= (t * s) * z[i];
                    }
                }
                for (a = 0; a < n_act; ++a) {
                    lam[(int)order[a]] -= t * ((s * act[(int)order[a]]) * w[a]);
                }
                lam_p += t;
                ++changes;
                if ((blocking < 0) || (t2 <= t1)) {
                    /* add p: border S^-1 with w and delta */
                    for (a = 0; a < n_act; ++a) {
                        for (b = 0; b < n_act; ++b) {
                            sinv[(a * m) + b] += (w[a] * w[b]) / delta;
                        }
                        sinv[(a * m) + n_act] = -w[a] / delta;
                        sinv[(n_act * m) + a] = -w[a] / delta;
                    }
                    sinv[(n_act * m) + n_act] = (FJ_REAL)1 / delta;
                    order[n_act] = (FJ_REAL)p;
                    act[p] = s;
                    lam[p] = lam_p;
                    u[p] = bound;
                    ++n_act;
                    adding = 0;
                } else {
                    /* drop the blocking bound: Schur downdate of S^-1, then close the gap */
                    const int q = (int)order[blocking];
                    const FJ_REAL piv = sinv[(blocking * m) + blocking];
                    for (a = 0; a < n_act; ++a) {
                        for (b = 0; b < n_act; ++b) {
                            if ((a != blocking) && (b != blocking)) {
                                sinv[(a * m) + b] -= (sinv[(a * m) + blocking] * sinv[(blocking * m) + b]) / piv;
                            }
                        }
                    }
                    for (a = blocking; a < (n_act - 1); ++a) {
                        order[a] = order[a + 1];
                        for (b = 0; b < n_act; ++b) {
                            sinv[(a * m) + b] = sinv[((a + 1) * m) + b];
                        }
                    }
                    for (b = blocking; b < (n_act - 1); ++b) {
                        for (a = 0; a < (n_act - 1); ++a) {
                            sinv[(a * m) + b] = sinv[(a * m) + b + 1];
                        }
                    }
                    --n_act;
                    act[q] = zero;
                    lam[q] = zero;
                }
            }
        }
    }
    for (i = 0; i < m; ++i) {
        u[i] = FJ_NAME(fj_clip)(u[i], lo, hi);
    }
    return changes;
}

int FJ_NAME(fj_mpc_solve)(const FJ_NAME(fj_joint) *jt, const FJ_REAL x[2], const FJ_REAL x_d[2],
                          FJ_REAL lo, FJ_REAL hi, FJ_REAL *u, FJ_REAL *scratch, int *iterations)
{
    const int m = jt->n_moves;
    const FJ_REAL beta = jt->beta;
    FJ_REAL *c = &scratch[0];
    FJ_REAL *y = &scratch[m];
    FJ_REAL *zp = &scratch[2 * m];
    int i;
    int inside = 1;
    int status;

    /* Fast path (SPEC section 5): the unconstrained optimum, exact when it lies in the box. */
    FJ_NAME(fj_affine)(jt, jt->ux, jt->ur, x, x_d, y);
    for (i = 0; i < m; ++i) {
        if (!((y[i] >= lo) && (y[i] <= hi))) {
            inside = 0;
        }
    }
    if (inside != 0) {
        for (i = 0; i < m; ++i) {
            u[i] = y[i];
        }
        *iterations = 0;
        status = FJ_STATUS_UNCONSTRAINED;
    } else if (jt->method == FJ_METHOD_ACTIVE_SET) {
        for (i = 0; i < m; ++i) {
            u[i] = y[i];
        }
        *iterations = FJ_NAME(fj_box_das)(jt, lo, hi, u, &scratch[4 * m]);
        status = FJ_STATUS_CONSTRAINED;
    } else {
        /* Projected fast gradient, constant momentum, fixed budget:
         * y = z + beta (z - z_prev);  z = clip((I - 2H/L) y - G/L). */
        int j;
        int k;
        FJ_NAME(fj_affine)(jt, jt->gx, jt->gr, x, x_d, c);
        for (i = 0; i < m; ++i) {
            u[i] = FJ_NAME(fj_clip)(u[i], lo, hi);
            zp[i] = u[i];
        }
        for (k = 0; k < jt->iterations; ++k) {
            for (i = 0; i < m; ++i) {
                y[i] = u[i] + (beta * (u[i] - zp[i]));
                zp[i] = u[i];
            }
            for (i = 0; i < m; ++i) {
                const FJ_REAL *row = &jt->hs[i * m];
                FJ_REAL acc = row[0] * y[0];
                for (j = 1; j < m; ++j) {
                    acc += row[j] * y[j];
                }
                u[i] = FJ_NAME(fj_clip)(acc - c[i], lo, hi);
            }
        }
        *iterations = jt->iterations;
        status = FJ_STATUS_CONSTRAINED;
    }
    return status;
}

int FJ_NAME(fj_mpc_solve_cold)(const FJ_NAME(fj_joint) *jt, const FJ_REAL x[2],
                               const FJ_REAL x_d[2], FJ_REAL lo, FJ_REAL hi, FJ_REAL *u,
                               FJ_REAL *scratch, int *iterations)
{
    int i;
    int status = FJ_STATUS_BAD_ARGUMENT;
    for (i = 0; i < jt->n_moves; ++i) {
        u[i] = (FJ_REAL)0;
    }
    *iterations = 0;
    if ((FJ_NAME(fj_finite)(lo) != 0) && (FJ_NAME(fj_finite)(hi) != 0) && (lo <= hi)) {
        status = FJ_NAME(fj_mpc_solve)(jt, x, x_d, lo, hi, u, scratch, iterations);
    }
    return status;
}

void FJ_NAME(fj_mpc_reset)(const FJ_NAME(fj_joint) *jt, FJ_REAL *u_warm)
{
    int i;
    for (i = 0; i < jt->n_moves; ++i) {
        u_warm[i] = (FJ_REAL)0;
    }
}

/* The step after the input check: bounds, warm start, solve, output guard. */
static void FJ_NAME(fj_mpc_step_valid)(const FJ_NAME(fj_joint) *jt, FJ_REAL *u_warm, FJ_REAL *scratch,
                                       const FJ_REAL x[2], const FJ_REAL x_d[2], FJ_REAL a_q_hat,
                                       FJ_NAME(fj_result) *res)
{
    const int m = jt->n_moves;
    const FJ_REAL zero = (FJ_REAL)0;
    FJ_REAL *u = &scratch[3 * m];
    /* Input bounds from the motor limits and the pre-compensation (5): tau_m = u - a_q_hat. */
    const FJ_REAL lo = jt->tau_m_min + a_q_hat;
    const FJ_REAL hi = jt->tau_m_max + a_q_hat;
    FJ_REAL tau_m;
    int finite = 1;
    int i;
    int j;
    int iterations = 0;
    int status;

    /* Start point: the previous solution advanced by one control period, or zero. */
    for (i = 0; i < m; ++i) {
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

    for (i = 0; i < m; ++i) {
        finite &= FJ_NAME(fj_finite)(u[i]);
    }
    tau_m = u[0] - a_q_hat;
    finite &= FJ_NAME(fj_finite)(tau_m);
    if (finite == 0) {
        FJ_NAME(fj_mpc_reset)(jt, u_warm);
        res->tau_m = FJ_NAME(fj_clip)(zero, jt->tau_m_min, jt->tau_m_max);
        res->u = zero;
        res->iterations = iterations;
        res->status = FJ_STATUS_NUMERIC;
    } else {
        for (i = 0; i < m; ++i) {
            u_warm[i] = u[i];
        }
        res->tau_m = FJ_NAME(fj_clip)(tau_m, jt->tau_m_min, jt->tau_m_max);
        res->u = u[0];
        res->iterations = iterations;
        res->status = status;
    }
}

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

void FJ_NAME(fj_mpc_step)(const FJ_NAME(fj_joint) *jt, FJ_REAL *u_warm, FJ_REAL *dob, FJ_REAL *scratch,
                          const FJ_REAL x[2], const FJ_REAL x_d[2], FJ_REAL a_q_hat,
                          FJ_REAL theta_dot, FJ_NAME(fj_result) *res)
{
    int observer = 0;
    FJ_REAL xd[2];
    FJ_REAL tau_f_hat = (FJ_REAL)0;
    int finite;

    if ((dob != NULL) && (jt->dob_gain > (FJ_REAL)0)) {
        observer = 1;
    }
    xd[0] = x_d[0];
    xd[1] = (jt->uses_tau_d_dot != 0) ? x_d[1] : (FJ_REAL)0;
    finite = FJ_NAME(fj_finite)(x[0]) & FJ_NAME(fj_finite)(x[1]) & FJ_NAME(fj_finite)(xd[0]) &
             FJ_NAME(fj_finite)(xd[1]) & FJ_NAME(fj_finite)(a_q_hat);
    if (observer != 0) {
        finite &= FJ_NAME(fj_finite)(theta_dot);
    }
    if (finite == 0) {
        FJ_NAME(fj_mpc_reset)(jt, u_warm);
        res->tau_m = FJ_NAME(fj_clip)((FJ_REAL)0, jt->tau_m_min, jt->tau_m_max);
        res->u = (FJ_REAL)0;
        res->iterations = 0;
        res->status = FJ_STATUS_BAD_INPUT;
    } else {
        if (observer != 0) {
            tau_f_hat = FJ_NAME(fj_dob_update)(jt, dob, theta_dot);
        }
        FJ_NAME(fj_mpc_step_valid)(jt, u_warm, scratch, x, xd, a_q_hat + tau_f_hat, res);
    }
    if (observer != 0) {
        if ((res->status >= FJ_STATUS_BAD_INPUT) || (FJ_NAME(fj_finite)(tau_f_hat) == 0)) {
            FJ_NAME(fj_dob_reset)(dob);
            tau_f_hat = (FJ_REAL)0;
        } else {
            dob[4] = res->tau_m;  /* what the motor gets this tick */
            dob[5] = x[0];
        }
    }
    res->tau_f_hat = tau_f_hat;
}

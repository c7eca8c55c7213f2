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

/* The active-set method keeps minv = (A_FF)^-1, symmetric, as its lower triangle only: entry
 * (a, b) with b <= a at minv[a * m + b]. */

/* y = minv w for the nf x nf symmetric minv (lower triangle), summed over b in order. */
static void FJ_NAME(fj_symv)(const FJ_REAL *minv, int m, const FJ_REAL *w, int nf, FJ_REAL *y)
{
    int a;
    int b;
    for (a = 0; a < nf; ++a) {
        const FJ_REAL *row = &minv[a * m];
        FJ_REAL acc = row[0] * w[0];
        for (b = 1; b <= a; ++b) {
            acc += row[b] * w[b];
        }
        for (b = a + 1; b < nf; ++b) {
            acc += minv[(b * m) + a] * w[b];
        }
        y[a] = acc;
    }
}

/* Remove position k from the free set: Schur downdate of src = (A_FF)^-1 by its pivot row d
 * (gathered beforehand) into dst, compacting rows and columns (dst may be src: every write goes
 * to a lower-triangle position already read). Also compacts the packed moves uf and the index
 * list idx (nf entries each). */
static void FJ_NAME(fj_das_downdate)(const FJ_REAL *src, FJ_REAL *dst, int m, const FJ_REAL *d, int k,
                                     int nf, FJ_REAL *uf, unsigned char *idx)
{
    const FJ_REAL piv = d[k];
    int a;
    int b;
    for (a = 0; a < k; ++a) { /* rows before k keep their place */
        const FJ_REAL c = d[a] / piv;
        const FJ_REAL *in = &src[a * m];
        FJ_REAL *out = &dst[a * m];
        for (b = 0; b <= a; ++b) {
            out[b] = in[b] - (c * d[b]);
        }
    }
    for (a = k + 1; a < nf; ++a) { /* rows after k move up by one, columns after k left */
        const FJ_REAL c = d[a] / piv;
        const FJ_REAL *in = &src[a * m];
        FJ_REAL *out = &dst[(a - 1) * m];
        for (b = 0; b < k; ++b) {
            out[b] = in[b] - (c * d[b]);
        }
        for (b = k + 1; b <= a; ++b) {
            out[b - 1] = in[b] - (c * d[b]);
        }
        idx[a - 1] = idx[a];
        uf[a - 1] = uf[a];
    }
}

/* Append variable i to the free set: border minv = (A_FF)^-1 with column A[F, i]. w, y: nf
 * reals of workspace. Returns 0 (minv unchanged) when the bordered matrix is not numerically
 * positive definite. */
static int FJ_NAME(fj_das_border)(FJ_REAL *minv, int m, const FJ_REAL *am, int i, int nf,
                                  unsigned char *idx, FJ_REAL *w, FJ_REAL *y)
{
    const FJ_REAL *col = &am[i * m]; /* A is symmetric: row i is column i */
    FJ_REAL sig = col[i];
    int a;
    int ok = 0;
    for (a = 0; a < nf; ++a) {
        w[a] = col[idx[a]];
    }
    FJ_NAME(fj_symv)(minv, m, w, nf, y);
    for (a = 0; a < nf; ++a) {
        sig -= w[a] * y[a];
    }
    if (sig > (FJ_REAL)0) {
        FJ_REAL *last = &minv[nf * m];
        for (a = 0; a < nf; ++a) {
            const FJ_REAL c = y[a] / sig;
            FJ_REAL *row = &minv[a * m];
            int b;
            for (b = 0; b <= a; ++b) {
                row[b] += c * y[b];
            }
            last[a] = -c;
        }
        last[nf] = (FJ_REAL)1 / sig;
        idx[nf] = (unsigned char)i;
        ok = 1;
    }
    return ok;
}

/* Dual active-set method (Goldfarb-Idnani, specialised to bounds) for min 1/2 u'Au + g'u over
 * the box, A = 2H (jt->hs), started at the unconstrained optimum: u holds u* on entry and the
 * solution on return. Every iterate is optimal on its free set F with the other moves at their
 * bounds; minv = (A_FF)^-1 and the free moves uf are kept packed in free-set order, so a change
 * costs O(|F| m). Each step pushes the free move with the largest violation (jt->selection 0)
 * or the largest dual gain violation^2 / minv_pp (1) to its bound, dropping first any bound
 * whose multiplier would turn negative; at most jt->iterations changes. Last, one step of iterative refinement on the final free set
 * recomputes the free moves from the gradient g (not from the large u*), which keeps the float
 * result accurate. minv starts as the table (2H)^-1 and is copied out by the first downdate.
 * work: minv (m x m), then uf, w, y, lam (m each). Returns the number of changes. */
static int FJ_NAME(fj_box_das)(const FJ_NAME(fj_joint) *jt, FJ_REAL lo, FJ_REAL hi, FJ_REAL *u,
                               const FJ_REAL *g, FJ_REAL *work)
{
    const int m = jt->n_moves;
    const FJ_REAL *am = jt->hs;
    const FJ_REAL zero = (FJ_REAL)0;
    const FJ_REAL tol = jt->tol;
    const int gain = jt->selection; /* 1: largest dual gain, 0: largest violation */
    FJ_REAL *minv = &work[0];
    FJ_REAL *uf = &work[m * m];
    FJ_REAL *w = &work[(m * m) + m];
    FJ_REAL *y = &work[(m * m) + (2 * m)];
    FJ_REAL *lam = &work[(m * m) + (3 * m)];
    const FJ_REAL *cur = jt->hinv;    /* minv until the first downdate, then the work copy */
    unsigned char fidx[FJ_MAX_MOVES]; /* free moves, in minv order */
    unsigned char aidx[FJ_MAX_MOVES]; /* moves at a bound */
    signed char sgn[FJ_MAX_MOVES];    /* per active entry: +1 at the upper bound, -1 at the lower */
    int nf = m;
    int na = 0;
    int changes = 0;
    int searching = 1;
    int i;
    int a;
    int b;

    for (i = 0; i < m; ++i) {
        fidx[i] = (unsigned char)i;
        uf[i] = u[i];
    }
    while ((searching != 0) && (changes < jt->iterations)) {
        FJ_REAL best = zero;
        FJ_REAL s = zero;
        FJ_REAL lam_p = zero;
        int kp = -1;
        int adding = 1;
        for (a = 0; a < nf; ++a) {
            const FJ_REAL over = uf[a] - hi;
            const FJ_REAL under = lo - uf[a];
            if ((over > tol) || (under > tol)) {
                const FJ_REAL viol = (over > under) ? over : under;
                const FJ_REAL score = (gain != 0) ? ((viol * viol) / cur[(a * m) + a]) : viol;
                if ((kp < 0) || (score > best)) {
                    best = score;
                    kp = a;
                    s = (over > under) ? (FJ_REAL)1 : (FJ_REAL)-1;
                }
            }
        }
        if (kp < 0) {
            searching = 0;
        }
        while ((searching != 0) && (adding != 0) && (changes < jt->iterations)) {
            const int p = (int)fidx[kp];
            const FJ_REAL bound = (s > zero) ? hi : lo;
            const FJ_REAL *rowk = &cur[kp * m];
            FJ_REAL dpp;
            /* w = row kp of the symmetric minv: the step direction of the free moves */
            for (a = 0; a <= kp; ++a) {
                w[a] = rowk[a];
            }
            for (a = kp + 1; a < nf; ++a) {
                w[a] = cur[(a * m) + kp];
            }
            dpp = w[kp];
            if (!(dpp > zero)) {
                searching = 0; /* numerically singular: keep the current point */
            } else {
                const FJ_REAL t_full = (s * (uf[kp] - bound)) / dpp;
                FJ_REAL t_block = zero;
                FJ_REAL t;
                FJ_REAL st;
                int blocking = -1;
                for (b = 0; b < na; ++b) {
                    const FJ_REAL *row = &am[(int)aidx[b] * m];
                    FJ_REAL acc = row[fidx[0]] * w[0];
                    FJ_REAL rate;
                    for (a = 1; a < nf; ++a) {
                        acc += row[fidx[a]] * w[a];
                    }
                    rate = ((sgn[b] > 0) ? s : -s) * acc;
                    y[b] = rate;
                    if (rate < zero) {
                        const FJ_REAL ratio = lam[b] / -rate;
                        if ((blocking < 0) || (ratio < t_block)) {
                            t_block = ratio;
                            blocking = b;
                        }
                    }
                }
                t = ((blocking < 0) || (t_full <= t_block)) ? t_full : t_block;
                st = s * t;
                for (a = 0; a < nf; ++a) {
                    uf[a] -= st * w[a];
                }
                for (b = 0; b < na; ++b) {
                    lam[b] += t * y[b];
                }
                lam_p += t;
                ++changes;
                if ((blocking < 0) || (t_full <= t_block)) {
                    /* p reaches its bound: it leaves the free set */
                    FJ_NAME(fj_das_downdate)(cur, minv, m, w, kp, nf, uf, fidx);
                    cur = minv;
                    --nf;
                    aidx[na] = (unsigned char)p;
                    sgn[na] = (s > zero) ? (signed char)1 : (signed char)-1;
                    lam[na] = lam_p;
                    u[p] = bound;
                    ++na;
                    adding = 0;
                } else {
                    /* a multiplier reaches zero first: that bound is dropped, p stays at kp */
                    const int q = (int)aidx[blocking];
                    if (FJ_NAME(fj_das_border)(minv, m, am, q, nf, fidx, w, y) == 0) {
                        searching = 0;
                    } else {
                        uf[nf] = u[q];
                        ++nf;
                        --na; /* the last entry takes the dropped one's place */
                        aidx[blocking] = aidx[na];
                        sgn[blocking] = sgn[na];
                        lam[blocking] = lam[na];
                    }
                }
            }
        }
    }
    /* Iterative refinement on the final free set: u_F -= minv (A u + g)_F. */
    for (a = 0; a < nf; ++a) {
        u[fidx[a]] = uf[a];
    }
    for (a = 0; a < nf; ++a) {
        const FJ_REAL *row = &am[(int)fidx[a] * m];
        FJ_REAL acc = g[fidx[a]];
        for (b = 0; b < m; ++b) {
            acc += row[b] * u[b];
        }
        w[a] = acc;
    }
    FJ_NAME(fj_symv)(cur, m, w, nf, y);
    for (a = 0; a < nf; ++a) {
        u[fidx[a]] = uf[a] - y[a];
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
        FJ_NAME(fj_affine)(jt, jt->gx, jt->gr, x, x_d, c);
        *iterations = FJ_NAME(fj_box_das)(jt, lo, hi, u, c, &scratch[4 * m]);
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

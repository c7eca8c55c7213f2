/* fj_das_rows.inc: the dual active-set method on the box and the state rows (SPEC section 11),
 * compiled with FJ_WITH_STATE_ROWS and the active set or the explicit law. One precision of the fjgen runtime, included by fj_mpc_f32.c and
 * fj_mpc_f64.c (with FJ_REAL, FJ_BITS and FJ_NAME(name) defined) after fj_base.inc. No include guard. */

#if (FJ_WITH_ACTIVE_SET || FJ_WITH_EXPLICIT) && FJ_WITH_STATE_ROWS
/* The state-row code reads the state as xo: (tau, tau'), and for an offset-free joint (sc_td not
 * NULL, SPEC section 12) tau_d third, since the moves are then u - tau_d. */

/* State part of state row k's normalised prediction: fx . x, plus td tau_d with sc_td. */
static FJ_REAL FJ_NAME(fj_sc_offset)(const FJ_NAME(fj_joint) *jt, const FJ_REAL *xo, int k)
{
    const FJ_REAL *dat = &jt->sc_data[k * FJ_SC_DATA];
    FJ_REAL off = (dat[0] * xo[0]) + (dat[1] * xo[1]);
    if (jt->sc_td != NULL) {
        off += jt->sc_td[k] * xo[2];
    }
    return off;
}

/* Normalised prediction of state row k at the moves xs: rows[k] . u + fx . x (+ td tau_d). */
static FJ_REAL FJ_NAME(fj_sc_pred)(const FJ_NAME(fj_joint) *jt, const FJ_REAL *x, const FJ_REAL *xs, int k)
{
    const int m = jt->n_moves;
    const FJ_REAL *row = &jt->sc_rows[k * m];
    FJ_REAL acc = row[0] * xs[0];
    int b;
    for (b = 1; b < m; ++b) {
        acc += row[b] * xs[b];
    }
    acc += FJ_NAME(fj_sc_offset)(jt, x, k);
    return acc;
}

/* Slack (>= 0 when met) of constraint c of fj_state_das at the point xs: c < 2 m the bounds
 * (2 i: u_i <= hi, 2 i + 1: u_i >= lo), 2 m: sigma >= 0 (phase 2), then two per state row k
 * (upper, lower), its prediction rows[k] . u + fx . x normalised. */
static FJ_REAL FJ_NAME(fj_sc_slack)(const FJ_NAME(fj_joint) *jt, const FJ_REAL *x, FJ_REAL lo, FJ_REAL hi,
                                    const FJ_REAL *xs, int phase, int c)
{
    const int m = jt->n_moves;
    FJ_REAL s;
    if (c < (2 * m)) {
        const int i = c / 2;
        s = ((c % 2) == 0) ? (hi - xs[i]) : (xs[i] - lo);
    } else if (c == (2 * m)) {
        s = xs[m];
    } else {
        const int k = (c - (2 * m) - 1) / 2;
        const FJ_REAL *dat = &jt->sc_data[k * FJ_SC_DATA];
        const FJ_REAL acc = FJ_NAME(fj_sc_pred)(jt, x, xs, k);
        s = (((c - (2 * m) - 1) % 2) == 0) ? (dat[3] - acc) : (acc - dat[2]);
        if (phase == 2) {
            s += dat[4] * xs[m];
        }
    }
    return s;
}

/* 1 when state row k alone cannot be met by any moves in the box: its prediction's least value
 * over the box lies above its upper bound, or its largest below its lower bound (by more than
 * the tolerance). Proves the hard problem infeasible without a change. */
static int FJ_NAME(fj_sc_row_infeasible)(const FJ_NAME(fj_joint) *jt, const FJ_REAL *x, FJ_REAL lo, FJ_REAL hi,
                                         int k)
{
    const int m = jt->n_moves;
    const FJ_REAL *row = &jt->sc_rows[k * m];
    const FJ_REAL *dat = &jt->sc_data[k * FJ_SC_DATA];
    const FJ_REAL off = FJ_NAME(fj_sc_offset)(jt, x, k);
    FJ_REAL vmin = (row[0] >= (FJ_REAL)0) ? (row[0] * lo) : (row[0] * hi);
    FJ_REAL vmax = (row[0] >= (FJ_REAL)0) ? (row[0] * hi) : (row[0] * lo);
    int b;
    for (b = 1; b < m; ++b) {
        vmin += (row[b] >= (FJ_REAL)0) ? (row[b] * lo) : (row[b] * hi);
        vmax += (row[b] >= (FJ_REAL)0) ? (row[b] * hi) : (row[b] * lo);
    }
    vmin += off;
    vmax += off;
    return (((dat[3] - vmin) < -jt->tol) || ((vmax - dat[2]) < -jt->tol)) ? 1 : 0;
}

/* Entry (a, b) of the Hessian of fj_state_das's variables: A = 2H on the moves, 2 rho on sigma
 * (variable m), no coupling between them. */
static FJ_REAL FJ_NAME(fj_sc_hess)(const FJ_NAME(fj_joint) *jt, int a, int b)
{
    const int m = jt->n_moves;
    FJ_REAL v = (FJ_REAL)0;
    if ((a < m) && (b < m)) {
        v = jt->hs[(a * m) + b];
    } else if ((a == m) && (b == m)) {
        v = jt->sc_rho2;
    } else {
        /* a move and sigma: not coupled */
    }
    return v;
}

/* Component i of the normal of constraint c in the form n . x >= d (the numbering of
 * fj_sc_slack): -1 / +1 on the variable of an upper / lower bound, +1 on sigma for sigma >= 0,
 * -row / +row for a state row's upper / lower side and, in phase 2, its scale on sigma. */
static FJ_REAL FJ_NAME(fj_sc_normal)(const FJ_NAME(fj_joint) *jt, int phase, int c, int i)
{
    const int m = jt->n_moves;
    FJ_REAL v = (FJ_REAL)0;
    if (c < (2 * m)) {
        if ((c / 2) == i) {
            v = ((c % 2) == 0) ? (FJ_REAL)-1 : (FJ_REAL)1;
        }
    } else if (c == (2 * m)) {
        if (i == m) {
            v = (FJ_REAL)1;
        }
    } else {
        const int k = (c - (2 * m) - 1) / 2;
        if (i < m) {
            const FJ_REAL e = jt->sc_rows[(k * m) + i];
            v = (((c - (2 * m) - 1) % 2) == 0) ? -e : e;
        } else if (phase == 2) {
            v = jt->sc_data[(k * FJ_SC_DATA) + 4];
        } else {
            /* phase 1 has no sigma */
        }
    }
    return v;
}

/* out = M v for the symmetric nf x nf matrix M of which the lower triangle is kept (stride ld),
 * each sum from zero, left to right. */
static void FJ_NAME(fj_sc_symv)(const FJ_REAL *mat, int ld, int nf, const FJ_REAL *v, FJ_REAL *out)
{
    int a;
    int b;
    for (a = 0; a < nf; ++a) {
        const FJ_REAL *row = &mat[a * ld];
        FJ_REAL acc = (FJ_REAL)0;
        for (b = 0; b <= a; ++b) {
            acc += row[b] * v[b];
        }
        for (b = a + 1; b < nf; ++b) {
            acc += mat[(b * ld) + a] * v[b];
        }
        out[a] = acc;
    }
}

/* out = S v for the k x k matrix S (stride ld), each sum from zero, left to right. */
static void FJ_NAME(fj_sc_kmv)(const FJ_REAL *sm, int ld, int k, const FJ_REAL *v, FJ_REAL *out)
{
    int a;
    int b;
    for (a = 0; a < k; ++a) {
        const FJ_REAL *row = &sm[a * ld];
        FJ_REAL acc = (FJ_REAL)0;
        for (b = 0; b < k; ++b) {
            acc += row[b] * v[b];
        }
        out[a] = acc;
    }
}

/* The working set of fj_state_das and its factors, which its phases below update. The free
 * variables F (fidx, in Minv order; sigma is variable m in phase 2), the active bounds (bcon,
 * constraint numbers, multipliers lb) and the active rows (rcon, in W's column order, multipliers
 * lr); Minv = (A_FF)^-1 (lower triangle), W = Minv E_F' (|F| x k) and S^-1, the inverse of the
 * k x k Schur complement E_F W, all with leading dimension n1 = m + 1; the iterate xs; the work
 * vectors z, q, nv, rr, rb of a step; one flag per constraint in act. */
typedef struct {
    FJ_REAL *mi;
    FJ_REAL *wm;
    FJ_REAL *sm;
    FJ_REAL *xs;
    FJ_REAL *z;
    FJ_REAL *q;
    FJ_REAL *nv;
    FJ_REAL *rr; /* rates of the active rows' multipliers */
    FJ_REAL *rb; /* rates of the active bounds' multipliers */
    FJ_REAL *lb; /* multipliers of the active bounds */
    FJ_REAL *lr; /* multipliers of the active rows */
    FJ_REAL *act; /* 1: constraint c is in the working set */
    unsigned char fidx[FJ_MAX_MOVES + 1]; /* free variables, in Minv order */
    unsigned char bcon[FJ_MAX_MOVES + 1]; /* active bounds (constraint numbers) */
    int rcon[FJ_MAX_MOVES + 1];           /* active rows (constraint numbers), in W's column order */
    int n1;    /* m + 1, the leading dimension */
    int phase; /* 1: the hard problem, 2: the relaxation */
    int nf;    /* free variables */
    int nb;    /* active bounds */
    int k;     /* active rows */
} FJ_NAME(fj_sc_work);

/* Start (or restart) the search of a phase from the unconstrained optimum u with an empty working
 * set: Minv the table (2H)^-1; in the relaxation (phase 2) sigma joins as variable m, started at
 * its own optimum -w / (2 rho) with Minv_mm = 1 / (2 rho). */
static void FJ_NAME(fj_sc_start)(const FJ_NAME(fj_joint) *jt, const FJ_REAL *u, FJ_NAME(fj_sc_work) *w)
{
    const int m = jt->n_moves;
    const int n1 = w->n1;
    const int n = (w->phase == 1) ? m : n1;
    const int ncon = (2 * m) + 1 + (2 * jt->sc_count);
    const FJ_REAL zero = (FJ_REAL)0;
    int a;
    int b;
    for (a = 0; a < n; ++a) {
        w->fidx[a] = (unsigned char)a;
        w->xs[a] = (a < m) ? u[a] : -(jt->sc_weight / jt->sc_rho2);
        for (b = 0; b <= a; ++b) {
            w->mi[(a * n1) + b] = (a < m) ? jt->hinv[(a * m) + b] : zero;
        }
    }
    if (w->phase == 2) {
        w->mi[(m * n1) + m] = jt->sc_inv_rho2;
    }
    for (a = 0; a < ncon; ++a) {
        w->act[a] = zero;
    }
    w->nf = n;
    w->nb = 0;
    w->k = 0;
}

/* The constraint to add next, -1 when every one holds to within jt->tol: the most violated
 * bound of a free variable (and sigma >= 0) first, its position in F in *kp; only when the box
 * holds, the most violated side of an inactive row's prediction (widened by sigma in phase 2).
 * Constraint numbers: 2 i the upper and 2 i + 1 the lower bound of move i, 2 m sigma >= 0,
 * 2 m + 1 + 2 j the upper and 2 m + 2 + 2 j the lower side of row j. */
static int FJ_NAME(fj_sc_pick)(const FJ_NAME(fj_joint) *jt, const FJ_REAL *x, FJ_REAL lo, FJ_REAL hi,
                               const FJ_NAME(fj_sc_work) *w, int *kp)
{
    const int m = jt->n_moves;
    const FJ_REAL zero = (FJ_REAL)0;
    const FJ_REAL *xs = w->xs;
    FJ_REAL best = -jt->tol;
    int p = -1;
    int a;
    for (a = 0; a < w->nf; ++a) { /* the bounds of the free variables (and sigma >= 0) first */
        const int i = (int)w->fidx[a];
        if (i < m) {
            const FJ_REAL su = hi - xs[i];
            const FJ_REAL sl = xs[i] - lo;
            if (su < best) {
                best = su;
                p = 2 * i;
                *kp = a;
            }
            if (sl < best) {
                best = sl;
                p = (2 * i) + 1;
                *kp = a;
            }
        } else if (xs[m] < best) {
            best = xs[m];
            p = 2 * m;
            *kp = a;
        } else {
            /* sigma holds */
        }
    }
    if (p < 0) { /* the box holds: each row's prediction, both sides */
        int j;
        for (j = 0; j < jt->sc_count; ++j) {
            const int cu = (2 * m) + 1 + (2 * j);
            if ((w->act[cu] == zero) && (w->act[cu + 1] == zero)) {
                const FJ_REAL *dat = &jt->sc_data[j * FJ_SC_DATA];
                const FJ_REAL acc = FJ_NAME(fj_sc_pred)(jt, x, xs, j);
                FJ_REAL su = dat[3] - acc;
                FJ_REAL sl = acc - dat[2];
                if (w->phase == 2) {
                    su += dat[4] * xs[m];
                    sl += dat[4] * xs[m];
                }
                if (su < best) {
                    best = su;
                    p = cu;
                }
                if (sl < best) {
                    best = sl;
                    p = cu + 1;
                }
            }
        }
    }
    return p;
}

/* The step towards constraint p (a bound: its variable at position kp of F): its normal on F in
 * nv, q = Minv nv, rr = S^-1 W' nv (W' nv in rb first), z = q - W rr, the move of the free
 * variables per unit step; returns delta = nv . z, and in *qn n' A^-1 n, the scale a delta below
 * sc_rtol times it counts as zero (p dependent on the working set). */
static FJ_REAL FJ_NAME(fj_sc_direction)(const FJ_NAME(fj_joint) *jt, FJ_NAME(fj_sc_work) *w, int p, int kp,
                                        FJ_REAL *qn)
{
    const int m = jt->n_moves;
    const int n1 = w->n1;
    const int nf = w->nf;
    const int k = w->k;
    const FJ_REAL zero = (FJ_REAL)0;
    const FJ_REAL *mi = w->mi;
    const FJ_REAL *wm = w->wm;
    FJ_REAL *z = w->z;
    FJ_REAL *q = w->q;
    FJ_REAL *nv = w->nv;
    FJ_REAL *rr = w->rr;
    FJ_REAL *rb = w->rb;
    FJ_REAL delta = zero;
    int a;
    int j;
    if (p <= (2 * m)) {
        const FJ_REAL sg = FJ_NAME(fj_sc_normal)(jt, w->phase, p, (int)w->fidx[kp]);
        const int i = (int)w->fidx[kp];
        for (a = 0; a < nf; ++a) {
            nv[a] = zero;
            if (kp >= a) {
                q[a] = sg * mi[(kp * n1) + a];
            } else {
                q[a] = sg * mi[(a * n1) + kp];
            }
        }
        nv[kp] = sg;
        for (j = 0; j < k; ++j) {
            rb[j] = sg * wm[(kp * n1) + j];
        }
        *qn = (i < m) ? jt->hinv[(i * m) + i] : jt->sc_inv_rho2;
    } else {
        const int kr = (p - (2 * m) - 1) / 2;
        const FJ_REAL *prow = &jt->sc_rows[kr * m];
        int upper = 0;
        if (((p - (2 * m) - 1) % 2) == 0) {
            upper = 1;
        }
        for (a = 0; a < nf; ++a) { /* fj_sc_normal of p on the free variables */
            const int ia = (int)w->fidx[a];
            if (ia == m) {
                nv[a] = jt->sc_data[(kr * FJ_SC_DATA) + 4];
            } else if (upper != 0) {
                nv[a] = -prow[ia];
            } else {
                nv[a] = prow[ia];
            }
        }
        FJ_NAME(fj_sc_symv)(mi, n1, nf, nv, q);
        for (j = 0; j < k; ++j) {
            FJ_REAL acc = zero;
            for (a = 0; a < nf; ++a) {
                acc += wm[(a * n1) + j] * nv[a];
            }
            rb[j] = acc;
        }
        *qn = jt->sc_data[(kr * FJ_SC_DATA) + ((w->phase == 1) ? 5 : 6)];
    }
    FJ_NAME(fj_sc_kmv)(w->sm, n1, k, rb, rr); /* rr = S^-1 W' nv */
    for (a = 0; a < nf; ++a) { /* z = q - W rr, delta = nv . z */
        FJ_REAL acc = q[a];
        for (j = 0; j < k; ++j) {
            acc -= wm[(a * n1) + j] * rr[j];
        }
        z[a] = acc;
        delta += nv[a] * z[a];
    }
    return delta;
}

/* The rates at which the active constraints' multipliers fall along the step towards p: the
 * bounds' n_p - A z - E' rr on their variable, in rb, the rows' in rr; returns the one whose
 * multiplier reaches zero first (an active bound b as b, an active row j as nb + j; -1: none)
 * and its step length in *t1. */
static int FJ_NAME(fj_sc_blocking)(const FJ_NAME(fj_joint) *jt, FJ_NAME(fj_sc_work) *w, int p, FJ_REAL *t1)
{
    const int m = jt->n_moves;
    const int nf = w->nf;
    const int nb = w->nb;
    const int k = w->k;
    const FJ_REAL zero = (FJ_REAL)0;
    const FJ_REAL *z = w->z;
    const FJ_REAL *rr = w->rr;
    FJ_REAL *rb = w->rb;
    int blk = -1;
    int a;
    int b;
    int j;
    for (b = 0; b < nb; ++b) { /* the bounds' rates: n_p - A z - E' rr on their variable */
        const int c = (int)w->bcon[b];
        int i = m;
        if (c < (2 * m)) {
            i = c / 2;
        }
        FJ_REAL acc = zero; /* a bound candidate's normal is zero off its own variable */
        if (p > (2 * m)) {
            acc = FJ_NAME(fj_sc_normal)(jt, w->phase, p, i);
        }
        if (i < m) { /* (A z)_i: sigma (free or not) is not coupled to a move */
            const FJ_REAL *hr = &jt->hs[i * m];
            for (a = 0; a < nf; ++a) {
                const int ia = (int)w->fidx[a];
                if (ia < m) {
                    acc -= hr[ia] * z[a];
                }
            }
        }
        for (j = 0; j < k; ++j) {
            acc -= FJ_NAME(fj_sc_normal)(jt, w->phase, w->rcon[j], i) * rr[j];
        }
        if ((c < (2 * m)) && ((c % 2) == 0)) { /* an upper bound's normal is -1 */
            acc = -acc;
        }
        rb[b] = acc;
        if (rb[b] > zero) {
            const FJ_REAL ratio = w->lb[b] / rb[b];
            if ((blk < 0) || (ratio < *t1)) {
                *t1 = ratio;
                blk = b;
            }
        }
    }
    for (j = 0; j < k; ++j) {
        if (rr[j] > zero) {
            const FJ_REAL ratio = w->lr[j] / rr[j];
            if ((blk < 0) || (ratio < *t1)) {
                *t1 = ratio;
                blk = nb + j;
            }
        }
    }
    return blk;
}

/* S^-1 += rr (rr / delta)': a row joins (bordered below) or a free variable leaves, k x k. */
static void FJ_NAME(fj_sc_rank1)(FJ_NAME(fj_sc_work) *w, FJ_REAL delta)
{
    const int n1 = w->n1;
    const int k = w->k;
    const FJ_REAL *rr = w->rr;
    FJ_REAL *q = w->q;
    FJ_REAL *sm = w->sm;
    int a;
    int b;
    int j;
    for (j = 0; j < k; ++j) {
        q[j] = rr[j] / delta;
    }
    for (a = 0; a < k; ++a) {
        for (b = 0; b < k; ++b) {
            sm[(a * n1) + b] += rr[a] * q[b];
        }
    }
}

/* Bound p joins: variable fidx[kp] reaches its bound and leaves F: Minv_ab - w_a w_b / w_kp and
 * W_a -= (w_a / w_kp) W_kp over the others, w = Minv's column kp; S loses W_kp W_kp' / w_kp:
 * S^-1 += rr rr' / delta. lam_p: the multiplier it joins with. */
static void FJ_NAME(fj_sc_bound_joins)(const FJ_NAME(fj_joint) *jt, FJ_NAME(fj_sc_work) *w, int p, int kp,
                                       FJ_REAL delta, FJ_REAL lam_p, FJ_REAL lo, FJ_REAL hi)
{
    const int m = jt->n_moves;
    const int n1 = w->n1;
    const int nf = w->nf;
    const int k = w->k;
    const int i = (int)w->fidx[kp];
    FJ_REAL *mi = w->mi;
    FJ_REAL *wm = w->wm;
    FJ_REAL *z = w->z;
    FJ_REAL *nv = w->nv;
    FJ_REAL *rr = w->rr;
    FJ_REAL d;
    int ar = 0;
    int a;
    int b;
    int j;
    FJ_NAME(fj_sc_rank1)(w, delta);
    for (a = 0; a < nf; ++a) {
        if (kp >= a) {
            nv[a] = mi[(kp * n1) + a];
        } else {
            nv[a] = mi[(a * n1) + kp];
        }
    }
    d = nv[kp];
    for (a = 0; a < nf; ++a) {
        z[a] = nv[a] / d;
    }
    for (j = 0; j < k; ++j) {
        rr[j] = wm[(kp * n1) + j];
    }
    for (a = 0; a < nf; ++a) {
        if (a != kp) {
            int br = 0;
            for (b = 0; b <= a; ++b) {
                if (b != kp) {
                    mi[(ar * n1) + br] = mi[(a * n1) + b] - (z[a] * nv[b]);
                    ++br;
                }
            }
            for (j = 0; j < k; ++j) {
                wm[(ar * n1) + j] = wm[(a * n1) + j] - (z[a] * rr[j]);
            }
            w->fidx[ar] = w->fidx[a];
            ++ar;
        }
    }
    w->nf = nf - 1;
    if (p < (2 * m)) {
        w->xs[i] = ((p % 2) == 0) ? hi : lo;
    } else {
        w->xs[m] = (FJ_REAL)0;
    }
    w->bcon[w->nb] = (unsigned char)p;
    w->lb[w->nb] = lam_p;
    w->nb += 1;
    w->act[p] = (FJ_REAL)1;
}

/* Row p joins: its column of W is q = Minv n_F, S^-1 is bordered; it holds where the step put it.
 * lam_p: the multiplier it joins with. */
static void FJ_NAME(fj_sc_row_joins)(FJ_NAME(fj_sc_work) *w, int p, FJ_REAL delta, FJ_REAL lam_p)
{
    const int n1 = w->n1;
    const int k = w->k;
    const FJ_REAL *q = w->q;
    FJ_REAL *sm = w->sm;
    int a;
    for (a = 0; a < w->nf; ++a) {
        w->wm[(a * n1) + k] = q[a];
    }
    FJ_NAME(fj_sc_rank1)(w, delta); /* S^-1 bordered: q holds rr / delta now */
    for (a = 0; a < k; ++a) {
        sm[(a * n1) + k] = -q[a];
        sm[(k * n1) + a] = -q[a];
    }
    sm[(k * n1) + k] = (FJ_REAL)1 / delta;
    w->rcon[k] = p;
    w->lr[k] = lam_p;
    w->k = k + 1;
    w->act[p] = (FJ_REAL)1;
}

/* Active bound blk gives way: its variable iq joins F (Minv bordered with w = A_F,iq, y = Minv w,
 * sig = A_iq,iq - w . y; W bordered alike, S^-1 downdated); the last bound takes its place.
 * Returns 0 (nothing changed) when sig is not positive: the bordered A_FF is numerically
 * singular. */
static int FJ_NAME(fj_sc_bound_leaves)(const FJ_NAME(fj_joint) *jt, FJ_NAME(fj_sc_work) *w, int blk)
{
    const int m = jt->n_moves;
    const int n1 = w->n1;
    const int nf = w->nf;
    const int k = w->k;
    const int c = (int)w->bcon[blk];
    int iq = m;
    if (c < (2 * m)) {
        iq = c / 2;
    }
    const int last = w->nb - 1;
    const FJ_REAL zero = (FJ_REAL)0;
    const FJ_REAL one = (FJ_REAL)1;
    FJ_REAL *mi = w->mi;
    FJ_REAL *wm = w->wm;
    FJ_REAL *sm = w->sm;
    FJ_REAL *z = w->z;
    FJ_REAL *q = w->q;
    FJ_REAL *nv = w->nv;
    FJ_REAL *rr = w->rr;
    FJ_REAL *rb = w->rb;
    FJ_REAL sig = FJ_NAME(fj_sc_hess)(jt, iq, iq);
    int ok = 0;
    int a;
    for (a = 0; a < nf; ++a) {
        nv[a] = FJ_NAME(fj_sc_hess)(jt, iq, (int)w->fidx[a]);
    }
    FJ_NAME(fj_sc_symv)(mi, n1, nf, nv, q);
    for (a = 0; a < nf; ++a) {
        sig -= nv[a] * q[a];
    }
    if (sig > zero) {
        int b;
        int j;
        for (j = 0; j < k; ++j) { /* (w' W - E_iq) / sig */
            FJ_REAL acc = -FJ_NAME(fj_sc_normal)(jt, w->phase, w->rcon[j], iq);
            for (a = 0; a < nf; ++a) {
                acc += nv[a] * wm[(a * n1) + j];
            }
            z[j] = acc / sig;
        }
        if (k > 0) { /* S gains sig z z': S^-1 -= sig s s' / (1 + sig z . s), s = S^-1 z */
            FJ_REAL den = one;
            FJ_NAME(fj_sc_kmv)(sm, n1, k, z, rr);
            for (j = 0; j < k; ++j) {
                den += sig * (z[j] * rr[j]);
            }
            for (a = 0; a < k; ++a) {
                rb[a] = (sig * rr[a]) / den;
            }
            for (a = 0; a < k; ++a) {
                for (b = 0; b < k; ++b) {
                    sm[(a * n1) + b] -= rb[a] * rr[b];
                }
            }
        }
        for (a = 0; a < nf; ++a) {
            rb[a] = q[a] / sig;
            for (b = 0; b <= a; ++b) {
                mi[(a * n1) + b] += rb[a] * q[b];
            }
            for (j = 0; j < k; ++j) {
                wm[(a * n1) + j] += q[a] * z[j];
            }
        }
        for (a = 0; a < nf; ++a) {
            mi[(nf * n1) + a] = -rb[a];
        }
        mi[(nf * n1) + nf] = one / sig;
        for (j = 0; j < k; ++j) {
            wm[(nf * n1) + j] = -z[j];
        }
        w->fidx[nf] = (unsigned char)iq;
        w->nf = nf + 1;
        w->act[c] = zero;
        w->bcon[blk] = w->bcon[last]; /* the last bound takes its place */
        w->lb[blk] = w->lb[last];
        w->nb = last;
        ok = 1;
    }
    return ok;
}

/* Active row jr gives way: S^-1 without row and column jr, its column of W leaves; the last row
 * takes its place. */
static void FJ_NAME(fj_sc_row_leaves)(FJ_NAME(fj_sc_work) *w, int jr)
{
    const int n1 = w->n1;
    const int k = w->k;
    const int last = k - 1;
    FJ_REAL *sm = w->sm;
    FJ_REAL *wm = w->wm;
    FJ_REAL *z = w->z;
    const FJ_REAL sjj = sm[(jr * n1) + jr];
    int a;
    int b;
    w->act[w->rcon[jr]] = (FJ_REAL)0;
    for (a = 0; a < k; ++a) {
        z[a] = sm[(a * n1) + jr];
    }
    for (a = 0; a < k; ++a) { /* S^-1 without row and column jr */
        if (a != jr) {
            for (b = 0; b < k; ++b) {
                if (b != jr) {
                    sm[(a * n1) + b] -= z[a] * (z[b] / sjj);
                }
            }
        }
    }
    for (b = 0; b < k; ++b) {
        sm[(jr * n1) + b] = sm[(last * n1) + b];
    }
    for (a = 0; a < k; ++a) {
        sm[(a * n1) + jr] = sm[(a * n1) + last];
    }
    sm[(jr * n1) + jr] = sm[(last * n1) + last];
    for (a = 0; a < w->nf; ++a) {
        wm[(a * n1) + jr] = wm[(a * n1) + last];
    }
    w->rcon[jr] = w->rcon[last];
    w->lr[jr] = w->lr[last];
    w->k = last;
}

/* One step of iterative refinement on the final working set of phase 1, from the gradient g = G:
 * with r = (A x + g)_F (in z) and s the active rows' slacks, mu = S^-1 (W' r - s) (in rr) and
 * x_F += W mu - Minv r (in q); the bounds hold exactly already. */
static void FJ_NAME(fj_sc_refine)(const FJ_NAME(fj_joint) *jt, const FJ_REAL *x, FJ_REAL lo, FJ_REAL hi,
                                  const FJ_REAL *g, FJ_NAME(fj_sc_work) *w)
{
    const int m = jt->n_moves;
    const int n1 = w->n1;
    const int nf = w->nf;
    const int k = w->k;
    const FJ_REAL zero = (FJ_REAL)0;
    const FJ_REAL *wm = w->wm;
    FJ_REAL *xs = w->xs;
    FJ_REAL *z = w->z;
    FJ_REAL *rr = w->rr;
    FJ_REAL *rb = w->rb;
    FJ_REAL *q = w->q;
    int a;
    int b;
    int j;
    for (a = 0; a < nf; ++a) {
        const int i = (int)w->fidx[a];
        const FJ_REAL *hr = &jt->hs[i * m];
        FJ_REAL acc = g[i];
        for (b = 0; b < m; ++b) {
            acc += hr[b] * xs[b];
        }
        z[a] = acc;
    }
    for (j = 0; j < k; ++j) {
        FJ_REAL acc = zero;
        for (a = 0; a < nf; ++a) {
            acc += wm[(a * n1) + j] * z[a];
        }
        rb[j] = acc - FJ_NAME(fj_sc_slack)(jt, x, lo, hi, xs, w->phase, w->rcon[j]);
    }
    FJ_NAME(fj_sc_kmv)(w->sm, n1, k, rb, rr);
    FJ_NAME(fj_sc_symv)(w->mi, n1, nf, z, q);
    for (a = 0; a < nf; ++a) {
        FJ_REAL acc = zero;
        for (j = 0; j < k; ++j) {
            acc += wm[(a * n1) + j] * rr[j];
        }
        xs[w->fidx[a]] += acc - q[a];
    }
}

/* Dual active-set method of Goldfarb and Idnani on the box and the state rows (SPEC section
 * 11), for min 1/2 x'Ax + g'x, A = 2H: u holds the unconstrained optimum on entry and the
 * solution on return. The working set is kept as the box solver keeps it, plus the active state
 * rows (fj_sc_work): the free variables F with the inverse Minv of A_FF, bordered and downdated as
 * a bound leaves or joins (O(|F|^2)), and for the k active rows, normals E_F on F, W = Minv E_F'
 * and the inverse of the k x k Schur complement S = E_F W (k is small: the rows that hold with
 * equality); each change is a rank-one update of the three, O(|F|^2 + k |F| + k^2). A step
 * towards constraint p (fj_sc_pick) with normal n moves the free variables by
 * z = Minv n_F - W S^-1 W' n_F (fj_sc_direction) and the multipliers of the rows by -S^-1 W' n_F,
 * those of the bounds by what keeps A x + g in the span of the normals (fj_sc_blocking). Its
 * phases: a bound joins, a row joins, a bound leaves, a row leaves (fj_sc_bound_joins,
 * fj_sc_row_joins, fj_sc_bound_leaves, fj_sc_row_leaves); the refinement; the relaxation.
 * A violated bound of a free variable is taken before any row, so a tick whose rows hold at the
 * box optimum costs what the box solver costs, and the rows are scanned only once the box
 * holds. Phase 1 is the hard problem (skipped when one state row alone is out of reach of the
 * box, fj_sc_row_infeasible). A violated constraint whose normal lies in the span of the
 * working set (z = 0) while no multiplier can give way proves it infeasible; phase 2 then solves
 * the relaxation with one shared slack sigma (variable m; rows widened by sigma times their
 * scale, cost w sigma + rho sigma^2) from scratch (fj_sc_start), with the changes left. At most
 * jt->iterations changes in all. Once phase 1 ends, one step of iterative refinement from the
 * gradient g = G (fj_sc_refine) puts the free variables back on the working set's
 * equality-constrained optimum (not in phase 2, whose multipliers are of the order of w).
 * *relaxed: 1 when phase 2 ended with sigma > 0.
 * scratch (FJ_SCRATCH_LEN_SC reals) from 4 m on: Minv, W, S^-1 ((m+1)^2 each), xs, z, q, nv, rr,
 * rb, lb, lr (m+1 each), then one flag per constraint (2 m + 1 + 2 rows). Returns the number of
 * changes. */
static int FJ_NAME(fj_state_das)(const FJ_NAME(fj_joint) *jt, const FJ_REAL *x, FJ_REAL lo, FJ_REAL hi,
                                 FJ_REAL *u, const FJ_REAL *g, FJ_REAL *scratch, int *relaxed)
{
    const int m = jt->n_moves;
    const int n1 = m + 1;
    const FJ_REAL zero = (FJ_REAL)0;
    /* the carve FJ_SCRATCH_LEN_SC counts: FJ_SCRATCH_LEN(m), FJ_SC_SCRATCH_BLOCKS blocks,
     * FJ_SC_SCRATCH_VECTORS vectors numbered 0 .. 7, FJ_SC_SCRATCH_FLAGS(m, sc_count) flags */
    FJ_REAL *vec = &scratch[FJ_SCRATCH_LEN(m) + (FJ_SC_SCRATCH_BLOCKS * n1 * n1)];
    FJ_NAME(fj_sc_work) w;
    int changes = 0;
    int done = 0;
    int a;
    int j;

    w.mi = &scratch[FJ_SCRATCH_LEN(m)];
    w.wm = &scratch[FJ_SCRATCH_LEN(m) + (n1 * n1)];
    w.sm = &scratch[FJ_SCRATCH_LEN(m) + (2 * n1 * n1)];
    w.xs = &vec[0];
    w.z = &vec[n1];
    w.q = &vec[2 * n1];
    w.nv = &vec[3 * n1];
    w.rr = &vec[4 * n1];
    w.rb = &vec[5 * n1];
    w.lb = &vec[6 * n1];
    w.lr = &vec[7 * n1];
    w.act = &vec[FJ_SC_SCRATCH_VECTORS * n1];
    w.n1 = n1;
    w.phase = 1;
    w.nf = 0; /* fj_sc_start sets the working set; the counts start empty */
    w.nb = 0;
    w.k = 0;
    *relaxed = 0;
    for (j = 0; (j < jt->sc_count) && (w.phase == 1); ++j) {
        if (FJ_NAME(fj_sc_row_infeasible)(jt, x, lo, hi, j) != 0) {
            w.phase = 2; /* one row alone is out of reach: straight to the relaxation */
        }
    }
    while (done == 0) {
        int infeasible = 0;
        int failed = 0;
        int searching = 1;
        FJ_NAME(fj_sc_start)(jt, u, &w);
        while ((searching != 0) && (changes < jt->iterations)) {
            FJ_REAL lam_p = zero;
            int kp = -1;
            int added = 0;
            const int p = FJ_NAME(fj_sc_pick)(jt, x, lo, hi, &w, &kp);
            if (p < 0) {
                searching = 0;
            }
            while ((searching != 0) && (added == 0) && (changes < jt->iterations)) {
                FJ_REAL qn;
                FJ_REAL t1 = zero;
                const FJ_REAL delta = FJ_NAME(fj_sc_direction)(jt, &w, p, kp, &qn);
                const int blk = FJ_NAME(fj_sc_blocking)(jt, &w, p, &t1);
                int full = 0;
                if ((w.k < w.nf) && (delta > (jt->sc_rtol * qn))) {
                    full = 1;
                }
                if ((full == 0) && (blk < 0)) {
                    infeasible = 1;
                    searching = 0;
                } else {
                    FJ_REAL step = t1;
                    int add = 0;
                    if (full != 0) {
                        const FJ_REAL t2 = -FJ_NAME(fj_sc_slack)(jt, x, lo, hi, w.xs, w.phase, p) / delta;
                        if ((blk < 0) || (t2 <= t1)) {
                            step = t2;
                            add = 1;
                        }
                    }
                    ++changes;
                    if (full != 0) {
                        for (a = 0; a < w.nf; ++a) {
                            w.xs[w.fidx[a]] += step * w.z[a];
                        }
                    }
                    for (a = 0; a < w.nb; ++a) {
                        w.lb[a] -= step * w.rb[a];
                    }
                    for (j = 0; j < w.k; ++j) {
                        w.lr[j] -= step * w.rr[j];
                    }
                    lam_p += step;
                    if ((add != 0) && (p <= (2 * m))) {
                        FJ_NAME(fj_sc_bound_joins)(jt, &w, p, kp, delta, lam_p, lo, hi);
                        added = 1;
                    } else if (add != 0) {
                        FJ_NAME(fj_sc_row_joins)(&w, p, delta, lam_p);
                        added = 1;
                    } else if (blk < w.nb) {
                        if (FJ_NAME(fj_sc_bound_leaves)(jt, &w, blk) == 0) {
                            failed = 1;
                            searching = 0;
                        }
                    } else {
                        FJ_NAME(fj_sc_row_leaves)(&w, blk - w.nb);
                    }
                }
            }
        }
        if ((infeasible != 0) && (w.phase == 1)) {
            w.phase = 2; /* the relaxation, from scratch with the changes left */
        } else {
            done = 1;
            if ((infeasible == 0) && (failed == 0) && ((w.nb + w.k) > 0) && (w.phase == 1)) {
                FJ_NAME(fj_sc_refine)(jt, x, lo, hi, g, &w);
            }
        }
    }
    if ((w.phase == 2) && (w.xs[m] > zero)) {
        *relaxed = 1;
    }
    for (a = 0; a < m; ++a) {
        u[a] = FJ_NAME(fj_clip)(w.xs[a], lo, hi);
    }
    return changes;
}

/* The state-row solve after the fast path (fj_mpc_solve): from the unconstrained optimum (in
 * scratch[m .. 2 m), copied to u), with G in its place for the refinement; xo what the rows read
 * of the state (fj_sc_offset). Returns FJ_STATUS_CONSTRAINED, or FJ_STATUS_STATE_BOUND_RELAXED
 * when only the relaxation met the rows; the changes in *iterations. */
static int FJ_NAME(fj_das_rows_solve)(const FJ_NAME(fj_joint) *jt, const FJ_REAL x[2], const FJ_REAL x_d[2],
                                      const FJ_REAL *xo, FJ_REAL lo, FJ_REAL hi, FJ_REAL *u, FJ_REAL *scratch,
                                      int *iterations)
{
    const int m = jt->n_moves;
    FJ_REAL *y = &scratch[m];
    int relaxed;
    int i;
    int status = FJ_STATUS_CONSTRAINED;
    for (i = 0; i < m; ++i) {
        u[i] = y[i];
    }
    FJ_NAME(fj_affine)(jt, jt->gx, jt->gr, x, x_d, y); /* G, for the refinement */
    *iterations = FJ_NAME(fj_state_das)(jt, xo, lo, hi, u, y, scratch, &relaxed);
    if (relaxed != 0) {
        status = FJ_STATUS_STATE_BOUND_RELAXED;
    }
    return status;
}
#endif /* (FJ_WITH_ACTIVE_SET || FJ_WITH_EXPLICIT) && FJ_WITH_STATE_ROWS */

/* fj_das.inc: the dual active-set method on the box, compiled with FJ_WITH_ACTIVE_SET and with
 * FJ_WITH_EXPLICIT (the explicit law's solve_qp runs it). One precision of the fjgen runtime, included by fj_mpc_f32.c and
 * fj_mpc_f64.c (with FJ_REAL, FJ_BITS and FJ_NAME(name) defined) after fj_base.inc. No include guard. */

#if FJ_WITH_ACTIVE_SET || FJ_WITH_EXPLICIT /* the explicit law's solve_qp runs the active set */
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
 * to a lower-triangle position already read). Also takes the step uf -= st d of the free moves
 * and compacts them and the index list idx (nf entries each). */
static void FJ_NAME(fj_das_downdate)(const FJ_REAL *src, FJ_REAL *dst, int m, const FJ_REAL *d, int k,
                                     int nf, FJ_REAL st, FJ_REAL *uf, unsigned char *idx)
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
        uf[a] -= st * d[a];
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
        uf[a - 1] = uf[a] - (st * d[a]);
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

/* One step of iterative refinement of the free moves: uf -= minv (A u + G)_F with the moves at
 * their bounds in u (G from the tables, not from the large u*). w, y: nf reals of workspace. */
static void FJ_NAME(fj_das_refine)(const FJ_NAME(fj_joint) *jt, const FJ_REAL *g, const FJ_REAL *minv,
                                   int nf, const unsigned char *idx, FJ_REAL *uf, FJ_REAL *u, FJ_REAL *w,
                                   FJ_REAL *y)
{
    const int m = jt->n_moves;
    int a;
    int b;
    for (a = 0; a < nf; ++a) {
        u[idx[a]] = uf[a];
    }
    for (a = 0; a < nf; ++a) {
        const FJ_REAL *row = &jt->hs[(int)idx[a] * m];
        FJ_REAL acc = g[idx[a]];
        for (b = 0; b < m; ++b) {
            acc += row[b] * u[b];
        }
        w[a] = acc;
    }
    FJ_NAME(fj_symv)(minv, m, w, nf, y);
    for (a = 0; a < nf; ++a) {
        uf[a] -= y[a];
    }
}

/* The bound fj_box_das adds next: the free move (index in free-set order, -1: none) with the largest
 * violation beyond jt->tol (jt->selection 0; decided by the largest and the smallest free move, the
 * first of equal ones, the upper bound winning a tie) or the largest dual gain violation^2 / minv_pp
 * (1), and in *s the side: +1 the upper bound, -1 the lower. */
static int FJ_NAME(fj_das_pick)(const FJ_NAME(fj_joint) *jt, const FJ_REAL *cur, const FJ_REAL *uf, int nf,
                                FJ_REAL lo, FJ_REAL hi, FJ_REAL *s)
{
    const int m = jt->n_moves;
    const FJ_REAL tol = jt->tol;
    FJ_REAL best = (FJ_REAL)0;
    int kp = -1;
    int a;
    if (jt->selection != 0) {
        for (a = 0; a < nf; ++a) {
            const FJ_REAL over = uf[a] - hi;
            const FJ_REAL under = lo - uf[a];
            if ((over > tol) || (under > tol)) {
                const FJ_REAL viol = (over > under) ? over : under;
                const FJ_REAL score = (viol * viol) / cur[(a * m) + a];
                if ((kp < 0) || (score > best)) {
                    best = score;
                    kp = a;
                    *s = (over > under) ? (FJ_REAL)1 : (FJ_REAL)-1;
                }
            }
        }
    } else if (nf > 0) {
        int kmax = 0;
        int kmin = 0;
        FJ_REAL vmax = uf[0];
        FJ_REAL vmin = uf[0];
        FJ_REAL over;
        FJ_REAL under;
        for (a = 1; a < nf; ++a) {
            const FJ_REAL v = uf[a];
            if (v > vmax) {
                vmax = v;
                kmax = a;
            }
            if (v < vmin) {
                vmin = v;
                kmin = a;
            }
        }
        over = vmax - hi;
        under = lo - vmin;
        if ((over > tol) && !(under > over)) {
            kp = kmax;
            *s = (FJ_REAL)1;
        } else if (under > tol) {
            kp = kmin;
            *s = (FJ_REAL)-1;
        } else {
            kp = -1;
        }
    } else {
        kp = -1;
    }
    return kp;
}

/* The rates of the active bounds' multipliers along the step w of the free moves towards the bound
 * of side s, in y (after taking the previous change's pending multiplier step t_prev y on the first
 * `pending` of them), and the bound whose multiplier reaches zero first: returns its entry (-1:
 * none) and its step length in *t_block. */
static int FJ_NAME(fj_das_blocking)(const FJ_REAL *am, int m, const FJ_REAL *w, const unsigned char *fidx, int nf,
                                    const unsigned char *aidx, const FJ_REAL *sgn, int na, FJ_REAL s,
                                    FJ_REAL t_prev, int pending, FJ_REAL *lam, FJ_REAL *y, FJ_REAL *t_block)
{
    const FJ_REAL zero = (FJ_REAL)0;
    int blocking = -1;
    int a;
    int b;
    for (b = 0; b < na; ++b) {
        const FJ_REAL *row = &am[(int)aidx[b] * m];
        FJ_REAL acc = row[fidx[0]] * w[0];
        FJ_REAL rate;
        if (b < pending) {
            lam[b] += t_prev * y[b]; /* the multiplier step of the previous change */
        }
        for (a = 1; a < nf; ++a) {
            acc += row[fidx[a]] * w[a];
        }
        rate = (sgn[b] * s) * acc;
        y[b] = rate;
        if (rate < zero) {
            const FJ_REAL ratio = lam[b] / -rate;
            if ((blocking < 0) || (ratio < *t_block)) {
                *t_block = ratio;
                blocking = b;
            }
        }
    }
    return blocking;
}

/* Dual active-set method (Goldfarb-Idnani, specialised to bounds) for min 1/2 u'Au + g'u over
 * the box, A = 2H (jt->hs), started at the unconstrained optimum: u holds u* on entry and the
 * solution on return. Every iterate is optimal on its free set F with the other moves at their
 * bounds; minv = (A_FF)^-1 and the free moves uf are kept packed in free-set order, so a change
 * costs O(|F| m). Each step pushes the free move with the largest violation (jt->selection 0)
 * or the largest dual gain violation^2 / minv_pp (1) to its bound, dropping first any bound
 * whose multiplier would turn negative; at most jt->iterations changes. With jt->refine, when no
 * bound is violated one step of iterative refinement recomputes the free moves from the gradient
 * G (not from the large u*), which keeps the float result accurate on ill-conditioned weights,
 * and the search goes on if that moved a free move past its bound.
 * minv starts as the table (2H)^-1; after the first change it is the table hinv1 (when given)
 * or the work copy that the downdates write.
 * g: G (read only with jt->refine). scratch: the signs of the active bounds (m reals), then
 * from 4 m on minv (m x m), uf, w, y, lam (m each); u may be scratch[3 m .. 4 m), g
 * scratch[m .. 2 m). Returns the number of changes. */
static int FJ_NAME(fj_box_das)(const FJ_NAME(fj_joint) *jt, FJ_REAL lo, FJ_REAL hi, FJ_REAL *u,
                               const FJ_REAL *g, FJ_REAL *scratch)
{
    const int m = jt->n_moves;
    const FJ_REAL *am = jt->hs;
    const FJ_REAL zero = (FJ_REAL)0;
    FJ_REAL *work = &scratch[4 * m];
    FJ_REAL *minv = &work[0];
    FJ_REAL *uf = &work[m * m];
    FJ_REAL *w = &work[(m * m) + m];
    FJ_REAL *y = &work[(m * m) + (2 * m)];
    FJ_REAL *lam = &work[(m * m) + (3 * m)];
    FJ_REAL *sgn = &scratch[0]; /* per active entry: +1 at the upper bound, -1 at the lower */
    const FJ_REAL *cur = jt->hinv;    /* minv until the first downdate, then the work copy */
    unsigned char fidx[FJ_MAX_MOVES]; /* free moves, in minv order */
    unsigned char aidx[FJ_MAX_MOVES]; /* moves at a bound */
    FJ_REAL t_prev = zero; /* step length of the last change, its multiplier step still pending */
    int pending = 0;       /* active entries whose step t_prev y is pending */
    int refined = 0;       /* 1: refined at least once */
    int failed = 0;        /* 1: stopped on a numerically singular step */
    int nf = m;
    int na = 0;
    int changes = 0;
    int passes = 1;        /* 0 once the search (and refinement) is done */
    int i;
    int a;
    int b;

    for (i = 0; i < m; ++i) {
        fidx[i] = (unsigned char)i;
        uf[i] = u[i];
    }
    while (passes != 0) {
        const int start = changes;
        int searching = 1;
        while ((searching != 0) && (changes < jt->iterations)) {
            FJ_REAL s = zero;
            FJ_REAL lam_p = zero;
            int kp;
            int adding = 1;
            kp = FJ_NAME(fj_das_pick)(jt, cur, uf, nf, lo, hi, &s);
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
                    failed = 1;
                } else {
                    const FJ_REAL t_full = (s * (uf[kp] - bound)) / dpp;
                    FJ_REAL t_block = zero;
                    FJ_REAL t;
                    FJ_REAL st;
                    const int blocking = FJ_NAME(fj_das_blocking)(am, m, w, fidx, nf, aidx, sgn, na, s, t_prev,
                                                                  pending, lam, y, &t_block);
                    t = ((blocking < 0) || (t_full <= t_block)) ? t_full : t_block;
                    st = s * t;
                    t_prev = t; /* lam += t y is taken at the next change's rates, or below */
                    pending = na;
                    lam_p += t;
                    ++changes;
                    if ((blocking < 0) || (t_full <= t_block)) {
                        /* p reaches its bound: it leaves the free set */
                        if ((cur == jt->hinv) && (jt->hinv1 != NULL)) {
                            /* the first change: the downdated inverse is a table */
                            cur = &jt->hinv1[kp * m * m];
                            for (a = 0; a < kp; ++a) {
                                uf[a] -= st * w[a];
                            }
                            for (a = kp + 1; a < nf; ++a) {
                                fidx[a - 1] = fidx[a];
                                uf[a - 1] = uf[a] - (st * w[a]);
                            }
                        } else {
                            FJ_NAME(fj_das_downdate)(cur, minv, m, w, kp, nf, st, uf, fidx);
                            cur = minv;
                        }
                        --nf;
                        aidx[na] = (unsigned char)p;
                        sgn[na] = s;
                        lam[na] = lam_p;
                        u[p] = bound;
                        ++na;
                        adding = 0;
                    } else {
                        /* a multiplier reaches zero first: that bound is dropped, p stays at kp */
                        const int q = (int)aidx[blocking];
                        for (a = 0; a < nf; ++a) {
                            uf[a] -= st * w[a];
                        }
                        for (b = 0; b < na; ++b) { /* the multiplier step now: bordering reuses y */
                            lam[b] += t * y[b];
                        }
                        pending = 0;
                        if (cur != minv) { /* still the table: bordering needs the work copy */
                            for (a = 0; a < nf; ++a) {
                                for (b = 0; b <= a; ++b) {
                                    minv[(a * m) + b] = cur[(a * m) + b];
                                }
                            }
                            cur = minv;
                        }
                        if (FJ_NAME(fj_das_border)(minv, m, am, q, nf, fidx, w, y) == 0) {
                            searching = 0;
                            failed = 1;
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
        /* No bound violated (or the budget spent): refine the free moves, then look again, since
         * refining may push one past its bound; stop once a pass changes nothing. */
        if ((jt->refine == 0) || (failed != 0) || ((changes == start) && (refined != 0))) {
            passes = 0;
        } else {
            for (b = 0; b < pending; ++b) {
                lam[b] += t_prev * y[b]; /* y is the refinement's workspace */
            }
            pending = 0;
            FJ_NAME(fj_das_refine)(jt, g, cur, nf, fidx, uf, u, w, y);
            refined = 1;
            if (changes >= jt->iterations) {
                passes = 0;
            }
        }
    }
    for (a = 0; a < nf; ++a) { /* the moves at a bound hold it exactly; clip the free ones */
        u[fidx[a]] = FJ_NAME(fj_clip)(uf[a], lo, hi);
    }
    return changes;
}


/* The box active set's solve after the fast path (fj_mpc_solve): from the unconstrained optimum
 * (in scratch[m .. 2 m), copied to u), with G in its place for the refinement. Returns
 * FJ_STATUS_CONSTRAINED, the changes in *iterations. */
static int FJ_NAME(fj_das_solve)(const FJ_NAME(fj_joint) *jt, const FJ_REAL x[2], const FJ_REAL x_d[2],
                                 FJ_REAL lo, FJ_REAL hi, FJ_REAL *u, FJ_REAL *scratch, int *iterations)
{
    const int m = jt->n_moves;
    FJ_REAL *y = &scratch[m];
    int i;
    for (i = 0; i < m; ++i) {
        u[i] = y[i];
    }
    if (jt->refine != 0) { /* G, for the refinement; the unconstrained optimum is in u now */
        FJ_NAME(fj_affine)(jt, jt->gx, jt->gr, x, x_d, y);
    }
    *iterations = FJ_NAME(fj_box_das)(jt, lo, hi, u, y, scratch);
    return FJ_STATUS_CONSTRAINED;
}
#endif /* FJ_WITH_ACTIVE_SET || FJ_WITH_EXPLICIT */

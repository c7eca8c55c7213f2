/* Implementation of one precision of the fjgen runtime. Included by fj_mpc_f32.c and
 * fj_mpc_f64.c with FJ_REAL and FJ_NAME(name) defined. The numpy twin of this code is
 * fjgen.solvers.twin (solve, box_das, StepTwin): keep the two in the same operation order. */

/* Floating-point contract (fj_mpc.h): IEEE arithmetic, every a * b + c rounded twice, as the
 * numpy twin computes it. fj_mpc.h stops the build under the modes that cannot keep it; here the
 * contraction into fused multiply-adds is turned off for this code whatever the command line says
 * (GNU C modes contract by default): gcc ignores the STDC pragma but honours its optimize pragma;
 * clang honours the STDC pragma, except under -ffp-contract=fast (see fj_mpc.h). */
#if defined(__GNUC__) && !defined(__clang__)
#pragma GCC optimize("fp-contract=off")
#else
#pragma STDC FP_CONTRACT OFF
#endif

/* The bit pattern of v, copied byte by byte (what memcpy does, without <string.h>; compilers
 * turn it into one register move). */
static FJ_BITS FJ_NAME(fj_bits)(FJ_REAL v)
{
    FJ_BITS b = 0u;
    const unsigned char *src = (const unsigned char *)&v;
    unsigned char *dst = (unsigned char *)&b;
    size_t i;
    for (i = 0u; i < sizeof b; ++i) {
        dst[i] = src[i];
    }
    return b;
}

/* 1 when v is neither NaN nor infinite. Read from the bit pattern (exponent field not all ones),
 * so no compiler mode that assumes finite arithmetic can fold the test away. */
static int FJ_NAME(fj_finite)(FJ_REAL v)
{
    return ((FJ_NAME(fj_bits)(v) & FJ_EXP_MASK) != FJ_EXP_MASK) ? 1 : 0;
}

/* 1 when v is a NaN (exponent field all ones, fraction not zero), from the bit pattern. */
static int FJ_NAME(fj_isnan)(FJ_REAL v)
{
    const FJ_BITS b = FJ_NAME(fj_bits)(v);
    return (((b & FJ_EXP_MASK) == FJ_EXP_MASK) && ((b & FJ_FRAC_MASK) != 0u)) ? 1 : 0;
}

/* Projection onto [lo, hi]. A NaN passes through unchanged, decided on its bit pattern: a
 * compiler that rewrites the compares into min/max instructions (which turn a NaN into one of
 * the limits) cannot launder it into a finite move, so the output guard sees it in every build. */
static FJ_REAL FJ_NAME(fj_clip)(FJ_REAL v, FJ_REAL lo, FJ_REAL hi)
{
    FJ_REAL r = v;
    if (FJ_NAME(fj_isnan)(v) == 0) {
        r = (v < lo) ? lo : ((v > hi) ? hi : v);
    }
    return r;
}

/* The motor torque written to a result: v clamped to the motor limits when finite; otherwise
 * (never reached after the guards, kept so no path can emit a NaN) the fallback 0 clamped. */
static FJ_REAL FJ_NAME(fj_torque)(const FJ_NAME(fj_joint) *jt, FJ_REAL v)
{
    const FJ_REAL t = (FJ_NAME(fj_finite)(v) != 0) ? v : (FJ_REAL)0;
    return FJ_NAME(fj_clip)(t, jt->tau_m_min, jt->tau_m_max);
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

#if FJ_WITH_EXPLICIT
/* The explicit law (SPEC section 10): theta = (tau - tau_d, tau' - tau_d', c) for MNR, or
 * (tau, tau', tau_d[, tau_d'], c) for MCR and for a joint with state rows (whose bounds depend on
 * the state itself), c the shift of the bounds; with symmetric limits
 * mirror theta into the half-space the tree covers (the law is odd); walk the tree (at most
 * xp_depth nodes, each one dot product and a compare), evaluate the leaf's law. Writes v_0 before
 * the clamp and returns the law's index. */
static int FJ_NAME(fj_xp_eval)(const FJ_NAME(fj_joint) *jt, const FJ_REAL x[2], const FJ_REAL x_d[2],
                               FJ_REAL c, FJ_REAL *v)
{
    FJ_REAL th[FJ_XP_MAX_DIM];
    const int d = jt->xp_dim;
    const FJ_REAL *k;
    FJ_REAL acc;
    const uint32_t count = (uint32_t)jt->xp_node_count;
    const uint32_t zeros = (uint32_t)jt->xp_zero_planes;
    const uint32_t bits = (uint32_t)jt->xp_child_bits;
    const uint32_t mask = (((uint32_t)1) << bits) - 1U;
    uint32_t code = (uint32_t)jt->xp_root;
    int law = 0;
    int flip = 0;
    int n;
    int i;
    int step;

    if ((jt->natural_reference != 0) && (jt->sc_count == 0)) {
        th[0] = x[0] - x_d[0];
        th[1] = x[1] - x_d[1];
        n = 2;
    } else {
        th[0] = x[0];
        th[1] = x[1];
        th[2] = x_d[0];
        n = 3;
        if (d == FJ_XP_MAX_DIM) {
            th[3] = x_d[1];
            n = 4;
        }
    }
    th[n] = c;
    if (jt->xp_half != NULL) { /* symmetric limits: the law is odd, the tree covers one half */
        acc = jt->xp_half[0] * th[0];
        for (i = 1; i < d; ++i) {
            acc += jt->xp_half[i] * th[i];
        }
        if (acc > (FJ_REAL)0) {
            flip = 1;
            for (i = 0; i < d; ++i) {
                th[i] = -th[i];
            }
        }
    }
    for (step = 0; (step < jt->xp_depth) && (code < count); ++step) {
        const uint32_t word = jt->xp_nodes[code];
        const uint32_t plane = word >> (2U * bits);
        const FJ_REAL *p = &jt->xp_planes[plane * (uint32_t)d];
        acc = p[0] * th[0];
        for (i = 1; i < d; ++i) {
            acc += p[i] * th[i];
        }
        code = (acc <= ((plane < zeros) ? (FJ_REAL)0 : (FJ_REAL)1)) ? ((word >> bits) & mask) : (word & mask);
    }
    if (code >= count) {
        law = (int)code - (int)count;
    }
    k = &jt->xp_laws[law * (d + 1)];
    acc = k[0] * th[0];
    for (i = 1; i < d; ++i) {
        acc += k[i] * th[i];
    }
    acc += k[d];
    *v = (flip != 0) ? -acc : acc;
    return law;
}

#endif /* FJ_WITH_EXPLICIT */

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
    const FJ_REAL tol = jt->tol;
    FJ_REAL *work = &scratch[4 * m];
    const int gain = jt->selection; /* 1: largest dual gain, 0: largest violation */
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
            FJ_REAL best = zero;
            FJ_REAL s = zero;
            FJ_REAL lam_p = zero;
            int kp = -1;
            int adding = 1;
            if (gain != 0) {
                for (a = 0; a < nf; ++a) {
                    const FJ_REAL over = uf[a] - hi;
                    const FJ_REAL under = lo - uf[a];
                    if ((over > tol) || (under > tol)) {
                        const FJ_REAL viol = (over > under) ? over : under;
                        const FJ_REAL score = (viol * viol) / cur[(a * m) + a];
                        if ((kp < 0) || (score > best)) {
                            best = score;
                            kp = a;
                            s = (over > under) ? (FJ_REAL)1 : (FJ_REAL)-1;
                        }
                    }
                }
            } else if (nf > 0) {
                /* largest violation: decided by the largest and the smallest free move (the first of
                 * equal ones); the upper bound wins a tie */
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
                    s = (FJ_REAL)1;
                } else if (under > tol) {
                    kp = kmin;
                    s = (FJ_REAL)-1;
                } else {
                    kp = -1;
                }
            } else {
                kp = -1;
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
                    failed = 1;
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
                            if ((blocking < 0) || (ratio < t_block)) {
                                t_block = ratio;
                                blocking = b;
                            }
                        }
                    }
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

#endif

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

/* Dual active-set method of Goldfarb and Idnani on the box and the state rows (SPEC section
 * 11), for min 1/2 x'Ax + g'x, A = 2H: u holds the unconstrained optimum on entry and the
 * solution on return. The working set is kept as the box solver keeps it, plus the active state
 * rows: the free variables F (those not at a bound of the working set) with the inverse Minv of
 * A_FF (lower triangle, bordered and downdated as a bound leaves or joins, O(|F|^2)), and for
 * the k active rows, normals E_F on F, W = Minv E_F' (|F| x k) and the inverse of the k x k
 * Schur complement S = E_F W (k is small: the rows that hold with equality); each change is a
 * rank-one update of the three, O(|F|^2 + k |F| + k^2). A step towards constraint p with
 * normal n moves the free variables by z = Minv n_F - W S^-1 W' n_F and the multipliers of the
 * rows by -S^-1 W' n_F, those of the bounds by what keeps A x + g in the span of the normals.
 * A violated bound of a free variable is taken before any row, so a tick whose rows hold at the
 * box optimum costs what the box solver costs, and the rows are scanned only once the box
 * holds. Phase 1 is the hard problem (skipped when one state row alone is out of reach of the
 * box, fj_sc_row_infeasible). A violated constraint whose normal lies in the span of the
 * working set (z = 0) while no multiplier can give way proves it infeasible; phase 2 then solves
 * the relaxation with one shared slack sigma (variable m; rows widened by sigma times their
 * scale, cost w sigma + rho sigma^2) from scratch, with the changes left. At most
 * jt->iterations changes in all. Once phase 1 ends, one step of iterative refinement from the
 * gradient g = G puts the free variables back on the working set's equality-constrained optimum
 * (not in phase 2, whose multipliers are of the order of w). *relaxed: 1 when phase 2 ended with
 * sigma > 0.
 * scratch (FJ_SCRATCH_LEN_SC reals) from 4 m on: Minv, W, S^-1 ((m+1)^2 each), xs, z, q, nv, rr,
 * rb, lb, lr (m+1 each), then one flag per constraint (2 m + 1 + 2 rows). Returns the number of
 * changes. */
static int FJ_NAME(fj_state_das)(const FJ_NAME(fj_joint) *jt, const FJ_REAL *x, FJ_REAL lo, FJ_REAL hi,
                                 FJ_REAL *u, const FJ_REAL *g, FJ_REAL *scratch, int *relaxed)
{
    const int m = jt->n_moves;
    const int n1 = m + 1;
    const int ncon = (2 * m) + 1 + (2 * jt->sc_count);
    const FJ_REAL zero = (FJ_REAL)0;
    const FJ_REAL one = (FJ_REAL)1;
    /* the carve FJ_SCRATCH_LEN_SC counts: FJ_SCRATCH_LEN(m), FJ_SC_SCRATCH_BLOCKS blocks,
     * FJ_SC_SCRATCH_VECTORS vectors numbered 0 .. 7, FJ_SC_SCRATCH_FLAGS(m, sc_count) flags */
    FJ_REAL *mi = &scratch[FJ_SCRATCH_LEN(m)];
    FJ_REAL *wm = &mi[n1 * n1];
    FJ_REAL *sm = &wm[n1 * n1];
    FJ_REAL *vec = &mi[FJ_SC_SCRATCH_BLOCKS * n1 * n1];
    FJ_REAL *xs = &vec[0 * n1];
    FJ_REAL *z = &vec[1 * n1];
    FJ_REAL *q = &vec[2 * n1];
    FJ_REAL *nv = &vec[3 * n1];
    FJ_REAL *rr = &vec[4 * n1]; /* rates of the active rows' multipliers */
    FJ_REAL *rb = &vec[5 * n1]; /* rates of the active bounds' multipliers */
    FJ_REAL *lb = &vec[6 * n1]; /* multipliers of the active bounds */
    FJ_REAL *lr = &vec[7 * n1]; /* multipliers of the active rows */
    FJ_REAL *act = &vec[FJ_SC_SCRATCH_VECTORS * n1]; /* 1: constraint c is in the working set */
    unsigned char fidx[FJ_MAX_MOVES + 1]; /* free variables, in Minv order */
    unsigned char bcon[FJ_MAX_MOVES + 1]; /* active bounds (constraint numbers) */
    int rcon[FJ_MAX_MOVES + 1];           /* active rows (constraint numbers), in W's column order */
    int changes = 0;
    int phase = 1;
    int done = 0;
    int a;
    int b;
    int j;

    *relaxed = 0;
    for (j = 0; (j < jt->sc_count) && (phase == 1); ++j) {
        if (FJ_NAME(fj_sc_row_infeasible)(jt, x, lo, hi, j) != 0) {
            phase = 2; /* one row alone is out of reach: straight to the relaxation */
        }
    }
    while (done == 0) {
        const int n = (phase == 1) ? m : n1;
        int nf = n;
        int nb = 0;
        int k = 0;
        int infeasible = 0;
        int failed = 0;
        int searching = 1;
        for (a = 0; a < n; ++a) {
            fidx[a] = (unsigned char)a;
            xs[a] = (a < m) ? u[a] : -(jt->sc_weight / jt->sc_rho2);
            for (b = 0; b <= a; ++b) {
                mi[(a * n1) + b] = (a < m) ? jt->hinv[(a * m) + b] : zero;
            }
        }
        if (phase == 2) {
            mi[(m * n1) + m] = jt->sc_inv_rho2;
        }
        for (a = 0; a < ncon; ++a) {
            act[a] = zero;
        }
        while ((searching != 0) && (changes < jt->iterations)) {
            FJ_REAL best = -jt->tol;
            FJ_REAL lam_p = zero;
            int p = -1;
            int kp = -1;
            int added = 0;
            for (a = 0; a < nf; ++a) { /* the bounds of the free variables (and sigma >= 0) first */
                const int i = (int)fidx[a];
                if (i < m) {
                    const FJ_REAL su = hi - xs[i];
                    const FJ_REAL sl = xs[i] - lo;
                    if (su < best) {
                        best = su;
                        p = 2 * i;
                        kp = a;
                    }
                    if (sl < best) {
                        best = sl;
                        p = (2 * i) + 1;
                        kp = a;
                    }
                } else if (xs[m] < best) {
                    best = xs[m];
                    p = 2 * m;
                    kp = a;
                } else {
                    /* sigma holds */
                }
            }
            if (p < 0) { /* the box holds: each row's prediction, both sides */
                for (j = 0; j < jt->sc_count; ++j) {
                    const int cu = (2 * m) + 1 + (2 * j);
                    if ((act[cu] == zero) && (act[cu + 1] == zero)) {
                        const FJ_REAL *dat = &jt->sc_data[j * FJ_SC_DATA];
                        const FJ_REAL acc = FJ_NAME(fj_sc_pred)(jt, x, xs, j);
                        FJ_REAL su = dat[3] - acc;
                        FJ_REAL sl = acc - dat[2];
                        if (phase == 2) {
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
            if (p < 0) {
                searching = 0;
            }
            while ((searching != 0) && (added == 0) && (changes < jt->iterations)) {
                FJ_REAL delta = zero;
                FJ_REAL qn;
                FJ_REAL t1 = zero;
                int blk = -1;
                int full = 0;
                /* the candidate's normal on F in nv, q = Minv nv, W' nv in rb */
                if (p <= (2 * m)) {
                    const FJ_REAL sg = FJ_NAME(fj_sc_normal)(jt, phase, p, (int)fidx[kp]);
                    const int i = (int)fidx[kp];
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
                    qn = (i < m) ? jt->hinv[(i * m) + i] : jt->sc_inv_rho2;
                } else {
                    const int kr = (p - (2 * m) - 1) / 2;
                    const FJ_REAL *prow = &jt->sc_rows[kr * m];
                    const int upper = (((p - (2 * m) - 1) % 2) == 0) ? 1 : 0;
                    for (a = 0; a < nf; ++a) { /* fj_sc_normal of p on the free variables */
                        const int ia = (int)fidx[a];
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
                    qn = jt->sc_data[(kr * FJ_SC_DATA) + ((phase == 1) ? 5 : 6)];
                }
                FJ_NAME(fj_sc_kmv)(sm, n1, k, rb, rr); /* rr = S^-1 W' nv */
                for (a = 0; a < nf; ++a) { /* z = q - W rr, delta = nv . z */
                    FJ_REAL acc = q[a];
                    for (j = 0; j < k; ++j) {
                        acc -= wm[(a * n1) + j] * rr[j];
                    }
                    z[a] = acc;
                    delta += nv[a] * z[a];
                }
                for (b = 0; b < nb; ++b) { /* the bounds' rates: n_p - A z - E' rr on their variable */
                    const int c = (int)bcon[b];
                    const int i = (c < (2 * m)) ? (c / 2) : m;
                    FJ_REAL acc = zero; /* a bound candidate's normal is zero off its own variable */
                    if (p > (2 * m)) {
                        acc = FJ_NAME(fj_sc_normal)(jt, phase, p, i);
                    }
                    if (i < m) { /* (A z)_i: sigma (free or not) is not coupled to a move */
                        const FJ_REAL *hr = &jt->hs[i * m];
                        for (a = 0; a < nf; ++a) {
                            const int ia = (int)fidx[a];
                            if (ia < m) {
                                acc -= hr[ia] * z[a];
                            }
                        }
                    }
                    for (j = 0; j < k; ++j) {
                        acc -= FJ_NAME(fj_sc_normal)(jt, phase, rcon[j], i) * rr[j];
                    }
                    if ((c < (2 * m)) && ((c % 2) == 0)) { /* an upper bound's normal is -1 */
                        acc = -acc;
                    }
                    rb[b] = acc;
                    if (rb[b] > zero) {
                        const FJ_REAL ratio = lb[b] / rb[b];
                        if ((blk < 0) || (ratio < t1)) {
                            t1 = ratio;
                            blk = b;
                        }
                    }
                }
                for (j = 0; j < k; ++j) {
                    if (rr[j] > zero) {
                        const FJ_REAL ratio = lr[j] / rr[j];
                        if ((blk < 0) || (ratio < t1)) {
                            t1 = ratio;
                            blk = nb + j;
                        }
                    }
                }
                if ((k < nf) && (delta > (jt->sc_rtol * qn))) {
                    full = 1;
                }
                if ((full == 0) && (blk < 0)) {
                    infeasible = 1;
                    searching = 0;
                } else {
                    FJ_REAL step = t1;
                    int add = 0;
                    if (full != 0) {
                        const FJ_REAL t2 = -FJ_NAME(fj_sc_slack)(jt, x, lo, hi, xs, phase, p) / delta;
                        if ((blk < 0) || (t2 <= t1)) {
                            step = t2;
                            add = 1;
                        }
                    }
                    ++changes;
                    if (full != 0) {
                        for (a = 0; a < nf; ++a) {
                            xs[fidx[a]] += step * z[a];
                        }
                    }
                    for (b = 0; b < nb; ++b) {
                        lb[b] -= step * rb[b];
                    }
                    for (j = 0; j < k; ++j) {
                        lr[j] -= step * rr[j];
                    }
                    lam_p += step;
                    if ((add != 0) && (p <= (2 * m))) {
                        /* variable fidx[kp] reaches its bound and leaves F: Minv_ab - w_a w_b / w_kp
                         * and W_a -= (w_a / w_kp) W_kp over the others, w = Minv's column kp */
                        const int i = (int)fidx[kp];
                        FJ_REAL d;
                        int ar = 0;
                        for (j = 0; j < k; ++j) { /* S loses W_kp W_kp' / w_kp: S^-1 += rr rr' / delta */
                            q[j] = rr[j] / delta;
                        }
                        for (a = 0; a < k; ++a) {
                            for (b = 0; b < k; ++b) {
                                sm[(a * n1) + b] += rr[a] * q[b];
                            }
                        }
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
                                fidx[ar] = fidx[a];
                                ++ar;
                            }
                        }
                        --nf;
                        if (p < (2 * m)) {
                            xs[i] = ((p % 2) == 0) ? hi : lo;
                        } else {
                            xs[m] = zero;
                        }
                        bcon[nb] = (unsigned char)p;
                        lb[nb] = lam_p;
                        ++nb;
                        act[p] = one;
                        added = 1;
                    } else if (add != 0) {
                        /* a state row joins: its column of W is q = Minv n_F, S^-1 is bordered;
                         * it holds where the step put it */
                        for (a = 0; a < nf; ++a) {
                            wm[(a * n1) + k] = q[a];
                        }
                        for (j = 0; j < k; ++j) { /* S^-1 bordered */
                            q[j] = rr[j] / delta;
                        }
                        for (a = 0; a < k; ++a) {
                            for (b = 0; b < k; ++b) {
                                sm[(a * n1) + b] += rr[a] * q[b];
                            }
                        }
                        for (a = 0; a < k; ++a) {
                            sm[(a * n1) + k] = -q[a];
                            sm[(k * n1) + a] = -q[a];
                        }
                        sm[(k * n1) + k] = one / delta;
                        rcon[k] = p;
                        lr[k] = lam_p;
                        ++k;
                        act[p] = one;
                        added = 1;
                    } else if (blk < nb) {
                        /* a bound gives way: its variable iq joins F (Minv bordered with
                         * w = A_F,iq, y = Minv w, sig = A_iq,iq - w . y; W bordered alike) */
                        const int c = (int)bcon[blk];
                        const int iq = (c < (2 * m)) ? (c / 2) : m;
                        const int last = nb - 1;
                        FJ_REAL sig = FJ_NAME(fj_sc_hess)(jt, iq, iq);
                        for (a = 0; a < nf; ++a) {
                            nv[a] = FJ_NAME(fj_sc_hess)(jt, iq, (int)fidx[a]);
                        }
                        FJ_NAME(fj_sc_symv)(mi, n1, nf, nv, q);
                        for (a = 0; a < nf; ++a) {
                            sig -= nv[a] * q[a];
                        }
                        if (!(sig > zero)) {
                            failed = 1;
                            searching = 0;
                        } else {
                            for (j = 0; j < k; ++j) { /* (w' W - E_iq) / sig */
                                FJ_REAL acc = -FJ_NAME(fj_sc_normal)(jt, phase, rcon[j], iq);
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
                            fidx[nf] = (unsigned char)iq;
                            ++nf;
                            act[c] = zero;
                            bcon[blk] = bcon[last]; /* the last bound takes its place */
                            lb[blk] = lb[last];
                            --nb;
                        }
                    } else {
                        /* a row gives way: its column of W leaves, the last takes its place */
                        const int jr = blk - nb;
                        const int last = k - 1;
                        const FJ_REAL sjj = sm[(jr * n1) + jr];
                        act[rcon[jr]] = zero;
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
                        for (a = 0; a < nf; ++a) {
                            wm[(a * n1) + jr] = wm[(a * n1) + last];
                        }
                        rcon[jr] = rcon[last];
                        lr[jr] = lr[last];
                        --k;
                    }
                }
            }
        }
        if ((infeasible != 0) && (phase == 1)) {
            phase = 2;
        } else {
            done = 1;
            if ((infeasible == 0) && (failed == 0) && ((nb + k) > 0) && (phase == 1)) {
                /* one step of iterative refinement on the final working set, from G: with
                 * r = (A x + g)_F (in z) and s the active rows' slacks, mu = S^-1 (W' r - s)
                 * (in rr) and x_F += W mu - Minv r (in q); the bounds hold exactly already */
                for (a = 0; a < nf; ++a) {
                    const int i = (int)fidx[a];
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
                    rb[j] = acc - FJ_NAME(fj_sc_slack)(jt, x, lo, hi, xs, phase, rcon[j]);
                }
                FJ_NAME(fj_sc_kmv)(sm, n1, k, rb, rr);
                FJ_NAME(fj_sc_symv)(mi, n1, nf, z, q);
                for (a = 0; a < nf; ++a) {
                    FJ_REAL acc = zero;
                    for (j = 0; j < k; ++j) {
                        acc += wm[(a * n1) + j] * rr[j];
                    }
                    xs[fidx[a]] += acc - q[a];
                }
            }
        }
    }
    if ((phase == 2) && (xs[m] > zero)) {
        *relaxed = 1;
    }
    for (a = 0; a < m; ++a) {
        u[a] = FJ_NAME(fj_clip)(xs[a], lo, hi);
    }
    return changes;
}
#endif /* (FJ_WITH_ACTIVE_SET || FJ_WITH_EXPLICIT) && FJ_WITH_STATE_ROWS */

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
    else if (jt->sc_count > 0) { /* state rows: the general dual active-set method */
        int relaxed;
        for (i = 0; i < m; ++i) {
            u[i] = y[i];
        }
        FJ_NAME(fj_affine)(jt, jt->gx, jt->gr, x, x_d, y); /* G, for the refinement */
        *iterations = FJ_NAME(fj_state_das)(jt, xo, lo, hi, u, y, scratch, &relaxed);
        status = FJ_STATUS_CONSTRAINED;
        if (relaxed != 0) {
            status = FJ_STATUS_STATE_BOUND_RELAXED;
        }
    }
#endif
#if FJ_WITH_ACTIVE_SET || FJ_WITH_EXPLICIT
    else if (jt->method != FJ_METHOD_FAST_GRADIENT) { /* active set (also solve_qp of the explicit law) */
        for (i = 0; i < m; ++i) {
            u[i] = y[i];
        }
        if (jt->refine != 0) { /* G, for the refinement; the unconstrained optimum is in u now */
            FJ_NAME(fj_affine)(jt, jt->gx, jt->gr, x, x_d, y);
        }
        *iterations = FJ_NAME(fj_box_das)(jt, lo, hi, u, y, scratch);
        status = FJ_STATUS_CONSTRAINED;
    }
#endif
#if FJ_WITH_FAST_GRADIENT
    else if (jt->method == FJ_METHOD_FAST_GRADIENT) {
        /* Projected fast gradient, constant momentum, fixed budget:
         * y = z + beta (z - z_prev);  z = clip((I - 2H/L) y - G/L). */
        const FJ_REAL beta = jt->beta;
        FJ_REAL *c = &scratch[0];
        FJ_REAL *zp = &scratch[2 * m];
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
        (FJ_NAME(fj_finite)(lo_s) != 0) && (FJ_NAME(fj_finite)(hi_s) != 0)) {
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
        if ((status != FJ_STATUS_BAD_ARGUMENT) && (jt->offset_free != 0)) { /* back to absolute moves */
            for (i = 0; i < jt->n_moves; ++i) {
                u[i] += x_d[0];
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

#if FJ_WITH_EXPLICIT
/* The explicit law's step after the input check: the law (SPEC section 10), the output guard and
 * the clamp. No warm start, no iteration. c is the shift of the bounds (fj_mpc_step). */
static void FJ_NAME(fj_mpc_step_explicit)(const FJ_NAME(fj_joint) *jt, const FJ_REAL x[2], const FJ_REAL x_d[2],
                                          FJ_REAL c, FJ_NAME(fj_result) *res)
{
    const FJ_REAL zero = (FJ_REAL)0;
    FJ_REAL v;
    const int law = FJ_NAME(fj_xp_eval)(jt, x, x_d, c, &v);
    res->iterations = 0;
    if (FJ_NAME(fj_finite)(v) == 0) {
        res->tau_m = FJ_NAME(fj_torque)(jt, zero);
        res->u = zero;
        res->status = FJ_STATUS_NUMERIC;
    } else {
        const FJ_REAL tau_m = FJ_NAME(fj_torque)(jt, v);
        res->tau_m = tau_m;
        res->u = tau_m + c;
        if (jt->offset_free != 0) { /* the absolute input u = u~ + tau_d */
            res->u += x_d[0];
        }
        if ((law == jt->xp_free_law) && (tau_m == v)) {
            res->status = FJ_STATUS_UNCONSTRAINED;
        } else if (law >= jt->xp_relaxed_law) { /* the relaxation's law: a state bound not met */
            res->status = FJ_STATUS_STATE_BOUND_RELAXED;
        } else {
            res->status = FJ_STATUS_CONSTRAINED;
        }
    }
}

#endif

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

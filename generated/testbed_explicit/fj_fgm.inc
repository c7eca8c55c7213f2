/* fj_fgm.inc: the projected fast gradient method, compiled with FJ_WITH_FAST_GRADIENT. One
 * precision of the fjgen runtime, included by fj_mpc_f32.c and fj_mpc_f64.c (with FJ_REAL, FJ_BITS
 * and FJ_NAME(name) defined) after fj_base.inc. No include guard. */

#if FJ_WITH_FAST_GRADIENT
/* Projected fast gradient, constant momentum, fixed budget (SPEC section 4), from the start point
 * in u (clipped first) to the moves in u:
 * y = z + beta (z - z_prev);  z = clip((I - 2H/L) y - G/L).
 * scratch: G/L, y, z_prev (m each; FJ_SCRATCH_LEN with the moves u at 3 m). Returns
 * FJ_STATUS_CONSTRAINED, the budget in *iterations. */
static int FJ_NAME(fj_fgm_solve)(const FJ_NAME(fj_joint) *jt, const FJ_REAL x[2], const FJ_REAL x_d[2],
                                 FJ_REAL lo, FJ_REAL hi, FJ_REAL *u, FJ_REAL *scratch, int *iterations)
{
    const int m = jt->n_moves;
    const FJ_REAL beta = jt->beta;
    FJ_REAL *c = &scratch[0];
    FJ_REAL *y = &scratch[m];
    FJ_REAL *zp = &scratch[2 * m];
    int i;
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
    return FJ_STATUS_CONSTRAINED;
}
#endif /* FJ_WITH_FAST_GRADIENT */

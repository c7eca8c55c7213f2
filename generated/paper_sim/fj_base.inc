/* fj_base.inc: what every kind of the fjgen runtime shares (the floating-point pragmas, the bit-pattern
 * checks, the clamp, the affine maps). One precision, included first by fj_mpc_f32.c and fj_mpc_f64.c
 * with FJ_REAL, FJ_BITS, FJ_EXP_MASK, FJ_FRAC_MASK and FJ_NAME(name) defined; then come the kinds
 * (fj_explicit.inc, fj_das.inc, fj_das_rows.inc, fj_fgm.inc), each compiled when its FJ_WITH_*
 * macro of fj_mpc_kinds.h is 1, and the step (fj_step.inc). The numpy twin of this code is
 * fjgen.solvers.twin (solve, box_das, state_das, StepTwin): keep the two in the same operation order.
 * No include guard. */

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

/*
 * libFuzzer target for the generated <prefix>_step. The first input byte chooses how the rest is
 * read, one tick after another, five reals per joint per tick:
 *   even: raw reals (any bit pattern: NaN, infinities, denormals, huge values);
 *   odd:  each real a signed 16-bit integer scaled by 2^-s, s = (byte >> 1) & 15, so the
 *         fuzzer also spends its time on the plausible torques where the solver does its work.
 * After every tick each tau_m must be finite (judged on its bit pattern) and within its joint's
 * limits, and each status one of the codes a step returns (UNCONSTRAINED, CONSTRAINED,
 * BAD_INPUT, NUMERIC); anything else aborts, and ASan/UBSan catch memory and undefined
 * behaviour. Every FZ_QP_EVERY-th tick also cold-solves the raw QP of one joint
 * (<prefix>_solve_qp, joints in turn) with x = (tau, tau'), x_d = (tau_d, tau_d') and the move bounds the step would use,
 * [tau_m_min + a_q_hat, tau_m_max + a_q_hat]: its status must be a defined code, BAD_ARGUMENT
 * exactly when a bound is not finite, every move finite (NUMERIC: all zero, for a NaN state or
 * an overflow), and with x, x_d and the bounds at most 1e6 in magnitude the first move of a
 * solved QP (the one applied) within the bounds. Before the first input the start-up self-test runs once
 * and must pass.
 * At exit the number of ticks stepped goes to stderr as "fz_steps: N", and how often each status
 * came out of the step and of solve_qp as "fz_status: step s0 s1 ... ; qp s0 s1 ..." (codes 0..5).
 *
 * Build: clang -fsanitize=fuzzer,address,undefined -DFZ_HEADER='"testbed.h"' -DFZ_PREFIX=testbed
 *        -DFZ_UPPER=TESTBED -I<generated dir> fuzz_step.c <generated .c files>
 */
#include <stddef.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include FZ_HEADER

#define FZ_CAT_(a, b) a##b
#define FZ_CAT(a, b) FZ_CAT_(a, b)
#define FZ_P(x) FZ_CAT(FZ_PREFIX, x)
#define FZ_U(x) FZ_CAT(FZ_UPPER, x)
#define FZ_NJ FZ_U(_NUM_JOINTS)

typedef FZ_P(_real) fz_real;

/* The cold QP costs several steps, so it is checked on every fourth tick only. */
#define FZ_QP_EVERY 4

int LLVMFuzzerInitialize(int *argc, char ***argv);
int LLVMFuzzerTestOneInput(const uint8_t *data, size_t size);

static unsigned long long fz_steps;
/* Statuses seen, per code 0..FZ_CODES-1: of the step's joints, of solve_qp. */
#define FZ_CODES 6
static unsigned long long fz_step_status[FZ_CODES];
static unsigned long long fz_qp_status[FZ_CODES];

static void fz_count(unsigned long long *hist, int st)
{
    if (st >= 0 && st < FZ_CODES) {
        ++hist[st];
    }
}

static void fz_report(void)
{
    int k;
    fprintf(stderr, "fz_steps: %llu\n", fz_steps);
    fprintf(stderr, "fz_status: step");
    for (k = 0; k < FZ_CODES; ++k) {
        fprintf(stderr, " %llu", fz_step_status[k]);
    }
    fprintf(stderr, " ; qp");
    for (k = 0; k < FZ_CODES; ++k) {
        fprintf(stderr, " %llu", fz_qp_status[k]);
    }
    fprintf(stderr, "\n");
}

/* Finite iff the exponent field is not all ones; no floating-point operation involved. */
static int fz_finite(fz_real t)
{
    if (sizeof(fz_real) == sizeof(uint32_t)) {
        uint32_t b;
        memcpy(&b, &t, sizeof(b));
        return (b & 0x7f800000u) != 0x7f800000u;
    } else {
        uint64_t b;
        memcpy(&b, &t, sizeof(b));
        return (b & 0x7ff0000000000000ull) != 0x7ff0000000000000ull;
    }
}

/* Finite and at most 1e6 in magnitude: where the first move is checked against the bounds (far
 * out, the law's first move, clamp plus shift, may round an ulp past a bound). */
static int fz_moderate(fz_real t)
{
    return fz_finite(t) && t <= (fz_real)1e6 && t >= (fz_real)-1e6;
}

/* The raw QP of joint j cold-solved with the step's bounds; aborts on a broken promise. */
static void fz_check_qp(FZ_P(_workspace) *ws, const FZ_P(_input) *in, int j)
{
    static const fz_real lo[FZ_NJ] = FZ_U(_TAU_M_MIN_LIST);
    static const fz_real hi[FZ_NJ] = FZ_U(_TAU_M_MAX_LIST);
    const fz_real x[2] = {in->tau[j], in->tau_dot[j]};
    const fz_real x_d[2] = {in->tau_d[j], in->tau_d_dot[j]};
    const fz_real u_min = lo[j] + in->a_q_hat[j];
    const fz_real u_max = hi[j] + in->a_q_hat[j];
    fz_real u[FZ_U(_MAX_MOVES)];
    int iterations = -1;
    int k;
    const int st = FZ_P(_solve_qp)(ws, j, x, x_d, u_min, u_max, u, &iterations);
    const int bounds_ok = fz_finite(u_min) && fz_finite(u_max);
    fz_count(fz_qp_status, st);
    int bad = (st == FZ_U(_STATUS_BAD_ARGUMENT)) != !bounds_ok || iterations < 0;
    for (k = 0; k < FZ_U(_MAX_MOVES); ++k) { /* every answer, even NUMERIC's zeros, is finite */
        bad |= !fz_finite(u[k]);
    }
    if (st == FZ_U(_STATUS_UNCONSTRAINED) || st == FZ_U(_STATUS_CONSTRAINED)
        || st == FZ_U(_STATUS_STATE_BOUND_RELAXED)) {
        if (fz_moderate(x[0]) && fz_moderate(x[1]) && fz_moderate(x_d[0]) && fz_moderate(x_d[1])
            && fz_moderate(u_min) && fz_moderate(u_max)) {
            bad |= u[0] < u_min || u[0] > u_max;
        }
    } else if (st == FZ_U(_STATUS_NUMERIC)) {
        for (k = 0; k < FZ_U(_MAX_MOVES); ++k) {
            bad |= u[k] != (fz_real)0;
        }
    } else if (st != FZ_U(_STATUS_BAD_ARGUMENT)) {
        bad = 1;
    }
    if (bad) {
        fprintf(stderr,
            "fuzz_step: solve_qp joint %d: x (%a, %a) x_d (%a, %a) bounds [%a, %a]: status %d iterations %d "
            "u[0] %a\n",
            j, (double)x[0], (double)x[1], (double)x_d[0], (double)x_d[1], (double)u_min, (double)u_max, st,
            iterations, (double)u[0]);
        for (k = 0; k < FZ_U(_MAX_MOVES); ++k) {
            fprintf(stderr, " %a", (double)u[k]);
        }
        fprintf(stderr, "\n");
        abort();
    }
}

int LLVMFuzzerInitialize(int *argc, char ***argv)
{
    static FZ_P(_workspace) ws;
    (void)argc;
    (void)argv;
    if (FZ_P(_selftest)(&ws) != 0) {
        fprintf(stderr, "fuzz_step: the start-up self-test fails in this build\n");
        abort();
    }
    atexit(fz_report);
    return 0;
}

int LLVMFuzzerTestOneInput(const uint8_t *data, size_t size)
{
    static const fz_real lo[FZ_NJ] = FZ_U(_TAU_M_MIN_LIST);
    static const fz_real hi[FZ_NJ] = FZ_U(_TAU_M_MAX_LIST);
    static FZ_P(_workspace) ws;
    FZ_P(_input) in;
    FZ_P(_output) out;
    fz_real *v = (fz_real *)(void *)&in;
    const size_t nreal = sizeof(in) / sizeof(fz_real);
    size_t tick;
    size_t off;
    size_t k;
    int scaled;
    fz_real scale = 1;
    int i;

    if (size < 1) {
        return 0;
    }
    scaled = data[0] & 1;
    for (k = 0; k < (size_t)((data[0] >> 1) & 15); ++k) {
        scale /= 2;
    }
    tick = scaled ? 2 * nreal : sizeof(in);
    FZ_P(_init)(&ws);
    for (off = 1; off + tick <= size; off += tick) {
        if (scaled) {
            for (k = 0; k < nreal; ++k) {
                int16_t s;
                memcpy(&s, data + off + 2 * k, sizeof(s));
                v[k] = (fz_real)s * scale;
            }
        } else {
            memcpy(&in, data + off, tick);
        }
        FZ_P(_step)(&ws, &in, &out);
        ++fz_steps;
        if ((((off - 1) / tick) % FZ_QP_EVERY) == 0) {
            fz_check_qp(&ws, &in, (int)(((off - 1) / tick / FZ_QP_EVERY) % (size_t)FZ_NJ));
        }
        for (i = 0; i < FZ_NJ; ++i) {
            const fz_real t = out.tau_m[i];
            const int st = out.status[i];
            fz_count(fz_step_status, st);
            if (!fz_finite(t) || t < lo[i] || t > hi[i]
                || !(st == FZ_U(_STATUS_UNCONSTRAINED) || st == FZ_U(_STATUS_CONSTRAINED)
                     || st == FZ_U(_STATUS_BAD_INPUT) || st == FZ_U(_STATUS_NUMERIC)
                     || st == FZ_U(_STATUS_STATE_BOUND_RELAXED))) {
                fprintf(stderr, "fuzz_step: tick %llu joint %d: tau_m %.9g status %d\n", fz_steps, i,
                    (double)t, st);
                abort();
            }
        }
    }
    return 0;
}

/*
 * libFuzzer target for the generated <prefix>_step: the input bytes are taken as raw reals
 * (any bit pattern: NaN, infinities, denormals, huge values), five per joint per tick, for as
 * many ticks as the input holds. After every tick each tau_m must be finite and within its
 * joint's limits; anything else aborts, and ASan/UBSan catch memory and undefined behaviour.
 *
 * Build: clang -fsanitize=fuzzer,address,undefined -DFZ_HEADER='"testbed.h"' -DFZ_PREFIX=testbed
 *        -DFZ_UPPER=TESTBED -I<generated dir> fuzz_step.c <generated .c files>
 */
#include <stddef.h>
#include <stdint.h>
#include <stdlib.h>
#include <string.h>
#include FZ_HEADER

#define FZ_CAT_(a, b) a##b
#define FZ_CAT(a, b) FZ_CAT_(a, b)
#define FZ_P(x) FZ_CAT(FZ_PREFIX, x)
#define FZ_U(x) FZ_CAT(FZ_UPPER, x)
#define FZ_NJ FZ_U(_NUM_JOINTS)

typedef FZ_P(_real) fz_real;

int LLVMFuzzerTestOneInput(const uint8_t *data, size_t size);

int LLVMFuzzerTestOneInput(const uint8_t *data, size_t size)
{
    static const fz_real lo[FZ_NJ] = FZ_U(_TAU_M_MIN_LIST);
    static const fz_real hi[FZ_NJ] = FZ_U(_TAU_M_MAX_LIST);
    static FZ_P(_workspace) ws;
    FZ_P(_input) in;
    FZ_P(_output) out;
    const size_t tick = sizeof(in);
    size_t off;
    int i;

    FZ_P(_init)(&ws);
    for (off = 0; off + tick <= size; off += tick) {
        memcpy(&in, data + off, tick);
        FZ_P(_step)(&ws, &in, &out);
        for (i = 0; i < FZ_NJ; ++i) {
            const fz_real t = out.tau_m[i];
            if (!(t - t == 0) || t < lo[i] || t > hi[i] || out.status[i] < 0 || out.status[i] > 3) {
                abort();
            }
        }
    }
    return 0;
}

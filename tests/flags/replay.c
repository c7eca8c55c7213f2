/*
 * Replays hostile inputs through a generated controller and prints every answer exactly: one
 * line per tick and joint, "R <tick> <joint> <tau_m bits in hex> <status>", then the self-test's
 * count, "selftest <mismatches>". tests/test_flags.py builds it under many compiler modes and
 * compares the lines with those of the -std=c99 -O2 build.
 *
 * Build with -DRP_HEADER='"x.h"' -DRP_PREFIX=x -DRP_UPPER=X -DRP_INPUTS='"inputs.h"'; the inputs
 * file defines RP_TICKS and rp_in[RP_TICKS][fields][joints] as bit patterns (RP_BITS).
 * On the target (-DRP_TARGET) the output goes through semihosting.
 */
#include <stdint.h>
#include <stdio.h>
#include <string.h>
#include RP_HEADER
#include RP_INPUTS

#define RP_CAT_(a, b) a##b
#define RP_CAT(a, b) RP_CAT_(a, b)
#define RP_P(x) RP_CAT(RP_PREFIX, x)
#define RP_U(x) RP_CAT(RP_UPPER, x)
#define RP_NJ RP_U(_NUM_JOINTS)

#ifdef RP_TARGET
extern void initialise_monitor_handles(void);
#endif

static RP_P(_workspace) ws;

int main(void)
{
    RP_P(_input) in;
    RP_P(_output) out;
    int k;
    int i;
#ifdef RP_TARGET
    initialise_monitor_handles();
#endif
    RP_P(_init)(&ws);
    for (k = 0; k < RP_TICKS; ++k) {
        for (i = 0; i < RP_NJ; ++i) {
            memcpy(&in.tau[i], &rp_in[k][0][i], sizeof in.tau[i]);
            memcpy(&in.tau_dot[i], &rp_in[k][1][i], sizeof in.tau_dot[i]);
            memcpy(&in.tau_d[i], &rp_in[k][2][i], sizeof in.tau_d[i]);
            memcpy(&in.tau_d_dot[i], &rp_in[k][3][i], sizeof in.tau_d_dot[i]);
            memcpy(&in.a_q_hat[i], &rp_in[k][4][i], sizeof in.a_q_hat[i]);
#if RP_U(_HAS_OBSERVER)
            memcpy(&in.theta_dot[i], &rp_in[k][5][i], sizeof in.theta_dot[i]);
#endif
        }
        RP_P(_step)(&ws, &in, &out);
        for (i = 0; i < RP_NJ; ++i) {
            RP_BITS b;
            memcpy(&b, &out.tau_m[i], sizeof b);
            printf("R %d %d %llx %d\n", k, i, (unsigned long long)b, out.status[i]);
        }
    }
    printf("selftest %d\n", RP_P(_selftest)(&ws));
    return 0;
}

/* The smallest drive firmware that runs a generated controller: init once, then step on inputs
 * the compiler cannot see. fjgen links it with --gc-sections to measure the flash a firmware that
 * only steps the controller keeps of it (solve_qp and the self-test are dropped).
 * Build with -DFW_HEADER='"x.h"' -DFW_PREFIX=x. */
#include FW_HEADER

#define FW_CAT_(a, b) a##b
#define FW_CAT(a, b) FW_CAT_(a, b)
#define FW_P(x) FW_CAT(FW_PREFIX, x)

static FW_P(_workspace) ws;
volatile int fw_ticks = 3;
FW_P(_input) fw_in;
FW_P(_output) fw_out;

int main(void)
{
    int i;
    FW_P(_init)(&ws);
    for (i = 0; i < fw_ticks; ++i) {
        FW_P(_step)(&ws, &fw_in, &fw_out);
    }
    return fw_out.status[0];
}

/*
 * Checks a QEMU MPS2 board's instruction counting (tests/test_firmware.py, test_board_counts):
 * the harness's counter read around a block of exactly 1000 NOPs, the same block twice, and a
 * loop of multiply-adds in float and in double, 100 and 200 iterations each. Prints the counts,
 * the FPU's feature registers and the double loop's result (which the test compares with
 * Python's). Built with the board's -DFW_COUNTER_ADDR and -DFW_COUNTER_NS, the shared start-up
 * code and the board's linker script.
 */
#include <stdio.h>

extern void initialise_monitor_handles(void);

#define FW_COUNTER (*(volatile unsigned int *)FW_COUNTER_ADDR)
#define N10 "nop\n\tnop\n\tnop\n\tnop\n\tnop\n\tnop\n\tnop\n\tnop\n\tnop\n\tnop\n\t"
#define N100 N10 N10 N10 N10 N10 N10 N10 N10 N10 N10

volatile double fw_da = 1.25;
volatile double fw_db = 2.5;
volatile float fw_fa = 1.25f;
volatile float fw_fb = 2.5f;
volatile float fw_sink;

static unsigned long instructions(unsigned int ticks)
{
    return ((unsigned long)ticks * (unsigned long)FW_COUNTER_NS + 512ul) >> 10;
}

__attribute__((noinline)) static void nops_1000(void)
{
    __asm volatile(N100 N100 N100 N100 N100 N100 N100 N100 N100 N100);
}

__attribute__((noinline)) static void nops_2000(void)
{
    nops_1000();
    nops_1000();
}

__attribute__((noinline)) static double dmac(double a, double b, int n)
{
    double x = 0.0;
    int i;
    for (i = 0; i < n; ++i) {
        x = x * a + b;
    }
    return x;
}

__attribute__((noinline)) static float fmac(float a, float b, int n)
{
    float x = 0.0f;
    int i;
    for (i = 0; i < n; ++i) {
        x = x * a + b;
    }
    return x;
}

int main(void)
{
    unsigned int t0;
    unsigned int t1;
    unsigned int overhead;
    unsigned long n1;
    unsigned long n2;
    double d;
    int k;

    initialise_monitor_handles();
    t0 = FW_COUNTER;
    t1 = FW_COUNTER;
    overhead = t1 - t0;
    t0 = FW_COUNTER;
    nops_1000();
    t1 = FW_COUNTER;
    n1 = instructions(t1 - t0 - overhead);
    t0 = FW_COUNTER;
    nops_2000();
    t1 = FW_COUNTER;
    n2 = instructions(t1 - t0 - overhead);
    printf("nops 1000: %lu 2000: %lu\n", n1, n2);
    for (k = 100; k <= 200; k += 100) {
        t0 = FW_COUNTER;
        d = dmac(fw_da, fw_db, k);
        t1 = FW_COUNTER;
        n1 = instructions(t1 - t0 - overhead);
        t0 = FW_COUNTER;
        fw_sink = fmac(fw_fa, fw_fb, k);
        t1 = FW_COUNTER;
        n2 = instructions(t1 - t0 - overhead);
        printf("mac %d: double %lu float %lu result %.17g\n", k, n1, n2, d);
    }
    printf("MVFR0 %08x CPACR %08x\n", *(volatile unsigned int *)0xE000EF40u,
           *(volatile unsigned int *)0xE000ED88u);
    return 0;
}

/* Minimal bare-metal start-up for the QEMU MPS2 boards fjgen runs on (mps2-an386 Cortex-M4F,
 * mps2-an500 Cortex-M7, mps2-an505 Cortex-M33): vector table, .data/.bss set-up, FPU enable, then
 * main() and exit() through semihosting (newlib rdimon). The board's linker script places the
 * vector table where the core fetches it at reset (address 0; on the an505 the Secure VTOR,
 * 0x10000000).
 *
 * On the Cortex-M33 the core leaves reset in Secure state and this program never leaves it: the
 * CPACR written below is then the Secure one, which is all the Secure code needs for the FPU
 * (NSACR, which would grant the FPU to Non-secure code, stays at its reset value, and FPCCR's
 * lazy stacking defaults serve, as no exception handler uses the FPU). */
#include <stdint.h>
#include <stdlib.h>

extern uint32_t _sidata, _sdata, _edata, _sbss, _ebss, _estack;
extern int main(void);
extern void _exit(int status);

void Reset_Handler(void);
void Fault_Handler(void);
void _init(void);
void _fini(void);

void _init(void) {}
void _fini(void) {}

void Fault_Handler(void)
{
    _exit(99); /* a fault is a failure: QEMU exits with status 99 */
}

__attribute__((section(".isr_vector"), used)) static void (*const vectors[16])(void) = {
    (void (*)(void))(&_estack), Reset_Handler, Fault_Handler, Fault_Handler, Fault_Handler,
    Fault_Handler, Fault_Handler, 0, 0, 0, 0, Fault_Handler, Fault_Handler, 0, Fault_Handler, Fault_Handler,
};

void Reset_Handler(void)
{
    uint32_t *src = &_sidata;
    uint32_t *dst;
    for (dst = &_sdata; dst < &_edata; ++dst) {
        *dst = *src++;
    }
    for (dst = &_sbss; dst < &_ebss; ++dst) {
        *dst = 0u;
    }
    /* CPACR: full access to CP10 and CP11 (the FPU is off at reset) */
    *(volatile uint32_t *)0xE000ED88u |= (0xFu << 20);
    __asm volatile("dsb\n\tisb" ::: "memory");
    exit(main());
}

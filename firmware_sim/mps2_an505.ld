/* Memory map of QEMU's mps2-an505 (Cortex-M33 in an SSE-200 style IoT kit, hw/arm/mps2-tz.c): the
 * core leaves reset in Secure state with its Secure VTOR at 0x10000000, and this program stays
 * Secure, so it uses the Secure aliases (address bit 28 set): ZBT SSRAM1 (4 MiB, code) at
 * 0x10000000 (alias of 0x00000000), ZBT SSRAM2 and 3 (2 MiB each, contiguous; data) at 0x38000000
 * (alias of 0x28000000). The memory protection controllers reset with every block Secure, so the
 * Non-secure views at 0x00000000 and 0x28000000 would fault. */
MEMORY
{
    FLASH (rx)  : ORIGIN = 0x10000000, LENGTH = 4M
    RAM   (rwx) : ORIGIN = 0x38000000, LENGTH = 4M
}

ENTRY(Reset_Handler)
_estack = ORIGIN(RAM) + LENGTH(RAM);

SECTIONS
{
    .isr_vector : { KEEP(*(.isr_vector)) } > FLASH
    .text :
    {
        *(.text*)
        *(.rodata*)
        . = ALIGN(4);
    } > FLASH
    .ARM.extab : { *(.ARM.extab* .gnu.linkonce.armextab.*) } > FLASH
    .ARM.exidx : { __exidx_start = .; *(.ARM.exidx*) __exidx_end = .; } > FLASH
    .preinit_array : { __preinit_array_start = .; KEEP(*(.preinit_array*)) __preinit_array_end = .; } > FLASH
    .init_array : { __init_array_start = .; KEEP(*(SORT(.init_array.*))) KEEP(*(.init_array*)) __init_array_end = .; } > FLASH
    .fini_array : { __fini_array_start = .; KEEP(*(SORT(.fini_array.*))) KEEP(*(.fini_array*)) __fini_array_end = .; } > FLASH
    . = ALIGN(4);
    _sidata = .;
    .data : AT(_sidata)
    {
        _sdata = .;
        *(.data*)
        . = ALIGN(4);
        _edata = .;
    } > RAM
    .bss (NOLOAD) :
    {
        _sbss = .;
        *(.bss*)
        *(COMMON)
        . = ALIGN(4);
        _ebss = .;
    } > RAM
    . = ALIGN(8);
    end = .;
    _end = .;
    __end__ = .;
}

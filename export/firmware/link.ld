/* Memory of the MPS2 boards as QEMU models them (mps2-an386 Cortex-M4, mps2-an500 Cortex-M7):
 * code from address 0 (where the vector table must be), data in the SRAM at 0x20000000.
 * The regions are the boards' full sizes; what the policy needs is measured, not assumed
 * (docs/embedded.md, "Flash and RAM"). */
MEMORY
{
    FLASH (rx)  : ORIGIN = 0x00000000, LENGTH = 4M
    RAM   (rwx) : ORIGIN = 0x20000000, LENGTH = 4M
}

STACK_SIZE = 0x8000;
ENTRY(Reset_Handler)

SECTIONS
{
    .isr_vector : { KEEP(*(.isr_vector)) } > FLASH
    .text : { *(.text .text.*) } > FLASH
    .rodata : { . = ALIGN(8); *(.rodata .rodata.*) . = ALIGN(8); } > FLASH
    .ARM.exidx : { *(.ARM.exidx* .gnu.linkonce.armexidx.*) } > FLASH
    _sidata = LOADADDR(.data);
    .data : { . = ALIGN(8); _sdata = .; *(.data .data.*) . = ALIGN(8); _edata = .; } > RAM AT > FLASH
    .bss (NOLOAD) : { . = ALIGN(8); _sbss = .; *(.bss .bss.* COMMON) . = ALIGN(8); _ebss = .; } > RAM
    .stack (NOLOAD) : { . = ALIGN(8); _sstack = .; . = . + STACK_SIZE; _estack = .; } > RAM
}

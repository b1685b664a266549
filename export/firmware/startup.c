/* Bare-metal start-up for the MPS2 Cortex-M4/M7 boards in QEMU (docs/embedded.md).
 * No C library: the vector table, .data/.bss set-up, the FPU switched on before any
 * float instruction, the stack painted so the harness can measure its high-water mark,
 * and the few memory routines GCC may call on its own. */
#include <stddef.h>
#include <stdint.h>

extern uint32_t _sidata, _sdata, _edata, _sbss, _ebss, _sstack, _estack;
int main(void);
void Reset_Handler(void);
void Fault_Handler(void);
void sh_exit(int ok);

#define STACK_PAINT 0xA5A5A5A5u

__attribute__((section(".isr_vector"), used))
static void (*const vectors[16])(void) = {
    (void (*)(void))(&_estack), Reset_Handler, Fault_Handler, Fault_Handler, Fault_Handler,
    Fault_Handler, Fault_Handler, 0, 0, 0, 0, Fault_Handler, Fault_Handler, 0, Fault_Handler, Fault_Handler,
};

void Fault_Handler(void) { sh_exit(0); for (;;) {} }

void *memcpy(void *d, const void *s, size_t n)
{
    unsigned char *dd = d;
    const unsigned char *ss = s;
    while (n--) *dd++ = *ss++;
    return d;
}

void *memset(void *d, int c, size_t n)
{
    unsigned char *dd = d;
    while (n--) *dd++ = (unsigned char)c;
    return d;
}

/* the lowest stack word that was ever written (painted words are untouched) */
unsigned stack_high_water_bytes(void)
{
    uint32_t *p = &_sstack;
    while (p < &_estack && *p == STACK_PAINT) ++p;
    return (unsigned)((uintptr_t)&_estack - (uintptr_t)p);
}

__attribute__((noreturn)) void Reset_Handler(void)
{
    volatile uint32_t *cpacr = (volatile uint32_t *)0xE000ED88u;
    uint32_t *src = &_sidata, *dst, *sp;
    *cpacr |= 0xFu << 20;  /* CP10 + CP11 full access: the FPU */
    __asm__ volatile("dsb\n\tisb" ::: "memory");
    for (dst = &_sdata; dst < &_edata;) *dst++ = *src++;
    for (dst = &_sbss; dst < &_ebss;) *dst++ = 0;
    __asm__ volatile("mov %0, sp" : "=r"(sp));
    for (dst = &_sstack; dst < sp - 16;) *dst++ = STACK_PAINT;
    sh_exit(main() == 0);
    for (;;) {}
}

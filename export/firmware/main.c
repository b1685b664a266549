/* Parity and cost harness for the generated policy on an emulated Cortex-M board.
 *
 * Reads states from modn_in.bin and writes results to modn_out.bin through Arm
 * semihosting (QEMU -semihosting), so the only channel between host and firmware is
 * the bytes both sides agree on (bench/mcu.py writes and reads them):
 *   in:  u32 magic 'MODN', u32 n_states, u32 state_bytes, then n_states x struct modn_state
 *   out: u32 magic, u32 n_records, u32 calibration ticks of CALIBRATION_LOOPS x {subs; bne}
 *        (2 instructions each: checks the ticks-to-instructions scale on the run itself), then per (state, loaded drone) one record
 *        {i32 decide, u32 decide_ticks, u32 q_ticks, u32 act_ticks, float q[10]}, then u32 stack bytes.
 * Ticks are SysTick counts at the core clock; under QEMU -icount shift=0 the virtual clock
 * advances 1 ns per instruction and the MPS2 core clock is 25 MHz, so one tick = 40
 * instructions (docs/embedded.md, "Instructions per decision"). */
#include <stdint.h>
#include "modn_policy.h"

#define MAGIC 0x4E444F4Du
#define SYST_CSR (*(volatile uint32_t *)0xE000E010u)
#define SYST_RVR (*(volatile uint32_t *)0xE000E014u)
#define SYST_CVR (*(volatile uint32_t *)0xE000E018u)

unsigned stack_high_water_bytes(void);

static int sh(int op, void *arg)
{
    register int r0 __asm__("r0") = op;
    register void *r1 __asm__("r1") = arg;
    __asm__ volatile("bkpt 0xAB" : "+r"(r0) : "r"(r1) : "memory");
    return r0;
}

static int sh_open(const char *name, int mode)
{
    int len = 0;
    uint32_t args[3];
    while (name[len]) ++len;
    args[0] = (uint32_t)name; args[1] = (uint32_t)mode; args[2] = (uint32_t)len;
    return sh(0x01, args);
}

static int sh_rw(int op, int fd, void *buf, unsigned n)
{
    uint32_t args[3];
    args[0] = (uint32_t)fd; args[1] = (uint32_t)buf; args[2] = n;
    return sh(op, args) == 0 ? 0 : -1;  /* returns the bytes NOT transferred */
}

static void say(const char *text) { sh(0x04, (void *)text); }

void sh_exit(int ok) { sh(0x18, (void *)(ok ? 0x20026u : 0x20023u)); }

static struct modn_state state;

#define CALIBRATION_LOOPS 100000u

static uint32_t calibration_ticks(void)
{
    register uint32_t n __asm__("r0") = CALIBRATION_LOOPS;
    uint32_t t0 = SYST_CVR, t1;
    __asm__ volatile("1: subs %0, %0, #1\n\tbne 1b" : "+r"(n) :: "cc");
    t1 = SYST_CVR;
    return (t0 - t1) & 0xFFFFFFu;
}

struct record { int32_t decide; uint32_t decide_ticks, q_ticks, act_ticks; float q[MODN_N_ACTIONS]; };

static uint32_t elapsed(uint32_t t0, uint32_t t1) { return (t0 - t1) & 0xFFFFFFu; }  /* SysTick counts down */

int main(void)
{
    uint32_t head[3], i, n_states, loaded = 0, stack;
    int in = sh_open("modn_in.bin", 1), out = sh_open("modn_out.bin", 5), d;
    if (in < 0 || out < 0 || sh_rw(0x06, in, head, sizeof head) != 0 || head[0] != MAGIC ||
        head[2] != sizeof(struct modn_state)) {
        say("modn firmware: bad or missing modn_in.bin\n");
        return 1;
    }
    n_states = head[1];
    for (d = 0; d < MODN_N_DRONES; ++d)
        loaded += (uint32_t)modn_drone_loaded(d);
    head[1] = n_states * loaded;
    SYST_RVR = 0xFFFFFFu;
    SYST_CVR = 0;
    SYST_CSR = 5u;  /* enabled, core clock, no interrupt */
    head[2] = calibration_ticks();
    if (sh_rw(0x05, out, head, sizeof head) != 0)
        return 1;
    for (i = 0; i < n_states; ++i) {
        float obs[MODN_OBS_SIZE];
        if (sh_rw(0x06, in, &state, sizeof state) != 0 || modn_encode(&state, obs) != 0) {
            say("modn firmware: short or invalid state\n");
            return 1;
        }
        for (d = 0; d < MODN_N_DRONES; ++d) {
            struct record r;
            uint32_t t0, t1;
            if (!modn_drone_loaded(d))
                continue;
            t0 = SYST_CVR;
            r.decide = modn_decide(d, &state);
            t1 = SYST_CVR;
            r.decide_ticks = elapsed(t0, t1);
            t0 = SYST_CVR;
            (void)modn_q(d, obs, r.q);
            t1 = SYST_CVR;
            r.q_ticks = elapsed(t0, t1);
            t0 = SYST_CVR;
            (void)modn_act(d, obs);
            t1 = SYST_CVR;
            r.act_ticks = elapsed(t0, t1);
            if (sh_rw(0x05, out, &r, sizeof r) != 0)
                return 1;
        }
    }
    stack = stack_high_water_bytes();
    if (sh_rw(0x05, out, &stack, sizeof stack) != 0)
        return 1;
    sh(0x02, &out);
    say("modn firmware: done\n");
    return 0;
}

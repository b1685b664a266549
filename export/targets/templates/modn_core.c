/* ---- modn decision core (export/targets/templates/modn_core.c; docs/embedded.md) ----
 * Everything above this line is generated data (and the encoder, generated from
 * mission/encoder.py's segments); everything below is the same for every bundle.
 * No double anywhere: a Cortex-M4 has a single-precision FPU only, and every double
 * operation there is a libgcc call. The encoder reads float32 tables computed by mission/
 * at export time; the shield compares the float32 battery with a float32 threshold per
 * (cell, action) chosen so that it never allows what the float64 shield vetoes
 * (export/targets/shield_table.py proves the rule; tests/export/test_shield_table.py
 * searches for a counter-example). */

int modn_drone_loaded(int drone)
{
    return drone >= 0 && drone < MODN_N_DRONES && MODN_NETS[drone] != 0;
}

unsigned modn_state_bytes(void) { return (unsigned)sizeof(struct modn_state); }

#if MODN_INT8
/* int8 weights x int16 activations -> int32 sums, output-major, the sums in registers
 * (export/targets/int8.py: the scheme, and the weight layout this kernel reads).
 * Activations travel as packed int16 pairs in 32-bit words (x[2k] low half, x[2k+1] high).
 * Weights: one 32-bit word per output and 4 inputs, bytes ordered (w0, w2, w1, w3), so
 * SXTB16 of the word is the int16 pair (w0, w1) and SXTB16 of the word rotated by 8 is
 * (w2, w3): two SMLADs, four multiply-adds, no repacking. Outputs go in blocks of 4 (then
 * 2, then 1) whose words are interleaved group by group, so one pointer walks them.
 * The DSP path (SMLAD/SXTB16, ACLE intrinsics) and the portable C99 path compute the same
 * integers, so the Q-values are bit-identical on any core (checked on host, M4 and M7). */
#if defined(__ARM_FEATURE_DSP) && !defined(MODN_PORTABLE)
#include <arm_acle.h>
#define MODN_KERNEL "dsp"
#define MAC2(acc, w, x) ((acc) = __smlad((int32_t)(w), (int32_t)(x), (acc)))
#if !MODN_WIDE
static inline int32_t dot4(int32_t acc, uint32_t w, uint32_t xa, uint32_t xb)
{
    int32_t hi;
    __asm__("sxtb16 %0, %1, ror #8" : "=r"(hi) : "r"(w));
    acc = __smlad((int32_t)__sxtb16((int32_t)w), (int32_t)xa, acc);
    return __smlad(hi, (int32_t)xb, acc);
}
#endif
#else
#define MODN_KERNEL "portable"
static int32_t s16(uint32_t x, int half) { return (int32_t)((x >> (16 * half)) & 0xFFFFu) - (int32_t)(((x >> (16 * half)) & 0x8000u) << 1); }
#define MAC2(acc, w, x) ((acc) += s16((w), 0) * s16((x), 0) + s16((w), 1) * s16((x), 1))
#if !MODN_WIDE
static int32_t s8(uint32_t w, int byte) { return (int32_t)((w >> (8 * byte)) & 0xFFu) - (int32_t)(((w >> (8 * byte)) & 0x80u) << 1); }
static int32_t dot4(int32_t acc, uint32_t w, uint32_t xa, uint32_t xb)
{
    return acc + s16(xa, 0) * s8(w, 0) + s16(xa, 1) * s8(w, 2) + s16(xb, 0) * s8(w, 1) + s16(xb, 1) * s8(w, 3);
}
#endif
#endif

#if MODN_WIDE && defined(__ARM_FEATURE_DSP) && !defined(MODN_PORTABLE)
/* The wide layout's 4-output block on a DSP core, the hot loop of the whole decision: per
 * group of 4 inputs one LDRD of the activations, two LDMs of the 4 outputs' 8 weight words
 * and 8 SMLADs (16 multiply-adds in 13 instructions). The sums start at init[0..3] and stay
 * in r4-r7. Then, with m == 0, they are stored to out[0..3]; else each is requantised as
 * requant() below does (SMMULR = (acc * m + 2^31) >> 32, ASR by shift, USAT #15 = relu and
 * saturation) and the four int16 results stored as two packed words. n_g >= 1. */
void modn_block4(const uint32_t *w, const uint32_t *x, const uint32_t *x_end, void *out, const int32_t *init,
                 const int32_t *m, int shift);
__asm__(".syntax unified\n.thumb\n.text\n.align 2\n.global modn_block4\n.type modn_block4, %function\n.thumb_func\n"
        "modn_block4:\n"
        "    push {r4-r11, lr}\n"
        "    ldr r12, [sp, #36]\n"
        "    ldmia r12, {r4-r7}\n"
        "1:  ldrd r8, r9, [r1], #8\n"
        "    ldmia r0!, {r10, r11, r12, lr}\n"
        "    smlad r4, r10, r8, r4\n"
        "    smlad r4, r11, r9, r4\n"
        "    smlad r5, r12, r8, r5\n"
        "    smlad r5, lr, r9, r5\n"
        "    ldmia r0!, {r10, r11, r12, lr}\n"
        "    smlad r6, r10, r8, r6\n"
        "    smlad r6, r11, r9, r6\n"
        "    smlad r7, r12, r8, r7\n"
        "    smlad r7, lr, r9, r7\n"
        "    cmp r1, r2\n"
        "    bne 1b\n"
        "    ldr r12, [sp, #40]\n"
        "    cmp r12, #0\n"
        "    bne 2f\n"
        "    stmia r3, {r4-r7}\n"
        "    pop {r4-r11, pc}\n"
        "2:  ldmia r12, {r8-r11}\n"
        "    ldr r12, [sp, #44]\n"
        "    smmulr r4, r4, r8\n"
        "    smmulr r5, r5, r9\n"
        "    smmulr r6, r6, r10\n"
        "    smmulr r7, r7, r11\n"
        "    asr r4, r4, r12\n"
        "    asr r5, r5, r12\n"
        "    asr r6, r6, r12\n"
        "    asr r7, r7, r12\n"
        "    usat r4, #15, r4\n"
        "    usat r5, #15, r5\n"
        "    usat r6, #15, r6\n"
        "    usat r7, #15, r7\n"
        "    pkhbt r4, r4, r5, lsl #16\n"
        "    pkhbt r6, r6, r7, lsl #16\n"
        "    strd r4, r6, [r3]\n"
        "    pop {r4-r11, pc}\n"
        ".size modn_block4, .-modn_block4\n");
#define MODN_ASM_BLOCK4 1
#else
#define MODN_ASM_BLOCK4 0
#endif

#if MODN_WIDE
/* wide layout: the int8 weights held as int16 pairs, 2 words per output and group of 4
 * inputs (twice the flash of the packed layout, no SXTB16: one SMLAD per 2 multiply-adds) */
#define GROUP(a, w, xa, xb) do { MAC2(a, (w)[0], xa); MAC2(a, (w)[1], xb); } while (0)
#define WPG 2
#else
/* packed layout: 4 int8 weights a word, sign-extended in registers by SXTB16 */
#define GROUP(a, w, xa, xb) ((a) = dot4((a), (w)[0], (xa), (xb)))
#define WPG 1
#endif

/* acc[o] for all outputs: x has n_g groups of 4 inputs (2 words each); w in blocks of 4
 * outputs (then 2, then 1), group by group, WPG words per output and group */
static inline void sums(const uint32_t *restrict w, const uint32_t *restrict x, int32_t *restrict acc,
                        const int32_t *init, const int n_g, const int o_start, const int n_out)
{
    int o = o_start, g;
    for (; o + 4 <= n_out; o += 4) {
        int32_t a0 = init[o], a1 = init[o + 1], a2 = init[o + 2], a3 = init[o + 3];
        const uint32_t *xp = x;
        for (g = 0; g < n_g; ++g, xp += 2, w += 4 * WPG) {
            const uint32_t xa = xp[0], xb = xp[1];
            GROUP(a0, w, xa, xb);
            GROUP(a1, w + WPG, xa, xb);
            GROUP(a2, w + 2 * WPG, xa, xb);
            GROUP(a3, w + 3 * WPG, xa, xb);
        }
        acc[o] = a0; acc[o + 1] = a1; acc[o + 2] = a2; acc[o + 3] = a3;
    }
    for (; o + 2 <= n_out; o += 2) {
        int32_t a0 = init[o], a1 = init[o + 1];
        const uint32_t *xp = x;
        for (g = 0; g < n_g; ++g, xp += 2, w += 2 * WPG) {
            GROUP(a0, w, xp[0], xp[1]);
            GROUP(a1, w + WPG, xp[0], xp[1]);
        }
        acc[o] = a0; acc[o + 1] = a1;
    }
    for (; o < n_out; ++o) {
        int32_t a0 = init[o];
        for (g = 0; g < n_g; ++g, w += WPG)
            GROUP(a0, w, x[2 * g], x[2 * g + 1]);
        acc[o] = a0;
    }
}

/* a hidden layer: the sums start at the bias (in accumulator units); the output is
 * relu(floor((acc * m[o] + 2^31) / 2^(32 + shift))) saturated to int16, all in integers (the
 * next layer's input scale is folded into m at export), written as packed pairs and padded
 * with zeros to the next layer's n_g_next groups */
static inline uint32_t requant(int32_t acc, int32_t m, const int shift)
{
    const int64_t t = (int64_t)acc * m + ((int64_t)1 << 31);
    /* relu: t < 0 -> 0, so no right shift of a negative number (implementation-defined) */
    const uint64_t v = t < 0 ? 0u : (uint64_t)t >> (32 + shift);
    return v > 32767u ? 32767u : (uint32_t)v;
}

static inline void dense_hidden(const struct modn_layer *L, const uint32_t *restrict x, uint32_t *restrict y,
                                const int n_g, const int n_out, const int n_g_next)
{
    int32_t acc[MODN_MAX_WIDTH];
    const int shift = L->shift;
    int o = 0;
#if MODN_ASM_BLOCK4
    for (; o + 4 <= n_out; o += 4)  /* sums and requantisation in registers, 4 outputs at a time */
        modn_block4(L->w + 4 * WPG * n_g * (o >> 2), x, x + 2 * n_g, y + (o >> 1), L->bias + o, L->m + o, shift);
#endif
    sums(L->w + WPG * n_g * o, x, acc, L->bias, n_g, o, n_out);
    for (; o + 1 < n_out; o += 2)
        y[o >> 1] = requant(acc[o], L->m[o], shift) | (requant(acc[o + 1], L->m[o + 1], shift) << 16);
    if (o < n_out)
        y[o >> 1] = requant(acc[o], L->m[o], shift);
    for (o = (n_out + 1) >> 1; o < 2 * n_g_next; ++o)
        y[o] = 0;
}

/* the output layer: q[o] = acc * mult[o] + b[o] in float32 (its int bias is 0) */
static inline void dense_last(const struct modn_layer *L, const uint32_t *restrict x, float *restrict q, const int n_g,
                              const int n_out)
{
    int32_t acc[MODN_MAX_WIDTH];
    int o = 0;
#if MODN_ASM_BLOCK4
    for (; o + 4 <= n_out; o += 4)
        modn_block4(L->w + 4 * WPG * n_g * (o >> 2), x, x + 2 * n_g, acc + o, L->bias + o, 0, 0);
#endif
    sums(L->w + WPG * n_g * o, x, acc, L->bias, n_g, o, n_out);
    for (o = 0; o < n_out; ++o)
        q[o] = (float)acc[o] * L->mult[o] + L->b[o];
}

/* the first layer's input: x * inv_scale in float32, saturated, rounded half away from zero */
static inline uint32_t q16(float v)
{
    v = v > 32767.0f ? 32767.0f : (v < -32767.0f ? -32767.0f : v);
    return (uint32_t)(v >= 0.0f ? (int32_t)(v + 0.5f) : -(int32_t)(0.5f - v)) & 0xFFFFu;
}

static inline void quantise_obs(const float *obs, float inv, uint32_t *x, const int n_in, const int n_g)
{
    int i;
    for (i = 0; i + 1 < n_in; i += 2)
        x[i >> 1] = q16(obs[i] * inv) | (q16(obs[i + 1] * inv) << 16);
    if (i < n_in)
        x[i >> 1] = q16(obs[i] * inv);
    for (i = (n_in + 1) >> 1; i < 2 * n_g; ++i)
        x[i] = 0;
}
#else
#define MODN_KERNEL "float32"
/* float32: input-major (for each input i every output's sum gets x[i] * w[i][o]); each
 * output adds its terms in input order, so the result does not depend on the compiler
 * (C99 mode: no FMA contraction), and the loop over outputs vectorises on a host */
static void dense(const struct modn_layer *L, const float *restrict x, float *restrict y, int relu,
                  const int n_in, const int n_out)
{
    int i, o;
    for (o = 0; o < n_out; ++o)
        y[o] = L->b[o];
    for (i = 0; i < n_in; ++i) {
        const float xi = x[i], *w = L->w + (long)i * n_out;
        if (xi == 0.0f)  /* exact: adding 0 * w (w finite) leaves every sum unchanged */
            continue;
        for (o = 0; o < n_out; ++o)
            y[o] += xi * w[o];
    }
    if (relu)
        for (o = 0; o < n_out; ++o)
            y[o] = y[o] < 0.0f ? 0.0f : y[o];
}
#endif

const char *modn_kernel(void) { return MODN_KERNEL; }

int modn_q(int drone, const float *obs, float *q)
{
#if MODN_INT8
    uint32_t h[2][MODN_MAX_WORDS];
#else
    float h[2][MODN_MAX_WIDTH];
#endif
    const struct modn_layer *net;
    int i;
    if (!modn_drone_loaded(drone) || obs == 0 || q == 0)
        return -1;
    net = MODN_NETS[drone];
    MODN_FORWARD(net, obs, h, q);  /* generated: one layer call per layer with its sizes as constants */
    for (i = 0; i < MODN_N_ACTIONS; ++i)  /* a NaN must never pass as a Q-value */
        if (!(q[i] == q[i]))
            return -1;
    return 0;
}

static int argmax10(const float *q)
{
    int i, best = 0;
    for (i = 1; i < MODN_N_ACTIONS; ++i)  /* first maximum wins, as numpy.argmax */
        if (q[i] > q[best])
            best = i;
    return best;
}

int modn_act(int drone, const float *obs)
{
    float q[MODN_N_ACTIONS];
    if (modn_q(drone, obs, q) != 0)
        return -1;
    return argmax10(q);
}

static int cell_ok(const int32_t *xy) { return xy[0] >= 0 && xy[0] < MODN_GRID && xy[1] >= 0 && xy[1] < MODN_GRID; }

static int state_ok(const struct modn_state *s)
{
    int j, k;
    for (j = 0; j < MODN_N_TASKS; ++j)
        if (!cell_ok(s->task_xy[j]) || s->remaining[j] < 0 || s->remaining[j] > MODN_MAX_TASK_LENGTH)
            return 0;
    for (k = 0; k < MODN_N_DRONES; ++k) {
        const float b = s->battery[k];
        if (!cell_ok(s->drone_xy[k]) || s->last_action[k] < 0 || s->last_action[k] >= MODN_N_ACTIONS)
            return 0;
        if (!(b == b) || b - b != 0.0f)  /* NaN or infinite */
            return 0;
    }
    return 1;
}

#if MODN_REACH
static const signed char DX[10] = {0, 0, -1, 1, -1, 1, -1, 1, 0, 0};
static const signed char DY[10] = {-1, 1, 0, 0, -1, -1, 1, 1, 0, 0};

static int clampi(int v, int lo, int hi) { return v < lo ? lo : (v > hi ? hi : v); }

static void relax(unsigned char *f, int at, int x, int y)
{
    if (x >= 0 && x < MODN_GRID && y >= 0 && y < MODN_GRID && f[x * MODN_GRID + y] + 1 < f[at])
        f[at] = (unsigned char)(f[x * MODN_GRID + y] + 1);
}

/* field[x * MODN_GRID + y]: Chebyshev steps from the cell (x, y) to the nearest open task,
   MODN_GRID - 1 when none is open (no cell of the grid is farther from another). One forward and
   one backward sweep over the cells, each looking at the four neighbours already swept, give the
   exact chessboard distance (Rosenfeld and Pfaltz's two-pass transform): a few hundred compares a
   decision instead of drones x 9 x tasks distances (grid-8: 26 x 9 x 26). */
static void open_task_field(const struct modn_state *s, unsigned char *field)
{
    int c, j, x, y;
    for (c = 0; c < MODN_GRID * MODN_GRID; ++c)
        field[c] = MODN_GRID - 1;
    for (j = 0; j < MODN_N_TASKS; ++j)
        if (s->remaining[j] > 0)
            field[s->task_xy[j][0] * MODN_GRID + s->task_xy[j][1]] = 0;
    for (x = 0; x < MODN_GRID; ++x)
        for (y = 0; y < MODN_GRID; ++y) {
            c = x * MODN_GRID + y;
            relax(field, c, x - 1, y - 1); relax(field, c, x - 1, y); relax(field, c, x - 1, y + 1); relax(field, c, x, y - 1);
        }
    for (x = MODN_GRID - 1; x >= 0; --x)
        for (y = MODN_GRID - 1; y >= 0; --y) {
            c = x * MODN_GRID + y;
            relax(field, c, x + 1, y + 1); relax(field, c, x + 1, y); relax(field, c, x + 1, y - 1); relax(field, c, x, y + 1);
        }
}

/* the field read at the cell action j of drone k lands on (clipped at the edge, as the grid world clips) */
#define MODN_REACH_AT(field, s, k, j) \
    (field)[clampi((s)->drone_xy[k][0] + DX[j], 0, MODN_GRID - 1) * MODN_GRID + clampi((s)->drone_xy[k][1] + DY[j], 0, MODN_GRID - 1)]
#endif

int modn_encode(const struct modn_state *s, float *obs)
{
    int o = 0;
    if (s == 0 || obs == 0)
        return -1;
    if (!state_ok(s))
        return -2;
    MODN_ENCODE_SEGMENTS(s, obs, o);  /* generated from mission.encoder.layout(scenario), segment by segment */
    return o == MODN_OBS_SIZE ? 0 : -2;
}

int modn_shield(int drone, const struct modn_state *s, int action)
{
    int cell, i;
    if (s == 0 || drone < 0 || drone >= MODN_N_DRONES || action < 0 || action >= MODN_N_ACTIONS)
        return -1;
    if (!state_ok(s))
        return -2;
    /* the action clipped at the grid edge (mission.safety.clip_to_grid), and the least
     * float32 battery that keeps the return reserve after it (-FLT_MAX for the home move) */
    cell = s->drone_xy[drone][0] * MODN_GRID + s->drone_xy[drone][1];
    i = cell * MODN_N_ACTIONS + action;
    return s->battery[drone] >= MODN_SHIELD_MIN_BATTERY[i] ? MODN_SHIELD_ACTION[i] : MODN_HOME_ACTION[cell];
}

#if MODN_INT8
/* int8: the encoder writes the network's int16 input directly (the same integers as
 * quantising modn_encode's vector: the tables are quantise_input of its float32 values) */
static int act_from_state(int drone, const struct modn_state *s)
{
    int32_t xs[MODN_OBS_SIZE + 1];
    uint32_t h[2][MODN_MAX_WORDS];
    float q[MODN_N_ACTIONS];
    const struct modn_layer *net = MODN_NETS[drone];
    int o = 0, i;
    MODN_ENCODE_Q(s, xs, o);
    xs[MODN_OBS_SIZE] = 0;
    for (i = 0; i < MODN_OBS_SIZE; i += 2)
        h[0][i >> 1] = ((uint32_t)xs[i] & 0xFFFFu) | ((uint32_t)xs[i + 1] << 16);
    for (i = (MODN_OBS_SIZE + 1) >> 1; i < MODN_MAX_WORDS; ++i)
        h[0][i] = 0;
    MODN_FORWARD_INT(net, h, q);
    for (i = 0; i < MODN_N_ACTIONS; ++i)
        if (!(q[i] == q[i]))
            return -1;
    return argmax10(q);
}
#endif

int modn_decide(int drone, const struct modn_state *s)
{
    int a;
    if (s == 0 || !modn_drone_loaded(drone))
        return -1;
    if (!state_ok(s))
        return -2;
#if MODN_INT8
    a = act_from_state(drone, s);
#else
    {
        float obs[MODN_OBS_SIZE];
        if (modn_encode(s, obs) != 0)
            return -2;
        a = modn_act(drone, obs);
    }
#endif
    if (a < 0)
        return -1;
    return modn_shield(drone, s, a);
}

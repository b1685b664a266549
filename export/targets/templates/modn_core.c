/* ---- modn decision core (export/targets/templates/modn_core.c; docs/embedded.md) ----
 * Everything above this line is generated data; everything below is the same for every bundle.
 * The encoder, shield and grid rules mirror mission/encoder.py, mission/safety.py and
 * onboard/shield.py; the export-time parity gate proves they agree on every state tried.
 * Doubles where onboard uses float64 (scales, battery, return energy), so the encoder's
 * float32 values and the shield's comparisons round exactly as numpy's do. */

static const signed char DX[10] = {0, 0, -1, 1, -1, 1, -1, 1, 0, 0};
static const signed char DY[10] = {-1, 1, 0, 0, -1, -1, 1, 1, 0, 0};
/* MOVE_FOR[dx + 1][dy + 1]: the action of a displacement, HOVER for (0, 0) (mission/grid.py) */
static const unsigned char MOVE_FOR[3][3] = {{4, 2, 6}, {0, 8, 1}, {5, 3, 7}};

static int clampi(int v, int lo, int hi) { return v < lo ? lo : (v > hi ? hi : v); }
static int absi(int v) { return v < 0 ? -v : v; }

int modn_drone_loaded(int drone)
{
    return drone >= 0 && drone < MODN_N_DRONES && MODN_NETS[drone] != 0;
}

unsigned modn_state_bytes(void) { return (unsigned)sizeof(struct modn_state); }

/* The layer sizes reach dense() as constants (MODN_FORWARD), so the compiler specialises
 * each call: the loop over outputs unrolls and its sums stay in registers.
 * Both kinds run input-major: for each input i, every output's sum gets x[i] * w[i][o].
 * Each output still adds its terms in input order (so float results do not depend on the
 * compiler), but the inner loop over outputs has no dependency chain and vectorises. */
#if MODN_INT8
/* int8 weights x int16 activations -> int32 sums, one float multiply per output (per-channel
 * scale); export/targets/int8.py explains the scheme and why the activations are 16-bit */
static void dense(const struct modn_layer *L, const float *restrict x, float *restrict y, int relu,
                  const int n_in, const int n_out)
{
    int32_t acc[MODN_MAX_WIDTH];  /* |acc| <= 127 * 32767 * n_in < 2^31 (checked at export) */
    int i, o;
    for (o = 0; o < n_out; ++o)
        acc[o] = 0;
    for (i = 0; i < n_in; ++i) {
        float v = x[i] * L->inv_in_scale;
        const signed char *w = L->w + (long)i * n_out;
        int32_t xq;
        v = v > 32767.0f ? 32767.0f : (v < -32767.0f ? -32767.0f : v);
        xq = v >= 0.0f ? (int32_t)(v + 0.5f) : -(int32_t)(0.5f - v);
        for (o = 0; o < n_out; ++o)
            acc[o] += xq * (int32_t)w[o];
    }
    for (o = 0; o < n_out; ++o) {
        float v = (float)acc[o] * L->mult[o] + L->b[o];
        y[o] = (relu && v < 0.0f) ? 0.0f : v;
    }
}
#else
static void dense(const struct modn_layer *L, const float *restrict x, float *restrict y, int relu,
                  const int n_in, const int n_out)
{
    int i, o;
    for (o = 0; o < n_out; ++o)
        y[o] = L->b[o];
    for (i = 0; i < n_in; ++i) {
        const float xi = x[i], *w = L->w + (long)i * n_out;
        for (o = 0; o < n_out; ++o)
            y[o] += xi * w[o];
    }
    if (relu)
        for (o = 0; o < n_out; ++o)
            y[o] = y[o] < 0.0f ? 0.0f : y[o];
}
#endif

int modn_q(int drone, const float *obs, float *q)
{
    float h[2][MODN_MAX_WIDTH];
    const struct modn_layer *net;
    int i;
    if (!modn_drone_loaded(drone) || obs == 0 || q == 0)
        return -1;
    net = MODN_NETS[drone];
    MODN_FORWARD(net, obs, h, q);  /* generated: one dense() per layer with its sizes as constants */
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

static int state_ok(const struct modn_state *s)
{
    int j, k;
    for (j = 0; j < MODN_N_TASKS; ++j) {
        if (s->task_xy[j][0] < 0 || s->task_xy[j][0] >= MODN_GRID || s->task_xy[j][1] < 0 ||
            s->task_xy[j][1] >= MODN_GRID || s->remaining[j] < 0)
            return 0;
    }
    for (k = 0; k < MODN_N_DRONES; ++k) {
        double b = s->battery[k];
        if (s->drone_xy[k][0] < 0 || s->drone_xy[k][0] >= MODN_GRID || s->drone_xy[k][1] < 0 ||
            s->drone_xy[k][1] >= MODN_GRID || s->last_action[k] < 0 || s->last_action[k] >= MODN_N_ACTIONS)
            return 0;
        if (!(b == b) || b - b != 0.0)  /* NaN or infinite */
            return 0;
    }
    return 1;
}

int modn_encode(const struct modn_state *s, float *obs)
{
    int j, k, o = 0;
    if (s == 0 || obs == 0)
        return -1;
    if (!state_ok(s))
        return -2;
    for (j = 0; j < MODN_N_TASKS; ++j) {
        obs[o++] = (float)((double)s->task_xy[j][0] * MODN_INV_SPAN);
        obs[o++] = (float)((double)s->task_xy[j][1] * MODN_INV_SPAN);
    }
    for (k = 0; k < MODN_N_DRONES; ++k) {
        obs[o++] = (float)((double)s->drone_xy[k][0] * MODN_INV_SPAN);
        obs[o++] = (float)((double)s->drone_xy[k][1] * MODN_INV_SPAN);
    }
    for (k = 0; k < MODN_N_DRONES; ++k) {
#if MODN_ONEHOT
        int a;
        for (a = 0; a < MODN_N_ACTIONS; ++a)
            obs[o++] = (a == s->last_action[k]) ? 1.0f : 0.0f;
#else
        obs[o++] = (float)((double)s->last_action[k] * MODN_INV_ACTION);
#endif
    }
    for (j = 0; j < MODN_N_TASKS; ++j)
        obs[o++] = (float)((double)s->remaining[j] * MODN_INV_TASK_LENGTH);
    for (k = 0; k < MODN_N_DRONES; ++k) {
        double b = s->battery[k] * MODN_INV_BATTERY;
        obs[o++] = (float)(b < -1.0 ? -1.0 : (b > 1.0 ? 1.0 : b));
    }
#if MODN_REACH
    /* steps from each action's landing cell to the nearest open task (mission/encoder.py, reach) */
    for (k = 0; k < MODN_N_DRONES; ++k) {
        int a;
        for (a = 0; a < 9; ++a) {
            int lx = clampi(s->drone_xy[k][0] + DX[a], 0, MODN_GRID - 1);
            int ly = clampi(s->drone_xy[k][1] + DY[a], 0, MODN_GRID - 1);
            int best = MODN_GRID - 1;
            for (j = 0; j < MODN_N_TASKS; ++j) {
                if (s->remaining[j] > 0) {
                    int ddx = absi(lx - s->task_xy[j][0]), ddy = absi(ly - s->task_xy[j][1]);
                    int d = ddx > ddy ? ddx : ddy;
                    if (d < best)
                        best = d;
                }
            }
            obs[o++] = (float)((double)best * MODN_INV_SPAN);
        }
    }
#endif
    return o == MODN_OBS_SIZE ? 0 : -2;
}

/* Energy of one step (mission/env.py step_energy) */
static double step_cost(int x, int y, int nx, int ny, int a)
{
    int at_base = (x == MODN_GRID - 1) && (y == MODN_GRID - 1);
    double hover = at_base ? 0.0 : MODN_P_HOVER;
    if (a < 8) {
        int axes = MODN_CLIP_FLOWN ? absi(nx - x) + absi(ny - y) : absi(DX[a]) + absi(DY[a]);
        return axes == 2 ? MODN_DIAGONAL_COST : (axes == 1 ? MODN_STRAIGHT_COST : hover);
    }
    return a == 9 ? MODN_EXECUTE_COST : hover;
}

int modn_shield(int drone, const struct modn_state *s, int action)
{
    int x, y, a, nx, ny, home;
    double left, need;
    if (s == 0 || drone < 0 || drone >= MODN_N_DRONES || action < 0 || action >= MODN_N_ACTIONS)
        return -1;
    if (!state_ok(s))
        return -2;
    x = s->drone_xy[drone][0];
    y = s->drone_xy[drone][1];
    a = action;
    if (a < 8) {  /* clip at the grid edge as the grid world flies it (mission.safety.clip_to_grid) */
        int fx = clampi(x + DX[a], 0, MODN_GRID - 1) - x, fy = clampi(y + DY[a], 0, MODN_GRID - 1) - y;
        a = MOVE_FOR[fx + 1][fy + 1];
    }
    nx = clampi(x + DX[a], 0, MODN_GRID - 1);
    ny = clampi(y + DY[a], 0, MODN_GRID - 1);
    home = MODN_HOME_ACTION[x * MODN_GRID + y];
    left = s->battery[drone] - step_cost(x, y, nx, ny, a);
    need = MODN_RETURN_ENERGY[nx * MODN_GRID + ny] + MODN_SHIELD_MARGIN;
    return (a == home || left >= need) ? a : home;
}

int modn_decide(int drone, const struct modn_state *s)
{
    float obs[MODN_OBS_SIZE];
    int a, rc;
    if (s == 0 || !modn_drone_loaded(drone))
        return -1;
    rc = modn_encode(s, obs);
    if (rc != 0)
        return rc;
    a = modn_act(drone, obs);
    if (a < 0)
        return -1;
    return modn_shield(drone, s, a);
}

/* ftsm_mcu: the MCU's application layer (see ftsm_mcu.h and docs/protocol.md). */
#include "ftsm_mcu.h"

#include <float.h>
#include <math.h>
#include <string.h>

#define HW_FLAGS (FTSM_FLAG_LIMIT_SWITCH | FTSM_FLAG_FAULT)

static void put_f64_le(uint8_t *p, double v)
{
    uint64_t bits;
    unsigned i;
    memcpy(&bits, &v, sizeof bits); /* bit for bit: a NaN stays the NaN sent */
    for (i = 0u; i < 8u; i++) {
        p[i] = (uint8_t)(bits >> (8u * i));
    }
}

static double get_f64_le(const uint8_t *p)
{
    uint64_t bits = 0u;
    double v;
    unsigned i;
    for (i = 0u; i < 8u; i++) {
        bits |= (uint64_t)p[i] << (8u * i);
    }
    memcpy(&v, &bits, sizeof v);
    return v;
}

/* binary32 as MCU_STATE carries it: finite values beyond its range become +-FLT_MAX (a double to
 * float conversion out of range is undefined behaviour in C); NaN and inf travel. */
static float to_f32(double v)
{
    if (isfinite(v) && v > (double)FLT_MAX) {
        return FLT_MAX;
    }
    if (isfinite(v) && v < -(double)FLT_MAX) {
        return -FLT_MAX;
    }
    return (float)v;
}

/* Round half to even, |v| < 2^31 (no rint: libm is limited to pow, sin, cos, fabs). */
static double round_even(double v)
{
    double whole = (double)(int32_t)v; /* truncates towards zero; exact in this range */
    const double frac = v - whole;
    if (frac > 0.5 || (frac == 0.5 && ((int32_t)whole % 2) != 0)) {
        whole += 1.0;
    } else if (frac < -0.5 || (frac == -0.5 && ((int32_t)whole % 2) != 0)) {
        whole -= 1.0;
    }
    return whole;
}

double ftsm_mcu_dac(double volts, double full_scale, uint16_t bits, uint32_t *code)
{
    const double codes = (double)((uint32_t)1u << bits);
    const double lsb = 2.0 * full_scale / codes;
    const double half = codes / 2.0;
    double q = volts / lsb;
    /* Clamping before rounding gives the same code as after (rounding is monotonic, the bounds are
     * integers) and keeps q in round_even's range; NaN (never produced here) gives code 0 V. */
    if (q != q) {
        q = 0.0;
    } else if (q < -half) {
        q = -half;
    } else if (q > half - 1.0) {
        q = half - 1.0;
    }
    q = round_even(q);
    *code = (uint32_t)(q + half);
    return q * lsb;
}

const char *ftsm_mcu_init(ftsm_mcu_t *mcu, const ftsm_mcu_config_t *cfg)
{
    if (cfg->period_us == 0u || cfg->period_us >= 0x80000000u) {
        return "period_us must be 1 .. 2147483647 us";
    }
    if (cfg->watchdog_timeout_us == 0u || cfg->watchdog_timeout_us >= 0x80000000u) {
        return "watchdog_timeout_us must be 1 .. 2147483647 us (default 50000)";
    }
    if (cfg->host_timeout_us == 0u || cfg->host_timeout_us >= 0x80000000u) {
        return "host_timeout_us must be 1 .. 2147483647 us (default 250000)";
    }
    if (cfg->status_period == 0u) {
        return "status_period must be >= 1 period (default 100)";
    }
    if (cfg->hw_limit_mv > FTSM_HW_VOLTAGE_LIMIT_MV) {
        return "hw_limit_mv is above FTSM_HW_VOLTAGE_LIMIT_MV; define that for your output stage";
    }
    if (cfg->dac_bits < 1u || cfg->dac_bits > 24u) {
        return "dac_bits must be 1 .. 24";
    }
    if (!(isfinite(cfg->dac_full_scale) && cfg->dac_full_scale > 0.0)) {
        return "dac_full_scale must be a finite voltage > 0";
    }
    memset(mcu, 0, sizeof *mcu);
    mcu->cfg = *cfg;
    ftsm_decoder_init(&mcu->dec);
    ftsm_seq_init(&mcu->win);
    (void)ftsm_wd_init(&mcu->wd, cfg->watchdog_timeout_us);
    (void)ftsm_wd_set_limit(&mcu->wd, cfg->hw_limit_mv);
    ftsm_law_init(&mcu->law);
    mcu->cal.cart_gain = 1.0; /* unused until a configuration brings the bridge's calibration */
    mcu->cal.swing_gain = 1.0;
    mcu->dt = (double)cfg->period_us * 1e-6;
    mcu->mode = FTSM_CONTROL_HOST;
    mcu->hello_due = 1u; /* announce ourselves after boot */
    return NULL;
}

/* ---- receiving ---- */

static void remember_ack(ftsm_mcu_t *mcu, const ftsm_ack_t *ack)
{
    uint32_t i;
    for (i = 0u; i < mcu->acks_kept_len; i++) {
        if (mcu->acks_kept[i].acked_seq == ack->acked_seq) {
            mcu->acks_kept[i] = *ack; /* the same number again (a new session): the newest answer */
            return;
        }
    }
    if (mcu->acks_kept_len < FTSM_MCU_ACKS_KEPT) {
        mcu->acks_kept[mcu->acks_kept_len++] = *ack;
    } else {
        mcu->acks_kept[mcu->acks_kept_next] = *ack; /* replaces the oldest */
        mcu->acks_kept_next = (mcu->acks_kept_next + 1u) % FTSM_MCU_ACKS_KEPT;
    }
}

static void queue_ack(ftsm_mcu_t *mcu, const ftsm_ack_t *ack)
{
    if (mcu->ack_queue_len < FTSM_MCU_ACK_QUEUE) {
        mcu->ack_queue[mcu->ack_queue_len++] = *ack;
    } else {
        mcu->counters.acks_dropped++;
    }
}

static uint8_t apply_config(ftsm_mcu_t *mcu, const ftsm_config_apply_t *apply)
{
    double v[FTSM_LAW_CONFIG_VALUES];
    ftsm_law_config_t cfg;
    ftsm_calibration_t cal;
    ftsm_cfg_status_t status;
    unsigned i;

    if (ftsm_crc32(mcu->staging, FTSM_MCU_CONFIG_BYTES) != apply->crc) {
        return FTSM_ACK_CRC_MISMATCH; /* a chunk lost or stale: nothing changes */
    }
    for (i = 0u; i < FTSM_LAW_CONFIG_VALUES; i++) {
        v[i] = get_f64_le(&mcu->staging[8u * i]);
    }
    if (!ftsm_law_config_from_values(v, &cfg, &cal)) {
        return FTSM_ACK_BAD_FIELD;
    }
    if (cfg.ts != mcu->dt) {
        return FTSM_ACK_PERIOD_MISMATCH;
    }
    if (cfg.u_max > (double)mcu->wd.limit_mv / 1000.0) {
        return FTSM_ACK_LIMIT_ABOVE_HANDSHAKE;
    }
    /* The swap is whole or not at all: both keep the running configuration when they refuse. */
    status = mcu->configured ? ftsm_law_update(&mcu->law, &cfg) : ftsm_law_configure(&mcu->law, &cfg);
    if (status != FTSM_CFG_OK) {
        return (uint8_t)status;
    }
    mcu->cal = cal;
    mcu->configured = 1u;
    mcu->config_version = apply->version;
    mcu->config_crc = apply->crc;
    return FTSM_ACK_OK;
}

static void control_message(ftsm_mcu_t *mcu, uint32_t now_us, const ftsm_msg_t *msg, ftsm_seq_verdict_t verdict)
{
    ftsm_ack_t ack;
    uint32_t i;

    if (verdict == FTSM_SEQ_DUPLICATE) { /* the host may have lost the ACK: answer again, do not act */
        for (i = 0u; i < mcu->acks_kept_len; i++) {
            if (mcu->acks_kept[i].acked_seq == msg->seq) {
                queue_ack(mcu, &mcu->acks_kept[i]);
                break;
            }
        }
        return;
    }
    if (verdict != FTSM_SEQ_NEW) {
        return;
    }
    mcu->host_seen_us = now_us;
    ack.status = FTSM_ACK_OK;
    switch (msg->type) {
    case FTSM_MSG_CONFIG_CHUNK: {
        const ftsm_config_chunk_t *c = &msg->body.config_chunk; /* index < 13: the decoder checked */
        for (i = 0u; i < FTSM_CONFIG_VALUES_PER_CHUNK; i++) {
            put_f64_le(&mcu->staging[8u * (FTSM_CONFIG_VALUES_PER_CHUNK * c->index + i)], c->value[i]);
        }
        break;
    }
    case FTSM_MSG_CONFIG_APPLY:
        ack.status = apply_config(mcu, &msg->body.config_apply);
        break;
    case FTSM_MSG_SET_TARGET:
        if (!mcu->configured ||
            !ftsm_law_set_target(&mcu->law, (ftsm_ref_kind_t)msg->body.set_target.kind, msg->body.set_target.target)) {
            ack.status = FTSM_ACK_TARGET_REFUSED;
        }
        break;
    default: { /* FTSM_MSG_SET_CONTROL */
        const ftsm_set_control_t *s = &msg->body.set_control;
        if (s->mode != mcu->mode) {
            mcu->zero_ticks = 1u; /* a mode switch passes through 0 V for one period */
        }
        mcu->mode = s->mode;
        mcu->law_enabled = s->enable ? 1u : 0u;
        if (s->enable) {
            mcu->host_tripped = 0u; /* the only way out of a host-liveness trip */
        }
        ftsm_law_enable(&mcu->law, s->enable && s->mode == FTSM_CONTROL_MCU && !mcu->host_tripped);
        break;
    }
    }
    ack.acked_type = (uint8_t)msg->type;
    ack.acked_seq = msg->seq;
    ack.config_version = mcu->config_version;
    ack.config_crc = mcu->config_crc;
    remember_ack(mcu, &ack);
    queue_ack(mcu, &ack);
    mcu->counters.acks++;
}

static void on_frame(ftsm_mcu_t *mcu, uint32_t now_us, const ftsm_msg_t *msg)
{
    ftsm_mcu_counters_t *c = &mcu->counters;
    ftsm_seq_verdict_t verdict;

    if (msg->type == FTSM_MSG_HELLO) {
        const ftsm_hello_t *h = &msg->body.hello;
        c->hellos++;
        if (!mcu->have_host_session || h->session_id != mcu->host_session) { /* numbers from 0 again */
            mcu->have_host_session = 1u;
            mcu->host_session = h->session_id;
            ftsm_seq_reset(&mcu->win);
            c->host_sessions++;
        }
        (void)ftsm_seq_check(&mcu->win, msg->seq);
        (void)ftsm_wd_set_limit(&mcu->wd, h->voltage_limit_mv < mcu->cfg.hw_limit_mv ? h->voltage_limit_mv
                                                                                     : mcu->cfg.hw_limit_mv);
        mcu->synced = 1u;
        mcu->hello_due = 1u; /* reply at the tick, with the limit now in force */
        return;
    }
    verdict = ftsm_seq_check(&mcu->win, msg->seq);
    switch (msg->type) {
    case FTSM_MSG_CONFIG_CHUNK:
    case FTSM_MSG_CONFIG_APPLY:
    case FTSM_MSG_SET_TARGET:
    case FTSM_MSG_SET_CONTROL:
        control_message(mcu, now_us, msg, verdict);
        return;
    default:
        break;
    }
    if (verdict != FTSM_SEQ_NEW) {
        if (msg->type == FTSM_MSG_COMMAND) { /* stale: never applied */
            mcu->rejected = 1u;
            if (verdict == FTSM_SEQ_DUPLICATE) {
                c->cmd_duplicates++;
            } else if (verdict == FTSM_SEQ_REORDERED) {
                c->cmd_reordered++;
            } else {
                c->cmd_replayed++;
            }
        }
        return;
    }
    mcu->host_seen_us = now_us; /* any NEW host frame feeds the host-liveness watchdog */
    if (msg->type == FTSM_MSG_COMMAND) {
        ftsm_wd_command(&mcu->wd, now_us, &msg->body.command);
        c->commands++;
    } else if (msg->type == FTSM_MSG_HEARTBEAT) {
        c->heartbeats++;
    }
}

void ftsm_mcu_receive(ftsm_mcu_t *mcu, uint32_t now_us, const uint8_t *data, size_t len)
{
    size_t i;
    ftsm_msg_t msg;
    for (i = 0u; i < len; i++) {
        if (ftsm_decoder_push(&mcu->dec, data[i], &msg)) {
            on_frame(mcu, now_us, &msg);
        }
    }
}

/* ---- one period ---- */

/* MCU mode: host liveness, the law from this period's counts, the MCU's voltage limit. */
static double law_tick(ftsm_mcu_t *mcu, uint32_t now_us, uint16_t cart_adc, uint16_t swing_adc,
                       uint16_t *flags, ftsm_law_output_t *o)
{
    const uint32_t silent_us = (uint32_t)(now_us - mcu->host_seen_us);
    const double limit = (double)mcu->wd.limit_mv / 1000.0;
    double u;

    /* Only while the law drives the motor: a silent host with the law disabled stops nothing (as IDLE). */
    if (mcu->law_enabled && !mcu->host_tripped && silent_us >= mcu->cfg.host_timeout_us) {
        mcu->host_tripped = 1u;
        ftsm_law_enable(&mcu->law, false);
        mcu->counters.host_silent_trips++;
    }
    ftsm_law_step_adc(&mcu->law, &mcu->cal, (double)mcu->tick * mcu->dt, cart_adc, swing_adc, o);
    mcu->counters.law_ticks++;
    u = o->u;
    if (fabs(u) > limit) {
        u = u > 0.0 ? limit : -limit;
        *flags |= FTSM_FLAG_CLAMPED;
    }
    if (mcu->zero_ticks) {
        u = 0.0;
        mcu->zero_ticks--;
    }
    if (mcu->host_tripped) {
        *flags |= FTSM_FLAG_WATCHDOG_TRIPPED;
        u = 0.0;
    } else if (mcu->law_enabled) {
        *flags |= FTSM_FLAG_ENABLED;
    }
    return u;
}

static size_t put(ftsm_mcu_t *mcu, ftsm_msg_t *m, uint8_t *tx, size_t cap, size_t n)
{
    size_t k;
    m->seq = mcu->tx_seq;
    k = ftsm_encode(m, &tx[n], cap - n);
    if (k != 0u) {
        mcu->tx_seq++; /* every frame sent is numbered by one counter, whatever its type */
        mcu->counters.tx_frames++;
    }
    return k;
}

size_t ftsm_mcu_tick(ftsm_mcu_t *mcu, uint32_t now_us, uint16_t cart_adc, uint16_t swing_adc,
                     uint16_t interlock, uint8_t *tx, size_t tx_cap, ftsm_mcu_output_t *out)
{
    ftsm_mcu_counters_t *c = &mcu->counters;
    const ftsm_counters_t *d = &mcu->dec.counters;
    ftsm_wd_output_t wo = ftsm_wd_update(&mcu->wd, now_us);
    uint16_t flags = 0u;
    double volts;
    uint32_t dropped;
    ftsm_msg_t m;
    size_t n = 0u;
    size_t k;
    uint32_t i;
    uint32_t sent;

    memset(out, 0, sizeof *out);
    if (mcu->wd.mode == FTSM_WD_TRIPPED && !mcu->tripped) {
        c->watchdog_trips++;
    }
    mcu->tripped = mcu->wd.mode == FTSM_WD_TRIPPED;
    if (mcu->mode == FTSM_CONTROL_MCU) {
        volts = law_tick(mcu, now_us, cart_adc, swing_adc, &flags, &out->law);
        out->has_state = 1u;
    } else {
        volts = (double)wo.voltage_mv / 1000.0;
        flags = wo.flags;
        if (mcu->zero_ticks) {
            volts = 0.0;
            mcu->zero_ticks--;
        }
    }
    if (interlock & HW_FLAGS) { /* the hardware interlocks still win */
        volts = 0.0;
        flags |= (uint16_t)(interlock & HW_FLAGS);
    }
    out->applied_v = ftsm_mcu_dac(volts, mcu->cfg.dac_full_scale, mcu->cfg.dac_bits, &out->dac_code);
    out->applied_mv = ftsm_volts_to_mv(out->applied_v);
    if (!mcu->synced) {
        flags |= FTSM_FLAG_UNSYNCED;
    }
    if (mcu->rejected) {
        flags |= FTSM_FLAG_CMD_REJECTED;
        mcu->rejected = 0u;
    }
    if (mcu->wd.clamped != mcu->clamped_seen) {
        flags |= FTSM_FLAG_CLAMPED;
        mcu->clamped_seen = mcu->wd.clamped;
    }
    dropped = d->crc_errors + d->framing_errors + d->oversize;
    if (dropped != mcu->rx_dropped_seen) {
        flags |= FTSM_FLAG_RX_ERROR;
        mcu->rx_dropped_seen = dropped;
    }

    m.type = FTSM_MSG_SAMPLE;
    m.body.sample.t_us = now_us;
    m.body.sample.cart_adc = cart_adc;
    m.body.sample.swing_adc = swing_adc;
    m.body.sample.applied_mv = out->applied_mv;
    m.body.sample.flags = flags;
    n += put(mcu, &m, tx, tx_cap, n);
    if (out->has_state) {
        const ftsm_law_output_t *o = &out->law;
        m.type = FTSM_MSG_MCU_STATE;
        m.body.mcu_state.t_us = now_us;
        m.body.mcu_state.x_dot = to_f32(o->x_dot);
        m.body.mcu_state.theta_dot = to_f32(o->theta_dot);
        m.body.mcu_state.x_ref = to_f32(o->x_ref);
        m.body.mcu_state.s1 = to_f32(o->s1);
        m.body.mcu_state.s2 = to_f32(o->s2);
        m.body.mcu_state.S = to_f32(o->S);
        m.body.mcu_state.guard = (uint16_t)(o->guard & 0xFFFFu);
        m.body.mcu_state.config_version = mcu->config_version;
        n += put(mcu, &m, tx, tx_cap, n);
    }
    sent = 0u;
    for (i = 0u; i < mcu->ack_queue_len; i++) {
        m.type = FTSM_MSG_ACK;
        m.body.ack = mcu->ack_queue[i];
        k = put(mcu, &m, tx, tx_cap, n);
        if (k == 0u) {
            break; /* no room: the rest go with the next tick */
        }
        n += k;
        sent++;
    }
    for (i = sent; i < mcu->ack_queue_len; i++) {
        mcu->ack_queue[i - sent] = mcu->ack_queue[i];
    }
    mcu->ack_queue_len -= sent;
    if (mcu->hello_due) {
        m.type = FTSM_MSG_HELLO;
        m.body.hello.protocol_version = FTSM_PROTOCOL_VERSION;
        m.body.hello.sample_period_us = mcu->cfg.period_us;
        m.body.hello.session_id = mcu->cfg.boot_id;
        m.body.hello.voltage_limit_mv = (uint16_t)mcu->wd.limit_mv; /* the limit in force */
        k = put(mcu, &m, tx, tx_cap, n);
        if (k != 0u) {
            n += k;
            mcu->hello_due = 0u;
        }
    }
    if (mcu->tick % mcu->cfg.status_period == mcu->cfg.status_period - 1u) {
        m.type = FTSM_MSG_STATUS;
        ftsm_mcu_status(mcu, &m.body.status);
        n += put(mcu, &m, tx, tx_cap, n);
    }
    out->flags = flags;
    out->wd_mode = (uint8_t)mcu->wd.mode;
    out->control_mode = mcu->mode;
    out->configured = mcu->configured;
    out->config_version = mcu->config_version;
    out->voltage_limit_mv = (uint16_t)mcu->wd.limit_mv;
    mcu->tick++;
    c->ticks++;
    return n;
}

const ftsm_mcu_counters_t *ftsm_mcu_counters(const ftsm_mcu_t *mcu)
{
    return &mcu->counters;
}

const ftsm_counters_t *ftsm_mcu_rx_counters(const ftsm_mcu_t *mcu)
{
    return &mcu->dec.counters;
}

void ftsm_mcu_status(const ftsm_mcu_t *mcu, ftsm_status_t *status)
{
    const ftsm_counters_t *d = &mcu->dec.counters;
    const ftsm_mcu_counters_t *c = &mcu->counters;
    status->counter[0] = d->frames_ok;
    status->counter[1] = d->crc_errors;
    status->counter[2] = d->framing_errors + d->oversize;
    status->counter[3] = c->cmd_duplicates; /* COMMANDs only, as named (docs/protocol.md STATUS) */
    status->counter[4] = c->cmd_reordered;
    status->counter[5] = c->cmd_replayed;
    status->counter[6] = mcu->wd.clamped;
    status->counter[7] = mcu->wd.trips;
}

size_t ftsm_mcu_sizeof(int which)
{
    switch (which) {
    case 0:
        return sizeof(ftsm_mcu_t);
    case 1:
        return sizeof(ftsm_mcu_config_t);
    case 2:
        return sizeof(ftsm_mcu_counters_t);
    case 3:
        return sizeof(ftsm_mcu_output_t);
    case 4:
        return sizeof(ftsm_counters_t);
    case 5:
        return FTSM_MCU_TX_CAP;
    default:
        return 0u;
    }
}

/*
 * False-acceptance count of the frame checks under random byte corruption, both protocol
 * versions in one run (built and run by bench_frame_integrity.py).
 *
 *   bench_frame_integrity N SHARE SEED
 *
 * Streams N COMMAND and N SAMPLE frames of random content, each byte replaced by another value
 * with probability SHARE, through the streaming decoder: v2 is firmware/ftsm_proto.c itself,
 * v1 (CRC-16/CCITT-FALSE, trailing delimiter only) is re-implemented here as the baseline. A
 * decoded frame that differs from the frame sent with its sequence number is a false acceptance.
 */
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "ftsm_proto.h"

static uint64_t rng_state;

static uint32_t rnd(void) /* xorshift64*, seeded */
{
    rng_state ^= rng_state >> 12;
    rng_state ^= rng_state << 25;
    rng_state ^= rng_state >> 27;
    return (uint32_t)((rng_state * 2685821657736338717ull) >> 32);
}

static int chance(double p)
{
    return rnd() < (uint32_t)(p * 4294967296.0);
}

/* --- protocol v1, the baseline: COBS(v1 | type | seq | payload | crc16) | 0x00 ------------- */

static uint16_t crc16(const uint8_t *d, size_t n)
{
    uint16_t crc = 0xFFFFu;
    size_t i;
    int b;
    for (i = 0u; i < n; ++i) {
        crc ^= (uint16_t)(d[i] << 8);
        for (b = 0; b < 8; ++b) {
            crc = (uint16_t)((crc & 0x8000u) ? ((unsigned)crc << 1) ^ 0x1021u : (unsigned)crc << 1);
        }
    }
    return crc;
}

static size_t v1_encode(const ftsm_msg_t *m, uint8_t *out)
{
    uint8_t raw[32];
    size_t n = 4u;
    uint16_t crc;
    raw[0] = 1u;
    raw[1] = (uint8_t)m->type;
    raw[2] = (uint8_t)(m->seq & 0xFFu);
    raw[3] = (uint8_t)(m->seq >> 8);
    if (m->type == FTSM_MSG_COMMAND) {
        uint16_t mv = (uint16_t)m->body.command.voltage_mv;
        raw[4] = (uint8_t)(mv & 0xFFu);
        raw[5] = (uint8_t)(mv >> 8);
        raw[6] = m->body.command.enable ? 1u : 0u;
        n = 7u;
    } else {
        const ftsm_sample_t *s = &m->body.sample;
        uint16_t mv = (uint16_t)s->applied_mv;
        memcpy(&raw[4], (const uint8_t[]){(uint8_t)s->t_us, (uint8_t)(s->t_us >> 8), (uint8_t)(s->t_us >> 16),
                                          (uint8_t)(s->t_us >> 24), (uint8_t)s->cart_adc,
                                          (uint8_t)(s->cart_adc >> 8), (uint8_t)s->swing_adc,
                                          (uint8_t)(s->swing_adc >> 8), (uint8_t)mv, (uint8_t)(mv >> 8),
                                          (uint8_t)s->flags, (uint8_t)(s->flags >> 8)}, 12u);
        n = 16u;
    }
    crc = crc16(raw, n);
    raw[n++] = (uint8_t)(crc & 0xFFu);
    raw[n++] = (uint8_t)(crc >> 8);
    n = ftsm_cobs_encode(raw, n, out, 40u);
    out[n] = 0u;
    return n + 1u;
}

typedef struct {
    uint8_t buf[64];
    size_t len;
    int discarding;
} v1_decoder_t;

/* v1's checks in v1's order: length, COBS, CRC, version, type and length, enable. */
static int v1_push(v1_decoder_t *d, uint8_t byte, ftsm_msg_t *m)
{
    uint8_t raw[64];
    size_t n = 0u;
    if (byte != 0u) {
        if (d->discarding) {
            return 0;
        }
        if (d->len >= 19u) {
            d->discarding = 1;
            d->len = 0u;
        } else {
            d->buf[d->len++] = byte;
        }
        return 0;
    }
    if (d->discarding || d->len == 0u) {
        d->discarding = 0;
        d->len = 0u;
        return 0;
    }
    if (!ftsm_cobs_decode(d->buf, d->len, raw, sizeof raw, &n) || n < 6u) {
        d->len = 0u;
        return 0;
    }
    d->len = 0u;
    if (crc16(raw, n - 2u) != (uint16_t)(raw[n - 2u] | (raw[n - 1u] << 8)) || raw[0] != 1u) {
        return 0;
    }
    m->seq = (uint16_t)(raw[2] | (raw[3] << 8));
    if (raw[1] == FTSM_MSG_COMMAND && n == 9u && raw[6] <= 1u) {
        m->type = FTSM_MSG_COMMAND;
        m->body.command.voltage_mv = (int16_t)(uint16_t)(raw[4] | (raw[5] << 8));
        m->body.command.enable = raw[6] == 1u;
        return 1;
    }
    if (raw[1] == FTSM_MSG_SAMPLE && n == 18u) {
        ftsm_sample_t *s = &m->body.sample;
        m->type = FTSM_MSG_SAMPLE;
        s->t_us = (uint32_t)raw[4] | ((uint32_t)raw[5] << 8) | ((uint32_t)raw[6] << 16) | ((uint32_t)raw[7] << 24);
        s->cart_adc = (uint16_t)(raw[8] | (raw[9] << 8));
        s->swing_adc = (uint16_t)(raw[10] | (raw[11] << 8));
        s->applied_mv = (int16_t)(uint16_t)(raw[12] | (raw[13] << 8));
        s->flags = (uint16_t)(raw[14] | (raw[15] << 8));
        return 1;
    }
    return 0;
}

/* --- the run ------------------------------------------------------------------------------ */

static ftsm_msg_t sent[65536]; /* by sequence number: what was sent with it last */

static int same(const ftsm_msg_t *a, const ftsm_msg_t *b)
{
    if (a->type != b->type || a->seq != b->seq) {
        return 0;
    }
    if (a->type == FTSM_MSG_COMMAND) {
        return a->body.command.voltage_mv == b->body.command.voltage_mv &&
               a->body.command.enable == b->body.command.enable;
    }
    return memcmp(&a->body.sample, &b->body.sample, sizeof a->body.sample) == 0;
}

static void random_msg(ftsm_msg_t *m, ftsm_msg_type_t type, uint16_t seq)
{
    memset(m, 0, sizeof *m);
    m->type = type;
    m->seq = seq;
    if (type == FTSM_MSG_COMMAND) {
        m->body.command.voltage_mv = (int16_t)((int32_t)(rnd() % 20001u) - 10000); /* +-10 V */
        m->body.command.enable = chance(0.9);
    } else {
        m->body.sample.t_us = rnd();
        m->body.sample.cart_adc = (uint16_t)(rnd() & 0x0FFFu);
        m->body.sample.swing_adc = (uint16_t)(rnd() & 0x0FFFu);
        m->body.sample.applied_mv = (int16_t)((int32_t)(rnd() % 20001u) - 10000);
        m->body.sample.flags = (uint16_t)(rnd() & 0x1Fu);
    }
}

typedef struct {
    unsigned long long frames, corrupted, accepted, false_accepts;
    double worst_false_mv; /* largest |voltage| of a falsely accepted COMMAND [mV] */
    long worst_adc;        /* largest ADC count of a falsely accepted SAMPLE */
} result_t;

static result_t run(int version, ftsm_msg_type_t type, unsigned long long n, double share)
{
    result_t r = {0u, 0u, 0u, 0u, 0.0, -1};
    ftsm_decoder_t dec2;
    v1_decoder_t dec1 = {{0}, 0u, 0};
    unsigned long long i;
    ftsm_decoder_init(&dec2);
    memset(sent, 0, sizeof sent);
    for (i = 0u; i < n; ++i) {
        uint8_t frame[FTSM_MAX_FRAME_LEN + 8];
        size_t len, k;
        int hit = 0;
        ftsm_msg_t m;
        random_msg(&m, type, (uint16_t)(i & 0xFFFFu));
        sent[m.seq] = m;
        len = version == 2 ? ftsm_encode(&m, frame, sizeof frame) : v1_encode(&m, frame);
        for (k = 0u; k < len; ++k) {
            ftsm_msg_t got;
            uint8_t b = frame[k];
            int done;
            if (chance(share)) {
                b = (uint8_t)(b ^ (uint8_t)(1u + rnd() % 255u)); /* any other value, 0x00 included */
                hit = 1;
            }
            done = version == 2 ? ftsm_decoder_push(&dec2, b, &got) : v1_push(&dec1, b, &got);
            if (done) {
                ++r.accepted;
                if (!same(&got, &sent[got.seq])) {
                    ++r.false_accepts;
                    if (got.type == FTSM_MSG_COMMAND && got.body.command.enable) {
                        double mv = got.body.command.voltage_mv;
                        mv = mv < 0 ? -mv : mv;
                        r.worst_false_mv = mv > r.worst_false_mv ? mv : r.worst_false_mv;
                    } else if (got.type == FTSM_MSG_SAMPLE) {
                        long adc = got.body.sample.cart_adc > got.body.sample.swing_adc ? got.body.sample.cart_adc
                                                                                        : got.body.sample.swing_adc;
                        r.worst_adc = adc > r.worst_adc ? adc : r.worst_adc;
                    }
                }
            }
        }
        r.corrupted += (unsigned long long)hit;
        ++r.frames;
    }
    return r;
}

int main(int argc, char **argv)
{
    unsigned long long n;
    double share;
    int version, t;
    if (argc != 4) {
        fprintf(stderr, "usage: %s N SHARE SEED\n", argv[0]);
        return 2;
    }
    n = strtoull(argv[1], NULL, 10);
    share = strtod(argv[2], NULL);
    for (version = 1; version <= 2; ++version) {
        for (t = 0; t < 2; ++t) {
            ftsm_msg_type_t type = t == 0 ? FTSM_MSG_COMMAND : FTSM_MSG_SAMPLE;
            result_t r;
            rng_state = strtoull(argv[3], NULL, 10) * 2654435761ull + 1u + (unsigned)(version * 2 + t);
            r = run(version, type, n, share);
            printf("{\"version\": %d, \"type\": \"%s\", \"frames\": %llu, \"corrupted\": %llu, \"accepted\": %llu, "
                   "\"false_accepts\": %llu, \"worst_false_command_mv\": %.0f, \"worst_false_adc\": %ld}\n",
                   version, t == 0 ? "COMMAND" : "SAMPLE", r.frames, r.corrupted, r.accepted, r.false_accepts,
                   r.worst_false_mv, r.worst_adc);
            fflush(stdout);
        }
    }
    return 0;
}

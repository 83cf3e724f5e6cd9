/*
 * ftsm_proto: host <-> MCU serial protocol, version 1. See ftsm_proto.h and
 * docs/protocol.md. C99, no malloc, no mutable globals.
 */
#include "ftsm_proto.h"

/* CRC-16/CCITT-FALSE, poly 0x1021, MSB first: table[i] = CRC of the byte i << 8. */
static const uint16_t crc_table[256] = {
    0x0000u, 0x1021u, 0x2042u, 0x3063u, 0x4084u, 0x50A5u, 0x60C6u, 0x70E7u,
    0x8108u, 0x9129u, 0xA14Au, 0xB16Bu, 0xC18Cu, 0xD1ADu, 0xE1CEu, 0xF1EFu,
    0x1231u, 0x0210u, 0x3273u, 0x2252u, 0x52B5u, 0x4294u, 0x72F7u, 0x62D6u,
    0x9339u, 0x8318u, 0xB37Bu, 0xA35Au, 0xD3BDu, 0xC39Cu, 0xF3FFu, 0xE3DEu,
    0x2462u, 0x3443u, 0x0420u, 0x1401u, 0x64E6u, 0x74C7u, 0x44A4u, 0x5485u,
    0xA56Au, 0xB54Bu, 0x8528u, 0x9509u, 0xE5EEu, 0xF5CFu, 0xC5ACu, 0xD58Du,
    0x3653u, 0x2672u, 0x1611u, 0x0630u, 0x76D7u, 0x66F6u, 0x5695u, 0x46B4u,
    0xB75Bu, 0xA77Au, 0x9719u, 0x8738u, 0xF7DFu, 0xE7FEu, 0xD79Du, 0xC7BCu,
    0x48C4u, 0x58E5u, 0x6886u, 0x78A7u, 0x0840u, 0x1861u, 0x2802u, 0x3823u,
    0xC9CCu, 0xD9EDu, 0xE98Eu, 0xF9AFu, 0x8948u, 0x9969u, 0xA90Au, 0xB92Bu,
    0x5AF5u, 0x4AD4u, 0x7AB7u, 0x6A96u, 0x1A71u, 0x0A50u, 0x3A33u, 0x2A12u,
    0xDBFDu, 0xCBDCu, 0xFBBFu, 0xEB9Eu, 0x9B79u, 0x8B58u, 0xBB3Bu, 0xAB1Au,
    0x6CA6u, 0x7C87u, 0x4CE4u, 0x5CC5u, 0x2C22u, 0x3C03u, 0x0C60u, 0x1C41u,
    0xEDAEu, 0xFD8Fu, 0xCDECu, 0xDDCDu, 0xAD2Au, 0xBD0Bu, 0x8D68u, 0x9D49u,
    0x7E97u, 0x6EB6u, 0x5ED5u, 0x4EF4u, 0x3E13u, 0x2E32u, 0x1E51u, 0x0E70u,
    0xFF9Fu, 0xEFBEu, 0xDFDDu, 0xCFFCu, 0xBF1Bu, 0xAF3Au, 0x9F59u, 0x8F78u,
    0x9188u, 0x81A9u, 0xB1CAu, 0xA1EBu, 0xD10Cu, 0xC12Du, 0xF14Eu, 0xE16Fu,
    0x1080u, 0x00A1u, 0x30C2u, 0x20E3u, 0x5004u, 0x4025u, 0x7046u, 0x6067u,
    0x83B9u, 0x9398u, 0xA3FBu, 0xB3DAu, 0xC33Du, 0xD31Cu, 0xE37Fu, 0xF35Eu,
    0x02B1u, 0x1290u, 0x22F3u, 0x32D2u, 0x4235u, 0x5214u, 0x6277u, 0x7256u,
    0xB5EAu, 0xA5CBu, 0x95A8u, 0x8589u, 0xF56Eu, 0xE54Fu, 0xD52Cu, 0xC50Du,
    0x34E2u, 0x24C3u, 0x14A0u, 0x0481u, 0x7466u, 0x6447u, 0x5424u, 0x4405u,
    0xA7DBu, 0xB7FAu, 0x8799u, 0x97B8u, 0xE75Fu, 0xF77Eu, 0xC71Du, 0xD73Cu,
    0x26D3u, 0x36F2u, 0x0691u, 0x16B0u, 0x6657u, 0x7676u, 0x4615u, 0x5634u,
    0xD94Cu, 0xC96Du, 0xF90Eu, 0xE92Fu, 0x99C8u, 0x89E9u, 0xB98Au, 0xA9ABu,
    0x5844u, 0x4865u, 0x7806u, 0x6827u, 0x18C0u, 0x08E1u, 0x3882u, 0x28A3u,
    0xCB7Du, 0xDB5Cu, 0xEB3Fu, 0xFB1Eu, 0x8BF9u, 0x9BD8u, 0xABBBu, 0xBB9Au,
    0x4A75u, 0x5A54u, 0x6A37u, 0x7A16u, 0x0AF1u, 0x1AD0u, 0x2AB3u, 0x3A92u,
    0xFD2Eu, 0xED0Fu, 0xDD6Cu, 0xCD4Du, 0xBDAAu, 0xAD8Bu, 0x9DE8u, 0x8DC9u,
    0x7C26u, 0x6C07u, 0x5C64u, 0x4C45u, 0x3CA2u, 0x2C83u, 0x1CE0u, 0x0CC1u,
    0xEF1Fu, 0xFF3Eu, 0xCF5Du, 0xDF7Cu, 0xAF9Bu, 0xBFBAu, 0x8FD9u, 0x9FF8u,
    0x6E17u, 0x7E36u, 0x4E55u, 0x5E74u, 0x2E93u, 0x3EB2u, 0x0ED1u, 0x1EF0u,
};

uint16_t ftsm_crc16(uint16_t crc, const uint8_t *data, size_t len)
{
    size_t i;
    for (i = 0u; i < len; ++i) {
        crc = (uint16_t)((uint16_t)(crc << 8) ^ crc_table[((crc >> 8) ^ data[i]) & 0xFFu]);
    }
    return crc;
}

static void put_u16(uint8_t *p, uint16_t v)
{
    p[0] = (uint8_t)(v & 0xFFu);
    p[1] = (uint8_t)(v >> 8);
}

static void put_u32(uint8_t *p, uint32_t v)
{
    p[0] = (uint8_t)(v & 0xFFu);
    p[1] = (uint8_t)((v >> 8) & 0xFFu);
    p[2] = (uint8_t)((v >> 16) & 0xFFu);
    p[3] = (uint8_t)(v >> 24);
}

static uint16_t get_u16(const uint8_t *p)
{
    return (uint16_t)((uint16_t)p[0] | (uint16_t)((uint16_t)p[1] << 8));
}

static uint32_t get_u32(const uint8_t *p)
{
    return (uint32_t)p[0] | ((uint32_t)p[1] << 8) | ((uint32_t)p[2] << 16) |
           ((uint32_t)p[3] << 24);
}

/* Two's complement both ways without implementation-defined conversions. */
static void put_i16(uint8_t *p, int16_t v)
{
    put_u16(p, (uint16_t)v);
}

static int16_t get_i16(const uint8_t *p)
{
    uint16_t u = get_u16(p);
    return (int16_t)(u < 0x8000u ? (int32_t)u : (int32_t)u - 0x10000);
}

size_t ftsm_cobs_encode(const uint8_t *src, size_t len, uint8_t *dst, size_t dst_cap)
{
    size_t out = 1u;      /* next data byte goes here */
    size_t code_pos = 0u; /* where the current block's code byte goes */
    uint8_t code = 1u;    /* 1 + data bytes in the current block */
    size_t i;

    if (dst == NULL || dst_cap < len + len / 254u + 1u) {
        return 0u;
    }
    for (i = 0u; i < len; ++i) {
        if (src[i] != 0u) {
            dst[out++] = src[i];
            ++code;
        }
        if (src[i] == 0u || code == 0xFFu) {
            dst[code_pos] = code;
            code = 1u;
            code_pos = out;
            /* A full block at the very end needs no trailing code byte. */
            if (src[i] == 0u || i + 1u < len) {
                ++out;
            }
        }
    }
    if (code_pos < out) {
        dst[code_pos] = code;
    }
    return out;
}

bool ftsm_cobs_decode(const uint8_t *src, size_t len, uint8_t *dst, size_t dst_cap,
                      size_t *out_len)
{
    size_t i = 0u;
    size_t out = 0u;

    while (i < len) {
        const uint8_t code = src[i];
        const size_t end = i + code;
        size_t j;

        if (code == 0u || end > len) {
            return false;
        }
        for (j = i + 1u; j < end; ++j) {
            if (src[j] == 0u || out >= dst_cap) {
                return false;
            }
            dst[out++] = src[j];
        }
        i = end;
        if (code != 0xFFu && i < len) {
            if (out >= dst_cap) {
                return false;
            }
            dst[out++] = 0u;
        }
    }
    *out_len = out;
    return true;
}

size_t ftsm_encode(const ftsm_msg_t *msg, uint8_t *frame, size_t frame_cap)
{
    uint8_t raw[FTSM_MAX_RAW_LEN];
    size_t n = FTSM_HEADER_LEN;
    size_t encoded;

    raw[0] = (uint8_t)FTSM_PROTOCOL_VERSION;
    raw[1] = (uint8_t)msg->type;
    put_u16(&raw[2], msg->seq);
    switch (msg->type) {
    case FTSM_MSG_HELLO:
        raw[4] = msg->body.hello.protocol_version;
        put_u32(&raw[5], msg->body.hello.sample_period_us);
        n += 5u;
        break;
    case FTSM_MSG_HEARTBEAT:
        break;
    case FTSM_MSG_COMMAND:
        put_i16(&raw[4], msg->body.command.voltage_mv);
        raw[6] = msg->body.command.enable ? 1u : 0u;
        n += 3u;
        break;
    case FTSM_MSG_SAMPLE:
        put_u32(&raw[4], msg->body.sample.t_us);
        put_u16(&raw[8], msg->body.sample.cart_adc);
        put_u16(&raw[10], msg->body.sample.swing_adc);
        put_i16(&raw[12], msg->body.sample.applied_mv);
        put_u16(&raw[14], msg->body.sample.flags);
        n += 12u;
        break;
    default:
        return 0u;
    }
    put_u16(&raw[n], ftsm_crc16(FTSM_CRC_INIT, raw, n));
    n += FTSM_CRC_LEN;
    if (frame == NULL || frame_cap < 1u) {
        return 0u;
    }
    encoded = ftsm_cobs_encode(raw, n, frame, frame_cap - 1u);
    if (encoded == 0u) {
        return 0u;
    }
    frame[encoded] = (uint8_t)FTSM_DELIMITER;
    return encoded + 1u;
}

/* Body of a frame whose CRC and version are good; false if type or length is wrong. */
static bool parse_body(uint8_t type, const uint8_t *p, size_t len, ftsm_msg_t *m)
{
    switch (type) {
    case FTSM_MSG_SAMPLE:
        if (len != 12u) {
            return false;
        }
        m->type = FTSM_MSG_SAMPLE;
        m->body.sample.t_us = get_u32(&p[0]);
        m->body.sample.cart_adc = get_u16(&p[4]);
        m->body.sample.swing_adc = get_u16(&p[6]);
        m->body.sample.applied_mv = get_i16(&p[8]);
        m->body.sample.flags = get_u16(&p[10]);
        return true;
    case FTSM_MSG_COMMAND:
        if (len != 3u || p[2] > 1u) {
            return false;
        }
        m->type = FTSM_MSG_COMMAND;
        m->body.command.voltage_mv = get_i16(&p[0]);
        m->body.command.enable = p[2] == 1u;
        return true;
    case FTSM_MSG_HEARTBEAT:
        if (len != 0u) {
            return false;
        }
        m->type = FTSM_MSG_HEARTBEAT;
        return true;
    case FTSM_MSG_HELLO:
        if (len != 5u) {
            return false;
        }
        m->type = FTSM_MSG_HELLO;
        m->body.hello.protocol_version = p[0];
        m->body.hello.sample_period_us = get_u32(&p[1]);
        return true;
    default:
        return false;
    }
}

void ftsm_decoder_init(ftsm_decoder_t *dec)
{
    ftsm_counters_t zero = {0u, 0u, 0u, 0u, 0u, 0u};
    dec->len = 0u;
    dec->discarding = false;
    dec->counters = zero;
}

/* Check the run of n bytes in dec->buf; same order of checks as protocol.py. */
static bool finish_run(ftsm_decoder_t *dec, size_t n, ftsm_msg_t *msg)
{
    uint8_t raw[FTSM_MAX_RAW_LEN];
    size_t raw_len = 0u;
    ftsm_msg_t m;

    if (!ftsm_cobs_decode(dec->buf, n, raw, sizeof raw, &raw_len) ||
        raw_len < FTSM_HEADER_LEN + FTSM_CRC_LEN) {
        dec->counters.framing_errors++;
    } else {
        const size_t body_len = raw_len - FTSM_CRC_LEN;
        if (ftsm_crc16(FTSM_CRC_INIT, raw, body_len) != get_u16(&raw[body_len])) {
            dec->counters.crc_errors++;
        } else if (raw[0] != FTSM_PROTOCOL_VERSION) {
            dec->counters.version_errors++;
            dec->counters.framing_errors++;
        } else if (!parse_body(raw[1], &raw[FTSM_HEADER_LEN], body_len - FTSM_HEADER_LEN,
                               &m)) {
            dec->counters.framing_errors++;
        } else {
            m.seq = get_u16(&raw[2]);
            *msg = m;
            dec->counters.frames_ok++;
            return true;
        }
    }
    dec->counters.bytes_discarded += (uint32_t)n;
    return false;
}

bool ftsm_decoder_push(ftsm_decoder_t *dec, uint8_t byte, ftsm_msg_t *msg)
{
    size_t n;

    if (byte != FTSM_DELIMITER) {
        if (dec->discarding) {
            dec->counters.bytes_discarded++;
        } else if (dec->len >= FTSM_MAX_ENCODED_LEN) {
            /* Too long to be a frame: drop it now, resynchronise at the next delimiter. */
            dec->counters.oversize++;
            dec->counters.bytes_discarded += (uint32_t)dec->len + 1u;
            dec->len = 0u;
            dec->discarding = true;
        } else {
            dec->buf[dec->len++] = byte;
        }
        return false;
    }
    n = dec->len;
    dec->len = 0u;
    if (dec->discarding) {
        dec->discarding = false;
        return false;
    }
    if (n == 0u) {
        return false; /* back-to-back delimiters are legal padding */
    }
    return finish_run(dec, n, msg);
}

bool ftsm_wd_init(ftsm_watchdog_t *wd, uint32_t timeout_us)
{
    const bool ok = timeout_us > 0u && timeout_us < 0x80000000u;
    wd->timeout_us = ok ? timeout_us : FTSM_WD_DEFAULT_TIMEOUT_US;
    wd->last_command_us = 0u;
    wd->voltage_mv = 0;
    wd->mode = FTSM_WD_IDLE;
    return ok;
}

void ftsm_wd_command(ftsm_watchdog_t *wd, uint32_t now_us, const ftsm_command_t *cmd)
{
    wd->last_command_us = now_us;
    if (cmd->enable) {
        wd->mode = FTSM_WD_ENABLED; /* the only way out of TRIPPED */
        wd->voltage_mv = cmd->voltage_mv;
    } else {
        wd->voltage_mv = 0;
        if (wd->mode != FTSM_WD_TRIPPED) {
            wd->mode = FTSM_WD_DISABLED;
        }
    }
}

ftsm_wd_output_t ftsm_wd_update(ftsm_watchdog_t *wd, uint32_t now_us)
{
    ftsm_wd_output_t out = {0, 0u};

    if (wd->mode == FTSM_WD_ENABLED || wd->mode == FTSM_WD_DISABLED) {
        /* Unsigned difference: correct across the u32 clock wrap. */
        const uint32_t elapsed = (uint32_t)(now_us - wd->last_command_us);
        if (elapsed >= wd->timeout_us) {
            wd->mode = FTSM_WD_TRIPPED;
            wd->voltage_mv = 0;
        }
    }
    if (wd->mode == FTSM_WD_ENABLED) {
        out.voltage_mv = wd->voltage_mv;
        out.flags = FTSM_FLAG_ENABLED;
    } else if (wd->mode == FTSM_WD_TRIPPED) {
        out.flags = FTSM_FLAG_WATCHDOG_TRIPPED;
    }
    return out;
}

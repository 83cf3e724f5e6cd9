/*
 * ftsm_proto: host <-> MCU serial protocol, version 2. See ftsm_proto.h and
 * docs/protocol.md. C99, no malloc, no mutable globals.
 */
#include "ftsm_proto.h"

#include <string.h> /* memcpy: the bits of a float, without type punning */

/* CRC-32/ISO-HDLC (zlib), reflected poly 0xEDB88320: table[i] = CRC step of the byte i. */
static const uint32_t crc_table[256] = {
    0x00000000u, 0x77073096u, 0xEE0E612Cu, 0x990951BAu, 0x076DC419u, 0x706AF48Fu,
    0xE963A535u, 0x9E6495A3u, 0x0EDB8832u, 0x79DCB8A4u, 0xE0D5E91Eu, 0x97D2D988u,
    0x09B64C2Bu, 0x7EB17CBDu, 0xE7B82D07u, 0x90BF1D91u, 0x1DB71064u, 0x6AB020F2u,
    0xF3B97148u, 0x84BE41DEu, 0x1ADAD47Du, 0x6DDDE4EBu, 0xF4D4B551u, 0x83D385C7u,
    0x136C9856u, 0x646BA8C0u, 0xFD62F97Au, 0x8A65C9ECu, 0x14015C4Fu, 0x63066CD9u,
    0xFA0F3D63u, 0x8D080DF5u, 0x3B6E20C8u, 0x4C69105Eu, 0xD56041E4u, 0xA2677172u,
    0x3C03E4D1u, 0x4B04D447u, 0xD20D85FDu, 0xA50AB56Bu, 0x35B5A8FAu, 0x42B2986Cu,
    0xDBBBC9D6u, 0xACBCF940u, 0x32D86CE3u, 0x45DF5C75u, 0xDCD60DCFu, 0xABD13D59u,
    0x26D930ACu, 0x51DE003Au, 0xC8D75180u, 0xBFD06116u, 0x21B4F4B5u, 0x56B3C423u,
    0xCFBA9599u, 0xB8BDA50Fu, 0x2802B89Eu, 0x5F058808u, 0xC60CD9B2u, 0xB10BE924u,
    0x2F6F7C87u, 0x58684C11u, 0xC1611DABu, 0xB6662D3Du, 0x76DC4190u, 0x01DB7106u,
    0x98D220BCu, 0xEFD5102Au, 0x71B18589u, 0x06B6B51Fu, 0x9FBFE4A5u, 0xE8B8D433u,
    0x7807C9A2u, 0x0F00F934u, 0x9609A88Eu, 0xE10E9818u, 0x7F6A0DBBu, 0x086D3D2Du,
    0x91646C97u, 0xE6635C01u, 0x6B6B51F4u, 0x1C6C6162u, 0x856530D8u, 0xF262004Eu,
    0x6C0695EDu, 0x1B01A57Bu, 0x8208F4C1u, 0xF50FC457u, 0x65B0D9C6u, 0x12B7E950u,
    0x8BBEB8EAu, 0xFCB9887Cu, 0x62DD1DDFu, 0x15DA2D49u, 0x8CD37CF3u, 0xFBD44C65u,
    0x4DB26158u, 0x3AB551CEu, 0xA3BC0074u, 0xD4BB30E2u, 0x4ADFA541u, 0x3DD895D7u,
    0xA4D1C46Du, 0xD3D6F4FBu, 0x4369E96Au, 0x346ED9FCu, 0xAD678846u, 0xDA60B8D0u,
    0x44042D73u, 0x33031DE5u, 0xAA0A4C5Fu, 0xDD0D7CC9u, 0x5005713Cu, 0x270241AAu,
    0xBE0B1010u, 0xC90C2086u, 0x5768B525u, 0x206F85B3u, 0xB966D409u, 0xCE61E49Fu,
    0x5EDEF90Eu, 0x29D9C998u, 0xB0D09822u, 0xC7D7A8B4u, 0x59B33D17u, 0x2EB40D81u,
    0xB7BD5C3Bu, 0xC0BA6CADu, 0xEDB88320u, 0x9ABFB3B6u, 0x03B6E20Cu, 0x74B1D29Au,
    0xEAD54739u, 0x9DD277AFu, 0x04DB2615u, 0x73DC1683u, 0xE3630B12u, 0x94643B84u,
    0x0D6D6A3Eu, 0x7A6A5AA8u, 0xE40ECF0Bu, 0x9309FF9Du, 0x0A00AE27u, 0x7D079EB1u,
    0xF00F9344u, 0x8708A3D2u, 0x1E01F268u, 0x6906C2FEu, 0xF762575Du, 0x806567CBu,
    0x196C3671u, 0x6E6B06E7u, 0xFED41B76u, 0x89D32BE0u, 0x10DA7A5Au, 0x67DD4ACCu,
    0xF9B9DF6Fu, 0x8EBEEFF9u, 0x17B7BE43u, 0x60B08ED5u, 0xD6D6A3E8u, 0xA1D1937Eu,
    0x38D8C2C4u, 0x4FDFF252u, 0xD1BB67F1u, 0xA6BC5767u, 0x3FB506DDu, 0x48B2364Bu,
    0xD80D2BDAu, 0xAF0A1B4Cu, 0x36034AF6u, 0x41047A60u, 0xDF60EFC3u, 0xA867DF55u,
    0x316E8EEFu, 0x4669BE79u, 0xCB61B38Cu, 0xBC66831Au, 0x256FD2A0u, 0x5268E236u,
    0xCC0C7795u, 0xBB0B4703u, 0x220216B9u, 0x5505262Fu, 0xC5BA3BBEu, 0xB2BD0B28u,
    0x2BB45A92u, 0x5CB36A04u, 0xC2D7FFA7u, 0xB5D0CF31u, 0x2CD99E8Bu, 0x5BDEAE1Du,
    0x9B64C2B0u, 0xEC63F226u, 0x756AA39Cu, 0x026D930Au, 0x9C0906A9u, 0xEB0E363Fu,
    0x72076785u, 0x05005713u, 0x95BF4A82u, 0xE2B87A14u, 0x7BB12BAEu, 0x0CB61B38u,
    0x92D28E9Bu, 0xE5D5BE0Du, 0x7CDCEFB7u, 0x0BDBDF21u, 0x86D3D2D4u, 0xF1D4E242u,
    0x68DDB3F8u, 0x1FDA836Eu, 0x81BE16CDu, 0xF6B9265Bu, 0x6FB077E1u, 0x18B74777u,
    0x88085AE6u, 0xFF0F6A70u, 0x66063BCAu, 0x11010B5Cu, 0x8F659EFFu, 0xF862AE69u,
    0x616BFFD3u, 0x166CCF45u, 0xA00AE278u, 0xD70DD2EEu, 0x4E048354u, 0x3903B3C2u,
    0xA7672661u, 0xD06016F7u, 0x4969474Du, 0x3E6E77DBu, 0xAED16A4Au, 0xD9D65ADCu,
    0x40DF0B66u, 0x37D83BF0u, 0xA9BCAE53u, 0xDEBB9EC5u, 0x47B2CF7Fu, 0x30B5FFE9u,
    0xBDBDF21Cu, 0xCABAC28Au, 0x53B39330u, 0x24B4A3A6u, 0xBAD03605u, 0xCDD70693u,
    0x54DE5729u, 0x23D967BFu, 0xB3667A2Eu, 0xC4614AB8u, 0x5D681B02u, 0x2A6F2B94u,
    0xB40BBE37u, 0xC30C8EA1u, 0x5A05DF1Bu, 0x2D02EF8Du,
};

uint32_t ftsm_crc32(const uint8_t *data, size_t len)
{
    uint32_t crc = 0xFFFFFFFFu;
    size_t i;
    for (i = 0u; i < len; ++i) {
        crc = (crc >> 8) ^ crc_table[(crc ^ data[i]) & 0xFFu];
    }
    return crc ^ 0xFFFFFFFFu;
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

static void put_f64(uint8_t *p, double v)
{
    uint64_t u;
    int i;
    memcpy(&u, &v, sizeof u);
    for (i = 0; i < 8; ++i) {
        p[i] = (uint8_t)((u >> (8 * i)) & 0xFFu);
    }
}

static double get_f64(const uint8_t *p)
{
    uint64_t u = 0u;
    double v;
    int i;
    for (i = 0; i < 8; ++i) {
        u |= (uint64_t)p[i] << (8 * i);
    }
    memcpy(&v, &u, sizeof v);
    return v;
}

static void put_f32(uint8_t *p, float v)
{
    uint32_t u;
    memcpy(&u, &v, sizeof u);
    put_u32(p, u);
}

static float get_f32(const uint8_t *p)
{
    uint32_t u = get_u32(p);
    float v;
    memcpy(&v, &u, sizeof v);
    return v;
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
    size_t i;

    raw[0] = (uint8_t)FTSM_PROTOCOL_VERSION;
    raw[1] = (uint8_t)msg->type;
    put_u16(&raw[2], msg->seq);
    switch (msg->type) {
    case FTSM_MSG_HELLO:
        raw[4] = msg->body.hello.protocol_version;
        put_u32(&raw[5], msg->body.hello.sample_period_us);
        put_u32(&raw[9], msg->body.hello.session_id);
        if (msg->body.hello.voltage_limit_mv > 0x7FFFu) {
            return 0u;
        }
        put_u16(&raw[13], msg->body.hello.voltage_limit_mv);
        n += FTSM_HELLO_LEN;
        break;
    case FTSM_MSG_HEARTBEAT:
        break;
    case FTSM_MSG_COMMAND:
        put_i16(&raw[4], msg->body.command.voltage_mv);
        raw[6] = msg->body.command.enable ? 1u : 0u;
        n += FTSM_COMMAND_LEN;
        break;
    case FTSM_MSG_SAMPLE:
        put_u32(&raw[4], msg->body.sample.t_us);
        put_u16(&raw[8], msg->body.sample.cart_adc);
        put_u16(&raw[10], msg->body.sample.swing_adc);
        put_i16(&raw[12], msg->body.sample.applied_mv);
        put_u16(&raw[14], msg->body.sample.flags);
        n += FTSM_SAMPLE_LEN;
        break;
    case FTSM_MSG_STATUS:
        for (i = 0u; i < FTSM_STATUS_COUNTERS; ++i) {
            put_u32(&raw[4u + 4u * i], msg->body.status.counter[i]);
        }
        n += FTSM_STATUS_LEN;
        break;
    case FTSM_MSG_CONFIG_CHUNK:
        if (msg->body.config_chunk.index >= FTSM_CONFIG_CHUNKS) {
            return 0u;
        }
        raw[4] = msg->body.config_chunk.index;
        for (i = 0u; i < FTSM_CONFIG_VALUES_PER_CHUNK; ++i) {
            put_f64(&raw[5u + 8u * i], msg->body.config_chunk.value[i]);
        }
        n += FTSM_CONFIG_CHUNK_LEN;
        break;
    case FTSM_MSG_CONFIG_APPLY:
        put_u16(&raw[4], msg->body.config_apply.version);
        put_u32(&raw[6], msg->body.config_apply.crc);
        n += FTSM_CONFIG_APPLY_LEN;
        break;
    case FTSM_MSG_SET_TARGET:
        if (msg->body.set_target.kind > 1u) {
            return 0u;
        }
        raw[4] = msg->body.set_target.kind;
        put_f64(&raw[5], msg->body.set_target.target);
        put_u16(&raw[13], msg->body.set_target.move_id);
        n += FTSM_SET_TARGET_LEN;
        break;
    case FTSM_MSG_SET_CONTROL:
        if (msg->body.set_control.mode > FTSM_CONTROL_MCU) {
            return 0u;
        }
        raw[4] = msg->body.set_control.mode;
        raw[5] = msg->body.set_control.enable ? 1u : 0u;
        n += FTSM_SET_CONTROL_LEN;
        break;
    case FTSM_MSG_ACK:
        raw[4] = msg->body.ack.acked_type;
        put_u16(&raw[5], msg->body.ack.acked_seq);
        raw[7] = msg->body.ack.status;
        put_u16(&raw[8], msg->body.ack.config_version);
        put_u32(&raw[10], msg->body.ack.config_crc);
        n += FTSM_ACK_LEN;
        break;
    case FTSM_MSG_MCU_STATE:
        put_u32(&raw[4], msg->body.mcu_state.t_us);
        put_f32(&raw[8], msg->body.mcu_state.x_dot);
        put_f32(&raw[12], msg->body.mcu_state.theta_dot);
        put_f32(&raw[16], msg->body.mcu_state.x_ref);
        put_f32(&raw[20], msg->body.mcu_state.s1);
        put_f32(&raw[24], msg->body.mcu_state.s2);
        put_f32(&raw[28], msg->body.mcu_state.S);
        put_u16(&raw[32], msg->body.mcu_state.guard);
        put_u16(&raw[34], msg->body.mcu_state.config_version);
        n += FTSM_MCU_STATE_LEN;
        break;
    default:
        return 0u;
    }
    put_u32(&raw[n], ftsm_crc32(raw, n));
    n += FTSM_CRC_LEN;
    if (frame == NULL || frame_cap < 2u) {
        return 0u;
    }
    frame[0] = (uint8_t)FTSM_DELIMITER; /* ends any garbage the receiver holds */
    encoded = ftsm_cobs_encode(raw, n, &frame[1], frame_cap - 2u);
    if (encoded == 0u) {
        return 0u;
    }
    frame[encoded + 1u] = (uint8_t)FTSM_DELIMITER;
    return encoded + 2u;
}

/* Body of a frame whose CRC and version are good; false if length or a value is wrong. */
static bool parse_body(uint8_t type, const uint8_t *p, size_t len, ftsm_msg_t *m)
{
    size_t i;

    switch (type) {
    case FTSM_MSG_SAMPLE:
        if (len != FTSM_SAMPLE_LEN) {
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
        if (len != FTSM_COMMAND_LEN || p[2] > 1u) {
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
        if (len != FTSM_HELLO_LEN || get_u16(&p[9]) > 0x7FFFu) {
            return false;
        }
        m->type = FTSM_MSG_HELLO;
        m->body.hello.protocol_version = p[0];
        m->body.hello.sample_period_us = get_u32(&p[1]);
        m->body.hello.session_id = get_u32(&p[5]);
        m->body.hello.voltage_limit_mv = get_u16(&p[9]);
        return true;
    case FTSM_MSG_STATUS:
        if (len != FTSM_STATUS_LEN) {
            return false;
        }
        m->type = FTSM_MSG_STATUS;
        for (i = 0u; i < FTSM_STATUS_COUNTERS; ++i) {
            m->body.status.counter[i] = get_u32(&p[4u * i]);
        }
        return true;
    case FTSM_MSG_CONFIG_CHUNK:
        if (len != FTSM_CONFIG_CHUNK_LEN || p[0] >= FTSM_CONFIG_CHUNKS) {
            return false;
        }
        m->type = FTSM_MSG_CONFIG_CHUNK;
        m->body.config_chunk.index = p[0];
        for (i = 0u; i < FTSM_CONFIG_VALUES_PER_CHUNK; ++i) {
            m->body.config_chunk.value[i] = get_f64(&p[1u + 8u * i]);
        }
        return true;
    case FTSM_MSG_CONFIG_APPLY:
        if (len != FTSM_CONFIG_APPLY_LEN) {
            return false;
        }
        m->type = FTSM_MSG_CONFIG_APPLY;
        m->body.config_apply.version = get_u16(&p[0]);
        m->body.config_apply.crc = get_u32(&p[2]);
        return true;
    case FTSM_MSG_SET_TARGET:
        if (len != FTSM_SET_TARGET_LEN || p[0] > 1u) {
            return false;
        }
        m->type = FTSM_MSG_SET_TARGET;
        m->body.set_target.kind = p[0];
        m->body.set_target.target = get_f64(&p[1]);
        m->body.set_target.move_id = get_u16(&p[9]);
        return true;
    case FTSM_MSG_SET_CONTROL:
        if (len != FTSM_SET_CONTROL_LEN || p[0] > FTSM_CONTROL_MCU || p[1] > 1u) {
            return false;
        }
        m->type = FTSM_MSG_SET_CONTROL;
        m->body.set_control.mode = p[0];
        m->body.set_control.enable = p[1] == 1u;
        return true;
    case FTSM_MSG_ACK:
        /* status must be one Python's AckStatus knows: 0..11 or 0x80..0x84 */
        if (len != FTSM_ACK_LEN || (p[3] > 11u && (p[3] < 0x80u || p[3] > 0x84u))) {
            return false;
        }
        m->type = FTSM_MSG_ACK;
        m->body.ack.acked_type = p[0];
        m->body.ack.acked_seq = get_u16(&p[1]);
        m->body.ack.status = p[3];
        m->body.ack.config_version = get_u16(&p[4]);
        m->body.ack.config_crc = get_u32(&p[6]);
        return true;
    case FTSM_MSG_MCU_STATE:
        if (len != FTSM_MCU_STATE_LEN) {
            return false;
        }
        m->type = FTSM_MSG_MCU_STATE;
        m->body.mcu_state.t_us = get_u32(&p[0]);
        m->body.mcu_state.x_dot = get_f32(&p[4]);
        m->body.mcu_state.theta_dot = get_f32(&p[8]);
        m->body.mcu_state.x_ref = get_f32(&p[12]);
        m->body.mcu_state.s1 = get_f32(&p[16]);
        m->body.mcu_state.s2 = get_f32(&p[20]);
        m->body.mcu_state.S = get_f32(&p[24]);
        m->body.mcu_state.guard = get_u16(&p[28]);
        m->body.mcu_state.config_version = get_u16(&p[30]);
        return true;
    default:
        return false;
    }
}

static bool known_type(uint8_t type)
{
    return type == FTSM_MSG_HELLO || type == FTSM_MSG_HEARTBEAT || type == FTSM_MSG_COMMAND ||
           type == FTSM_MSG_SAMPLE || type == FTSM_MSG_STATUS || type == FTSM_MSG_CONFIG_CHUNK ||
           type == FTSM_MSG_CONFIG_APPLY || type == FTSM_MSG_SET_TARGET ||
           type == FTSM_MSG_SET_CONTROL || type == FTSM_MSG_ACK || type == FTSM_MSG_MCU_STATE;
}

void ftsm_decoder_init(ftsm_decoder_t *dec)
{
    ftsm_counters_t zero = {0u, 0u, 0u, 0u, 0u, 0u, 0u};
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

    if (n < FTSM_MIN_ENCODED_LEN ||
        !ftsm_cobs_decode(dec->buf, n, raw, sizeof raw, &raw_len) ||
        raw_len < FTSM_HEADER_LEN + FTSM_CRC_LEN) {
        dec->counters.framing_errors++;
    } else {
        const size_t body_len = raw_len - FTSM_CRC_LEN;
        if (ftsm_crc32(raw, body_len) != get_u32(&raw[body_len])) {
            dec->counters.crc_errors++;
        } else if (raw[0] != FTSM_PROTOCOL_VERSION) {
            dec->counters.version_errors++;
            dec->counters.framing_errors++;
        } else if (!known_type(raw[1])) {
            dec->counters.unknown_types++;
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
        return false; /* back-to-back delimiters: the start of a frame, or padding */
    }
    return finish_run(dec, n, msg);
}

void ftsm_seq_init(ftsm_seq_window_t *w)
{
    size_t i;
    w->have_last = false;
    w->last = 0u;
    w->seen = 0u;
    w->lost = 0u;
    for (i = 0u; i < 4u; ++i) {
        w->counts[i] = 0u;
    }
}

void ftsm_seq_reset(ftsm_seq_window_t *w)
{
    w->have_last = false;
    w->seen = 0u;
}

ftsm_seq_verdict_t ftsm_seq_check(ftsm_seq_window_t *w, uint16_t seq)
{
    ftsm_seq_verdict_t v;

    if (!w->have_last) {
        v = FTSM_SEQ_NEW;
        w->have_last = true;
        w->last = seq;
        w->seen = 1u;
    } else {
        const uint16_t step = (uint16_t)(seq - w->last);
        if (step != 0u && step < 0x8000u) {
            v = FTSM_SEQ_NEW;
            w->lost += (uint32_t)step - 1u;
            w->seen = step < FTSM_SEQ_WINDOW ? ((w->seen << step) | 1u) : 1u;
            w->last = seq;
        } else {
            const uint16_t back = (uint16_t)(w->last - seq);
            if (back >= FTSM_SEQ_WINDOW) {
                v = FTSM_SEQ_REPLAYED;
            } else if ((w->seen >> back) & 1u) {
                v = FTSM_SEQ_DUPLICATE;
            } else {
                v = FTSM_SEQ_REORDERED;
                w->seen |= (uint64_t)1u << back;
            }
        }
    }
    w->counts[v]++;
    return v;
}

bool ftsm_wd_init(ftsm_watchdog_t *wd, uint32_t timeout_us)
{
    const bool ok = timeout_us > 0u && timeout_us < 0x80000000u;
    wd->timeout_us = ok ? timeout_us : FTSM_WD_DEFAULT_TIMEOUT_US;
    wd->last_command_us = 0u;
    wd->voltage_mv = 0;
    wd->limit_mv = FTSM_HW_VOLTAGE_LIMIT_MV;
    wd->clamped = 0u;
    wd->trips = 0u;
    wd->mode = FTSM_WD_IDLE;
    return ok;
}

uint16_t ftsm_wd_set_limit(ftsm_watchdog_t *wd, uint16_t limit_mv)
{
    wd->limit_mv = (int16_t)(limit_mv < FTSM_HW_VOLTAGE_LIMIT_MV ? limit_mv
                                                                 : FTSM_HW_VOLTAGE_LIMIT_MV);
    if (wd->voltage_mv > wd->limit_mv) {
        wd->voltage_mv = wd->limit_mv;
    } else if (wd->voltage_mv < -wd->limit_mv) {
        wd->voltage_mv = (int16_t)-wd->limit_mv;
    }
    return (uint16_t)wd->limit_mv;
}

void ftsm_wd_command(ftsm_watchdog_t *wd, uint32_t now_us, const ftsm_command_t *cmd)
{
    wd->last_command_us = now_us;
    if (cmd->enable) {
        int16_t mv = cmd->voltage_mv;
        if (mv > wd->limit_mv || mv < -wd->limit_mv) {
            mv = mv > 0 ? wd->limit_mv : (int16_t)-wd->limit_mv;
            wd->clamped++;
        }
        wd->mode = FTSM_WD_ENABLED; /* the only way out of TRIPPED */
        wd->voltage_mv = mv;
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
            wd->trips++;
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

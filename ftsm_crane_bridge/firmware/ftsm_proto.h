/*
 * ftsm_proto: host <-> MCU serial protocol, version 1 (see docs/protocol.md).
 *
 * Portable C99: no malloc, no mutable globals, no HAL. Every buffer belongs to the caller
 * or lives in a struct the caller owns. Mirrors ftsm_crane_bridge/protocol.py and
 * watchdog.py byte for byte; test/test_ftsm_proto.c checks it against vectors made by the
 * Python codec.
 *
 * Frame on the wire: COBS(version u8 | type u8 | seq u16 | payload | crc16 u16) | 0x00,
 * little-endian, CRC-16/CCITT-FALSE (poly 0x1021, init 0xFFFF) over header and payload.
 */
#ifndef FTSM_PROTO_H
#define FTSM_PROTO_H

#include <stdbool.h>
#include <stddef.h>
#include <stdint.h>

#ifdef __cplusplus
extern "C" {
#endif

#define FTSM_PROTOCOL_VERSION 1u
#define FTSM_DELIMITER 0x00u
#define FTSM_HEADER_LEN 4u /* version u8, type u8, seq u16 */
#define FTSM_CRC_LEN 2u
#define FTSM_CRC_INIT 0xFFFFu
#define FTSM_MAX_PAYLOAD_LEN 12u /* SAMPLE */
#define FTSM_MAX_RAW_LEN (FTSM_HEADER_LEN + FTSM_MAX_PAYLOAD_LEN + FTSM_CRC_LEN)
#define FTSM_MAX_ENCODED_LEN (FTSM_MAX_RAW_LEN + 1u) /* COBS adds 1 byte per 254 */
#define FTSM_MAX_FRAME_LEN (FTSM_MAX_ENCODED_LEN + 1u) /* delimiter included: 20 */
#define FTSM_DEFAULT_SAMPLE_PERIOD_US 1000u

/* Status flags of a SAMPLE (u16). */
#define FTSM_FLAG_ENABLED 0x0001u          /* output applies the commanded voltage */
#define FTSM_FLAG_WATCHDOG_TRIPPED 0x0002u /* COMMAND timeout: 0 V, latched */
#define FTSM_FLAG_LIMIT_SWITCH 0x0004u     /* a cart end-of-travel switch is pressed */
#define FTSM_FLAG_FAULT 0x0008u            /* motor driver fault */
#define FTSM_FLAG_RX_ERROR 0x0010u         /* a host frame was dropped since last SAMPLE */

typedef enum {
    FTSM_MSG_HELLO = 0x01,     /* both ways: handshake */
    FTSM_MSG_HEARTBEAT = 0x02, /* host -> MCU: link alive, no COMMAND flowing */
    FTSM_MSG_COMMAND = 0x03,   /* host -> MCU: voltage set point */
    FTSM_MSG_SAMPLE = 0x04     /* MCU -> host: one sampling period */
} ftsm_msg_type_t;

typedef struct {
    uint8_t protocol_version;
    uint32_t sample_period_us; /* [us] host: expected; MCU: actual */
} ftsm_hello_t;

typedef struct {
    int16_t voltage_mv; /* [mV] */
    bool enable;        /* false: apply 0 V whatever voltage_mv says */
} ftsm_command_t;

typedef struct {
    uint32_t t_us;      /* [us] MCU clock at the ADC conversion, wraps */
    uint16_t cart_adc;  /* raw counts, cart potentiometer */
    uint16_t swing_adc; /* raw counts, swing potentiometer */
    int16_t applied_mv; /* [mV] voltage actually applied */
    uint16_t flags;     /* FTSM_FLAG_* */
} ftsm_sample_t;

typedef struct {
    ftsm_msg_type_t type;
    uint16_t seq;
    union {
        ftsm_hello_t hello;
        ftsm_command_t command;
        ftsm_sample_t sample; /* HEARTBEAT has no body */
    } body;
} ftsm_msg_t;

/* CRC-16/CCITT-FALSE; pass FTSM_CRC_INIT as crc to start. */
uint16_t ftsm_crc16(uint16_t crc, const uint8_t *data, size_t len);

/* COBS-encode len bytes of src into dst. Returns the encoded length (no delimiter), or 0
 * if dst_cap is too small (need len + len / 254 + 1). */
size_t ftsm_cobs_encode(const uint8_t *src, size_t len, uint8_t *dst, size_t dst_cap);

/* Decode a COBS run without delimiter. Returns false on a malformed encoding or if the
 * result does not fit dst_cap; otherwise stores the decoded length in *out_len. */
bool ftsm_cobs_decode(const uint8_t *src, size_t len, uint8_t *dst, size_t dst_cap,
                      size_t *out_len);

/* Encode msg as one complete frame, delimiter included. Returns the frame length
 * (at most FTSM_MAX_FRAME_LEN), or 0 for an unknown type or frame_cap too small. */
size_t ftsm_encode(const ftsm_msg_t *msg, uint8_t *frame, size_t frame_cap);

typedef struct {
    uint32_t frames_ok;
    uint32_t crc_errors;
    uint32_t framing_errors;  /* bad COBS, short, bad version, unknown type, bad length */
    uint32_t version_errors;  /* of framing_errors: good CRC, other protocol version */
    uint32_t bytes_discarded; /* bytes of dropped runs, delimiters not included */
    uint32_t oversize;        /* runs longer than FTSM_MAX_ENCODED_LEN */
} ftsm_counters_t;

/* Streaming decoder, one per direction. Treat the fields as private but for counters. */
typedef struct {
    uint8_t buf[FTSM_MAX_ENCODED_LEN];
    uint8_t len;
    bool discarding;
    ftsm_counters_t counters;
} ftsm_decoder_t;

void ftsm_decoder_init(ftsm_decoder_t *dec);

/* Push one received byte. Returns true when it completed a valid frame, stored in *msg.
 * Constant time except on a delimiter (decode of at most 19 bytes). */
bool ftsm_decoder_push(ftsm_decoder_t *dec, uint8_t byte, ftsm_msg_t *msg);

/* Command watchdog (same rules as watchdog.py). Times are MCU microseconds, u32, wrap. */
#define FTSM_WD_DEFAULT_TIMEOUT_US 50000u

typedef enum {
    FTSM_WD_IDLE = 0,     /* no COMMAND since boot: 0 V */
    FTSM_WD_DISABLED = 1, /* last COMMAND had enable=0: 0 V */
    FTSM_WD_ENABLED = 2,  /* applying the last COMMAND's voltage */
    FTSM_WD_TRIPPED = 3   /* timed out: 0 V, latched until a COMMAND with enable=1 */
} ftsm_wd_mode_t;

typedef struct {
    uint32_t timeout_us;
    uint32_t last_command_us;
    int16_t voltage_mv;
    ftsm_wd_mode_t mode;
} ftsm_watchdog_t;

typedef struct {
    int16_t voltage_mv; /* [mV] to apply now */
    uint16_t flags;     /* FTSM_FLAG_ENABLED and/or FTSM_FLAG_WATCHDOG_TRIPPED */
} ftsm_wd_output_t;

/* timeout_us must be 1..2^31-1; returns false (and uses the default) otherwise. */
bool ftsm_wd_init(ftsm_watchdog_t *wd, uint32_t timeout_us);
/* Call for every valid COMMAND. */
void ftsm_wd_command(ftsm_watchdog_t *wd, uint32_t now_us, const ftsm_command_t *cmd);
/* Call every control period, at least once per 2^31 us. */
ftsm_wd_output_t ftsm_wd_update(ftsm_watchdog_t *wd, uint32_t now_us);

#ifdef __cplusplus
}
#endif

#endif /* FTSM_PROTO_H */

/*
 * ftsm_proto: host <-> MCU serial protocol, version 2 (see docs/protocol.md).
 *
 * Portable C99: no malloc, no mutable globals, no HAL. Every buffer belongs to the caller
 * or lives in a struct the caller owns. Mirrors ftsm_crane_bridge/core/protocol.py and
 * watchdog.py byte for byte; test/test_ftsm_proto.c checks it against vectors made by the
 * Python codec.
 *
 * Frame on the wire: 0x00 | COBS(version u8 | type u8 | seq u16 | payload | crc32 u32) | 0x00,
 * little-endian, CRC-32/ISO-HDLC (zlib's crc32) over header and payload.
 *
 * Message types: 0x01-0x0F link messages below; 0x10-0x3F host -> MCU application messages,
 * 0x40-0x6F MCU -> host application messages (new firmware files add them: a case in
 * ftsm_encode, parse_body and known_type, and the Python twin); 0x70-0xFF reserved.
 */
#ifndef FTSM_PROTO_H
#define FTSM_PROTO_H

#include <stdbool.h>
#include <stddef.h>
#include <stdint.h>

#ifdef __cplusplus
extern "C" {
#endif

#define FTSM_PROTOCOL_VERSION 2u
#define FTSM_DELIMITER 0x00u
#define FTSM_HEADER_LEN 4u /* version u8, type u8, seq u16 */
#define FTSM_CRC_LEN 4u
#define FTSM_HELLO_LEN 11u
#define FTSM_COMMAND_LEN 3u
#define FTSM_SAMPLE_LEN 12u
#define FTSM_STATUS_COUNTERS 8u
#define FTSM_STATUS_LEN (4u * FTSM_STATUS_COUNTERS)
#define FTSM_CONFIG_CHUNK_LEN 25u
#define FTSM_CONFIG_APPLY_LEN 6u
#define FTSM_SET_TARGET_LEN 11u
#define FTSM_SET_CONTROL_LEN 2u
#define FTSM_ACK_LEN 10u
#define FTSM_MCU_STATE_LEN 32u
#define FTSM_CONFIG_VALUES_PER_CHUNK 3u
#define FTSM_CONFIG_CHUNKS 13u /* 39 binary64: ftsm_law_config_t's 35 fields, then the calibration */
#define FTSM_MAX_PAYLOAD_LEN FTSM_STATUS_LEN
#define FTSM_MAX_RAW_LEN (FTSM_HEADER_LEN + FTSM_MAX_PAYLOAD_LEN + FTSM_CRC_LEN)
#define FTSM_MAX_ENCODED_LEN (FTSM_MAX_RAW_LEN + 1u) /* COBS adds 1 byte per 254 */
#define FTSM_MIN_ENCODED_LEN (FTSM_HEADER_LEN + FTSM_CRC_LEN + 1u) /* a HEARTBEAT */
#define FTSM_MAX_FRAME_LEN (FTSM_MAX_ENCODED_LEN + 2u) /* both delimiters: 43 */
#define FTSM_DEFAULT_SAMPLE_PERIOD_US 1000u
#define FTSM_SEQ_WINDOW 64u /* frames a late one may lag the newest and still be told apart */

/* The output stage's own limit [mV]; a board with another amplifier defines it before
 * including this header. The host's HELLO can lower the limit in force, never raise it. */
#ifndef FTSM_HW_VOLTAGE_LIMIT_MV
#define FTSM_HW_VOLTAGE_LIMIT_MV 10000
#endif

/* Status flags of a SAMPLE (u16). */
#define FTSM_FLAG_ENABLED 0x0001u          /* output applies the commanded voltage */
#define FTSM_FLAG_WATCHDOG_TRIPPED 0x0002u /* COMMAND timeout: 0 V, latched */
#define FTSM_FLAG_LIMIT_SWITCH 0x0004u     /* a cart end-of-travel switch is pressed */
#define FTSM_FLAG_FAULT 0x0008u            /* motor driver fault */
#define FTSM_FLAG_RX_ERROR 0x0010u         /* a host frame was dropped since last SAMPLE */
#define FTSM_FLAG_UNSYNCED 0x0020u         /* no host HELLO answered since boot */
#define FTSM_FLAG_CMD_REJECTED 0x0040u     /* a COMMAND not newer was dropped since last SAMPLE */
#define FTSM_FLAG_CLAMPED 0x0080u          /* the applied voltage was cut to the limit */

typedef enum {
    FTSM_MSG_HELLO = 0x01,     /* both ways: handshake */
    FTSM_MSG_HEARTBEAT = 0x02, /* host -> MCU: link alive, no COMMAND flowing */
    FTSM_MSG_COMMAND = 0x03,   /* host -> MCU: voltage set point */
    FTSM_MSG_SAMPLE = 0x04,    /* MCU -> host: one sampling period */
    FTSM_MSG_STATUS = 0x05,    /* MCU -> host: receive and command counters */
    /* MCU control (docs/protocol.md sec. 11) */
    FTSM_MSG_CONFIG_CHUNK = 0x10, /* host -> MCU: three numbers of the staged configuration */
    FTSM_MSG_CONFIG_APPLY = 0x11, /* host -> MCU: apply the staged configuration */
    FTSM_MSG_SET_TARGET = 0x12,   /* host -> MCU: start a move */
    FTSM_MSG_SET_CONTROL = 0x13,  /* host -> MCU: control mode, law enable */
    FTSM_MSG_ACK = 0x40,          /* MCU -> host: answer to every 0x10-0x3F message */
    FTSM_MSG_MCU_STATE = 0x41     /* MCU -> host: what the law computed this tick */
} ftsm_msg_type_t;

/* ACK status: 0 ok, 1..11 ftsm_cfg_status_t (ftsm_law.h), then the MCU loop's refusals. */
#define FTSM_ACK_OK 0u
#define FTSM_ACK_CRC_MISMATCH 0x80u
#define FTSM_ACK_TARGET_REFUSED 0x81u
#define FTSM_ACK_LIMIT_ABOVE_HANDSHAKE 0x82u
#define FTSM_ACK_PERIOD_MISMATCH 0x83u
#define FTSM_ACK_BAD_FIELD 0x84u
#define FTSM_CONTROL_HOST 0u
#define FTSM_CONTROL_MCU 1u

typedef struct {
    uint8_t protocol_version;
    uint32_t sample_period_us; /* [us] host: expected; MCU: actual */
    uint32_t session_id;       /* host: new per port open; MCU: new per boot */
    uint16_t voltage_limit_mv; /* [mV] 0..32767; host: asked; MCU: in force */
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

/* STATUS counters, in wire order: rx_frames_ok, rx_crc_errors, rx_framing_errors,
 * cmd_duplicates, cmd_reordered, cmd_replayed, cmd_clamped, watchdog_trips. */
typedef struct {
    uint32_t counter[FTSM_STATUS_COUNTERS];
} ftsm_status_t;

/* Numbers travel as IEEE-754 binary64 / binary32, little-endian (the MCU's double must be 64-bit). */
typedef struct {
    uint8_t index; /* 0..FTSM_CONFIG_CHUNKS-1 */
    double value[FTSM_CONFIG_VALUES_PER_CHUNK];
} ftsm_config_chunk_t;

typedef struct {
    uint16_t version; /* host-chosen, echoed in ACK and MCU_STATE */
    uint32_t crc;     /* CRC-32 of the 312 staged bytes */
} ftsm_config_apply_t;

typedef struct {
    uint8_t kind; /* ftsm_ref_kind_t: 0 step, 1 trapezoid */
    double target; /* [m] */
    uint16_t move_id;
} ftsm_set_target_t;

typedef struct {
    uint8_t mode; /* FTSM_CONTROL_HOST or FTSM_CONTROL_MCU */
    bool enable;
} ftsm_set_control_t;

typedef struct {
    uint8_t acked_type;
    uint16_t acked_seq;
    uint8_t status; /* FTSM_ACK_* or ftsm_cfg_status_t */
    uint16_t config_version;
    uint32_t config_crc;
} ftsm_ack_t;

typedef struct {
    uint32_t t_us; /* the SAMPLE of the same tick */
    float x_dot, theta_dot, x_ref, s1, s2, S; /* [m/s] [rad/s] [m] */
    uint16_t guard; /* FTSM_GUARD_* */
    uint16_t config_version;
} ftsm_mcu_state_t;

typedef struct {
    ftsm_msg_type_t type;
    uint16_t seq;
    union {
        ftsm_hello_t hello;
        ftsm_command_t command;
        ftsm_sample_t sample;
        ftsm_status_t status; /* HEARTBEAT has no body */
        ftsm_config_chunk_t config_chunk;
        ftsm_config_apply_t config_apply;
        ftsm_set_target_t set_target;
        ftsm_set_control_t set_control;
        ftsm_ack_t ack;
        ftsm_mcu_state_t mcu_state;
    } body;
} ftsm_msg_t;

/* CRC-32/ISO-HDLC of len bytes (check value of "123456789": 0xCBF43926). */
uint32_t ftsm_crc32(const uint8_t *data, size_t len);

/* COBS-encode len bytes of src into dst. Returns the encoded length (no delimiter), or 0
 * if dst_cap is too small (need len + len / 254 + 1). */
size_t ftsm_cobs_encode(const uint8_t *src, size_t len, uint8_t *dst, size_t dst_cap);

/* Decode a COBS run without delimiter. Returns false on a malformed encoding or if the
 * result does not fit dst_cap; otherwise stores the decoded length in *out_len. */
bool ftsm_cobs_decode(const uint8_t *src, size_t len, uint8_t *dst, size_t dst_cap,
                      size_t *out_len);

/* Encode msg as one complete frame, both delimiters included. Returns the frame length
 * (at most FTSM_MAX_FRAME_LEN), or 0 for an unknown type, a value out of range or
 * frame_cap too small. */
size_t ftsm_encode(const ftsm_msg_t *msg, uint8_t *frame, size_t frame_cap);

typedef struct {
    uint32_t frames_ok;
    uint32_t crc_errors;
    uint32_t framing_errors;  /* short, bad COBS, bad version, unknown type, bad length/value */
    uint32_t version_errors;  /* of framing_errors: good CRC, other protocol version */
    uint32_t unknown_types;   /* of framing_errors: good CRC, this version, unknown type */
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
 * Constant time except on a delimiter ending a run of frame length (decode of at most
 * FTSM_MAX_ENCODED_LEN bytes). */
bool ftsm_decoder_push(ftsm_decoder_t *dec, uint8_t byte, ftsm_msg_t *msg);

/* Anti-replay window over u16 sequence numbers (same rules as protocol.SequenceWindow). */
typedef enum {
    FTSM_SEQ_NEW = 0,       /* newer than any seen: act on it */
    FTSM_SEQ_DUPLICATE = 1, /* seen already */
    FTSM_SEQ_REORDERED = 2, /* older than the newest by < FTSM_SEQ_WINDOW, not seen: late */
    FTSM_SEQ_REPLAYED = 3   /* older by FTSM_SEQ_WINDOW or more: stale */
} ftsm_seq_verdict_t;

typedef struct {
    bool have_last;
    uint16_t last;
    uint64_t seen; /* bit k: last - k was seen */
    uint32_t lost; /* numbers skipped by NEW steps */
    uint32_t counts[4]; /* per verdict */
} ftsm_seq_window_t;

void ftsm_seq_init(ftsm_seq_window_t *w);
/* Forget the numbers seen, keep the counts: call on a host HELLO with a new session id. */
void ftsm_seq_reset(ftsm_seq_window_t *w);
ftsm_seq_verdict_t ftsm_seq_check(ftsm_seq_window_t *w, uint16_t seq);

/* Command watchdog and voltage limit (same rules as watchdog.py). Times are MCU
 * microseconds, u32, wrap. */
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
    int16_t limit_mv; /* [mV] |applied| never exceeds it */
    uint32_t clamped; /* COMMANDs cut to the limit */
    uint32_t trips;   /* times the watchdog tripped */
    ftsm_wd_mode_t mode;
} ftsm_watchdog_t;

typedef struct {
    int16_t voltage_mv; /* [mV] to apply now, within +-limit_mv */
    uint16_t flags;     /* FTSM_FLAG_ENABLED and/or FTSM_FLAG_WATCHDOG_TRIPPED */
} ftsm_wd_output_t;

/* timeout_us must be 1..2^31-1; returns false (and uses the default) otherwise. The limit
 * starts at FTSM_HW_VOLTAGE_LIMIT_MV. */
bool ftsm_wd_init(ftsm_watchdog_t *wd, uint32_t timeout_us);
/* The limit the host's HELLO asks for, capped at FTSM_HW_VOLTAGE_LIMIT_MV; returns the
 * limit in force (send it back in the MCU's HELLO). */
uint16_t ftsm_wd_set_limit(ftsm_watchdog_t *wd, uint16_t limit_mv);
/* Call for every valid COMMAND whose sequence number ftsm_seq_check judged NEW. */
void ftsm_wd_command(ftsm_watchdog_t *wd, uint32_t now_us, const ftsm_command_t *cmd);
/* Call every control period, at least once per 2^31 us. */
ftsm_wd_output_t ftsm_wd_update(ftsm_watchdog_t *wd, uint32_t now_us);

#ifdef __cplusplus
}
#endif

#endif /* FTSM_PROTO_H */

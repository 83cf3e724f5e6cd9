/*
 * Host test of ftsm_proto.c against vectors produced by the Python codec.
 *
 *   cc -std=c99 -I.. ../ftsm_proto.c test_ftsm_proto.c -o test_ftsm_proto
 *   ./test_ftsm_proto vectors.txt
 *
 * test_firmware.py writes vectors.txt, one record per line, tokens separated by spaces,
 * "-" for empty hex:
 *
 *   CRC  <data hex> <crc>                       ftsm_crc32 of data
 *   COBS <raw hex> <encoded hex>                ftsm_cobs_encode / ftsm_cobs_decode
 *   ENC  <type> <seq> <fields...> <frame hex>   ftsm_encode, then decode of that frame
 *   DEC  <name> <stream hex>                    push the stream byte by byte; then
 *   MSG  <type> <seq> <fields...>               the next decoded message, and
 *   CNT  <ok> <crc> <framing> <version> <unknown> <discarded> <oversize>   end of DEC
 *   WDI  <timeout_us>                           ftsm_wd_init
 *   WDL  <limit_mv> <in_force_mv>               ftsm_wd_set_limit
 *   WDC  <now_us> <voltage_mv> <enable>         ftsm_wd_command
 *   WDU  <now_us> <voltage_mv> <flags> <mode> <clamped> <trips>   ftsm_wd_update, result
 *   SEQI                                        ftsm_seq_init
 *   SEQR                                        ftsm_seq_reset
 *   SEQ  <seq> <verdict> <lost>                 ftsm_seq_check, verdict and lost total
 *   CONST <name> <value>                        a constant of ftsm_proto.h
 *
 * Fields: HELLO version period_us session_id voltage_limit_mv; HEARTBEAT none; COMMAND
 * voltage_mv enable; SAMPLE t_us cart_adc swing_adc applied_mv flags; STATUS 8 counters;
 * CONFIG_CHUNK index v0 v1 v2; CONFIG_APPLY version crc; SET_TARGET kind target move_id;
 * SET_CONTROL mode enable; ACK type seq status version crc; MCU_STATE t_us x_dot theta_dot
 * x_ref s1 s2 S guard config_version. Binary64 numbers as the decimal u64 of their bits,
 * binary32 as the u32 of theirs, so NaN payloads and signed zeros compare exactly.
 * Exit status 1 on any mismatch.
 */
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "ftsm_proto.h"

#define MAX_LINE (1L << 17)
#define MAX_BYTES (1L << 16)
#define MAX_MSGS 4096

static char line[MAX_LINE];
static uint8_t bytes_a[MAX_BYTES];
static uint8_t bytes_b[MAX_BYTES + MAX_BYTES / 254 + 2];
static ftsm_msg_t decoded[MAX_MSGS];

static long line_no;
static long checks;
static long failures;

static void fail(const char *what)
{
    ++failures;
    fprintf(stderr, "vectors line %ld: %s\n", line_no, what);
}

static void check(int ok, const char *what)
{
    ++checks;
    if (!ok) {
        fail(what);
    }
}

static const char *next_token(void)
{
    const char *tok = strtok(NULL, " \r\n");
    if (tok == NULL) {
        fail("missing token");
        return "0";
    }
    return tok;
}

static long long next_int(void)
{
    return strtoll(next_token(), NULL, 10);
}

static double next_f64(void)
{
    uint64_t u = (uint64_t)strtoull(next_token(), NULL, 10);
    double v;
    memcpy(&v, &u, sizeof v);
    return v;
}

static float next_f32(void)
{
    uint32_t u = (uint32_t)strtoul(next_token(), NULL, 10);
    float v;
    memcpy(&v, &u, sizeof v);
    return v;
}

/* Hex string to bytes; returns the length, or -1 on a malformed string. */
static long parse_hex(const char *hex, uint8_t *out, long cap)
{
    long n = 0;
    if (strcmp(hex, "-") == 0) {
        return 0;
    }
    while (hex[0] != '\0' && hex[1] != '\0') {
        char pair[3];
        char *end;
        pair[0] = hex[0];
        pair[1] = hex[1];
        pair[2] = '\0';
        if (n >= cap) {
            return -1;
        }
        out[n++] = (uint8_t)strtoul(pair, &end, 16);
        if (*end != '\0') {
            return -1;
        }
        hex += 2;
    }
    return hex[0] == '\0' ? n : -1;
}

static long next_hex(uint8_t *out)
{
    long n = parse_hex(next_token(), out, MAX_BYTES);
    if (n < 0) {
        fail("malformed hex");
        return 0;
    }
    return n;
}

/* Message type, seq and fields from the tokens. */
static ftsm_msg_t next_msg(void)
{
    ftsm_msg_t m;
    memset(&m, 0, sizeof m);
    m.type = (ftsm_msg_type_t)next_int();
    m.seq = (uint16_t)next_int();
    switch (m.type) {
    case FTSM_MSG_HELLO:
        m.body.hello.protocol_version = (uint8_t)next_int();
        m.body.hello.sample_period_us = (uint32_t)next_int();
        m.body.hello.session_id = (uint32_t)next_int();
        m.body.hello.voltage_limit_mv = (uint16_t)next_int();
        break;
    case FTSM_MSG_STATUS: {
        size_t i;
        for (i = 0u; i < FTSM_STATUS_COUNTERS; ++i) {
            m.body.status.counter[i] = (uint32_t)next_int();
        }
        break;
    }
    case FTSM_MSG_HEARTBEAT:
        break;
    case FTSM_MSG_COMMAND:
        m.body.command.voltage_mv = (int16_t)next_int();
        m.body.command.enable = next_int() != 0;
        break;
    case FTSM_MSG_SAMPLE:
        m.body.sample.t_us = (uint32_t)next_int();
        m.body.sample.cart_adc = (uint16_t)next_int();
        m.body.sample.swing_adc = (uint16_t)next_int();
        m.body.sample.applied_mv = (int16_t)next_int();
        m.body.sample.flags = (uint16_t)next_int();
        break;
    case FTSM_MSG_CONFIG_CHUNK: {
        size_t i;
        m.body.config_chunk.index = (uint8_t)next_int();
        for (i = 0u; i < FTSM_CONFIG_VALUES_PER_CHUNK; ++i) {
            m.body.config_chunk.value[i] = next_f64();
        }
        break;
    }
    case FTSM_MSG_CONFIG_APPLY:
        m.body.config_apply.version = (uint16_t)next_int();
        m.body.config_apply.crc = (uint32_t)next_int();
        break;
    case FTSM_MSG_SET_TARGET:
        m.body.set_target.kind = (uint8_t)next_int();
        m.body.set_target.target = next_f64();
        m.body.set_target.move_id = (uint16_t)next_int();
        break;
    case FTSM_MSG_SET_CONTROL:
        m.body.set_control.mode = (uint8_t)next_int();
        m.body.set_control.enable = next_int() != 0;
        break;
    case FTSM_MSG_ACK:
        m.body.ack.acked_type = (uint8_t)next_int();
        m.body.ack.acked_seq = (uint16_t)next_int();
        m.body.ack.status = (uint8_t)next_int();
        m.body.ack.config_version = (uint16_t)next_int();
        m.body.ack.config_crc = (uint32_t)next_int();
        break;
    case FTSM_MSG_MCU_STATE:
        m.body.mcu_state.t_us = (uint32_t)next_int();
        m.body.mcu_state.x_dot = next_f32();
        m.body.mcu_state.theta_dot = next_f32();
        m.body.mcu_state.x_ref = next_f32();
        m.body.mcu_state.s1 = next_f32();
        m.body.mcu_state.s2 = next_f32();
        m.body.mcu_state.S = next_f32();
        m.body.mcu_state.guard = (uint16_t)next_int();
        m.body.mcu_state.config_version = (uint16_t)next_int();
        break;
    default:
        fail("unknown message type in vectors");
        break;
    }
    return m;
}

static int msg_equal(const ftsm_msg_t *a, const ftsm_msg_t *b)
{
    if (a->type != b->type || a->seq != b->seq) {
        return 0;
    }
    switch (a->type) {
    case FTSM_MSG_HELLO:
        return a->body.hello.protocol_version == b->body.hello.protocol_version &&
               a->body.hello.sample_period_us == b->body.hello.sample_period_us &&
               a->body.hello.session_id == b->body.hello.session_id &&
               a->body.hello.voltage_limit_mv == b->body.hello.voltage_limit_mv;
    case FTSM_MSG_STATUS:
        return memcmp(a->body.status.counter, b->body.status.counter,
                      sizeof a->body.status.counter) == 0;
    case FTSM_MSG_HEARTBEAT:
        return 1;
    case FTSM_MSG_COMMAND:
        return a->body.command.voltage_mv == b->body.command.voltage_mv &&
               a->body.command.enable == b->body.command.enable;
    case FTSM_MSG_SAMPLE:
        return a->body.sample.t_us == b->body.sample.t_us &&
               a->body.sample.cart_adc == b->body.sample.cart_adc &&
               a->body.sample.swing_adc == b->body.sample.swing_adc &&
               a->body.sample.applied_mv == b->body.sample.applied_mv &&
               a->body.sample.flags == b->body.sample.flags;
    case FTSM_MSG_CONFIG_CHUNK:
        return a->body.config_chunk.index == b->body.config_chunk.index &&
               memcmp(a->body.config_chunk.value, b->body.config_chunk.value,
                      sizeof a->body.config_chunk.value) == 0;
    case FTSM_MSG_CONFIG_APPLY:
        return a->body.config_apply.version == b->body.config_apply.version &&
               a->body.config_apply.crc == b->body.config_apply.crc;
    case FTSM_MSG_SET_TARGET:
        return a->body.set_target.kind == b->body.set_target.kind &&
               memcmp(&a->body.set_target.target, &b->body.set_target.target, sizeof(double)) == 0 &&
               a->body.set_target.move_id == b->body.set_target.move_id;
    case FTSM_MSG_SET_CONTROL:
        return a->body.set_control.mode == b->body.set_control.mode &&
               a->body.set_control.enable == b->body.set_control.enable;
    case FTSM_MSG_ACK:
        return a->body.ack.acked_type == b->body.ack.acked_type &&
               a->body.ack.acked_seq == b->body.ack.acked_seq &&
               a->body.ack.status == b->body.ack.status &&
               a->body.ack.config_version == b->body.ack.config_version &&
               a->body.ack.config_crc == b->body.ack.config_crc;
    case FTSM_MSG_MCU_STATE: {
        const ftsm_mcu_state_t *x = &a->body.mcu_state;
        const ftsm_mcu_state_t *y = &b->body.mcu_state;
        return x->t_us == y->t_us && memcmp(&x->x_dot, &y->x_dot, sizeof(float)) == 0 &&
               memcmp(&x->theta_dot, &y->theta_dot, sizeof(float)) == 0 &&
               memcmp(&x->x_ref, &y->x_ref, sizeof(float)) == 0 &&
               memcmp(&x->s1, &y->s1, sizeof(float)) == 0 &&
               memcmp(&x->s2, &y->s2, sizeof(float)) == 0 &&
               memcmp(&x->S, &y->S, sizeof(float)) == 0 && x->guard == y->guard &&
               x->config_version == y->config_version;
    }
    default:
        return 0;
    }
}

static void do_crc(void)
{
    long n = next_hex(bytes_a);
    long long want = next_int();
    check(ftsm_crc32(bytes_a, (size_t)n) == (uint32_t)want, "CRC mismatch");
}

static void do_cobs(void)
{
    static uint8_t expected[sizeof bytes_b];
    long raw_len = next_hex(bytes_a);
    long enc_len = parse_hex(next_token(), expected, (long)sizeof expected);
    size_t got = ftsm_cobs_encode(bytes_a, (size_t)raw_len, bytes_b, sizeof bytes_b);
    size_t dec_len = 0u;

    check(got == (size_t)enc_len && memcmp(bytes_b, expected, got) == 0,
          "COBS encoding differs from Python");
    check(ftsm_cobs_encode(bytes_a, (size_t)raw_len, bytes_b, (size_t)raw_len) == 0u,
          "COBS encode into a too small buffer must fail");
    check(ftsm_cobs_decode(expected, (size_t)enc_len, bytes_b, sizeof bytes_b, &dec_len) &&
              dec_len == (size_t)raw_len && memcmp(bytes_b, bytes_a, dec_len) == 0,
          "COBS decode does not give the raw bytes back");
}

static void do_enc(void)
{
    ftsm_msg_t m = next_msg();
    long want_len = next_hex(bytes_a);
    uint8_t frame[FTSM_MAX_FRAME_LEN];
    size_t n = ftsm_encode(&m, frame, sizeof frame);
    ftsm_decoder_t dec;
    ftsm_msg_t back;
    long frames = 0;
    long i;

    check(n == (size_t)want_len && memcmp(frame, bytes_a, n) == 0,
          "ftsm_encode differs from Python encode()");
    check(n > 0u && ftsm_encode(&m, frame, n - 1u) == 0u,
          "ftsm_encode into a buffer one byte short must fail");
    ftsm_decoder_init(&dec);
    for (i = 0; i < want_len; ++i) {
        if (ftsm_decoder_push(&dec, bytes_a[i], &back)) {
            frames += i + 1 == want_len ? 1 : 2; /* exactly one, at the delimiter */
        }
    }
    check(frames == 1 && msg_equal(&m, &back), "decoding the Python frame fails");
}

static long n_decoded;
static long n_checked;
static ftsm_counters_t dec_counters;

static void do_dec(void)
{
    ftsm_decoder_t dec;
    long n;
    long i;

    (void)next_token(); /* name */
    n = next_hex(bytes_a);
    ftsm_decoder_init(&dec);
    n_decoded = 0;
    n_checked = 0;
    for (i = 0; i < n; ++i) {
        ftsm_msg_t m;
        if (ftsm_decoder_push(&dec, bytes_a[i], &m)) {
            if (n_decoded < MAX_MSGS) {
                decoded[n_decoded] = m;
            }
            ++n_decoded;
        }
    }
    dec_counters = dec.counters; /* checked by the CNT line that closes the record */
}

static void do_msg(void)
{
    ftsm_msg_t want = next_msg();
    if (n_checked >= n_decoded || n_checked >= MAX_MSGS) {
        check(0, "C decoded fewer messages than Python");
        return;
    }
    check(msg_equal(&decoded[n_checked], &want), "decoded message differs from Python");
    ++n_checked;
}

static void do_cnt(void)
{
    const ftsm_counters_t c = dec_counters;
    long long ok = next_int();
    long long crc = next_int();
    long long framing = next_int();
    long long version = next_int();
    long long unknown = next_int();
    long long discarded = next_int();
    long long oversize = next_int();

    check(n_checked == n_decoded, "C decoded more messages than Python");
    check(c.frames_ok == ok && c.crc_errors == crc && c.framing_errors == framing &&
              c.version_errors == version && c.unknown_types == unknown &&
              c.bytes_discarded == discarded && c.oversize == oversize,
          "decoder counters differ from Python");
    if (c.frames_ok != ok || c.crc_errors != crc || c.framing_errors != framing ||
        c.version_errors != version || c.unknown_types != unknown ||
        c.bytes_discarded != discarded ||
        c.oversize != oversize) {
        fprintf(stderr, "  C counters: %lu %lu %lu %lu %lu %lu %lu\n",
                (unsigned long)c.frames_ok, (unsigned long)c.crc_errors,
                (unsigned long)c.framing_errors, (unsigned long)c.version_errors,
                (unsigned long)c.unknown_types,
                (unsigned long)c.bytes_discarded, (unsigned long)c.oversize);
    }
}

static ftsm_watchdog_t wd;

static void do_wdi(void)
{
    check(ftsm_wd_init(&wd, (uint32_t)next_int()), "ftsm_wd_init refused the timeout");
}

static void do_wdc(void)
{
    ftsm_command_t cmd;
    uint32_t now = (uint32_t)next_int();
    cmd.voltage_mv = (int16_t)next_int();
    cmd.enable = next_int() != 0;
    ftsm_wd_command(&wd, now, &cmd);
}

static void do_wdu(void)
{
    uint32_t now = (uint32_t)next_int();
    long long mv = next_int();
    long long flags = next_int();
    long long mode = next_int();
    long long clamped = next_int();
    long long trips = next_int();
    ftsm_wd_output_t out = ftsm_wd_update(&wd, now);
    check(out.voltage_mv == mv && out.flags == flags && (long long)wd.mode == mode &&
              (long long)wd.clamped == clamped && (long long)wd.trips == trips,
          "watchdog differs from watchdog.py");
}

static void do_wdl(void)
{
    uint16_t limit = (uint16_t)next_int();
    long long want = next_int();
    check((long long)ftsm_wd_set_limit(&wd, limit) == want, "watchdog limit differs from watchdog.py");
}

static ftsm_seq_window_t seqw;

static void do_seq(void)
{
    uint16_t seq = (uint16_t)next_int();
    long long verdict = next_int();
    long long lost = next_int();
    ftsm_seq_verdict_t got = ftsm_seq_check(&seqw, seq);
    check((long long)got == verdict && (long long)seqw.lost == lost,
          "sequence window differs from protocol.SequenceWindow");
}

struct named_constant {
    const char *name;
    long long value;
};

static const struct named_constant constants[] = {
    {"PROTOCOL_VERSION", FTSM_PROTOCOL_VERSION},
    {"HEADER_LEN", FTSM_HEADER_LEN},
    {"CRC_LEN", FTSM_CRC_LEN},
    {"MIN_ENCODED_LEN", FTSM_MIN_ENCODED_LEN},
    {"SEQ_WINDOW", FTSM_SEQ_WINDOW},
    {"HW_VOLTAGE_LIMIT_MV", FTSM_HW_VOLTAGE_LIMIT_MV},
    {"MSG_STATUS", FTSM_MSG_STATUS},
    {"FLAG_UNSYNCED", FTSM_FLAG_UNSYNCED},
    {"FLAG_CMD_REJECTED", FTSM_FLAG_CMD_REJECTED},
    {"FLAG_CLAMPED", FTSM_FLAG_CLAMPED},
    {"SEQ_NEW", FTSM_SEQ_NEW},
    {"SEQ_DUPLICATE", FTSM_SEQ_DUPLICATE},
    {"SEQ_REORDERED", FTSM_SEQ_REORDERED},
    {"SEQ_REPLAYED", FTSM_SEQ_REPLAYED},
    {"MAX_PAYLOAD_LEN", FTSM_MAX_PAYLOAD_LEN},
    {"MAX_FRAME_LEN", FTSM_MAX_FRAME_LEN},
    {"DEFAULT_SAMPLE_PERIOD_US", FTSM_DEFAULT_SAMPLE_PERIOD_US},
    {"MSG_HELLO", FTSM_MSG_HELLO},
    {"MSG_HEARTBEAT", FTSM_MSG_HEARTBEAT},
    {"MSG_COMMAND", FTSM_MSG_COMMAND},
    {"MSG_SAMPLE", FTSM_MSG_SAMPLE},
    {"MSG_CONFIG_CHUNK", FTSM_MSG_CONFIG_CHUNK},
    {"MSG_CONFIG_APPLY", FTSM_MSG_CONFIG_APPLY},
    {"MSG_SET_TARGET", FTSM_MSG_SET_TARGET},
    {"MSG_SET_CONTROL", FTSM_MSG_SET_CONTROL},
    {"MSG_ACK", FTSM_MSG_ACK},
    {"MSG_MCU_STATE", FTSM_MSG_MCU_STATE},
    {"CONFIG_CHUNKS", FTSM_CONFIG_CHUNKS},
    {"FLAG_ENABLED", FTSM_FLAG_ENABLED},
    {"FLAG_WATCHDOG_TRIPPED", FTSM_FLAG_WATCHDOG_TRIPPED},
    {"FLAG_LIMIT_SWITCH", FTSM_FLAG_LIMIT_SWITCH},
    {"FLAG_FAULT", FTSM_FLAG_FAULT},
    {"FLAG_RX_ERROR", FTSM_FLAG_RX_ERROR},
    {"WD_DEFAULT_TIMEOUT_US", FTSM_WD_DEFAULT_TIMEOUT_US},
    {"WD_IDLE", FTSM_WD_IDLE},
    {"WD_DISABLED", FTSM_WD_DISABLED},
    {"WD_ENABLED", FTSM_WD_ENABLED},
    {"WD_TRIPPED", FTSM_WD_TRIPPED},
};

static void do_const(void)
{
    const char *name = next_token();
    long long want = next_int();
    size_t i;
    for (i = 0u; i < sizeof constants / sizeof constants[0]; ++i) {
        if (strcmp(constants[i].name, name) == 0) {
            check(constants[i].value == want, "constant differs from Python");
            return;
        }
    }
    fail("constant unknown to the C test");
}

/* API contracts the vectors do not reach. */
static void builtin_checks(void)
{
    ftsm_watchdog_t w;
    ftsm_msg_t m;
    uint8_t frame[FTSM_MAX_FRAME_LEN];

    check(!ftsm_wd_init(&w, 0u) && w.timeout_us == FTSM_WD_DEFAULT_TIMEOUT_US,
          "ftsm_wd_init must refuse timeout 0");
    check(!ftsm_wd_init(&w, 0x80000000u), "ftsm_wd_init must refuse timeout >= 2^31");
    memset(&m, 0, sizeof m);
    m.type = (ftsm_msg_type_t)0x7F;
    check(ftsm_encode(&m, frame, sizeof frame) == 0u, "ftsm_encode must refuse a bad type");
    check(ftsm_crc32((const uint8_t *)"123456789", 9u) == 0xCBF43926u,
          "CRC-32/ISO-HDLC check value");
}

int main(int argc, char **argv)
{
    FILE *f;

    if (argc != 2) {
        fprintf(stderr, "usage: %s VECTORS.txt\n", argv[0]);
        return 2;
    }
    f = fopen(argv[1], "r");
    if (f == NULL) {
        perror(argv[1]);
        return 2;
    }
    builtin_checks();
    while (fgets(line, (int)sizeof line, f) != NULL) {
        const char *kind;
        ++line_no;
        if (strchr(line, '\n') == NULL && !feof(f)) {
            fail("line too long");
            break;
        }
        kind = strtok(line, " \r\n");
        if (kind == NULL || kind[0] == '#') {
            continue;
        } else if (strcmp(kind, "CRC") == 0) {
            do_crc();
        } else if (strcmp(kind, "COBS") == 0) {
            do_cobs();
        } else if (strcmp(kind, "ENC") == 0) {
            do_enc();
        } else if (strcmp(kind, "DEC") == 0) {
            do_dec();
        } else if (strcmp(kind, "MSG") == 0) {
            do_msg();
        } else if (strcmp(kind, "CNT") == 0) {
            do_cnt();
        } else if (strcmp(kind, "WDI") == 0) {
            do_wdi();
        } else if (strcmp(kind, "WDC") == 0) {
            do_wdc();
        } else if (strcmp(kind, "WDU") == 0) {
            do_wdu();
        } else if (strcmp(kind, "WDL") == 0) {
            do_wdl();
        } else if (strcmp(kind, "SEQI") == 0) {
            ftsm_seq_init(&seqw);
        } else if (strcmp(kind, "SEQR") == 0) {
            ftsm_seq_reset(&seqw);
        } else if (strcmp(kind, "SEQ") == 0) {
            do_seq();
        } else if (strcmp(kind, "CONST") == 0) {
            do_const();
        } else {
            fail("unknown record");
        }
    }
    fclose(f);
    printf("checks=%ld failures=%ld\n", checks, failures);
    return failures == 0 ? 0 : 1;
}

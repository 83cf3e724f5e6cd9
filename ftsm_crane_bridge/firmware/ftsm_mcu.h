/*
 * ftsm_mcu: the MCU's application layer, everything between the UART, the ADC and the DAC.
 *
 * Portable C99 on top of ftsm_proto (codec, sequence window, command watchdog) and ftsm_law (the
 * law): no malloc, no mutable globals, no HAL; from libm only what ftsm_law uses (fabs here).
 * One ftsm_mcu_t you own holds the whole MCU:
 *
 *   - host frames in (ftsm_mcu_receive): HELLO (new host session -> window reset, voltage limit,
 *     HELLO reply), COMMAND (to the watchdog if its sequence number is NEW; late, repeated and
 *     replayed ones counted and flagged), HEARTBEAT, and the MCU-control messages of
 *     docs/protocol.md sec. 11: CONFIG_CHUNK into a staging copy, CONFIG_APPLY (CRC check, then the
 *     configuration swapped in whole or refused whole), SET_TARGET, SET_CONTROL (host <-> MCU mode,
 *     enable), each answered by an ACK (a DUPLICATE answered again, not acted on twice);
 *   - one period (ftsm_mcu_tick): in host mode the watchdog decides the voltage, in MCU mode the law
 *     does from this period's ADC counts, cut to the voltage limit, stopped by the host-liveness
 *     timeout; interlocks force 0 V; the DAC code; then SAMPLE, MCU_STATE (MCU mode), the ACKs, a
 *     HELLO when due and a STATUS every status_period periods, all numbered by one tx counter.
 *
 * The behaviour is that of ftsm_crane_sim/nodes/virtual_mcu.py's Python MCU (--law python), which the
 * tests run side by side with this code (--law firmware) and compare byte for byte.
 *
 * Call both functions from ONE context (the 1 kHz timer interrupt: drain the UART's RX ring into
 * ftsm_mcu_receive, then ftsm_mcu_tick), or give the UART and timer interrupts the same priority.
 */
#ifndef FTSM_MCU_H
#define FTSM_MCU_H

#include <stdbool.h>
#include <stddef.h>
#include <stdint.h>

#include "ftsm_law.h"
#include "ftsm_proto.h"

#ifdef __cplusplus
extern "C" {
#endif

#define FTSM_MCU_ABI_VERSION 1u         /* bumped whenever a struct below changes */
#define FTSM_MCU_CONFIG_BYTES 312u      /* FTSM_LAW_CONFIG_VALUES binary64, little-endian */
#define FTSM_MCU_ACK_QUEUE 32u          /* ACKs waiting for the next tick's transmission */
#define FTSM_MCU_ACKS_KEPT 64u          /* ACKs remembered to answer a DUPLICATE again (FTSM_SEQ_WINDOW) */
#define FTSM_MCU_DEFAULT_HOST_TIMEOUT_US 250000u /* the host's sample_timeout: 250 ms */
#define FTSM_MCU_DEFAULT_STATUS_PERIOD 100u      /* STATUS at 10 Hz at 1 kHz */
/* A transmit buffer that always takes everything one tick can send: SAMPLE, MCU_STATE, a full ACK
 * queue, HELLO, STATUS. A UART at 921 600 baud carries 92 bytes per ms: with a smaller buffer the
 * ACKs that do not fit wait for the next tick (a HELLO or STATUS that does not fit too). */
#define FTSM_MCU_TX_CAP ((4u + FTSM_MCU_ACK_QUEUE) * FTSM_MAX_FRAME_LEN)

typedef struct {
    uint32_t period_us;           /* [us] sampling period: the HELLO's, and the ts a configuration must have */
    uint32_t watchdog_timeout_us; /* [us] COMMAND watchdog (host mode), 1 .. 2^31-1 */
    uint32_t host_timeout_us;     /* [us] MCU mode: no NEW host frame this long -> law off, latched */
    uint32_t status_period;       /* [periods] between STATUS frames, >= 1 */
    uint32_t boot_id;             /* new at every boot (hardware RNG); != 0 */
    uint16_t hw_limit_mv;         /* [mV] the output stage's limit, <= FTSM_HW_VOLTAGE_LIMIT_MV */
    uint16_t dac_bits;            /* DAC resolution over [-dac_full_scale, dac_full_scale); 1..24 */
    double dac_full_scale;        /* [V] > 0 */
} ftsm_mcu_config_t;

/* Since this boot (ftsm_mcu_init), u32, wrapping. */
typedef struct {
    uint32_t ticks;
    uint32_t commands;       /* COMMANDs applied (sequence number NEW) */
    uint32_t cmd_duplicates; /* COMMANDs dropped: seen already */
    uint32_t cmd_reordered;  /* ... late */
    uint32_t cmd_replayed;   /* ... far older than the newest */
    uint32_t host_sessions;  /* host HELLOs with a new session id */
    uint32_t hellos;         /* host HELLOs */
    uint32_t heartbeats;     /* NEW HEARTBEATs */
    uint32_t watchdog_trips; /* COMMAND watchdog trips */
    uint32_t tx_frames;
    uint32_t acks;              /* MCU-control messages acted on and answered */
    uint32_t acks_dropped;      /* ACKs lost because the queue was full */
    uint32_t law_ticks;         /* periods whose voltage the law computed */
    uint32_t host_silent_trips; /* MCU mode: the host-liveness timeout stopped the law */
} ftsm_mcu_counters_t;

/* What one period did. */
typedef struct {
    double applied_v;      /* [V] the DAC's output: set point on the DAC's grid */
    ftsm_law_output_t law; /* what the law computed (MCU mode only, see has_state) */
    int16_t applied_mv;    /* [mV] applied_v as the SAMPLE carries it */
    uint16_t flags;        /* FTSM_FLAG_* of the SAMPLE */
    uint8_t wd_mode;       /* ftsm_wd_mode_t after the update */
    uint8_t control_mode;  /* FTSM_CONTROL_HOST or FTSM_CONTROL_MCU */
    uint8_t has_state;     /* 1: MCU mode, an MCU_STATE was sent and `law` is valid */
    uint8_t configured;    /* 1: a configuration was applied since boot */
    uint32_t dac_code;     /* offset binary, 0 .. 2^dac_bits - 1: write it to the DAC */
    uint16_t config_version; /* the configuration in force */
    uint16_t voltage_limit_mv; /* [mV] the limit in force */
} ftsm_mcu_output_t;

/* Treat the fields as private; read counters, decoder counters and the watchdog if you like. */
typedef struct {
    ftsm_mcu_config_t cfg;
    ftsm_decoder_t dec;
    ftsm_seq_window_t win;
    ftsm_watchdog_t wd;
    ftsm_law_t law;
    ftsm_calibration_t cal;
    ftsm_mcu_counters_t counters;
    double dt;  /* [s] period_us * 1e-6 */
    uint64_t tick; /* periods since boot: the law's time base (no 71.6 min wrap) */
    uint8_t staging[FTSM_MCU_CONFIG_BYTES];
    ftsm_ack_t ack_queue[FTSM_MCU_ACK_QUEUE];
    ftsm_ack_t acks_kept[FTSM_MCU_ACKS_KEPT];
    uint32_t ack_queue_len;
    uint32_t acks_kept_len;
    uint32_t acks_kept_next; /* ring position of the oldest once full */
    uint32_t host_session;
    uint32_t host_seen_us; /* MCU clock of the last NEW host frame */
    uint32_t rx_dropped_seen, clamped_seen;
    uint32_t config_crc;
    uint16_t tx_seq;
    uint16_t config_version;
    uint8_t have_host_session, synced, hello_due, rejected, tripped;
    uint8_t mode, law_enabled, configured, host_tripped, zero_ticks;
} ftsm_mcu_t;

/* Boot: host mode, watchdog idle, law unconfigured and disabled, a HELLO due. Returns NULL, or
 * (mcu untouched) one line saying which setting is wrong. */
const char *ftsm_mcu_init(ftsm_mcu_t *mcu, const ftsm_mcu_config_t *cfg);

/* Bytes from the UART, received at MCU time now_us [us] (the tick's clock when drained in the tick). */
void ftsm_mcu_receive(ftsm_mcu_t *mcu, uint32_t now_us, const uint8_t *data, size_t len);

/* One period at MCU time now_us [us] with this period's ADC counts. interlock: FTSM_FLAG_LIMIT_SWITCH
 * and/or FTSM_FLAG_FAULT from the hardware, forcing 0 V. Writes the frames to send into tx (at most
 * tx_cap bytes; FTSM_MCU_TX_CAP takes everything) and returns their length; *out says what to
 * drive (out->dac_code, out->applied_v). */
size_t ftsm_mcu_tick(ftsm_mcu_t *mcu, uint32_t now_us, uint16_t cart_adc, uint16_t swing_adc,
                     uint16_t interlock, uint8_t *tx, size_t tx_cap, ftsm_mcu_output_t *out);

/* The nearest code of a `bits` DAC over [-full_scale, full_scale) (ties to even, clamped to the
 * codes): returns the voltage of that code [V], the offset-binary code in *code. */
double ftsm_mcu_dac(double volts, double full_scale, uint16_t bits, uint32_t *code);

/* The counters since boot, the receiver's, and those a STATUS frame would carry now. */
const ftsm_mcu_counters_t *ftsm_mcu_counters(const ftsm_mcu_t *mcu);
const ftsm_counters_t *ftsm_mcu_rx_counters(const ftsm_mcu_t *mcu);
void ftsm_mcu_status(const ftsm_mcu_t *mcu, ftsm_status_t *status);

/* sizeof of the structs, for a host loader's mirrors: 0 ftsm_mcu_t, 1 config, 2 counters, 3 output,
 * 4 ftsm_counters_t; 5 gives FTSM_MCU_TX_CAP. */
size_t ftsm_mcu_sizeof(int which);

#ifdef __cplusplus
}
#endif

#endif /* FTSM_MCU_H */

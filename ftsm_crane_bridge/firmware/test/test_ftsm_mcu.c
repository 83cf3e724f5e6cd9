/*
 * Host test of ftsm_mcu.c: replays a trace recorded from the Python MCU (virtual_mcu --law python)
 * and requires the same bytes out at every period, without Python or ctypes in between.
 *
 *   cc -std=c99 -Wall -Wextra -Werror -pedantic -I.. ../ftsm_proto.c ../ftsm_law.c ../ftsm_mcu.c \
 *      test_ftsm_mcu.c -lm -o test_ftsm_mcu
 *   ./test_ftsm_mcu mcu_trace.txt
 *
 * test_firmware_mcu.py writes the file, one record per line, bytes as hex ("-" for none):
 *
 *   BOOT <period_us> <watchdog_timeout_us> <host_timeout_us> <status_period> <boot_id> <hw_limit_mv>
 *        <dac_bits> <dac_full_scale>    ftsm_mcu_init (again: a restart)
 *   TICK <now_us> <cart_adc> <swing_adc> <rx hex> <tx hex>
 *                                       ftsm_mcu_receive(now_us, rx), then ftsm_mcu_tick must send tx
 *
 * Exit status 1 on any mismatch; the last line of stdout is "checks=N failures=M".
 */
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "ftsm_mcu.h"

#define MAX_LINE 16384
#define MAX_BYTES (MAX_LINE / 2)

static char line[MAX_LINE];
static uint8_t rx[MAX_BYTES], want[MAX_BYTES], got[FTSM_MCU_TX_CAP];

static size_t from_hex(const char *s, uint8_t *out)
{
    size_t n = 0u;
    if (strcmp(s, "-") == 0) {
        return 0u;
    }
    while (s[0] != '\0' && s[1] != '\0' && n < MAX_BYTES) {
        char pair[3] = {s[0], s[1], '\0'};
        out[n++] = (uint8_t)strtoul(pair, NULL, 16);
        s += 2;
    }
    return n;
}

int main(int argc, char **argv)
{
    static ftsm_mcu_t mcu;
    FILE *fh;
    long line_no = 0, checks = 0, failures = 0;
    int booted = 0;

    if (argc != 2 || (fh = fopen(argv[1], "r")) == NULL) {
        fprintf(stderr, "usage: %s TRACE (see the header of test_ftsm_mcu.c)\n", argv[0]);
        return 2;
    }
    while (fgets(line, sizeof line, fh) != NULL) {
        char kind[8], rx_hex[MAX_LINE / 2], tx_hex[MAX_LINE / 2];
        ++line_no;
        if (sscanf(line, "%7s", kind) != 1) {
            continue;
        }
        if (strcmp(kind, "BOOT") == 0) {
            unsigned long v[7];
            double full_scale;
            ftsm_mcu_config_t cfg;
            const char *why;
            if (sscanf(line, "BOOT %lu %lu %lu %lu %lu %lu %lu %lf", &v[0], &v[1], &v[2], &v[3], &v[4], &v[5],
                       &v[6], &full_scale) != 8) {
                fprintf(stderr, "trace line %ld: bad BOOT\n", line_no);
                return 2;
            }
            cfg.period_us = (uint32_t)v[0];
            cfg.watchdog_timeout_us = (uint32_t)v[1];
            cfg.host_timeout_us = (uint32_t)v[2];
            cfg.status_period = (uint32_t)v[3];
            cfg.boot_id = (uint32_t)v[4];
            cfg.hw_limit_mv = (uint16_t)v[5];
            cfg.dac_bits = (uint16_t)v[6];
            cfg.dac_full_scale = full_scale;
            why = ftsm_mcu_init(&mcu, &cfg);
            if (why != NULL) {
                fprintf(stderr, "trace line %ld: ftsm_mcu_init refused: %s\n", line_no, why);
                return 2;
            }
            booted = 1;
        } else if (strcmp(kind, "TICK") == 0 && booted) {
            unsigned long now, cart, swing;
            size_t n_rx, n_want, n_got;
            ftsm_mcu_output_t out;
            if (sscanf(line, "TICK %lu %lu %lu %8191s %8191s", &now, &cart, &swing, rx_hex, tx_hex) != 5) {
                fprintf(stderr, "trace line %ld: bad TICK\n", line_no);
                return 2;
            }
            n_rx = from_hex(rx_hex, rx);
            n_want = from_hex(tx_hex, want);
            ftsm_mcu_receive(&mcu, (uint32_t)now, rx, n_rx);
            n_got = ftsm_mcu_tick(&mcu, (uint32_t)now, (uint16_t)cart, (uint16_t)swing, 0u, got, sizeof got, &out);
            ++checks;
            if (n_got != n_want || memcmp(got, want, n_got) != 0) {
                size_t i = 0u;
                while (i < n_got && i < n_want && got[i] == want[i]) {
                    ++i;
                }
                ++failures;
                fprintf(stderr, "trace line %ld: C sent %lu bytes, Python %lu; first difference at byte %lu\n",
                        line_no, (unsigned long)n_got, (unsigned long)n_want, (unsigned long)i);
            }
        } else {
            fprintf(stderr, "trace line %ld: unknown record %s\n", line_no, kind);
            return 2;
        }
    }
    fclose(fh);
    printf("checks=%ld failures=%ld\n", checks, failures);
    return failures == 0 && checks > 0 ? 0 : 1;
}

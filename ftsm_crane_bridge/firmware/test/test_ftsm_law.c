/*
 * Host test of ftsm_law.c against vectors produced by the Python control core.
 *
 *   cc -std=c99 -Wall -Wextra -Werror -pedantic -I.. ../ftsm_law.c test_ftsm_law.c -lm -o test_ftsm_law
 *   ./test_ftsm_law law_vectors.txt
 *
 * test_firmware_law.py writes the file, one record per line, numbers as Python's repr
 * (strtod reads nan, inf, -inf), enums and guards as integers:
 *
 *   TOL  <rel>                      |c - py| <= rel * max(1, |py|) from here on (NaN == NaN)
 *   CONST <name> <value>            a constant of ftsm_law.h
 *   CFG  <status> <35 fields>       ftsm_law_configure with the fields of ftsm_law_config_t in order;
 *                                   status -1: any refusal
 *   LAW  <x th xd thd xr vr ar> <u s1 s2 S guard>        ftsm_law_compute
 *   TERMS <th xd thd> <f1 f2 b1 b2>                      ftsm_law_terms
 *   ESTI <ts cutoff_hz>             ftsm_est_init
 *   EST  <q dt> <rate>              ftsm_est_update (dt 0: nominal)
 *   REF  <kind start target t0 t1 t2 t> <xd vd ad>       ftsm_ref_eval
 *   UPD  <status> <35 fields>       ftsm_law_update, as CFG
 *   ENABLE <0|1>                    ftsm_law_enable
 *   TARGET <kind target> <accepted> ftsm_law_set_target
 *   RESET                           ftsm_law_reset
 *   STEP <t x th xd thd> <u s1 s2 S guard x_ref x_ref_dot x_dot theta_dot mv>  ftsm_law_step
 *   CAL  <cart_gain cart_offset swing_gain swing_offset>  the calibration of ADC records
 *   ADC  <t cart_adc swing_adc> <as STEP>                 ftsm_law_step_adc
 *   MV   <volts> <mv>                                     ftsm_volts_to_mv
 *
 * Exit status 1 on any mismatch; the last line of stdout is "checks=N failures=M".
 */
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "ftsm_law.h"

#define MAX_LINE 4096
#define MAX_TOKENS 64

static char line[MAX_LINE];
static char *tok[MAX_TOKENS];
static int ntok;
static long line_no;
static long checks;
static long failures;
static double tol = 0.0;

static void fail(const char *what, double got, double want)
{
    ++failures;
    fprintf(stderr, "vectors line %ld: %s: C %.17g, Python %.17g\n", line_no, what, got, want);
}

static void check_real(double got, double want, const char *what)
{
    double scale = fabs(want) > 1.0 ? fabs(want) : 1.0;
    ++checks;
    if (isnan(want) ? !isnan(got) : !(fabs(got - want) <= tol * scale || got == want)) {
        fail(what, got, want);
    }
}

static void check_int(long got, long want, const char *what)
{
    ++checks;
    if (got != want) {
        fail(what, (double)got, (double)want);
    }
}

static double num(int i)
{
    if (i >= ntok) {
        fprintf(stderr, "vectors line %ld: too few fields\n", line_no);
        exit(2);
    }
    return strtod(tok[i], NULL);
}

static int32_t inum(int i)
{
    return (int32_t)num(i);
}

static void tokenize(void)
{
    char *p = strtok(line, " \t\r\n");
    ntok = 0;
    while (p != NULL && ntok < MAX_TOKENS) {
        tok[ntok++] = p;
        p = strtok(NULL, " \t\r\n");
    }
}

static long constant(const char *name)
{
    static const struct {
        const char *name;
        long value;
    } table[] = {
        {"ABI_VERSION", FTSM_LAW_ABI_VERSION},
        {"GUARD_SATURATED", FTSM_GUARD_SATURATED},
        {"GUARD_NONFINITE_INPUT", FTSM_GUARD_NONFINITE_INPUT},
        {"GUARD_SINGULAR", FTSM_GUARD_SINGULAR},
        {"GUARD_NONFINITE_OUTPUT", FTSM_GUARD_NONFINITE_OUTPUT},
        {"GUARD_DISABLED", FTSM_GUARD_DISABLED},
        {"GUARD_TRACK_LIMIT", FTSM_GUARD_TRACK_LIMIT},
        {"GUARD_SWING_LIMIT", FTSM_GUARD_SWING_LIMIT},
        {"GUARD_UNCONFIGURED", FTSM_GUARD_UNCONFIGURED},
        {"LAW_FTSM", FTSM_LAW_FTSM},
        {"LAW_TSM", FTSM_LAW_TSM},
        {"LAW_SMC", FTSM_LAW_SMC},
        {"SWITCH_SGN", FTSM_SWITCH_SGN},
        {"SWITCH_SAT", FTSM_SWITCH_SAT},
        {"REF_STEP", FTSM_REF_STEP},
        {"REF_TRAPEZOID", FTSM_REF_TRAPEZOID},
    };
    size_t i;
    for (i = 0; i < sizeof table / sizeof table[0]; ++i) {
        if (strcmp(table[i].name, name) == 0) {
            return table[i].value;
        }
    }
    fprintf(stderr, "vectors line %ld: unknown constant %s\n", line_no, name);
    ++failures;
    return -1;
}

static void read_config(ftsm_law_config_t *c, int i)
{
    c->law = inum(i++);
    c->switching = inum(i++);
    c->alpha1 = num(i++);
    c->alpha2 = num(i++);
    c->beta1 = num(i++);
    c->beta2 = num(i++);
    c->q1 = inum(i++);
    c->p1 = inum(i++);
    c->q2 = inum(i++);
    c->p2 = inum(i++);
    c->k1 = num(i++);
    c->k2 = num(i++);
    c->eta = num(i++);
    c->K = num(i++);
    c->phi = num(i++);
    c->mp = num(i++);
    c->mc = num(i++);
    c->l = num(i++);
    c->g = num(i++);
    c->kT = num(i++);
    c->kb = num(i++);
    c->Ra = num(i++);
    c->r = num(i++);
    c->u_max = num(i++);
    c->theta_max = num(i++);
    c->singularity_margin = num(i++);
    c->e_floor = num(i++);
    c->track_min = num(i++);
    c->track_max = num(i++);
    c->swing_limit = num(i++);
    c->estimate_velocity = inum(i++);
    c->ts = num(i++);
    c->cutoff_hz = num(i++);
    c->trapezoid_t1 = num(i++);
    c->trapezoid_t2 = num(i);
}

static void check_output(const ftsm_law_output_t *o, int i, int full)
{
    check_real(o->u, num(i), "u");
    check_real(o->s1, num(i + 1), "s1");
    check_real(o->s2, num(i + 2), "s2");
    check_real(o->S, num(i + 3), "S");
    check_int((long)o->guard, (long)num(i + 4), "guard");
    if (full) {
        check_real(o->x_ref, num(i + 5), "x_ref");
        check_real(o->x_ref_dot, num(i + 6), "x_ref_dot");
        check_real(o->x_dot, num(i + 7), "x_dot");
        check_real(o->theta_dot, num(i + 8), "theta_dot");
        check_int((long)o->voltage_mv, (long)num(i + 9), "voltage_mv");
    }
}

int main(int argc, char **argv)
{
    static ftsm_law_t law;
    ftsm_estimator_t est;
    ftsm_calibration_t cal = {1.0, 0.0, 1.0, 0.0};
    FILE *f;

    if (argc != 2) {
        fprintf(stderr, "usage: %s law_vectors.txt\n", argv[0]);
        return 2;
    }
    f = fopen(argv[1], "r");
    if (f == NULL) {
        perror(argv[1]);
        return 2;
    }
    ftsm_law_init(&law);
    ftsm_est_init(&est, 1e-3, 50.0);
    while (fgets(line, sizeof line, f) != NULL) {
        const char *kind;
        ++line_no;
        tokenize();
        if (ntok == 0 || tok[0][0] == '#') {
            continue;
        }
        kind = tok[0];
        if (strcmp(kind, "TOL") == 0) {
            tol = num(1);
        } else if (strcmp(kind, "CONST") == 0) {
            check_int(constant(tok[1]), (long)num(2), "constant");
        } else if (strcmp(kind, "CFG") == 0 || strcmp(kind, "UPD") == 0) {
            ftsm_law_config_t c;
            long status;
            read_config(&c, 2);
            status = (long)(kind[0] == 'C' ? ftsm_law_configure(&law, &c) : ftsm_law_update(&law, &c));
            if (num(1) < 0.0) { /* refused, whatever the reason */
                check_int(status != 0, 1, "ftsm_law_configure refused");
            } else {
                check_int(status, (long)num(1), "ftsm_law_configure status");
            }
        } else if (strcmp(kind, "LAW") == 0) {
            ftsm_law_output_t o;
            ftsm_law_compute(&law, num(1), num(2), num(3), num(4), num(5), num(6), num(7), &o);
            check_output(&o, 8, 0);
        } else if (strcmp(kind, "TERMS") == 0) {
            double t[4];
            ftsm_law_terms(&law, num(1), num(2), num(3), t);
            check_real(t[0], num(4), "f1");
            check_real(t[1], num(5), "f2");
            check_real(t[2], num(6), "b1");
            check_real(t[3], num(7), "b2");
        } else if (strcmp(kind, "ESTI") == 0) {
            ftsm_est_init(&est, num(1), num(2));
        } else if (strcmp(kind, "EST") == 0) {
            check_real(ftsm_est_update(&est, num(1), num(2)), num(3), "estimated rate");
        } else if (strcmp(kind, "REF") == 0) {
            ftsm_ref_t r;
            double out[3];
            r.kind = inum(1);
            r.start = num(2);
            r.target = num(3);
            r.t0 = num(4);
            r.t1 = num(5);
            r.t2 = num(6);
            ftsm_ref_eval(&r, num(7), out);
            check_real(out[0], num(8), "x_d");
            check_real(out[1], num(9), "x_d'");
            check_real(out[2], num(10), "x_d''");
        } else if (strcmp(kind, "ENABLE") == 0) {
            ftsm_law_enable(&law, num(1) != 0.0);
        } else if (strcmp(kind, "TARGET") == 0) {
            const bool ok = ftsm_law_set_target(&law, (ftsm_ref_kind_t)inum(1), num(2));
            check_int(ok ? 1 : 0, (long)num(3), "ftsm_law_set_target accepted");
        } else if (strcmp(kind, "RESET") == 0) {
            ftsm_law_reset(&law);
        } else if (strcmp(kind, "STEP") == 0) {
            ftsm_law_input_t in;
            ftsm_law_output_t o;
            in.t = num(1);
            in.x = num(2);
            in.theta = num(3);
            in.x_dot = num(4);
            in.theta_dot = num(5);
            ftsm_law_step(&law, &in, &o);
            check_output(&o, 6, 1);
        } else if (strcmp(kind, "CAL") == 0) {
            cal.cart_gain = num(1);
            cal.cart_offset = num(2);
            cal.swing_gain = num(3);
            cal.swing_offset = num(4);
        } else if (strcmp(kind, "ADC") == 0) {
            ftsm_law_output_t o;
            ftsm_law_step_adc(&law, &cal, num(1), (uint16_t)inum(2), (uint16_t)inum(3), &o);
            check_output(&o, 4, 1);
        } else if (strcmp(kind, "MV") == 0) {
            check_int((long)ftsm_volts_to_mv(num(1)), (long)num(2), "voltage_mv");
        } else {
            fprintf(stderr, "vectors line %ld: unknown record %s\n", line_no, kind);
            ++failures;
        }
    }
    fclose(f);
    printf("checks=%ld failures=%ld\n", checks, failures);
    return failures == 0 ? 0 : 1;
}

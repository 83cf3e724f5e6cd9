/*
 * ftsm_law.c: see ftsm_law.h. Expressions keep the Python's operand order (law.py, model.py,
 * estimation.py, reference.py): floating-point addition and multiplication are not associative,
 * and the vector tests compare to a few ulp.
 */
#include "ftsm_law.h"

#include <math.h>

#define FTSM_PI 3.14159265358979323846

static double sig_pow(double e, double ae, double r)
{
    /* sign(e) |e|^r without copysign (not in the allowed libm subset) */
    const double m = pow(ae, r);
    return e < 0.0 ? -m : m;
}

static bool odd_positive(int32_t v)
{
    return v > 0 && (v % 2) == 1;
}

void ftsm_law_default_config(ftsm_law_config_t *cfg)
{
    cfg->law = FTSM_LAW_FTSM;
    cfg->switching = FTSM_SWITCH_SGN;
    cfg->alpha1 = 1.75;
    cfg->alpha2 = 0.01;
    cfg->beta1 = 0.8;
    cfg->beta2 = 0.4;
    cfg->q1 = 9;
    cfg->p1 = 11;
    cfg->q2 = 7;
    cfg->p2 = 9;
    cfg->k1 = 6.8;
    cfg->k2 = 5.4;
    cfg->eta = 0.5;
    cfg->K = 1.0;
    cfg->phi = 0.05;
    cfg->mp = 2.24;
    cfg->mc = 2.7;
    cfg->l = 1.0;
    cfg->g = 9.8065;
    cfg->kT = 0.05;
    cfg->kb = 0.05;
    cfg->Ra = 0.8;
    cfg->r = 0.01;
    cfg->u_max = 10.0;
    cfg->theta_max = 1.0;
    cfg->singularity_margin = 0.05;
    cfg->e_floor = 1e-5;
    cfg->track_min = -0.1;
    cfg->track_max = 2.1;
    cfg->swing_limit = 1.0;
    cfg->estimate_velocity = 0;
    cfg->ts = 1e-3;
    cfg->cutoff_hz = 50.0;
    cfg->trapezoid_t1 = 1.5;
    cfg->trapezoid_t2 = 3.5;
}

static bool to_int32(double v, int32_t *out)
{
    /* NaN fails the comparisons, so the cast only sees values in range */
    if (!(v >= -2147483648.0 && v <= 2147483647.0) || v != (double)(int32_t)v) {
        return false;
    }
    *out = (int32_t)v;
    return true;
}

bool ftsm_law_config_from_values(const double *values, ftsm_law_config_t *cfg, ftsm_calibration_t *cal)
{
    ftsm_law_config_t c;
    const double *v = values;
    if (!to_int32(v[0], &c.law) || !to_int32(v[1], &c.switching) || !to_int32(v[6], &c.q1) ||
        !to_int32(v[7], &c.p1) || !to_int32(v[8], &c.q2) || !to_int32(v[9], &c.p2) ||
        !to_int32(v[30], &c.estimate_velocity) || !isfinite(v[35]) || v[35] == 0.0 ||
        !isfinite(v[36]) || !isfinite(v[37]) || v[37] == 0.0 || !isfinite(v[38])) {
        return false;
    }
    c.alpha1 = v[2];
    c.alpha2 = v[3];
    c.beta1 = v[4];
    c.beta2 = v[5];
    c.k1 = v[10];
    c.k2 = v[11];
    c.eta = v[12];
    c.K = v[13];
    c.phi = v[14];
    c.mp = v[15];
    c.mc = v[16];
    c.l = v[17];
    c.g = v[18];
    c.kT = v[19];
    c.kb = v[20];
    c.Ra = v[21];
    c.r = v[22];
    c.u_max = v[23];
    c.theta_max = v[24];
    c.singularity_margin = v[25];
    c.e_floor = v[26];
    c.track_min = v[27];
    c.track_max = v[28];
    c.swing_limit = v[29];
    c.ts = v[31];
    c.cutoff_hz = v[32];
    c.trapezoid_t1 = v[33];
    c.trapezoid_t2 = v[34];
    *cfg = c;
    cal->cart_gain = v[35];
    cal->cart_offset = v[36];
    cal->swing_gain = v[37];
    cal->swing_offset = v[38];
    return true;
}

static ftsm_cfg_status_t check_config(const ftsm_law_config_t *c)
{
    const double numbers[] = {
        c->alpha1, c->alpha2, c->beta1, c->beta2, c->k1, c->k2, c->eta, c->K, c->phi,
        c->mp, c->mc, c->l, c->g, c->kT, c->kb, c->Ra, c->r,
        c->u_max, c->theta_max, c->singularity_margin, c->e_floor,
        c->track_min, c->track_max, c->swing_limit, c->ts, c->cutoff_hz,
        c->trapezoid_t1, c->trapezoid_t2,
    };
    const double model[] = {c->mp, c->mc, c->l, c->g, c->kT, c->kb, c->Ra, c->r};
    size_t i;
    bool uses_alpha;
    bool uses_beta;
    double ends0;
    double ends1;
    double worst;

    if (c->law < FTSM_LAW_FTSM || c->law > FTSM_LAW_SMC || c->switching < FTSM_SWITCH_SGN ||
        c->switching > FTSM_SWITCH_SAT || (c->estimate_velocity != 0 && c->estimate_velocity != 1)) {
        return FTSM_CFG_LAW;
    }
    for (i = 0; i < sizeof numbers / sizeof numbers[0]; ++i) {
        if (!isfinite(numbers[i])) {
            return FTSM_CFG_NONFINITE;
        }
    }
    uses_alpha = c->law != FTSM_LAW_TSM;
    uses_beta = c->law != FTSM_LAW_SMC;
    if (!(c->k1 > 0.0 && c->k2 > 0.0 && c->eta > 0.0 && c->K > 0.0 && c->phi > 0.0) ||
        (uses_alpha && !(c->alpha1 > 0.0 && c->alpha2 > 0.0)) ||
        (uses_beta && !(c->beta1 > 0.0 && c->beta2 > 0.0))) {
        return FTSM_CFG_GAIN;
    }
    if (uses_beta && !(odd_positive(c->q1) && odd_positive(c->p1) && odd_positive(c->q2) &&
                       odd_positive(c->p2) && c->q1 < c->p1 && c->q2 < c->p2)) {
        return FTSM_CFG_EXPONENT;
    }
    if (c->k1 == c->k2) {
        return FTSM_CFG_K1_K2;
    }
    for (i = 0; i < sizeof model / sizeof model[0]; ++i) {
        if (!(model[i] > 0.0)) {
            return FTSM_CFG_MODEL;
        }
    }
    if (!(c->u_max > 0.0 && c->e_floor > 0.0 && c->theta_max > 0.0 && c->theta_max < FTSM_PI / 2.0 &&
          c->singularity_margin >= 0.0 && c->singularity_margin < 1.0)) {
        return FTSM_CFG_LIMITS;
    }
    /* k1 b1 + k2 b2 = a mp l (k1 l - k2 cos theta) / D, monotonic in |theta| on [0, pi/2) */
    ends0 = c->k1 * c->l - c->k2;
    ends1 = c->k1 * c->l - c->k2 * cos(c->theta_max);
    worst = ends0 * ends1 > 0.0 ? (fabs(ends0) < fabs(ends1) ? fabs(ends0) : fabs(ends1)) : 0.0;
    if (worst < c->singularity_margin * c->k1 * c->l) {
        return FTSM_CFG_CONDITION_14;
    }
    if (!(c->track_min < c->track_max && c->swing_limit > 0.0)) {
        return FTSM_CFG_TRACK;
    }
    if (!(c->ts > 0.0 && c->cutoff_hz > 0.0)) {
        return FTSM_CFG_ESTIMATOR;
    }
    if (!(c->trapezoid_t1 > 0.0 && c->trapezoid_t1 <= c->trapezoid_t2)) {
        return FTSM_CFG_TRAPEZOID;
    }
    return FTSM_CFG_OK;
}

const char *ftsm_law_config_error(ftsm_cfg_status_t status)
{
    switch (status) {
    case FTSM_CFG_OK:
        return "ok";
    case FTSM_CFG_LAW:
        return "law must be 0 (ftsm), 1 (tsm) or 2 (smc), switching 0 (sgn) or 1 (sat), "
               "estimate_velocity 0 or 1";
    case FTSM_CFG_NONFINITE:
        return "every gain, crane constant and limit must be a finite number";
    case FTSM_CFG_GAIN:
        return "k1, k2, eta, K, phi must be > 0, and alpha1, alpha2 (ftsm, smc) and beta1, beta2 "
               "(ftsm, tsm) too";
    case FTSM_CFG_EXPONENT:
        return "q1, p1, q2, p2 must be positive odd integers with q1 < p1 and q2 < p2 "
               "(e.g. 9/11, 7/9)";
    case FTSM_CFG_K1_K2:
        return "k1 and k2 must differ (paper eq. 13)";
    case FTSM_CFG_MODEL:
        return "crane constants mp, mc, l, g, kT, kb, Ra, r must be > 0";
    case FTSM_CFG_LIMITS:
        return "u_max and e_floor must be > 0, theta_max in (0, pi/2) rad, singularity_margin in [0, 1)";
    case FTSM_CFG_CONDITION_14:
        return "condition (14) fails: k1*l - k2*cos(theta) comes within singularity_margin*k1*l of zero "
               "for |theta| <= theta_max; choose k1 * l clearly above k2";
    case FTSM_CFG_TRACK:
        return "track_min must be below track_max, and swing_limit > 0 rad";
    case FTSM_CFG_ESTIMATOR:
        return "ts and cutoff_hz must be > 0";
    case FTSM_CFG_TRAPEZOID:
        return "the trapezoid needs 0 < trapezoid_t1 <= trapezoid_t2";
    default:
        return "unknown configuration status";
    }
}

void ftsm_est_init(ftsm_estimator_t *est, double ts, double cutoff_hz)
{
    est->ts = ts;
    est->tau = 1.0 / (2.0 * FTSM_PI * cutoff_hz);
    ftsm_est_reset(est);
}

void ftsm_est_reset(ftsm_estimator_t *est)
{
    est->last = 0.0;
    est->rate = 0.0;
    est->primed = 0;
}

double ftsm_est_update(ftsm_estimator_t *est, double q, double dt)
{
    double h;
    double raw;
    if (!isfinite(q)) {
        return est->rate;
    }
    if (!est->primed) {
        est->last = q;
        est->primed = 1;
        return 0.0;
    }
    h = dt > 0.0 ? dt : est->ts; /* NaN > 0 is false */
    raw = (q - est->last) / h;
    est->last = q;
    /* backward-Euler discretisation of tau y' + y = raw: stable for any cutoff and step */
    est->rate += h / (est->tau + h) * (raw - est->rate);
    return est->rate;
}

void ftsm_ref_eval(const ftsm_ref_t *ref, double t, double out[3])
{
    double a;
    double t1;
    double t2;
    double tau;
    double tf;
    double d;
    out[1] = 0.0;
    out[2] = 0.0;
    if (ref->kind != FTSM_REF_TRAPEZOID) {
        out[0] = t >= ref->t0 ? ref->target : ref->start;
        return;
    }
    t1 = ref->t1;
    t2 = ref->t2;
    a = (ref->target - ref->start) / (t1 * t2);
    tau = t - ref->t0;
    tf = t2 + t1;
    if (tau <= 0.0) {
        out[0] = ref->start;
    } else if (tau <= t1) {
        out[0] = ref->start + 0.5 * a * tau * tau;
        out[1] = a * tau;
        out[2] = a;
    } else if (tau <= t2) {
        out[0] = ref->start + 0.5 * a * t1 * t1 + a * t1 * (tau - t1);
        out[1] = a * t1;
    } else if (tau <= tf) {
        d = tau - t2;
        out[0] = ref->start + 0.5 * a * t1 * t1 + a * t1 * (t2 - t1) + a * t1 * d - 0.5 * a * d * d;
        out[1] = a * (t1 - d);
        out[2] = -a;
    } else {
        out[0] = ref->target;
    }
}

void ftsm_law_init(ftsm_law_t *law)
{
    ftsm_law_default_config(&law->cfg);
    law->configured = 0;
    law->r1 = law->r2 = law->a1 = law->a2 = law->b1 = law->b2 = law->k1l = law->den_min = 0.0;
    law->mpl = law->mpl2 = law->mt = law->a = law->c = 0.0;
    ftsm_est_init(&law->est_x, law->cfg.ts, law->cfg.cutoff_hz);
    ftsm_est_init(&law->est_theta, law->cfg.ts, law->cfg.cutoff_hz);
    law->ref.kind = FTSM_REF_STEP;
    law->ref.start = law->ref.target = law->ref.t0 = 0.0;
    law->ref.t1 = law->cfg.trapezoid_t1;
    law->ref.t2 = law->cfg.trapezoid_t2;
    law->pending_ref = law->ref;
    law->has_ref = 0;
    law->pending = 1;
    law->enabled = 0;
}

static void bind(ftsm_law_t *law, const ftsm_law_config_t *cfg)
{
    const ftsm_law_config_t *c = &law->cfg;
    law->cfg = *cfg;
    law->configured = 1;
    law->r1 = c->law != FTSM_LAW_SMC ? (double)c->q1 / (double)c->p1 : 0.0;
    law->r2 = c->law != FTSM_LAW_SMC ? (double)c->q2 / (double)c->p2 : 0.0;
    law->a1 = c->law != FTSM_LAW_TSM ? c->alpha1 : 0.0;
    law->a2 = c->law != FTSM_LAW_TSM ? c->alpha2 : 0.0;
    law->b1 = c->law != FTSM_LAW_SMC ? c->beta1 : 0.0;
    law->b2 = c->law != FTSM_LAW_SMC ? c->beta2 : 0.0;
    law->k1l = c->k1 * c->l;
    law->den_min = c->singularity_margin * law->k1l;
    law->mpl = c->mp * c->l;
    law->mpl2 = c->mp * c->l * c->l;
    law->mt = c->mp + c->mc;
    law->a = c->kT / (c->Ra * c->r);
    law->c = c->kT * c->kb / (c->Ra * c->r * c->r);
}

ftsm_cfg_status_t ftsm_law_configure(ftsm_law_t *law, const ftsm_law_config_t *cfg)
{
    const ftsm_cfg_status_t status = check_config(cfg);
    if (status != FTSM_CFG_OK) {
        return status;
    }
    bind(law, cfg);
    ftsm_est_init(&law->est_x, cfg->ts, cfg->cutoff_hz);
    ftsm_est_init(&law->est_theta, cfg->ts, cfg->cutoff_hz);
    ftsm_law_reset(law);
    return FTSM_CFG_OK;
}

ftsm_cfg_status_t ftsm_law_update(ftsm_law_t *law, const ftsm_law_config_t *cfg)
{
    const ftsm_cfg_status_t status = check_config(cfg);
    bool restart_estimators;
    if (status != FTSM_CFG_OK) {
        return status;
    }
    if (!law->configured) {
        return ftsm_law_configure(law, cfg);
    }
    /* as the controller node's parameter callback: new estimators only if their settings changed */
    restart_estimators = law->cfg.ts != cfg->ts || law->cfg.cutoff_hz != cfg->cutoff_hz ||
                         law->cfg.estimate_velocity != cfg->estimate_velocity;
    bind(law, cfg);
    if (restart_estimators) {
        ftsm_est_init(&law->est_x, cfg->ts, cfg->cutoff_hz);
        ftsm_est_init(&law->est_theta, cfg->ts, cfg->cutoff_hz);
    }
    return FTSM_CFG_OK;
}

void ftsm_law_enable(ftsm_law_t *law, bool enabled)
{
    law->enabled = enabled ? 1 : 0;
}

bool ftsm_law_set_target(ftsm_law_t *law, ftsm_ref_kind_t kind, double target)
{
    if (!(kind == FTSM_REF_STEP || kind == FTSM_REF_TRAPEZOID) || !isfinite(target) ||
        !(law->cfg.track_min <= target && target <= law->cfg.track_max)) {
        return false;
    }
    law->pending_ref.kind = kind;
    law->pending_ref.target = target;
    law->pending = 2; /* 1: hold, 2: move to pending_ref.target */
    return true;
}

void ftsm_law_reset(ftsm_law_t *law)
{
    ftsm_est_reset(&law->est_x);
    ftsm_est_reset(&law->est_theta);
    law->has_ref = 0;
    law->pending = 1;
}

void ftsm_law_terms(const ftsm_law_t *law, double theta, double x_dot, double theta_dot, double out[4])
{
    const double mp = law->cfg.mp;
    const double mc = law->cfg.mc;
    const double l = law->cfg.l;
    const double g = law->cfg.g;
    const double mpl = law->mpl;
    const double mpl2 = law->mpl2;
    const double s = sin(theta);
    const double co = cos(theta);
    const double D = mpl2 * (mc + mp * s * s);
    out[0] = (-mpl2 * law->c * x_dot + mp * mpl2 * s * (l * theta_dot * theta_dot + g * co)) / D;
    out[1] = (mpl * law->c * x_dot * co - mpl * s * (law->mt * g + mpl * co * theta_dot * theta_dot)) / D;
    out[2] = mpl2 * law->a / D;
    out[3] = -mpl * law->a * co / D;
}

double ftsm_counts_to_position(double raw, double gain, double offset)
{
    return (raw - offset) / gain;
}

int16_t ftsm_volts_to_mv(double volts)
{
    const double mv = volts * 1000.0;
    double whole;
    double frac;
    if (!(mv > -32768.5)) { /* also NaN */
        return mv != mv ? 0 : INT16_MIN;
    }
    if (mv >= 32767.5) {
        return INT16_MAX;
    }
    whole = (double)(int32_t)mv; /* truncates towards zero; exact in this range */
    frac = mv - whole;           /* exact: whole and mv are within 1 of each other */
    if (frac > 0.5 || (frac == 0.5 && ((int32_t)whole % 2) != 0)) {
        whole += 1.0;
    } else if (frac < -0.5 || (frac == -0.5 && ((int32_t)whole % 2) != 0)) {
        whole -= 1.0;
    }
    return (int16_t)whole;
}

static void set_out(ftsm_law_output_t *out, double u, double s1, double s2, double S, uint32_t guard)
{
    out->u = u;
    out->voltage_mv = ftsm_volts_to_mv(u);
    out->s1 = s1;
    out->s2 = s2;
    out->S = S;
    out->guard = guard;
}

void ftsm_law_compute(const ftsm_law_t *law, double x, double theta, double x_dot, double theta_dot,
                      double x_ref, double x_ref_dot, double x_ref_ddot, ftsm_law_output_t *out)
{
    const double k1 = law->cfg.k1;
    const double k2 = law->cfg.k2;
    double e1, de1, e2, de2, s1, s2, d1, d2, S, sw, u, ae1, ae2, fl1, fl2;
    double terms[4];

    out->x_ref = x_ref;
    out->x_ref_dot = x_ref_dot;
    out->x_dot = x_dot;
    out->theta_dot = theta_dot;
    /* one check for all inputs: a sum is finite only if every term is (and does not overflow) */
    if (!isfinite(x + theta + x_dot + theta_dot + x_ref + x_ref_dot + x_ref_ddot)) {
        set_out(out, 0.0, 0.0, 0.0, 0.0, FTSM_GUARD_NONFINITE_INPUT);
        return;
    }
    e1 = x - x_ref;
    de1 = x_dot - x_ref_dot;
    e2 = theta;
    de2 = theta_dot;
    s1 = de1 + law->a1 * e1;
    s2 = de2 + law->a2 * e2;
    d1 = law->a1 * de1;
    d2 = law->a2 * de2;
    if (law->b1 != 0.0) {
        ae1 = fabs(e1);
        ae2 = fabs(e2);
        s1 += law->b1 * sig_pow(e1, ae1, law->r1);
        s2 += law->b2 * sig_pow(e2, ae2, law->r2);
        fl1 = ae1 >= law->cfg.e_floor ? ae1 : law->cfg.e_floor;
        fl2 = ae2 >= law->cfg.e_floor ? ae2 : law->cfg.e_floor;
        d1 += law->b1 * law->r1 * pow(fl1, law->r1 - 1.0) * de1;
        d2 += law->b2 * law->r2 * pow(fl2, law->r2 - 1.0) * de2;
    }
    S = k1 * s1 + k2 * s2;
    /* k1 b1 + k2 b2 = a mp l (k1 l - k2 cos theta) / D with a positive factor: guard the bracket */
    if (fabs(law->k1l - k2 * cos(theta)) < law->den_min) {
        set_out(out, 0.0, s1, s2, S, FTSM_GUARD_SINGULAR);
        return;
    }
    ftsm_law_terms(law, theta, x_dot, theta_dot, terms);
    if (law->cfg.switching == FTSM_SWITCH_SAT) {
        sw = S / law->cfg.phi;
        sw = sw > 1.0 ? 1.0 : (sw < -1.0 ? -1.0 : sw);
    } else {
        sw = S > 0.0 ? 1.0 : (S < 0.0 ? -1.0 : 0.0);
    }
    u = -(k1 * (terms[0] + d1 - x_ref_ddot) + k2 * (terms[1] + d2) + law->cfg.eta * sw + law->cfg.K * S) /
        (k1 * terms[2] + k2 * terms[3]);
    if (!isfinite(u + S)) {
        set_out(out, 0.0, 0.0, 0.0, 0.0, FTSM_GUARD_NONFINITE_OUTPUT);
        return;
    }
    if (u > law->cfg.u_max) {
        set_out(out, law->cfg.u_max, s1, s2, S, FTSM_GUARD_SATURATED);
    } else if (u < -law->cfg.u_max) {
        set_out(out, -law->cfg.u_max, s1, s2, S, FTSM_GUARD_SATURATED);
    } else {
        set_out(out, u, s1, s2, S, 0u);
    }
}

void ftsm_law_step(ftsm_law_t *law, const ftsm_law_input_t *in, ftsm_law_output_t *out)
{
    const ftsm_law_config_t *c = &law->cfg;
    double x_dot = in->x_dot;
    double theta_dot = in->theta_dot;
    double ref[3] = {NAN, 0.0, 0.0};

    if (!law->configured) {
        set_out(out, 0.0, 0.0, 0.0, 0.0, FTSM_GUARD_UNCONFIGURED | (law->enabled ? 0u : FTSM_GUARD_DISABLED));
        out->x_ref = NAN;
        out->x_ref_dot = 0.0;
        out->x_dot = x_dot;
        out->theta_dot = theta_dot;
        return;
    }
    if (c->estimate_velocity) {
        x_dot = ftsm_est_update(&law->est_x, in->x, 0.0);
        theta_dot = ftsm_est_update(&law->est_theta, in->theta, 0.0);
    }
    if (law->pending && isfinite(in->x)) {
        /* the move starts where the cart is, now (controller node _start_move) */
        law->ref.kind = law->pending == 2 ? law->pending_ref.kind : FTSM_REF_STEP;
        law->ref.start = in->x;
        law->ref.target = law->pending == 2 ? law->pending_ref.target : in->x;
        law->ref.t0 = in->t;
        law->ref.t1 = c->trapezoid_t1;
        law->ref.t2 = c->trapezoid_t2;
        law->has_ref = 1;
        law->pending = 0;
    }
    if (law->has_ref) {
        ftsm_ref_eval(&law->ref, in->t, ref);
    }
    ftsm_law_compute(law, in->x, in->theta, x_dot, theta_dot, ref[0], ref[1], ref[2], out);
    if (isfinite(in->x) && !(c->track_min <= in->x && in->x <= c->track_max)) {
        out->u = 0.0;
        out->guard |= FTSM_GUARD_TRACK_LIMIT;
    }
    if (isfinite(in->theta) && fabs(in->theta) > c->swing_limit) {
        out->u = 0.0;
        out->guard |= FTSM_GUARD_SWING_LIMIT;
    }
    if (!law->enabled) {
        out->u = 0.0;
        out->guard |= FTSM_GUARD_DISABLED;
    }
    out->voltage_mv = ftsm_volts_to_mv(out->u);
}

void ftsm_law_step_adc(ftsm_law_t *law, const ftsm_calibration_t *cal, double t, uint16_t cart_adc,
                       uint16_t swing_adc, ftsm_law_output_t *out)
{
    ftsm_law_input_t in;
    in.t = t;
    in.x = ftsm_counts_to_position((double)cart_adc, cal->cart_gain, cal->cart_offset);
    in.theta = ftsm_counts_to_position((double)swing_adc, cal->swing_gain, cal->swing_offset);
    in.x_dot = 0.0; /* no tachometers: used only when estimate_velocity = 0 */
    in.theta_dot = 0.0;
    ftsm_law_step(law, &in, out);
}

size_t ftsm_law_sizeof(int which)
{
    switch (which) {
    case 0:
        return sizeof(ftsm_law_config_t);
    case 1:
        return sizeof(ftsm_law_t);
    case 2:
        return sizeof(ftsm_law_input_t);
    case 3:
        return sizeof(ftsm_law_output_t);
    case 4:
        return sizeof(ftsm_ref_t);
    case 5:
        return sizeof(ftsm_estimator_t);
    case 6:
        return sizeof(ftsm_calibration_t);
    default:
        return 0u;
    }
}

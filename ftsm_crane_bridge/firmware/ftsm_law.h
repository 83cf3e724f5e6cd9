/*
 * ftsm_law: the hierarchical sliding-mode anti-sway law on the MCU (see README.md).
 *
 * Portable C99, the twin of ftsm_crane_control (law.py, estimation.py, reference.py and the
 * controller node's guards): no malloc, no mutable globals, no HAL, and from libm only pow,
 * sin, cos and fabs (isfinite is a C99 macro, not a call). Every operation is written in the
 * order of the Python so that, with the same libm, results agree bit for bit; test/test_ftsm_law.c
 * and ftsm_crane_bridge/test/test_firmware_law.py check them against vectors made by Python.
 * Do not build it with -ffast-math: the non-finite guards need IEEE semantics.
 *
 * State conventions (as ftsm_crane_control/core/model.py):
 *   x [m] cart position, theta [rad] swing (0 hanging down), x_dot [m/s], theta_dot [rad/s],
 *   u [V] motor voltage. Errors e1 = x - x_d, e2 = theta.
 */
#ifndef FTSM_LAW_H
#define FTSM_LAW_H

#include <stdbool.h>
#include <stddef.h>
#include <stdint.h>

#ifdef __cplusplus
extern "C" {
#endif

#define FTSM_LAW_ABI_VERSION 2u /* bumped whenever a struct below changes */

/* Guard bits of ftsm_law_output_t.guard: the law's own (law.py Guard) ... */
#define FTSM_GUARD_SATURATED 0x0001u        /* |u| clipped to u_max */
#define FTSM_GUARD_NONFINITE_INPUT 0x0002u  /* NaN or inf in state or reference: 0 V */
#define FTSM_GUARD_SINGULAR 0x0004u         /* condition (14) margin not met: 0 V */
#define FTSM_GUARD_NONFINITE_OUTPUT 0x0008u /* arithmetic overflow: 0 V */
/* ... then the loop's (ftsm_crane_control/core/interface.py GUARD_*), same numbers ... */
#define FTSM_GUARD_DISABLED 0x0010u    /* law disabled: 0 V */
#define FTSM_GUARD_TRACK_LIMIT 0x0040u /* cart outside [track_min, track_max]: 0 V */
/* ... and the MCU's own. */
#define FTSM_GUARD_SWING_LIMIT 0x0100u  /* |theta| > swing_limit: 0 V */
#define FTSM_GUARD_UNCONFIGURED 0x0200u /* no valid configuration yet: 0 V */

typedef enum { FTSM_LAW_FTSM = 0, FTSM_LAW_TSM = 1, FTSM_LAW_SMC = 2 } ftsm_law_kind_t;
typedef enum { FTSM_SWITCH_SGN = 0, FTSM_SWITCH_SAT = 1 } ftsm_switching_t;
typedef enum { FTSM_REF_STEP = 0, FTSM_REF_TRAPEZOID = 1 } ftsm_ref_kind_t;

/* Result of ftsm_law_configure; ftsm_law_config_error() names the field and the fix. */
typedef enum {
    FTSM_CFG_OK = 0,
    FTSM_CFG_LAW,          /* law or switching not one of the enums */
    FTSM_CFG_NONFINITE,    /* a number is NaN or inf */
    FTSM_CFG_GAIN,         /* a gain the law uses is <= 0 */
    FTSM_CFG_EXPONENT,     /* q, p not positive odd integers with q < p */
    FTSM_CFG_K1_K2,        /* k1 == k2 (eq. 13) */
    FTSM_CFG_MODEL,        /* a crane constant is <= 0 */
    FTSM_CFG_LIMITS,       /* u_max, e_floor <= 0, theta_max outside (0, pi/2), margin outside [0, 1) */
    FTSM_CFG_CONDITION_14, /* k1 l - k2 cos(theta) comes too close to 0 on |theta| <= theta_max */
    FTSM_CFG_TRACK,        /* track_min >= track_max or swing_limit <= 0 */
    FTSM_CFG_ESTIMATOR,    /* ts or cutoff_hz <= 0 */
    FTSM_CFG_TRAPEZOID     /* not 0 < t1 <= t2 */
} ftsm_cfg_status_t;

/* Everything the MCU needs, in SI units; fixed size, no pointers (it can travel in a message). */
typedef struct {
    /* gains (law.py Gains) */
    int32_t law;       /* ftsm_law_kind_t */
    int32_t switching; /* ftsm_switching_t */
    double alpha1;     /* [1/s] FTSM, SMC */
    double alpha2;     /* [1/s] FTSM, SMC */
    double beta1;      /* FTSM, TSM */
    double beta2;      /* FTSM, TSM */
    int32_t q1, p1, q2, p2; /* odd, q < p: FTSM, TSM */
    double k1, k2;     /* weights of s1, s2 in S */
    double eta;        /* switching gain */
    double K;          /* proportional reaching gain [1/s] */
    double phi;        /* boundary-layer width of sat(S / phi) */
    /* the controller's nominal crane (model.py CraneParams) */
    double mp, mc, l, g; /* [kg] [kg] [m] [m/s^2] */
    double kT, kb, Ra, r; /* [N m/A] [V s/rad] [ohm] [m] */
    /* limits (law.py ControllerConfig, controller node) */
    double u_max;              /* [V] */
    double theta_max;          /* working swing range of condition (14) [rad] */
    double singularity_margin; /* min |k1 l - k2 cos theta| / (k1 l) */
    double e_floor;            /* floor of |e| inside |e|^(q/p - 1) [m or rad] */
    double track_min, track_max; /* soft track limits [m] */
    double swing_limit;        /* |theta| beyond which the MCU applies 0 V [rad] */
    /* velocity estimator (estimation.py) and references (reference.py) */
    int32_t estimate_velocity; /* 0: use the sample's velocities; 1: estimate from positions */
    double ts;                 /* sampling period [s] */
    double cutoff_hz;          /* low-pass cutoff of the velocity estimate [Hz] */
    double trapezoid_t1;       /* end of acceleration after the move starts [s] */
    double trapezoid_t2;       /* start of deceleration after the move starts [s] */
} ftsm_law_config_t;

/* A cart reference: x_d(t), x_d'(t), x_d''(t) from `start` at t0 to `target`. */
typedef struct {
    int32_t kind; /* ftsm_ref_kind_t */
    double start, target; /* [m] */
    double t0, t1, t2;    /* [s]; t1, t2 relative to t0, trapezoid only */
} ftsm_ref_t;

/* First-order low-pass of the backward difference (estimation.py VelocityEstimator). */
typedef struct {
    double ts;   /* [s] */
    double tau;  /* filter time constant [s] */
    double last; /* previous position */
    double rate; /* filtered rate */
    int32_t primed; /* 0 until the first finite sample */
} ftsm_estimator_t;

/* One sensor sample, calibrated (counts -> m, rad happens before, see README). */
typedef struct {
    double t;         /* sample time [s], monotonic */
    double x, theta;  /* [m] [rad] */
    double x_dot, theta_dot; /* [m/s] [rad/s]; ignored when estimate_velocity = 1 */
} ftsm_law_input_t;

typedef struct {
    double u;         /* voltage to apply [V]: finite, |u| <= u_max, 0 when a stopping guard fired */
    int16_t voltage_mv; /* u in the protocol's unit: nearest mV, ties to even, clamped to int16 */
    double s1, s2, S; /* sliding variables */
    double x_ref, x_ref_dot; /* reference used [m] [m/s]; NaN before the first finite x */
    double x_dot, theta_dot; /* velocities used [m/s] [rad/s] */
    uint32_t guard;   /* FTSM_GUARD_* bits */
} ftsm_law_output_t;

/* eq. 41, raw = gain * q + offset, as the bridge's calibration parameters (ftsm-crane calibrate). */
typedef struct {
    double cart_gain, cart_offset;   /* [counts/m] [counts] */
    double swing_gain, swing_offset; /* [counts/rad] [counts] */
} ftsm_calibration_t;

/* The law with everything derived from its configuration, the estimators and the move. */
typedef struct {
    ftsm_law_config_t cfg;
    int32_t configured;
    /* constants of the law, bound once (law.py SlidingModeController.__init__) */
    double r1, r2, a1, a2, b1, b2, k1l, den_min;
    /* constants of the crane terms (model.py terms_function) */
    double mpl, mpl2, mt, a, c;
    ftsm_estimator_t est_x, est_theta;
    ftsm_ref_t ref;
    int32_t has_ref;      /* 0 until a move started (x_ref is NaN) */
    int32_t pending;      /* a move waits for the next finite x */
    ftsm_ref_t pending_ref; /* kind and target of that move (start, t0 filled in then) */
    int32_t enabled;
} ftsm_law_t;

/* ---- configuration ---- */

/* The paper's Table 1 gains and crane, law.py's and the controller node's default limits. */
void ftsm_law_default_config(ftsm_law_config_t *cfg);
/* Check cfg; when valid, copy it into law, reset the estimators and hold the next position
 * (the law stays disabled or enabled as it was). When invalid the previous configuration is kept. */
ftsm_cfg_status_t ftsm_law_configure(ftsm_law_t *law, const ftsm_law_config_t *cfg);
/* A change at run time, as the controller node's parameter callback: the move in progress, the
 * enable state and (unless ts, cutoff_hz or estimate_velocity change) the estimators are kept;
 * trapezoid_t1/t2 apply to the next move. Refused: the previous configuration is kept. */
ftsm_cfg_status_t ftsm_law_update(ftsm_law_t *law, const ftsm_law_config_t *cfg);
/* One line naming what is wrong and how to fix it; "ok" for FTSM_CFG_OK. */
const char *ftsm_law_config_error(ftsm_cfg_status_t status);
/* Initialise an unconfigured, disabled law (its steps return 0 V with FTSM_GUARD_UNCONFIGURED). */
void ftsm_law_init(ftsm_law_t *law);

/* The configuration as it travels (protocol CONFIG_CHUNK, docs/protocol.md sec. 11): the 35 fields
 * of ftsm_law_config_t in declaration order, then cart_gain, cart_offset, swing_gain, swing_offset,
 * each a double (integers too, exactly). */
#define FTSM_LAW_CONFIG_VALUES 39u
/* Unpack those numbers; false (cfg, cal untouched) if an integer field is not an int32 value or a
 * calibration number is not finite (or a gain is 0).
 * The numbers themselves are checked by ftsm_law_configure / ftsm_law_update. */
bool ftsm_law_config_from_values(const double *values, ftsm_law_config_t *cfg, ftsm_calibration_t *cal);

/* ---- run time ---- */

void ftsm_law_enable(ftsm_law_t *law, bool enabled);
/* Start a move to target at the next sample with a finite x, from that x, at that time.
 * Refused (false, the current move kept) unless target is finite and within the track limits. */
bool ftsm_law_set_target(ftsm_law_t *law, ftsm_ref_kind_t kind, double target);
/* Hold the position of the next sample; forget the estimators' history. */
void ftsm_law_reset(ftsm_law_t *law);
/* One period: estimator, move start, reference, law, loop guards. */
void ftsm_law_step(ftsm_law_t *law, const ftsm_law_input_t *in, ftsm_law_output_t *out);
/* The same from raw ADC counts, as the MCU reads them: calibration (eq. 41), then ftsm_law_step
 * with estimated velocities (configure estimate_velocity = 1: the MCU has no tachometers). */
void ftsm_law_step_adc(ftsm_law_t *law, const ftsm_calibration_t *cal, double t, uint16_t cart_adc,
                       uint16_t swing_adc, ftsm_law_output_t *out);

/* ---- the pieces, for tests and for firmware that wants its own loop ---- */

/* law.py SlidingModeController.compute: the bare law for one state and reference
 * (out->x_ref, x_ref_dot, x_dot, theta_dot are the inputs copied). Needs a configured law. */
void ftsm_law_compute(const ftsm_law_t *law, double x, double theta, double x_dot, double theta_dot,
                      double x_ref, double x_ref_dot, double x_ref_ddot, ftsm_law_output_t *out);
/* model.py crane_terms: x'' = f1 + b1 u, theta'' = f2 + b2 u; out = {f1, f2, b1, b2}. */
void ftsm_law_terms(const ftsm_law_t *law, double theta, double x_dot, double theta_dot, double out[4]);
void ftsm_est_init(ftsm_estimator_t *est, double ts, double cutoff_hz);
void ftsm_est_reset(ftsm_estimator_t *est);
/* Feed one position; dt <= 0 (or NaN) means the nominal ts. Returns the filtered rate. */
double ftsm_est_update(ftsm_estimator_t *est, double q, double dt);
/* out = {x_d [m], x_d' [m/s], x_d'' [m/s^2]} at time t [s]. */
void ftsm_ref_eval(const ftsm_ref_t *ref, double t, double out[3]);

/* Potentiometer.from_raw: (raw - offset) / gain [m or rad]. */
double ftsm_counts_to_position(double raw, double gain, double offset);
/* protocol.py's voltage unit: round(volts * 1000) to nearest, ties to even, clamped to
 * -32768..32767 mV; NaN gives 0. */
int16_t ftsm_volts_to_mv(double volts);

/* sizeof of the structs, so a host loader (ctypes) can check its mirror of them. */
size_t ftsm_law_sizeof(int which); /* 0 config, 1 law, 2 input, 3 output, 4 ref, 5 estimator, 6 calibration */

#ifdef __cplusplus
}
#endif

#endif /* FTSM_LAW_H */

# Tuned by `ftsm-crane tune`: law ftsm, robust nominal (1 plant(s)), seed 1, population 20, 30 generations.
# Tuning run: step 0 -> 1.5 m, 10 s at 0.001 s. Fitness (1 x ITSE + penalties): start 0.561062, tuned 0.461738.
# Limits: voltage 9 V, residual swing 0.00714527 rad, TV(u) 1890.2 V.
ftsm_controller:
  ros__parameters:
    law: ftsm
    alpha1: 1.4112109438627969
    alpha2: 0.002922290640569256
    beta1: 2.0256265291327247
    beta2: 0.7069878256243565
    q1: 9
    p1: 11
    q2: 7
    p2: 9
    k1: 7.036110972135572
    k2: 5.148658176987555
    eta: 0.5
    K: 1.0
    switching: sgn
    phi: 0.05
    model:
      mp: 2.24
      mc: 2.7
      l: 1.0
      g: 9.8065
      kT: 0.05
      kb: 0.05
      Ra: 0.8
      r: 0.01
    u_max: 10.0
    theta_max: 1.0
    singularity_margin: 0.05
    e_floor: 1.0e-05

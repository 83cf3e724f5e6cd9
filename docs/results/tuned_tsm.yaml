# Tuned by `ftsm-crane tune`: law tsm, robust nominal (1 plant(s)), seed 1, population 16, 20 generations.
# Tuning run: step 0 -> 1.5 m, 10 s at 0.001 s. Fitness (1 x ITSE + 20 x residual swing [rad] + 0.05 x swing settling [s] + 0.0001 x TV(u) [V] + penalties): start 2.33989, tuned 1.50694.
# Limits: voltage 9 V, residual swing 0.0198941 rad, TV(u) 596.397 V.
ftsm_controller:
  ros__parameters:
    law: tsm
    alpha1: 1.75
    alpha2: 0.01
    beta1: 1.2522450528226259
    beta2: 0.029999999999999995
    q1: 9
    p1: 11
    q2: 7
    p2: 9
    k1: 13.638686103892354
    k2: 8.028147957277643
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

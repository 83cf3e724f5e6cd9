# Tuned by `ftsm-crane tune`: law ftsm, robust worst (12 plant(s)), seed 1, population 20, 30 generations.
# Tuning run: step 0 -> 1.5 m, 10 s at 0.001 s. Fitness (1 x ITSE + penalties): start 0.839461, tuned 0.709619.
# Limits: voltage 9 V, residual swing 0.00850131 rad, TV(u) 1890.2 V.
ftsm_controller:
  ros__parameters:
    law: ftsm
    alpha1: 0.6081195277806284
    alpha2: 0.004707153688855751
    beta1: 1.832621843169747
    beta2: 0.2174524603969024
    q1: 9
    p1: 11
    q2: 7
    p2: 9
    k1: 7.496817450574101
    k2: 6.086277466508711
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

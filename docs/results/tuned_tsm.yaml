# Tuned by `ftsm-crane tune`: law tsm, robust nominal (1 plant(s)), seed 1, population 24, 30 generations.
# Tuning run: step 0 -> 1.5 m, 10 s at 0.001 s. Fitness (ITSE + penalties): start 1.54831, tuned 0.312691.
# Voltage limit 9 V.
ftsm_controller:
  ros__parameters:
    law: tsm
    alpha1: 1.75
    alpha2: 0.01
    beta1: 2.570394175550115
    beta2: 0.05621615739217832
    q1: 9
    p1: 11
    q2: 7
    p2: 9
    k1: 0.3064352762957606
    k2: 0.21357246454468767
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

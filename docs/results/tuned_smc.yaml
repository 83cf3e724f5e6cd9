# Tuned by `ftsm-crane tune`: law smc, robust nominal (1 plant(s)), seed 1, population 24, 30 generations.
# Tuning run: step 0 -> 1.5 m, 10 s at 0.001 s. Fitness (ITSE + penalties): start 0.809336, tuned 0.314564.
# Voltage limit 9 V.
ftsm_controller:
  ros__parameters:
    law: smc
    alpha1: 3.158464748086661
    alpha2: 0.0028977316242628014
    beta1: 0.8
    beta2: 0.4
    q1: 9
    p1: 11
    q2: 7
    p2: 9
    k1: 0.2298255817541741
    k2: 0.1507780013116299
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

# Tuned by `ftsm-crane tune`: law ftsm, robust nominal (1 plant(s)), seed 1, population 20, 30 generations.
# Tuning run: step 0 -> 1.5 m, 10 s at 0.001 s. Fitness (1 x ITSE + 20 x residual swing [rad] + 0.05 x swing settling [s] + 0.0001 x TV(u) [V] + penalties): start 1.04969, tuned 0.765979.
# Limits: voltage 9 V.
ftsm_controller:
  ros__parameters:
    law: ftsm
    alpha1: 2.2365890015373853
    alpha2: 0.22113702598951465
    beta1: 1.301179425796879
    beta2: 0.33480652263420607
    q1: 9
    p1: 11
    q2: 7
    p2: 9
    k1: 22.941905946979823
    k2: 17.029141225808953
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

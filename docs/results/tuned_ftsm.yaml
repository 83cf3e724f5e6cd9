# Tuned by `ftsm-crane tune`: law ftsm, robust nominal (1 plant(s)), seed 1, population 24, 30 generations.
# Tuning run: step 0 -> 1.5 m, 10 s at 0.001 s. Fitness (1 x ITSE + 20 x residual swing [rad] + 0.05 x swing settling [s] + 0.0001 x TV(u) [V] + penalties): start 1.04969, tuned 0.796844.
# Limits: voltage 9 V, residual swing 0.00714527 rad, TV(u) 1890.2 V.
ftsm_controller:
  ros__parameters:
    law: ftsm
    alpha1: 1.4140714506406225
    alpha2: 0.5154976279089294
    beta1: 1.5688373973081184
    beta2: 0.024601438469556095
    q1: 9
    p1: 11
    q2: 7
    p2: 9
    k1: 19.287865979840298
    k2: 14.090091761242888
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

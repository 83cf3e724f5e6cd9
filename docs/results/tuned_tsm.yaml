# Tuned by `ftsm-crane tune`: law tsm, robust nominal (1 plant(s)), seed 1, population 20, 30 generations.
# Tuning run: step 0 -> 1.5 m, 10 s at 0.001 s. Fitness (1 x ITSE + penalties): start 1.54831, tuned 0.422704.
# Limits: voltage 9 V, residual swing 0.0198941 rad, TV(u) 596.397 V.
ftsm_controller:
  ros__parameters:
    law: tsm
    alpha1: 1.75
    alpha2: 0.01
    beta1: 3.709820986868288
    beta2: 0.4177771301415868
    q1: 9
    p1: 11
    q2: 7
    p2: 9
    k1: 21.81868868712698
    k2: 16.040255442691485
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

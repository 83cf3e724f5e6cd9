# Tuned by `ftsm-crane tune`: law ftsm, robust nominal (1 plant(s)), seed 1, population 20, 30 generations.
# Tuning run: step 0 -> 1.5 m, 10 s at 0.001 s. Fitness (1 x ITSE + penalties): start 0.561062, tuned 0.321367.
# Limits: voltage 9 V.
ftsm_controller:
  ros__parameters:
    law: ftsm
    alpha1: 0.10886337344625864
    alpha2: 0.004363657326978746
    beta1: 3.636157468890093
    beta2: 0.12669686474731742
    q1: 9
    p1: 11
    q2: 7
    p2: 9
    k1: 0.3817308228127753
    k2: 0.24995933624139455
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

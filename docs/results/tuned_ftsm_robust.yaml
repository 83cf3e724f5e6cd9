# Tuned by `ftsm-crane tune`: law ftsm, robust worst (12 plant(s)), seed 1, population 24, 30 generations.
# Tuning run: step 0 -> 1.5 m, 10 s at 0.001 s. Fitness (ITSE + penalties): start 0.84116, tuned 0.581263.
# Voltage limit 9 V.
# Chattering weight 0.0001 per volt of total variation of u.
ftsm_controller:
  ros__parameters:
    law: ftsm
    alpha1: 0.19142666799423777
    alpha2: 0.03587775579333252
    beta1: 4.691480120225833
    beta2: 0.017057411296165188
    q1: 9
    p1: 11
    q2: 7
    p2: 9
    k1: 4.915580809313118
    k2: 3.1535201870937186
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

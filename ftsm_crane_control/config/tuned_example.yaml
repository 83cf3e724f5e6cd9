# Example output of `ftsm-crane tune` (copied from docs/results/tuned_ftsm_smooth.yaml, made by `ftsm-crane results`):
# FTSM on the 1.5 m step, ITSE + 1e-4 x TV(u), voltage limit 9 V. Use: ftsm-crane simulate --params FILE.
# Tuned by `ftsm-crane tune`: law ftsm, robust nominal (1 plant(s)), seed 1, population 24, 30 generations.
# Tuning run: step 0 -> 1.5 m, 10 s at 0.001 s. Fitness (ITSE + penalties): start 0.750083, tuned 0.427256.
# Voltage limit 9 V.
# Chattering weight 0.0001 per volt of total variation of u.
/**:  # the node given this file, whatever its namespace or name (-r __ns:=/crane1, launch namespace:=crane1)
  ros__parameters:
    law: ftsm
    alpha1: 0.1987135037101266
    alpha2: 0.30416338457414405
    beta1: 4.745918219674353
    beta2: 0.006672200393301646
    q1: 9
    p1: 11
    q2: 7
    p2: 9
    k1: 21.895038349108635
    k2: 14.505289419750861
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

# The lab crane: Table 1 crane + LuGre friction, deadband, weaker drive, pivot damping,
# potentiometers on a 12-bit ADC with noise, 12-bit DAC, 1 kHz. For crane_sim, virtual_mcu and
# `ftsm-crane simulate --sim-params`. Written by `python -m ftsm_crane_sim.tools.experiments --fit`:
# plant.u_sat = 3.1968, crane.Ra = 1.2352, plant.friction_fc = 0.11192, plant.swing_damping = 0.0085134 fitted by least squares to the
# paper's experiment figures; they give ftsm_settling 4.064, peak_speed 0.7098, peak_swing 0.1558, residual_swing 0.006943, tsm_settling 5.417, smc_settling 4.26.
crane_sim:
  ros__parameters:
    crane:
      mp: 2.24
      mc: 2.7
      l: 1.0
      g: 9.8065
      kT: 0.05
      kb: 0.05
      Ra: 1.2351963854699677
      r: 0.01
    plant:
      friction: true
      friction_fc: 0.1119164584289133
      friction_fs: 0.13989557303614164
      friction_vs: 0.01
      friction_sigma0: 10000.0
      friction_sigma1: 100.0
      friction_sigma2: 0.0
      deadband: 0.2
      deadband_gain_pos: 1.0
      deadband_gain_neg: 1.0
      u_sat: 3.1968450282182395
      dac_bits: 12
      back_emf: true
      swing_damping: 0.008513449999845215
      cart_disturbance: 0.0
      payload_disturbance: 0.0
      disturbance_start: 1.0
      disturbance_duration: 0.0
    sensors:
      enabled: true
      adc_bits: 12
      cart_gain: 1800.0
      cart_offset: 200.0
      swing_gain: 869.0
      swing_offset: 2048.0
      noise_counts: 1.0
    dt: 0.001
    substeps: 1
    control_period: 0.001  # the MCU's 1 kHz loop: simulate and tune on this file run it too
    initial:
      x: 0.0
      theta: 0.0
    seed: 0
    mode: realtime
    lockstep_timeout: 0.5
    duration: 0.0
    wait_for_subscribers: 1
    start_delay: 0.25
    start_paused: false
    publish_clock: true
    cart_joint: cart
    swing_joint: swing
    qos_reliability: reliable
    qos_depth: 1
    diagnostics_period: 1.0
    trace_file: ''

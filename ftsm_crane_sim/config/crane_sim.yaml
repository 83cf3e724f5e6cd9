# The simulated crane. Defaults reproduce the paper's simulation: ideal sensors, no friction.
/**:  # the node given this file, whatever its namespace or name (-r __ns:=/crane1, launch namespace:=crane1)
  ros__parameters:
    crane:                  # the plant; may differ from the controller's model (robustness cases)
      mp: 2.24              # payload [kg]
      mc: 2.7               # cart [kg]
      l: 1.0                # rope [m]
      g: 9.8065             # [m/s^2]
      kT: 0.05              # [N m/A]
      kb: 0.05              # [V s/rad]
      Ra: 0.8               # [ohm]
      r: 0.01               # pinion radius [m]
    plant:
      friction: false       # LuGre cart friction (eq. 2)
      friction_fc: 0.4      # Coulomb [N]
      friction_fs: 0.5      # stiction [N]
      friction_vs: 0.01     # Stribeck velocity [m/s]
      friction_sigma0: 10000.0  # bristle stiffness [N/m]
      friction_sigma1: 100.0    # bristle damping [N s/m]
      friction_sigma2: 0.0      # extra viscous [N s/m]
      deadband: 0.0         # eq. 36 Delta [V]; 0 = off
      deadband_gain_pos: 1.0
      deadband_gain_neg: 1.0
      u_sat: 10.0           # amplifier range [V]
      dac_bits: 0           # 0 = ideal; 12 for the AD5726
      back_emf: true
      swing_damping: 0.0    # [N m s/rad]
      cart_disturbance: 0.0     # force pulse on the cart [N]
      payload_disturbance: 0.0  # horizontal force pulse on the payload [N]
      disturbance_start: 1.0    # [s]
      disturbance_duration: 0.0 # [s]; 0 = off
    sensors:
      enabled: false        # potentiometers + ADC (eq. 41); false = exact positions
      adc_bits: 12
      cart_gain: 1800.0     # zeta1 of the cart pot [counts/m]
      cart_offset: 200.0    # zeta2 [counts]
      swing_gain: 869.0     # [counts/rad]
      swing_offset: 2048.0  # [counts]
      noise_counts: 0.0     # ADC noise standard deviation [counts]
    # --- node only (crane_sim; the command-line tools ignore these) ---
    dt: 0.001               # integration step [s]
    substeps: 1             # RK4 steps per dt
    control_period: 0.005   # joint_states period = control period [s] (200 Hz), a whole multiple of dt;
                            # the controller's dt must match (its default does); 0.001 for 1 kHz
    initial:
      x: 0.0                # initial cart position [m]
      theta: 0.0            # initial swing [rad]
    seed: 0                 # sensor-noise seed
    mode: realtime          # realtime (wall clock) | lockstep (one step per voltage_cmd, deterministic)
    lockstep_timeout: 0.5   # lockstep: reuse the last command after this long without one [s]
    duration: 0.0           # stop by itself after this sim time [s]; 0 = run until stopped
    wait_for_subscribers: 1 # the clock starts when this many joint_states subscribers are matched
    start_delay: 0.25       # then wait this long [s], so late-matching readers miss no sample
    start_paused: false     # resume with `ros2 service call ~/pause std_srvs/srv/SetBool "{data: false}"`
    publish_clock: true     # sim time on clock: /clock at the root, /crane1/clock in /crane1 (use_sim_time)
    cart_joint: cart
    swing_joint: swing
    qos_reliability: reliable  # reliable | best_effort (joint_states, voltage_cmd)
    qos_depth: 1            # keep-last depth: only the newest sample matters
    diagnostics_period: 1.0 # [s]
    trace_file: ""          # CSV of every step written at exit (t, state, applied u, ...); "" = none

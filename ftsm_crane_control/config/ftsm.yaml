# FTSM controller with the paper's Table 1 gains (Singh & Ha). Units: SI, voltages in V.
/**:  # the node given this file, whatever its namespace or name (-r __ns:=/crane1, launch namespace:=crane1)
  ros__parameters:
    law: ftsm            # ftsm | tsm | smc
    switching: sgn       # sgn (paper) | sat (boundary layer of width phi)
    phi: 0.05
    alpha1: 1.75
    alpha2: 0.01
    beta1: 0.8
    beta2: 0.4
    q1: 9
    p1: 11
    q2: 7
    p2: 9
    k1: 6.8
    k2: 5.4
    eta: 0.5
    K: 1.0
    u_max: 10.0              # output clamp [V]
    theta_max: 1.0           # swing range where condition (14) must hold [rad]
    singularity_margin: 0.05 # min |k1 l - k2 cos(theta)| / (k1 l)
    e_floor: 1.0e-5          # floor of |e| in |e|^(q/p-1) [m, rad]
    model:                   # the controller's nominal crane (Table 1 + motor constants)
      mp: 2.24
      mc: 2.7
      l: 1.0
      g: 9.8065
      kT: 0.05
      kb: 0.05
      Ra: 0.8
      r: 0.01
    # --- node only (ftsm_controller; the command-line tools ignore these) ---
    enabled: false           # start enabled; otherwise 0 V until `ros2 service call ~/enable`
    initial_target: .nan     # cart target of a move started at the first state [m]; .nan = hold
    reference: step          # profile of that move: step | trapezoid
    trapezoid_t1: 1.5        # end of acceleration [s] (Table 3), also for target/trapezoid
    trapezoid_t2: 3.5        # start of deceleration [s] (Table 3)
    velocity_source: measured  # measured (JointState velocities) | estimated (from positions)
    velocity_cutoff_hz: 50.0 # low-pass of the estimated velocities [Hz]
    dt: 0.005                # nominal sample period [s] = crane_sim control_period; gaps > 1.5 dt are late
    state_timeout: 0.05      # wall-clock time without a state before 0 V [s]
    track_min: -0.1          # soft track limits [m]: outside them 0 V
    track_max: 2.1
    cart_joint: cart
    swing_joint: swing
    qos_reliability: reliable  # reliable | best_effort (joint_states, voltage_cmd, controller_state)
    qos_depth: 1             # keep-last depth: only the newest sample matters
    diagnostics_period: 1.0  # [s]

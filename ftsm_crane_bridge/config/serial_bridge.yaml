# The serial bridge to the crane's microcontroller (docs/protocol.md). Units: SI, voltages in V.
# Calibration defaults match the simulator's potentiometers (crane_sim.yaml sensors.*), so the
# virtual MCU works out of the box; for a real crane run `ftsm-crane calibrate` and use its file.
/**:  # the node given this file, whatever its namespace or name (-r __ns:=/crane1, launch namespace:=crane1)
  ros__parameters:
    port: /dev/ttyACM0        # serial device or pyserial URL; the virtual MCU prints its pty (or --link PATH)
    baud: 921600              # 8N1; a 1 kHz loop uses 22 % of it (docs/protocol.md sec. 4)
    sample_period_us: 1000    # the MCU's sampling period; the handshake refuses an MCU with another
    # Potentiometers, eq. 41: raw = gain * q + offset  (written by `ftsm-crane calibrate`)
    cart_gain: 1800.0         # zeta1 of the cart pot [counts/m]
    cart_offset: 200.0        # zeta2 [counts]
    swing_gain: 869.0         # zeta1 of the swing pot [counts/rad]
    swing_offset: 2048.0      # zeta2 [counts]
    velocity_cutoff_hz: 50.0  # velocities: backward difference + first-order low-pass at this cutoff [Hz]
    cart_joint: cart
    swing_joint: swing
    voltage_min: -10.0        # commands are clamped to [voltage_min, voltage_max] [V]; NaN/inf -> 0 V
    voltage_max: 10.0
    command_timeout: 0.04     # no voltage_cmd for this long: COMMAND(0 V, enable=0) [s]; below the MCU watchdog
    mcu_watchdog_timeout: 0.05  # the MCU's command watchdog [s] (firmware: 50 ms); command_timeout must be below
    late_threshold: 0.001     # a sample read more than this after it was taken counts as late [s]
    hello_interval: 0.1       # HELLO repeat until the MCU answers [s]
    handshake_timeout: 2.0    # no MCU HELLO for this long: close and reopen the port [s]
    heartbeat_period: 0.1     # HEARTBEAT when nothing else was sent for this long [s]
    sample_timeout: 0.25      # no SAMPLE for this long: handshake again [s]
    reconnect_min: 0.1        # retry delay after a failed open or a lost port [s] ...
    reconnect_max: 2.0        # ... doubling up to this [s]
    adc_bits: 12              # the MCU converter's resolution: a larger count is a corrupted frame, dropped
    auto_rearm: false         # after a link loss 0 V until ~/rearm; true resumes the move by itself
    qos_reliability: reliable # reliable | best_effort (joint_states, voltage_cmd), as the controller
    qos_depth: 1              # keep-last depth: only the newest sample matters
    diagnostics_period: 1.0   # [s]
    control_on: host          # host: forward voltage_cmd; mcu: the MCU runs the firmware law (docs/protocol.md sec. 11)
    controller_params: ""     # mcu mode: the controller's parameter file for the MCU law ("" = its defaults)
    mcu_swing_limit: 1.0      # mcu mode: |theta| beyond which the MCU applies 0 V [rad]
    mcu_ack_timeout: 1.0      # mcu mode: a run-time configuration not confirmed by the MCU by then is refused [s]
    autostart: false          # managed node: configure/activate by `ros2 lifecycle set` or the launch file

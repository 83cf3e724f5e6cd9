"""Names shared by every node and tool: topics, joints, message layouts. No ROS import here.

Topics are relative, so `--ros-args -r __ns:=/crane1` moves a whole crane into its namespace.
"""

from __future__ import annotations

from ftsm_crane_control.core.law import Guard

__all__ = [
    "JOINT_STATES", "VOLTAGE_CMD", "CONTROLLER_STATE", "DIAGNOSTICS", "TARGET_STEP", "TARGET_TRAPEZOID",
    "CART_JOINT", "SWING_JOINT", "CONTROLLER_STATE_LAYOUT", "CONTROLLER_STATE_LABEL", "CLOCK",
    "GUARD_DISABLED", "GUARD_STALE", "GUARD_TRACK_LIMIT", "GUARD_BAD_STATE", "CONTROL_PERIOD",
]

# Shipped sample = control period of the loop over ROS [s] (200 Hz): the simulator's control_period
# and the controller's dt. The paper's step moves by < 0.5 % from 1 ms to 5 ms sampling (1.1 % at
# 10 ms), and 5 ms is the rate that comes closest to holding real time on a busy 2-core machine
# (README, "Real-time loop"). 1 kHz: control_period 0.001 on the simulator and dt 0.001 on the controller.
CONTROL_PERIOD = 0.005

JOINT_STATES = "joint_states"  # sensor_msgs/JointState: position [m, rad], velocity [m/s, rad/s]
VOLTAGE_CMD = "voltage_cmd"  # std_msgs/Float64 [V]
CONTROLLER_STATE = "controller_state"  # std_msgs/Float64MultiArray, layout below
# rosgraph_msgs/Clock from the simulator. Relative: /clock at the root namespace, /crane1/clock in
# /crane1, so two simulated cranes (each its own time) never publish one /clock; a use_sim_time
# node beside a namespaced simulator remaps it: --ros-args -r /clock:=/crane1/clock.
CLOCK = "clock"
DIAGNOSTICS = "/diagnostics"  # diagnostic_msgs/DiagnosticArray (absolute, as ROS tools expect)
TARGET_STEP = "target/step"  # std_msgs/Float64: new step move to this cart position [m]
TARGET_TRAPEZOID = "target/trapezoid"  # std_msgs/Float64: trapezoidal move to this position [m]

CART_JOINT = "cart"  # default joint names (parameters of every node)
SWING_JOINT = "swing"

# Float64MultiArray data on CONTROLLER_STATE, in this order (labels also in layout.dim[0].label):
CONTROLLER_STATE_LAYOUT = (
    "stamp",  # sample time of the joint state it answers [s]
    "x_ref",  # [m]
    "x_ref_dot",  # [m/s]
    "s1",
    "s2",
    "S",
    "u",  # published voltage [V]
    "guard",  # ftsm_crane_control.core.law.Guard flags as a number (16 = disabled, 32 = stale state, ...)
)
CONTROLLER_STATE_LABEL = ",".join(CONTROLLER_STATE_LAYOUT)  # layout.dim[0].label; size = stride = 8

# Guard bits of the control loop around the law; every bit is defined once, in law.Guard.
GUARD_DISABLED = int(Guard.DISABLED)  # controller disabled: 0 V
GUARD_STALE = int(Guard.STALE)  # no state within state_timeout (wall clock): 0 V
GUARD_TRACK_LIMIT = int(Guard.TRACK_LIMIT)  # cart outside the soft track limits: 0 V
GUARD_BAD_STATE = int(Guard.BAD_STATE)  # stamp not newer than the previous one, or joints missing: 0 V

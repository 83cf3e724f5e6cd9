"""The processes that play the crane: crane_sim (a ROS 2 node) and the virtual microcontroller (a pty, no ROS)."""

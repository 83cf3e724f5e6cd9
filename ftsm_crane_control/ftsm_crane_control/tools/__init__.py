"""For launch files and the recorder: launch helpers, the bag writer, the URDF, robot_state_publisher."""

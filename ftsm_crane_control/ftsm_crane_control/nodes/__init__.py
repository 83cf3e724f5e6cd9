"""The ROS 2 nodes and what only they need (parameters, hot path, diagnostics); thin adapters over the core."""

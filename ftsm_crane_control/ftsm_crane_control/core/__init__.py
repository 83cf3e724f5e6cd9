"""The pure core: no rclpy, no plotting; everything here is tested without ROS."""

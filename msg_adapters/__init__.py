"""ROS message <-> numpy adapters: pure functions over message objects, no node, no rclpy.init."""

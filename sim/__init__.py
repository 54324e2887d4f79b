"""PyBullet Franka stand-in: arm, gripper, three depth cameras, scenes. Knows no ROS."""

"""Thin rclpy nodes of VoxAfford and their entry points: adapter -> core -> adapter."""

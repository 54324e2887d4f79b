"""Procedural shapes, affordance labels, data set generation and readers (no ROS)."""

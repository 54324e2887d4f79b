"""The Franka Emika Panda's joint names, shared by every layer: core, adapters, sim and nodes.

They are the names of the Panda URDF (pybullet_data's ``franka_panda/panda.urdf``) and of the
``joint_states`` a Franka driver publishes. This module imports nothing, so that message
adapters, the simulation and the ROS nodes can use it without pulling in the model code.
"""

from __future__ import annotations

#: The seven arm joints, base to flange: the order of every ``(7,)`` joint vector.
PANDA_JOINT_NAMES: tuple[str, ...] = tuple(f"panda_joint{i}" for i in range(1, 8))

#: The two gripper finger joints, each the opening of one finger in metres.
PANDA_FINGER_JOINT_NAMES: tuple[str, ...] = ("panda_finger_joint1", "panda_finger_joint2")

__all__ = ["PANDA_FINGER_JOINT_NAMES", "PANDA_JOINT_NAMES"]

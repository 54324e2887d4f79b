"""PyBullet Franka stand-in: arm, gripper, three depth cameras, scenes. Knows no ROS.

- :mod:`sim.world`: :class:`~sim.world.SimWorld`, a private DIRECT client with a Panda on a
  table, one of the paper's five objects, ground truth (pose, held, lifted, affordance mask).
- :mod:`sim.arm`: :class:`~sim.arm.ArmInterface` (what a real driver implements too) and
  :class:`~sim.arm.PyBulletArm`; every trajectory is limit-checked before it moves the arm.
- :mod:`sim.cameras`: the three Femto-Bolt-like depth cameras and the calibration file.
- :mod:`sim.objects`: mug, cup, fruit, ladle and pan meshes and bodies.
- :mod:`sim.pick`: open → approach → close → lift → slip check on any ``ArmInterface``.
"""

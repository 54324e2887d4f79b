"""PyBullet Franka stand-in: arm, gripper, three depth cameras, scenes. Knows no ROS.

- :mod:`sim.world`: :class:`~sim.world.SimWorld`, a private DIRECT client with a Panda on a
  table, a target object (one of the paper's five or a user's mesh), alone or in clutter, and
  ground truth (pose, held, lifted, affordance mask, the strict verdict on a grasp:
  :func:`~sim.world.judge_grasp`).
- :mod:`sim.arm`: :class:`~sim.arm.ArmInterface` (what a real driver implements too) and
  :class:`~sim.arm.PyBulletArm`; every trajectory is limit-checked before it moves the arm.
- :mod:`sim.cameras`: the three Femto-Bolt-like depth cameras and the calibration file.
- :mod:`sim.objects`: mug, cup, fruit, ladle and pan meshes and bodies.
- :mod:`sim.mesh_objects`: a user's OBJ / STL / URDF mesh with its labelled regions, checked
  (missing, empty, non-manifold, too large for the gripper) and convex-decomposed (VHACD, cached).
- :mod:`sim.runner`: the world on its own thread, paced to the wall clock (``sim_node``'s core).

The pick itself (open → approach → close → lift → slip check on any ``ArmInterface``) is
:mod:`voxafford_core.grasping.pick`.
"""

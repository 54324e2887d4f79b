# The closed-loop pick in simulation: `ros2 launch voxafford_ros demo.launch.py [object:=pan]`,
# and `make demo` (voxafford_ros.supervisor), which start the same nodes with these files.
# affordance_node reads config/affordance.yaml first, then its section here.
sim_node:
  ros__parameters:
    real_time_factor: 0.0      # simulate as fast as the CPU allows
    camera_rate_hz: 2.0        # camera clouds per simulated second
    publish_colour: true       # rgb in the clouds: the front end finds flat objects by colour
affordance_node:
  ros__parameters:
    perception:
      max_cloud_age_s: 2.0     # the simulated cameras render a few clouds a second
      camera_wait_s: 1.0       # and one after the other: wait for the rest of a capture
grasp_node:
  ros__parameters:
    ground_truth_topic: /sim_node/ground_truth  # verify the lift with the simulator's truth
    arm:
      result_topic: /sim_node/trajectory_result   # the simulated controller's verdicts
      gripper_result_topic: /sim_node/gripper_result

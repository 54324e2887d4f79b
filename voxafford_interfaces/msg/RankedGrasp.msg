# One grasp of grasp_node's ~/plan_grasps, checked but not executed.

# Gripper TCP pose (panda_grasptarget) in the base frame: z the approach into the object,
# y the closing direction of the fingers.
geometry_msgs/PoseStamped pose
# Expected distance between the finger contacts, metres.
float32 width
# Candidate ranking score (higher is better) and its antipodal quality in [0, 1].
float32 score
float32 quality
# True when IK reaches the pre-grasp, the grasp and the lift along straight lines within
# Franka's joint position limits.
bool ik_ok
# True when the approach (from the current state) and lift trajectories pass the velocity,
# acceleration and jerk limits and the transfer to the pre-grasp keeps the open hand clear of
# the cloud; false when IK failed (nothing to check).
bool limits_ok
# Arm joint positions at the grasp (rad, panda_joint1..7); empty when IK failed.
float64[] joint_positions
# Why a check failed, or a summary when both passed.
string message

"""affordance_node on a robot: three depth cameras, their calibration file, the shipped model.

    ros2 launch voxafford_ros affordance.launch.py calibration_file:=/path/to/cameras.yaml
    ros2 service call /affordance_node/detect_affordance \\
      voxafford_interfaces/srv/DetectAffordance "{query: 'grasp the mug by its handle'}"

Its parameters come from config/affordance.yaml (copy it and pass your own with
`ros2 run voxafford_ros affordance_node --ros-args --params-file FILE`); `--show-args` lists the
arguments. The description lives in voxafford_ros.system.
"""

from voxafford_ros.system import launch_description


def generate_launch_description():
    return launch_description("affordance")

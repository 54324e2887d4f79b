"""The closed-loop pick in simulation: sim_node, affordance_node and grasp_node.

    ros2 launch voxafford_ros demo.launch.py [object:=pan] [seed:=3] [checkpoint:=DIR]
    ros2 service call /grasp_node/pick voxafford_interfaces/srv/Pick \\
      "{query: 'grasp the mug by its handle'}"

`ros2 launch voxafford_ros demo.launch.py --show-args` lists the arguments. The nodes, their
parameter files (config/) and the arguments are described once, in voxafford_ros.system, which
`make demo` reads as well.
"""

from voxafford_ros.system import launch_description


def generate_launch_description():
    return launch_description("demo")

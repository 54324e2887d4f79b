# affordance_node on a robot: `ros2 launch voxafford_ros affordance.launch.py
# calibration_file:=cameras.yaml`, or `ros2 run voxafford_ros affordance_node --ros-args
# --params-file config/affordance.yaml -p perception.calibration_file:=cameras.yaml`.
# A starting point to copy and edit: the values are the defaults. The calibration file and the
# model (checkpoint, preset, device) are launch arguments. Every parameter, with its
# description: `ros2 param describe /affordance_node <name>`, or voxafford_core/perception/config.py.
affordance_node:
  ros__parameters:
    # The depth cameras' PointCloud2 topics (sensor-data QoS), synchronised approximately.
    cloud_topics: [/camera_0/points, /camera_1/points, /camera_2/points]
    use_tf: true               # extrinsics from TF when tf2_ros is installed, else the file
    samplings: 1               # >1: average that many samplings of the object (steadier masks)
    min_presence: 0.0          # >0: refuse requests the model judges the object does not afford
    category_hint: true        # a query that names no object is told what the object is
    llm_precision: auto        # bfloat16 where the CPU has it in hardware, else float32
    llm_compile: false         # true: new queries 5-15 % faster, the first waits ~0.5-2 min (g++)
    perception:
      base_frame: panda_link0  # the frame of the fused cloud and of every result
      sync_slop_s: 0.05        # clouds within this many seconds are one capture
      max_cloud_age_s: 0.5     # older clouds are skipped (a stalled camera is named)
      camera_wait_s: 0.25      # a request waits this long for a camera not in the set yet
      workspace_min: [0.2, -0.45, -0.05]  # crop box in base_frame (m)
      workspace_max: [0.85, 0.45, 0.45]
      voxel_size: 0.005        # downsampling (m)
      target_selection: nearest  # or largest: the default target when a request names none
      default_threshold: 0.5   # mask = score >= threshold when a request gives none

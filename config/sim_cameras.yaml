# Camera extrinsics for voxafford_core.perception (T_base_camera: p_base = R p + t)
base_frame: panda_link0
cameras:
  camera_0:
    frame_id: camera_0_optical_frame
    T_base_camera:
      translation:
      - 1.0945333323392337
      - 0.0
      - 0.5320907072649045
      rotation_xyzw:
      - -0.6408563820557885
      - -0.6408563820557885
      - 0.2988362387301199
      - 0.2988362387301199
  camera_1:
    frame_id: camera_1_optical_frame
    T_base_camera:
      translation:
      - 0.2524678628281382
      - 0.4633792542391511
      - 0.531774036578378
      rotation_xyzw:
      - -0.23644296300480322
      - 0.8824171510260543
      - -0.39287742804503417
      - 0.10527118956908338
  camera_2:
    frame_id: camera_2_optical_frame
    T_base_camera:
      translation:
      - 0.2524678628281379
      - -0.46337925423915094
      - 0.531774036578378
      rotation_xyzw:
      - -0.8824171510260543
      - 0.2364429630048035
      - -0.10527118956908352
      - 0.3928774280450341

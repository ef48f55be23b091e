# GrandTour (ANYmal D + Boxi) topic mapping for `limo-convert --source.type=bags --source.topics=...`.
# The same mapping is built into `--source.type=grandtour_bags`, declared in converters/grandtour_topics.py
# (tests/test_convert_bags.py checks that this file spells it out exactly).
cameras:
  front: {topic: /boxi/hdr/front/image_raw/compressed, camera_info: /boxi/hdr/front/camera_info}
  left: {topic: /boxi/hdr/left/image_raw/compressed, camera_info: /boxi/hdr/left/camera_info}
  right: {topic: /boxi/hdr/right/image_raw/compressed, camera_info: /boxi/hdr/right/camera_info}
poses:
  # DLIO odometry is the pose of the Hesai LiDAR (child frame hesai_lidar) in dlio_map. With /tf_static the
  # exact chain T_map_base = T_map_hesai T_hesai_base is used; without it the LiDAR's +90 deg yaw is removed
  # (yaw_base = yaw_dlio - pi/2) and the 0.38 m lever arm is ignored, as in the released LiMo code.
  dlio:
    type: odometry
    topic: /boxi/dlio/lidar_map_odometry
    base_frame: base
    correction: [0.0, 0.0, -1.5707963267948966]
  # ANYmal state estimator: odom -> base, about 20 Hz. Also the frame of the elevation maps.
  state_estimator:
    type: odometry
    topic: /anymal/state_estimator/odometry
    base_frame: base
pose: dlio
elevation:
  topic: /anymal/elevation_mapping/elevation_map_raw
  layer: elevation
  pose: state_estimator
# /tf and /tf_static are read when present (the defaults); naming them here would make them required:
# tf_topic: /tf
# tf_static_topic: /tf_static

# A robot's own ROS 1 topics for `limo-convert --source.type=bags --source.topics=configs/robot_ros_topics.yaml`:
# a recording of a limo-ros run (or any teleoperated drive) becomes LiMo training data. Edit the names to your
# robot's and record them, e.g.
#   rosbag record -O drive.bag /camera/image_raw/compressed /camera/camera_info /odom /tf /tf_static
#   limo-convert --source.type=bags --source.path=drive.bag --source.topics=configs/robot_ros_topics.yaml \
#       --writer.with_elevation=false --repo_id=me/my_robot_drives --root=data/my_robot_drives
# (keep the elevation section and drop --writer.with_elevation=false when the robot records a grid_map_msgs/GridMap).
# Every key is checked: a typo is an error naming the closest valid key; every topic named must be in the bags.
cameras:
  # CompressedImage or raw Image (rgb8, bgr8, mono8, ...). The CameraInfo gives the camera model of the
  # pictures; it is optional.
  front: {topic: /camera/image_raw/compressed, camera_info: /camera/camera_info}
poses:
  # nav_msgs/Odometry of the base (its child_frame_id). When the odometry is of another frame (a LiDAR, an IMU),
  # /tf_static gives the chain to base_frame, or `correction: [x, y, yaw]` (the base in that frame) does.
  odom:
    type: odometry
    topic: /odom
    base_frame: base_link
pose: odom
# elevation:                   # optional: grid_map_msgs/GridMap for geometric labels
#   topic: /elevation_mapping/elevation_map_raw
#   layer: elevation
#   pose: odom

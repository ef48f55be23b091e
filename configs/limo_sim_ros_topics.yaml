# limo-sim-ros's topics (its defaults, which are GrandTour's names for the camera and the odometry) for
#   limo-convert --source.type=bags --source.path=run.bag --source.topics=configs/limo_sim_ros_topics.yaml \
#       --writer.with_elevation=false --repo_id=me/limo_sim_runs --root=data/limo_sim_runs
# after `rosbag record -O run.bag /boxi/hdr/front/image_raw/compressed /boxi/hdr/front/camera_info \
#   /anymal/state_estimator/odometry /tf /tf_static` (README "On a robot"). The simulator has no elevation
# mapping, hence --writer.with_elevation=false (teleop labels only; geometric slots need a map).
cameras:
  front: {topic: /boxi/hdr/front/image_raw/compressed, camera_info: /boxi/hdr/front/camera_info}
  # with --env.cameras=[front,left,right] add (and record) the side cameras:
  # left: {topic: /boxi/hdr/left/image_raw/compressed, camera_info: /boxi/hdr/left/camera_info}
  # right: {topic: /boxi/hdr/right/image_raw/compressed, camera_info: /boxi/hdr/right/camera_info}
poses:
  # nav_msgs/Odometry odom -> base, at 50 Hz; also on /tf.
  odom:
    type: odometry
    topic: /anymal/state_estimator/odometry
    base_frame: base
pose: odom

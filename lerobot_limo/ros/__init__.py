"""LiMo on a ROS 1 robot: the local-planner node (``limo-ros``) and the closed-loop world as a ROS robot
(``limo-sim-ros``).

ROS 1 comes from Debian's packages (rospy, rosbag, the common messages; :data:`rospy_env.INSTALL_COMMAND`),
which install for the system Python. Only the modules of this package import ROS, and only after
:func:`rospy_env.import_rospy` has made the system's ROS modules visible; importing the package itself
or its configs (``lerobot_limo.ros.config``) needs no ROS.
"""

"""The options of ``limo-ros`` and ``limo-sim-ros`` (importable without ROS, so ``--help`` works anywhere).

Default topics are GrandTour's (lerobot_limo/sim/robot.py, configs/grandtour_topics.yaml) for the cameras
and the odometry, RViz's ``/move_base_simple/goal`` for goals and ``/cmd_vel`` for velocity commands (a
plain ``geometry_msgs/Twist``; GrandTour's ``/anymal/twist_command`` is a TwistStamped, so it is not
reused). Both commands share these defaults, so the two started with no flags drive together.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from lerobot_limo.control.follower import FollowerConfig
from lerobot_limo.sim.robot import (
    BASE_FRAME,
    ELEVATION_LAYER,
    ELEVATION_TOPIC,
    ODOM_FRAME,
    STATE_TOPIC,
    grandtour_camera_name,
    image_topic,
)

GOAL_TOPIC = "/move_base_simple/goal"
CMD_VEL_TOPIC = "/cmd_vel"
PATH_TOPIC = "/limo/path"
STATUS_TOPIC = "/limo/status"
EVENTS_TOPIC = "/limo_sim/events"


def camera_image_topic(camera: str) -> str:
    """GrandTour's compressed-image topic of a dataset camera (``front`` -> ``/boxi/hdr/front/...``)."""
    return image_topic(grandtour_camera_name(camera))


def camera_info_topic_beside(image_topic: str) -> str:
    """The CameraInfo topic of an image topic, as ROS camera drivers name it (``/cam/image_raw/compressed``
    and ``/cam/image_raw`` -> ``/cam/camera_info``; GrandTour's ``/boxi/hdr/front/camera_info``)."""
    base = image_topic.removesuffix("/compressed")
    return base.rsplit("/", 1)[0] + "/camera_info"


@dataclass
class CameraTopics:
    """The camera topics both commands share (their own docstrings say what each does with them), by
    dataset camera name: ``--topics.image`` (front), ``--topics.image_left``, ``--topics.image_right``."""

    image: str = camera_image_topic("front")
    image_left: str = camera_image_topic("left")
    image_right: str = camera_image_topic("right")

    def camera_topic(self, camera: str) -> str:
        return {"front": self.image, "left": self.image_left, "right": self.image_right}[camera]


@dataclass
class NodeTopics(CameraTopics):
    """Topics of ``limo-ros``.

    Args:
        image: front camera, ``sensor_msgs/CompressedImage`` or ``sensor_msgs/Image`` (rgb8, bgr8, mono8),
            the type read from the topic.
        image_left / image_right: the side cameras, subscribed only for a side-camera checkpoint.
        odometry: ``nav_msgs/Odometry`` of the robot: its ``header.frame_id`` is the odometry frame (paths
            and goals live there), its ``child_frame_id`` the robot frame.
        goal: ``geometry_msgs/PoseStamped`` goals (RViz's "2D Nav Goal") in the odometry or the robot frame.
        path: the planned ``nav_msgs/Path`` (50 waypoints in the odometry frame, stamped with the image's
            time).
        cmd_vel: ``geometry_msgs/Twist`` velocity commands of the follower; empty: no follower, paths only.
        status: ``std_msgs/String``, about once a second: replans/s, latency, stale inputs, goal (JSON).
        diagnostics: the same as a ``diagnostic_msgs/DiagnosticArray`` (level WARN while stopped for stale
            inputs); empty: none.
        elevation: ``grid_map_msgs/GridMap`` in the odometry frame, subscribed only for
            ``--policy.type=limo_planner`` (the geometric planner plans on it).
    """

    odometry: str = STATE_TOPIC
    goal: str = GOAL_TOPIC
    path: str = PATH_TOPIC
    cmd_vel: str = CMD_VEL_TOPIC
    status: str = STATUS_TOPIC
    diagnostics: str = "/diagnostics"
    elevation: str = ELEVATION_TOPIC


@dataclass
class LimoRosConfig:
    """``limo-ros`` options (ROS_MASTER_URI from the environment, as every ROS tool).

    The planner, as lerobot-eval takes it: ``--policy.path=DIR_OR_REPO`` (a LiMo checkpoint; any other
    ``--policy.<field>`` overrides its config), or ``--policy.type=limo_straight_line`` / ``limo_planner``
    (weight-free baselines; limo_planner plans on the elevation map of ``--topics.elevation``) or
    ``--policy.type=limo`` (random weights: for timing only), with ``--policy.<field>`` flags of that
    type. ``--policy.use_amp=true`` runs LiMo under bfloat16 autocast (on a CPU with native bf16).

    Args:
        device: "cpu" or "cuda" (overrides ``--policy.device``).
        topics: topic names (``--topics.image``, ``--topics.odometry``, ``--topics.goal``, ...).
        rate_hz: replanning rate (paper: 6 Hz); each replan takes the newest image only, so a slow step
            never builds a queue of stale images.
        control_hz: rate of the follower's Twist commands (zeros whenever it must stand still).
        stale_s: an image or odometry older than this (time since it arrived) stops the robot.
        elevation_stale_s: the same for the elevation map (limo_planner; maps come slower).
        elevation_layer: the GridMap layer limo_planner plans on.
        goal_radius_m: the goal is reached (and cleared: the robot stops) within this distance.
        follower: the lookahead path follower's limits and gains (``--follower.max_vx`` ...).
        threads: torch CPU threads (0: torch's default).
        node_name: the ROS node name.
        status_period_s: seconds between status lines.
    """

    device: str | None = None
    topics: NodeTopics = field(default_factory=NodeTopics)
    rate_hz: float = 6.0
    control_hz: float = 30.0
    stale_s: float = 0.5
    elevation_stale_s: float = 2.0
    elevation_layer: str = ELEVATION_LAYER
    goal_radius_m: float = 0.5
    follower: FollowerConfig = field(default_factory=FollowerConfig)
    threads: int = 0
    node_name: str = "limo_ros"
    status_period_s: float = 1.0

    def __post_init__(self):
        for name in (
            "rate_hz",
            "control_hz",
            "stale_s",
            "elevation_stale_s",
            "goal_radius_m",
            "status_period_s",
        ):
            if not getattr(self, name) > 0:
                raise ValueError(f"--{name} must be > 0, got {getattr(self, name)}")
        if self.threads < 0:
            raise ValueError(f"--threads must be >= 0, got {self.threads}")


@dataclass
class SimTopics(CameraTopics):
    """Topics of ``limo-sim-ros`` (defaults: limo-ros's).

    Args:
        image: front camera (``sensor_msgs/CompressedImage``, JPEG); its CameraInfo beside it.
        image_left / image_right: the side cameras, published when ``--env.cameras`` has them.
        odometry: ``nav_msgs/Odometry`` (``odom`` -> ``base``), also sent on /tf.
        cmd_vel: ``geometry_msgs/Twist`` commands it integrates.
        goal: where the episode's goal is published (``geometry_msgs/PoseStamped`` in ``odom``, latched);
            empty: not published (send goals yourself, e.g. from RViz).
        events: ``std_msgs/String`` JSON lines: start, collision, arrival, timeout (latched).
        elevation: the true height map around the robot, ``grid_map_msgs/GridMap`` in ``odom`` (layer
            ``elevation``), for ``limo-ros --policy.type=limo_planner``.
    """

    odometry: str = STATE_TOPIC
    cmd_vel: str = CMD_VEL_TOPIC
    goal: str = GOAL_TOPIC
    events: str = EVENTS_TOPIC
    elevation: str = ELEVATION_TOPIC


@dataclass
class SimRosConfig:
    """``limo-sim-ros`` options: one limo_nav episode (or several) as a ROS robot in real time.

    The world, as lerobot-eval's ``--env.type=limo_nav`` takes it: ``--env.difficulty=open``,
    ``--env.world_seed``, ``--env.cameras=[front,left,right]``, ``--env.image_height``, ...;
    ``--env.episode_time_s`` is the time limit, ``--env.success_radius_m`` the arrival radius.

    Args:
        seed: the episode seed (start pose and goal; the world too unless ``--env.world_seed`` is set).
        episodes: episodes to run one after another (0: keep going until stopped).
        topics: topic names (``--topics.image``, ``--topics.cmd_vel``, ...).
        camera_hz: camera frame rate.
        odometry_hz: odometry and /tf rate; the robot's motion is integrated at ``--env.control_hz``.
        jpeg_quality: JPEG quality of the compressed images.
        elevation_hz: rate of the elevation map (0: none).
        elevation_window_m: side of the square elevation map around the robot (m).
        cmd_timeout_s: a Twist older than this is dropped (the robot stands), as a robot's watchdog.
        odom_frame / base_frame: frame names (GrandTour's).
        start_delay_s: seconds between start-up and the first goal (subscribers connect meanwhile).
        node_name: the ROS node name.
    """

    seed: int = 0
    episodes: int = 1
    topics: SimTopics = field(default_factory=SimTopics)
    camera_hz: float = 10.0
    odometry_hz: float = 50.0
    jpeg_quality: int = 90
    elevation_hz: float = 2.0
    elevation_window_m: float = 12.0
    cmd_timeout_s: float = 0.5
    odom_frame: str = ODOM_FRAME
    base_frame: str = BASE_FRAME
    start_delay_s: float = 1.0
    node_name: str = "limo_sim"

    def __post_init__(self):
        for name in ("camera_hz", "odometry_hz", "cmd_timeout_s"):
            if not getattr(self, name) > 0:
                raise ValueError(f"--{name} must be > 0, got {getattr(self, name)}")
        if self.elevation_hz < 0 or self.elevation_window_m < 8.0:
            raise ValueError(
                f"--elevation_hz must be >= 0 and --elevation_window_m >= 8 (the planner's map), got "
                f"{self.elevation_hz}, {self.elevation_window_m}"
            )
        if self.episodes < 0:
            raise ValueError(f"--episodes must be >= 0, got {self.episodes}")
        if not 1 <= self.jpeg_quality <= 100:
            raise ValueError(f"--jpeg_quality must be in [1, 100], got {self.jpeg_quality}")
        if self.start_delay_s < 0:
            raise ValueError(f"--start_delay_s must be >= 0, got {self.start_delay_s}")

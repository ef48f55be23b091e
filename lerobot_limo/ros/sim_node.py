"""``limo-sim-ros``: the limo_nav world as a ROS 1 robot, in real time.

The world, start, goal, renderer, collision and success checks are `LimoNavEnv`'s (``--env.*`` as
lerobot-eval's limo_nav); instead of a policy's path per step, the robot integrates the Twist commands it
receives (`LimoNavEnv.drive` at ``--env.control_hz``, a command older than ``cmd_timeout_s`` counts as
zero). It publishes:

- the camera(s): ``sensor_msgs/CompressedImage`` (JPEG) and ``sensor_msgs/CameraInfo`` (the equidistant
  fisheye model of the renderer) at ``camera_hz``, frame ``hdr_<camera>``;
- ``nav_msgs/Odometry`` (``odom`` -> ``base``) and the same transform on /tf at ``odometry_hz``; the base to
  camera transforms on /tf_static (latched);
- the episode's goal as a ``geometry_msgs/PoseStamped`` in ``odom`` (latched), and events as JSON
  ``std_msgs/String`` lines (start, arrived, collision, timeout; latched).

The odometry frame is the world frame of the env. The time limit (``--env.episode_time_s``) counts from the
first velocity command, i.e. from when a planner is connected.
"""

from __future__ import annotations

import json
import logging
import signal
import threading
import time

import numpy as np

from lerobot_limo.envs.configuration import LimoNavConfig
from lerobot_limo.envs.limo_nav import LimoNavEnv
from lerobot_limo.ros import messages
from lerobot_limo.ros.config import SimRosConfig, camera_info_topic_beside
from lerobot_limo.ros.planner_node import keep_logging
from lerobot_limo.sim.robot import BASE_HEIGHT_ABOVE_GROUND_M, grandtour_camera_name
from lerobot_limo.transforms import matrix_from_se2

rospy = messages.rospy
from geometry_msgs.msg import PoseStamped, Twist  # noqa: E402
from nav_msgs.msg import Odometry  # noqa: E402
from sensor_msgs.msg import CameraInfo, CompressedImage  # noqa: E402
from std_msgs.msg import String  # noqa: E402
from tf2_msgs.msg import TFMessage  # noqa: E402

logger = logging.getLogger("limo-sim-ros")


class SimRobotNode:
    """The simulated robot; `run` returns the finished episodes' records (limo_nav's episode records)."""

    def __init__(self, config: SimRosConfig, env_config: LimoNavConfig):
        self.config = config
        self.env_config = env_config
        self.env = LimoNavEnv(env_config)
        self.lock = threading.Lock()
        self.stop_event = threading.Event()
        self.command: tuple[float, np.ndarray] | None = None  # (received monotonic, twist)
        self.first_command = threading.Event()
        self.velocity = np.zeros(3)

    # ---------------------------------------------------------------------------------------------------
    def _on_cmd(self, msg: Twist) -> None:
        twist = messages.twist_array(msg)
        if not np.isfinite(twist).all():
            logger.warning("a non-finite Twist on %s was ignored", self.config.topics.cmd_vel)
            return
        with self.lock:
            self.command = (time.monotonic(), twist)
        self.first_command.set()

    def _current_twist(self) -> np.ndarray:
        with self.lock:
            if self.command is None or time.monotonic() - self.command[0] > self.config.cmd_timeout_s:
                return np.zeros(3)
            return self.command[1].copy()

    def _event(self, name: str, **fields) -> None:
        ep = self.env.episode
        payload = {"event": name, "seed": ep.seed, "world_seed": ep.world_seed, **fields}
        self.events_pub.publish(String(data=json.dumps(payload)))

    # ---------------------------------------------------------------------------------------------------
    def _publish_static(self) -> None:
        stamp = rospy.Time.now()
        transforms = [
            messages.transform_message(
                self.config.base_frame, grandtour_camera_name(camera), stamp, renderer.camera.T_base_camera
            )
            for camera, renderer in self.env.renderers.items()
        ]
        self.tf_static_pub.publish(messages.tf_message(transforms))

    def _publish_odometry(self) -> None:
        cfg, ep = self.config, self.env.episode
        with self.lock:
            pose, z, velocity = ep.pose.copy(), float(ep.z), self.velocity.copy()
        stamp = rospy.Time.now()
        self.odom_pub.publish(
            messages.odometry_message(pose, velocity, z, cfg.odom_frame, cfg.base_frame, stamp)
        )
        transform = messages.transform_message(
            cfg.odom_frame, cfg.base_frame, stamp, matrix_from_se2(pose, z)
        )
        self.tf_pub.publish(messages.tf_message([transform]))

    def _elevation_loop(self) -> None:
        """The true height map in a window around the robot (what an elevation mapping would give)."""
        cfg = self.config
        period = 1.0 / cfg.elevation_hz
        next_tick = time.monotonic()
        while not self.stop_event.is_set():
            world = self.env.world
            with self.lock:
                pose = self.env.episode.pose.copy()
            res = world.resolution
            half = int(round(cfg.elevation_window_m / (2 * res)))
            centre = np.floor((pose[:2] - np.asarray(world.origin_xy)) / res).astype(int)
            nx, ny = world.height.shape
            i0, j0 = np.clip(centre - half, 0, [nx, ny])
            i1, j1 = np.clip(centre + half, 0, [nx, ny])
            if i1 > i0 and j1 > j0:
                origin = np.asarray(world.origin_xy) + np.array([i0, j0]) * res
                self.elevation_pub.publish(
                    messages.gridmap_message(
                        world.height[i0:i1, j0:j1], res, origin, cfg.odom_frame, rospy.Time.now()
                    )
                )
            next_tick = max(next_tick + period, time.monotonic())
            self.stop_event.wait(max(0.0, next_tick - time.monotonic()))

    def _camera_loop(self) -> None:
        cfg = self.config
        period = 1.0 / cfg.camera_hz
        next_tick = time.monotonic()
        while not self.stop_event.is_set():
            ep = self.env.episode
            with self.lock:
                pose, z = ep.pose.copy(), float(ep.z)
            stamp = rospy.Time.now()
            for camera, renderer in self.env.renderers.items():
                frame = grandtour_camera_name(camera)
                image = renderer.render(pose, z)  # BGR
                self.image_pubs[camera].publish(
                    messages.compressed_image_message(image, frame, stamp, cfg.jpeg_quality)
                )
                self.info_pubs[camera].publish(
                    messages.camera_info_message(renderer.camera.camera_info(), frame, stamp)
                )
            next_tick = max(next_tick + period, time.monotonic())
            self.stop_event.wait(max(0.0, next_tick - time.monotonic()))

    # ---------------------------------------------------------------------------------------------------
    def _episode(self, seed: int) -> dict | None:
        cfg, env = self.config, self.env
        with self.lock:
            env.reset(seed=seed)
        ep = env.episode
        goal = PoseStamped(pose=messages.se2_pose(ep.goal, ep.z - BASE_HEIGHT_ABOVE_GROUND_M))
        goal.header.frame_id, goal.header.stamp = cfg.odom_frame, rospy.Time.now()
        start = [round(float(v), 3) for v in ep.start]
        target = [round(float(v), 3) for v in ep.goal]
        if self.stop_event.wait(cfg.start_delay_s):
            return None
        if cfg.topics.goal:
            self.goal_pub.publish(goal)
        self._event("start", start=start, goal=target, geodesic_m=round(ep.geodesic_m, 3))
        logger.info(
            "episode %d: start %s, goal %s in %s (%.1f m geodesic)",
            seed,
            start,
            target,
            cfg.odom_frame,
            ep.geodesic_m,
        )
        control_dt = 1.0 / self.env_config.control_hz
        odom_every = max(1, round(self.env_config.control_hz / cfg.odometry_hz))
        ground_every = max(1, round(self.env_config.control_hz / self.env_config.fps))
        started, tick, outcome = None, 0, None
        next_tick = time.monotonic()
        while not self.stop_event.is_set():
            if started is None and self.first_command.is_set():
                started = time.monotonic()
            twist = self._current_twist()
            with self.lock:
                self.velocity = twist
                outcome = env.drive(twist, control_dt)
                if tick % ground_every == 0:
                    env.follow_ground()
            if tick % odom_every == 0 or outcome is not None:
                self._publish_odometry()
            tick += 1
            elapsed = 0.0 if started is None else time.monotonic() - started
            if outcome is None and elapsed >= self.env_config.episode_time_s:
                outcome = "timeout"
            if outcome is not None:
                break
            next_tick += control_dt
            self.stop_event.wait(max(0.0, next_tick - time.monotonic()))
        if outcome is None:
            return None
        with self.lock:
            ep.steps = max(1, round(elapsed * self.env_config.fps))
            record = env.finish(outcome)
        name = {"success": "arrived", "collision": "collision", "timeout": "timeout"}[outcome]
        self._event(
            name,
            pose=[round(float(v), 3) for v in ep.pose],
            goal=target,
            time_s=round(elapsed, 2),
            distance_driven_m=round(record["distance_driven_m"], 3),
            final_distance_m=round(record["final_distance_m"], 3),
            spl=round(record["spl"], 4),
        )
        logger.info(
            "episode %d: %s after %.1f s, %.1f m driven, %.2f m from the goal, SPL %.2f",
            seed,
            name,
            elapsed,
            record["distance_driven_m"],
            record["final_distance_m"],
            record["spl"],
        )
        return record

    def run(self) -> list[dict]:
        cfg, topics = self.config, self.config.topics
        rospy.init_node(cfg.node_name, anonymous=False, disable_signals=True)
        keep_logging(logger)
        self.image_pubs, self.info_pubs = {}, {}
        for camera in self.env_config.cameras:
            image_topic = topics.camera_topic(camera)
            info_topic = camera_info_topic_beside(image_topic)
            self.image_pubs[camera] = rospy.Publisher(image_topic, CompressedImage, queue_size=2)
            self.info_pubs[camera] = rospy.Publisher(info_topic, CameraInfo, queue_size=2)
        self.odom_pub = rospy.Publisher(topics.odometry, Odometry, queue_size=10)
        self.tf_pub = rospy.Publisher("/tf", TFMessage, queue_size=10)
        self.tf_static_pub = rospy.Publisher("/tf_static", TFMessage, queue_size=2, latch=True)
        self.goal_pub = (
            rospy.Publisher(topics.goal, PoseStamped, queue_size=2, latch=True) if topics.goal else None
        )
        self.events_pub = rospy.Publisher(topics.events, String, queue_size=10, latch=True)
        rospy.Subscriber(topics.cmd_vel, Twist, self._on_cmd, queue_size=2)
        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, lambda *_: self.stop_event.set())
        records: list[dict] = []
        with self.lock:
            self.env.reset(seed=cfg.seed)
        self._publish_static()
        self._publish_odometry()
        camera = threading.Thread(target=self._camera_loop, name="limo-sim-camera", daemon=True)
        camera.start()
        if cfg.elevation_hz > 0:
            self.elevation_pub = rospy.Publisher(topics.elevation, messages.RawGridMap, queue_size=1)
            threading.Thread(target=self._elevation_loop, name="limo-sim-elevation", daemon=True).start()
        logger.info(
            "world %s (%s), cameras %s on %s; odometry %s; commands from %s",
            self.env.episode.world_seed,
            self.env_config.difficulty,
            list(self.env_config.cameras),
            ", ".join(topics.camera_topic(c) for c in self.env_config.cameras),
            topics.odometry,
            topics.cmd_vel,
        )
        index = 0
        while not self.stop_event.is_set() and (cfg.episodes == 0 or index < cfg.episodes):
            record = self._episode(cfg.seed + index)
            if record is None:
                break
            records.append(record)
            index += 1
        self.stop_event.set()
        camera.join(timeout=2.0)
        rospy.signal_shutdown("limo-sim-ros stopped")
        return records

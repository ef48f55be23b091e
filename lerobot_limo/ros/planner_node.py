"""``limo-ros``: LiMo as a ROS 1 local planner (paper IV-D: closed loop at 6 Hz, a lookahead follower).

Inputs: the camera image(s) (CompressedImage or Image, the type read from each message's connection),
nav_msgs/Odometry (its ``header.frame_id`` is the odometry frame, its ``child_frame_id`` the robot frame)
and geometry_msgs/PoseStamped goals in either of those two frames. Outputs: nav_msgs/Path (the policy's 50
waypoints in the odometry frame, stamped with the image's time) and, with a cmd_vel topic, Twist commands
from `lerobot_limo.control.PathFollower` at ``control_hz``.

Threads: ROS callbacks only store the newest message of each topic (receipt time and raw bytes; nothing is
queued); the planner thread wakes at ``rate_hz``, decodes the newest image(s), expresses the goal in the
robot frame at the image's time (odometry interpolated at the image stamp) and plans; the control thread
publishes the follower's Twist, or zeros when there is no goal, the goal is reached (it is then cleared),
an image or the odometry is older than ``stale_s``, or there is no path yet. On SIGINT/SIGTERM it sends
zeros and leaves.
"""

from __future__ import annotations

import collections
import json
import logging
import math
import signal
import statistics
import threading
import time
from dataclasses import dataclass

import numpy as np

from lerobot_limo import se2
from lerobot_limo.control import PathFollower
from lerobot_limo.gridmap import robot_centric_crop
from lerobot_limo.ros import messages
from lerobot_limo.ros.config import LimoRosConfig
from lerobot_limo.runtime.sources import InputError

rospy = messages.rospy
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue  # noqa: E402
from geometry_msgs.msg import PoseStamped, Twist  # noqa: E402
from nav_msgs.msg import Odometry, Path  # noqa: E402
from std_msgs.msg import String  # noqa: E402

logger = logging.getLogger("limo-ros")
ODOMETRY_HISTORY = 400  # odometry messages kept to look up the pose at an image's time (8 s at 50 Hz)


@dataclass
class Latest:
    """The newest message of a topic and when it arrived (monotonic seconds)."""

    received: float
    message: object


def keep_logging(*loggers: logging.Logger) -> None:
    """Show these loggers' lines on stderr after ``rospy.init_node``, whose logging set-up disables every
    logger created before it and routes the rest to its log files."""
    for log in loggers:
        log.disabled = False
        if not any(getattr(h, "_limo", False) for h in log.handlers):
            handler = logging.StreamHandler()
            handler.setFormatter(logging.Formatter(f"{log.name}: %(message)s"))
            handler._limo = True
            log.addHandler(handler)
        log.setLevel(logging.INFO)
        log.propagate = False


def _frame(name: str) -> str:
    return name.lstrip("/")


class LocalPlannerNode:
    """The node; `run` blocks until SIGINT/SIGTERM or ROS shutdown.

    Args:
        config: the parsed ``limo-ros`` options.
        planner: ``planner(views, goal) -> (50, 3)`` (`lerobot_limo.ros.planners.PolicyPlanner`).
        cameras: the cameras the planner needs, in its order (a topic each).
    """

    def __init__(self, config: LimoRosConfig, planner, cameras: tuple[str, ...] = ("front",)):
        self.config = config
        self.planner = planner
        self.cameras = tuple(cameras)
        self.lock = threading.Lock()
        self.stop_event = threading.Event()
        self.new_image = threading.Event()
        self.images: dict[str, Latest | None] = dict.fromkeys(self.cameras)
        self.odometry: Latest | None = None  # message: (stamp_s, pose)
        self.needs_elevation = bool(getattr(planner, "needs_elevation", False))
        self.elevation: Latest | None = None  # message: a RawGridMap
        self.history: collections.deque = collections.deque(maxlen=ODOMETRY_HISTORY)
        self.odom_frame: str | None = None
        self.base_frame: str | None = None
        self.goal: np.ndarray | None = None  # in the odometry frame
        self.pending_goal: PoseStamped | None = None
        self.plan: tuple[np.ndarray, np.ndarray] | None = None  # (planning pose in odom, path in robot frame)
        self.follower = PathFollower(config.follower)
        self.last_planned: object | None = None
        self.replan_times: collections.deque = collections.deque(maxlen=200)
        self.latencies_ms: collections.deque = collections.deque(maxlen=50)
        self.compute_ms: collections.deque = collections.deque(maxlen=50)
        self.last_twist = np.zeros(3)
        self.stop_reason = "no goal"
        self._last_warning = ("", -math.inf)

    # ---------------------------------------------------------------------------------------------------
    # ROS callbacks: store the newest message only.
    def _on_image(self, message, camera: str) -> None:
        with self.lock:
            self.images[camera] = Latest(time.monotonic(), message)
        if camera == self.cameras[0]:
            self.new_image.set()

    def _on_elevation(self, message) -> None:
        with self.lock:
            self.elevation = Latest(time.monotonic(), message)

    def _on_odometry(self, msg: Odometry) -> None:
        pose = messages.pose_se2(msg.pose.pose)
        stamp = messages.stamp_s(msg.header.stamp)
        if stamp <= 0:  # unstamped odometry: its arrival time
            stamp = rospy.get_time()
        with self.lock:
            self.odometry = Latest(time.monotonic(), (stamp, pose))
            if self.history and stamp < self.history[-1][0]:  # time went backwards (a bag replayed again)
                self.history.clear()
            if not self.history or stamp > self.history[-1][0]:
                self.history.append((stamp, pose))
            self.odom_frame = _frame(msg.header.frame_id)
            self.base_frame = _frame(msg.child_frame_id)
            pending, self.pending_goal = self.pending_goal, None
        if pending is not None:  # a goal that came before the first odometry (e.g. a latched one)
            self._on_goal(pending)

    def _on_goal(self, msg: PoseStamped) -> None:
        frame = _frame(msg.header.frame_id)
        goal = messages.pose_se2(msg.pose)
        with self.lock:
            if self.odometry is None:
                self.pending_goal = msg
                logger.info("goal in frame '%s' held until the first odometry names the frames", frame)
                return
            if frame == self.odom_frame:
                refusal = None
                self.goal = goal
            elif frame == self.base_frame:
                refusal = None
                stamp = messages.stamp_s(msg.header.stamp)
                self.goal = se2.compose(self._pose_at(stamp) if stamp > 0 else self.odometry.message[1], goal)
            else:
                refusal = (
                    f"goal in frame '{frame}' refused: the frames known are '{self.odom_frame}' (odometry) and "
                    f"'{self.base_frame}' (robot); stopping"
                )
            if refusal is not None:
                self.goal = None
            self.plan = None
            self.follower.reset()
        if refusal is not None:
            logger.warning(refusal)
        else:
            logger.info("new goal [%.2f, %.2f, %.2f] in %s", *self.goal, self.odom_frame)

    # ---------------------------------------------------------------------------------------------------
    def _pose_at(self, stamp: float) -> np.ndarray:
        """The odometry pose at ``stamp`` (interpolated; the nearest end outside the history)."""
        times = np.array([t for t, _ in self.history])
        poses = np.array([p for _, p in self.history])
        if len(times) < 2 or stamp <= times[0]:
            return poses[0].copy()
        if stamp >= times[-1]:
            return poses[-1].copy()
        return se2.interpolate_poses(times, poses, np.array([stamp]))[0]

    def _stale(self, now: float) -> list[str]:
        """The inputs that are missing or older than the stale limit, with their age."""
        limit = self.config.stale_s
        stale = []
        for name, latest in [
            *(("image " + c, self.images[c]) for c in self.cameras),
            ("odometry", self.odometry),
        ]:
            if latest is None:
                stale.append(f"{name} (none yet)")
            elif now - latest.received > limit:
                stale.append(f"{name} ({now - latest.received:.1f} s old)")
        if self.needs_elevation:
            if self.elevation is None:
                stale.append("elevation map (none yet)")
            elif now - self.elevation.received > self.config.elevation_stale_s:
                stale.append(f"elevation map ({now - self.elevation.received:.1f} s old)")
        return stale

    def _decode(self, camera: str, latest: Latest):
        """(the image's header stamp, RGB) of the newest message of a camera."""
        topic = self.config.topics.camera_topic(camera)
        kind = latest.message._connection_header.get("type", "")
        if kind not in messages.IMAGE_TYPES:
            raise InputError(
                f"topic {topic} carries {kind or 'an unknown type'}; expected one of {sorted(messages.IMAGE_TYPES)}"
            )
        message = messages.IMAGE_TYPES[kind]().deserialize(latest.message._buff)
        return messages.decode_image(message, topic)

    # ---------------------------------------------------------------------------------------------------
    def _robot_centric_map(self, latest: Latest, pose: np.ndarray, odom_frame: str) -> np.ndarray:
        """The newest elevation map as the planner's 200 x 200 robot-centric crop at ``pose``."""
        topic = self.config.topics.elevation
        gridmap, frame = messages.decode_gridmap(latest.message, self.config.elevation_layer, topic)
        if _frame(frame) != odom_frame:
            raise InputError(
                f"topic {topic}: the elevation map is in frame '{frame}'; limo-ros needs it in the odometry frame "
                f"'{odom_frame}'"
            )
        return robot_centric_crop(gridmap, pose)

    def _plan_once(self) -> None:
        with self.lock:
            goal, front = self.goal, self.images[self.cameras[0]]
            images = [self.images[c] for c in self.cameras]
            if goal is None or front is None or front is self.last_planned or self._stale(time.monotonic()):
                return
            self.last_planned = front
        views, header_stamp = [], None
        for camera, latest in zip(self.cameras, images, strict=True):
            image_stamp, rgb = self._decode(camera, latest)
            header_stamp = image_stamp if header_stamp is None else header_stamp
            views.append(rgb)
        stamp = messages.stamp_s(header_stamp)
        if stamp <= 0:  # an unstamped camera: the path is of the newest pose, stamped now
            header_stamp = rospy.Time.now()
        started = time.monotonic()
        with self.lock:
            pose = self._pose_at(stamp) if stamp > 0 else self.odometry.message[1]
            odom_frame, elevation = self.odom_frame, self.elevation
        if self.needs_elevation:
            path = self.planner(
                views, se2.relative(pose, goal), self._robot_centric_map(elevation, pose, odom_frame)
            )
        else:
            path = self.planner(views, se2.relative(pose, goal))
        if not np.isfinite(path).all():
            self._warn("the policy returned non-finite waypoints; the path is dropped")
            return
        self.path_pub.publish(messages.path_message(se2.compose(pose[None], path), odom_frame, header_stamp))
        done = time.monotonic()
        with self.lock:
            if self.goal is goal:  # a goal that changed meanwhile keeps its own (empty) plan
                self.plan = (pose, path)
                self.follower.set_path(path)
            self.replan_times.append(done)
            self.compute_ms.append((done - started) * 1e3)
            self.latencies_ms.append((done - front.received) * 1e3)

    def _warn(self, message: str, every_s: float = 5.0) -> bool:
        """Log a warning, but the same one at most every ``every_s`` seconds (a bad input repeats per image)."""
        now = time.monotonic()
        if message == self._last_warning[0] and now - self._last_warning[1] < every_s:
            return False
        self._last_warning = (message, now)
        logger.warning("%s", message)
        return True

    def _planner_loop(self) -> None:
        """Plan on each new front image as it arrives, but no more often than ``rate_hz``: an image that
        arrives early waits for its slot, and only the newest one is taken then."""
        period = 1.0 / self.config.rate_hz
        last_start = -math.inf
        while not self.stop_event.is_set():
            if not self.new_image.wait(timeout=0.1):
                continue
            wait = last_start + period - time.monotonic()
            if wait > 0 and self.stop_event.wait(wait):
                break
            self.new_image.clear()
            last_start = time.monotonic()
            try:
                self._plan_once()
            except InputError as err:
                self._warn(str(err))
            except Exception as err:  # keep the node alive (the control loop stops the robot), but say why
                if self._warn(f"planning failed: {type(err).__name__}: {err}"):
                    logger.debug("planning failed", exc_info=True)

    # ---------------------------------------------------------------------------------------------------
    def _control_once(self, dt: float) -> np.ndarray:
        """The twist to send now (zeros when the robot must stand) and why it stands."""
        with self.lock:
            now = time.monotonic()
            stale = self._stale(now)
            reason = None
            if self.goal is None:
                reason = "no goal"
            elif stale:
                reason = "stale " + ", ".join(stale)
            else:
                pose = self.odometry.message[1]
                distance = float(np.linalg.norm(self.goal[:2] - pose[:2]))
                if distance <= self.config.goal_radius_m:
                    logger.info("goal reached (%.2f m from it); goal cleared, stopping", distance)
                    self.goal, self.plan = None, None
                    reason = "goal reached"
                elif self.plan is None:
                    reason = "no path yet"
            if reason is not None:
                self.follower.reset()
                twist = np.zeros(3)
            else:
                plan_pose, _ = self.plan
                twist = self.follower.command(se2.relative(plan_pose, self.odometry.message[1]), dt)
            self.stop_reason = reason
            self.last_twist = twist
        return twist

    def _status(self) -> str:
        with self.lock:
            now = time.monotonic()
            window = [t for t in self.replan_times if now - t <= 2.0]
            rate = len(window) / 2.0
            latency = statistics.median(self.latencies_ms) if self.latencies_ms else math.nan
            compute = statistics.median(self.compute_ms) if self.compute_ms else math.nan
            stale = self._stale(now)
            has_goal, goal = self.goal is not None, None
            if self.goal is not None and self.odometry is not None:
                goal = float(np.linalg.norm(self.goal[:2] - self.odometry.message[1][:2]))
            status = {
                "replans_per_s": rate,
                "latency_ms": latency,
                "compute_ms": compute,
                "stale": stale,
                "goal_distance_m": goal,
                "stopped": self.stop_reason,
                "twist": [round(float(v), 3) for v in self.last_twist],
            }
        line = (
            f"{rate:.1f} replans/s, image-to-path {latency:.0f} ms (planning {compute:.0f} ms), "
            f"goal {'none' if goal is None else f'{goal:.1f} m'}, stale: {', '.join(stale) or 'none'}"
            + (f", stopped: {self.stop_reason}" if self.stop_reason else "")
        )
        self.status_pub.publish(String(data=json.dumps(status)))
        if self.diagnostics_pub is not None:
            level = DiagnosticStatus.WARN if stale and has_goal else DiagnosticStatus.OK
            entry = DiagnosticStatus(level=level, name="limo-ros: local planner", message=line)
            entry.hardware_id = self.config.node_name
            entry.values = [KeyValue(key=k, value=json.dumps(v)) for k, v in status.items()]
            array = DiagnosticArray(status=[entry])
            array.header.stamp = rospy.Time.now()
            self.diagnostics_pub.publish(array)
        return line

    def _control_loop(self) -> None:
        cfg = self.config
        period = 1.0 / cfg.control_hz
        next_tick = next_status = time.monotonic()
        while not self.stop_event.is_set():
            twist = self._control_once(period)
            if self.cmd_pub is not None:
                self.cmd_pub.publish(messages.twist_message(twist))
            if time.monotonic() >= next_status:
                logger.info("%s", self._status())
                next_status += cfg.status_period_s
            next_tick = max(next_tick + period, time.monotonic())
            self.stop_event.wait(max(0.0, next_tick - time.monotonic()))

    # ---------------------------------------------------------------------------------------------------
    def run(self) -> None:
        cfg, topics = self.config, self.config.topics
        rospy.init_node(cfg.node_name, anonymous=False, disable_signals=True)
        keep_logging(logger)
        self.path_pub = rospy.Publisher(topics.path, Path, queue_size=2)
        self.status_pub = rospy.Publisher(topics.status, String, queue_size=2)
        self.diagnostics_pub = (
            rospy.Publisher(topics.diagnostics, DiagnosticArray, queue_size=2) if topics.diagnostics else None
        )
        self.cmd_pub = rospy.Publisher(topics.cmd_vel, Twist, queue_size=2) if topics.cmd_vel else None
        for camera in self.cameras:  # AnyMsg: the type is read from each connection (CompressedImage/Image)
            rospy.Subscriber(
                topics.camera_topic(camera),
                rospy.AnyMsg,
                self._on_image,
                camera,
                queue_size=1,
                buff_size=2**26,
            )
        rospy.Subscriber(topics.odometry, Odometry, self._on_odometry, queue_size=10)
        if self.needs_elevation:
            rospy.Subscriber(
                topics.elevation, messages.RawGridMap, self._on_elevation, queue_size=1, buff_size=2**26
            )
        rospy.Subscriber(topics.goal, PoseStamped, self._on_goal, queue_size=2)
        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, lambda *_: self.stop_event.set())
        logger.info(
            "planning on %s at %.1f Hz; odometry %s, goals %s, paths %s, %s",
            ", ".join(topics.camera_topic(c) for c in self.cameras),
            cfg.rate_hz,
            topics.odometry,
            topics.goal,
            topics.path,
            f"Twist on {topics.cmd_vel} at {cfg.control_hz:.0f} Hz" if topics.cmd_vel else "no follower",
        )
        threads = [
            threading.Thread(target=self._planner_loop, name="limo-planner", daemon=True),
            threading.Thread(target=self._control_loop, name="limo-control", daemon=True),
        ]
        for thread in threads:
            thread.start()
        while not self.stop_event.is_set() and not rospy.is_shutdown():
            self.stop_event.wait(0.1)
        self.stop_event.set()
        threads[1].join(timeout=1.0)
        if self.cmd_pub is not None:  # a stopped planner never leaves the robot moving
            for _ in range(3):
                self.cmd_pub.publish(messages.twist_message(np.zeros(3)))
                time.sleep(0.05)
        logger.info("stopped (zero velocity sent)")
        rospy.signal_shutdown("limo-ros stopped")

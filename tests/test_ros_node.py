"""limo-ros against a real ROS 1 master: paths, velocity commands and every way the robot must stop.

A ``rosmaster`` is started on a free loopback port; limo-ros runs as its own process (the straight-line
policy, so the path's end point is known); this test process is the robot: it publishes a raw camera image
(sensor_msgs/Image, rgb8) at 10 Hz and odometry at 50 Hz at a fixed, non-trivial pose in ``odom``, sends
goals and listens to the Path and the Twist commands.
"""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from lerobot_limo import se2
from lerobot_limo.ros.rospy_env import INSTALL_COMMAND, local_master, ros_available

REPO = Path(__file__).resolve().parents[1]
WHY_NOT = ros_available()
pytestmark = pytest.mark.skipif(WHY_NOT is not None, reason=f"ROS 1 missing; install with: {INSTALL_COMMAND}")

POSE = np.array([3.0, -2.0, 0.7])  # the robot in odom: away from the origin, turned
MAX_VX, MAX_VY, MAX_WZ = 0.7, 0.15, 0.6
IMAGE_TOPIC, ODOM_TOPIC = "/test/camera/image_raw", "/test/odometry"


class Robot:
    """The robot side of the test: camera and odometry publishers, Path and Twist recorders."""

    def __init__(self):
        from geometry_msgs.msg import PoseStamped, Twist
        from nav_msgs.msg import Odometry, Path
        from sensor_msgs.msg import Image

        from lerobot_limo.ros import messages

        self.m, self.rospy = messages, messages.rospy
        self.pose = POSE.copy()
        self.camera_on = threading.Event()
        self.camera_on.set()
        self.stop = threading.Event()
        self.lock = threading.Lock()
        self.image_stamps: list = []
        self.paths: list = []  # (received monotonic, Path)
        self.twists: list = []  # (received monotonic, [vx, vy, wz])
        rospy = self.rospy
        self.image_pub = rospy.Publisher(IMAGE_TOPIC, Image, queue_size=2)
        self.odom_pub = rospy.Publisher(ODOM_TOPIC, Odometry, queue_size=10)
        self.goal_pub = rospy.Publisher("/test/goal", PoseStamped, queue_size=2, latch=True)
        from diagnostic_msgs.msg import DiagnosticArray

        self.diagnostics: list = []
        rospy.Subscriber("/diagnostics", DiagnosticArray, lambda m: self._record(self.diagnostics, m))
        rospy.Subscriber("/test/path", Path, lambda m: self._record(self.paths, m))
        rospy.Subscriber("/test/cmd_vel", Twist, lambda m: self._record(self.twists, messages.twist_array(m)))
        self.threads = [
            threading.Thread(target=self._camera, daemon=True),
            threading.Thread(target=self._odom, daemon=True),
        ]
        for thread in self.threads:
            thread.start()

    def _record(self, store, item):
        with self.lock:
            store.append((time.monotonic(), item))

    def _camera(self):
        from sensor_msgs.msg import Image

        rgb = np.zeros((48, 64, 3), np.uint8)
        rgb[24:] = (90, 140, 60)  # ground
        rgb[:24] = (200, 220, 240)  # sky
        while not self.stop.is_set():
            if self.camera_on.is_set():
                msg = Image(height=48, width=64, encoding="rgb8", step=64 * 3, data=rgb.tobytes())
                msg.header.stamp, msg.header.frame_id = self.rospy.Time.now(), "hdr_front"
                with self.lock:
                    self.image_stamps.append(msg.header.stamp)
                self.image_pub.publish(msg)
            time.sleep(0.1)

    def _odom(self):
        while not self.stop.is_set():
            with self.lock:
                pose = self.pose.copy()
            self.odom_pub.publish(
                self.m.odometry_message(pose, np.zeros(3), 0.57, "odom", "base", self.rospy.Time.now())
            )
            time.sleep(0.02)

    def send_goal(self, goal, frame="odom"):
        from geometry_msgs.msg import PoseStamped

        msg = PoseStamped(pose=self.m.se2_pose(np.asarray(goal, dtype=float)))
        msg.header.frame_id, msg.header.stamp = frame, self.rospy.Time.now()
        sent = time.monotonic()
        self.goal_pub.publish(msg)
        return sent

    def twists_since(self, t0):
        with self.lock:
            return [(t, v) for t, v in self.twists if t >= t0]

    def paths_since(self, t0):
        with self.lock:
            return [(t, p) for t, p in self.paths if t >= t0]

    def wait_for(self, predicate, timeout, what):
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            value = predicate()
            if value:
                return value
            time.sleep(0.05)
        raise AssertionError(f"timed out after {timeout} s waiting for {what}")


@pytest.fixture(scope="module")
def ros_env(tmp_path_factory):
    home = tmp_path_factory.mktemp("ros_home")
    saved = {
        k: os.environ.get(k) for k in ("ROS_MASTER_URI", "ROS_HOME", "ROS_LOG_DIR", "ROS_IP", "ROS_HOSTNAME")
    }
    with local_master(home) as env:
        os.environ.update(env)
        try:
            from lerobot_limo.ros.rospy_env import import_rospy

            import_rospy().init_node("limo_test_robot", anonymous=True, disable_signals=True)
            yield env
        finally:
            for key, value in saved.items():
                if value is None:
                    os.environ.pop(key, None)
                else:
                    os.environ[key] = value


@pytest.fixture(scope="module")
def robot(ros_env):
    robot = Robot()
    yield robot
    robot.stop.set()


@pytest.fixture(scope="module")
def node(ros_env, robot, tmp_path_factory):
    log_path = tmp_path_factory.mktemp("limo_ros") / "limo-ros.log"
    env = {
        **os.environ,
        **ros_env,
        "PYTHONPATH": f"{REPO}{os.pathsep}{os.environ.get('PYTHONPATH', '')}",
        "HF_HUB_OFFLINE": "1",
    }
    command = [
        sys.executable, "-m", "lerobot_limo.cli.ros", "--policy.type=limo_straight_line", "--policy.device=cpu",
        f"--topics.image={IMAGE_TOPIC}", f"--topics.odometry={ODOM_TOPIC}", "--topics.goal=/test/goal",
        "--topics.path=/test/path", "--topics.cmd_vel=/test/cmd_vel", "--stale_s=0.5",
        f"--follower.max_vx={MAX_VX}", f"--follower.max_vy={MAX_VY}", f"--follower.max_wz={MAX_WZ}",
    ]  # fmt: skip
    with open(log_path, "wb") as log:
        process = subprocess.Popen(command, env=env, stdout=log, stderr=subprocess.STDOUT)
        try:
            robot.wait_for(
                lambda: robot.twists_since(0) or process.poll() is not None, 180, "limo-ros to start"
            )
            assert process.poll() is None, log_path.read_text()
            yield process, log_path
        finally:
            if process.poll() is None:
                process.kill()
                process.wait()


def _moving(twists):
    return [v for _, v in twists if np.abs(v).max() > 1e-3]


def test_path_in_odom_frame_ends_at_goal_and_twist_heads_for_it(node, robot):
    # Before any goal the robot is told to stand, at the control rate.
    t0 = time.monotonic()
    time.sleep(0.5)
    standing = robot.twists_since(t0)
    assert len(standing) >= 8 and not _moving(standing)

    goal = np.array([5.0, 0.5, 0.3])  # odom frame, 3.2 m away
    sent = robot.send_goal(goal)
    _, path = robot.wait_for(lambda: robot.paths_since(sent), 10, "a Path")[0]
    assert path.header.frame_id == "odom"
    with robot.lock:
        assert path.header.stamp in robot.image_stamps  # stamped with the image it was planned on
    poses = robot.m.path_poses(path)
    assert poses.shape == (50, 3)
    np.testing.assert_allclose(poses[-1, :2], goal[:2], atol=1e-3)  # straight line: it ends at the goal
    np.testing.assert_allclose(poses[0, :2], POSE[:2], atol=0.2)  # and starts at the robot

    time.sleep(1.0)
    moving = _moving(robot.twists_since(sent))
    assert len(moving) >= 10
    local = se2.relative(POSE, goal)
    bearing = math.atan2(local[1], local[0])
    vx, vy, wz = np.array(moving).T
    assert np.all(np.abs(vx) <= MAX_VX + 1e-6) and np.all(np.abs(vy) <= MAX_VY + 1e-6)
    assert np.all(np.abs(wz) <= MAX_WZ + 1e-6)
    assert np.sign(wz[-1]) == np.sign(bearing) and abs(wz[-1]) > 0.1  # turning towards the goal
    # Counter-rotated into the odom frame the commanded velocity points at the goal (forward part).
    direction = math.atan2(goal[1] - POSE[1], goal[0] - POSE[0])
    heading = POSE[2] + math.atan2(vy[-1], max(vx[-1], 1e-9))
    assert vx[-1] >= 0 and abs(se2.wrap_angle(heading - direction)) < abs(bearing) + 0.3
    # The status, about once a second, also on /diagnostics.
    with robot.lock:
        status = robot.diagnostics[-1][1].status[0]
    values = {kv.key: json.loads(kv.value) for kv in status.values}
    assert status.name == "limo-ros: local planner" and values["replans_per_s"] > 0 and values["stale"] == []


def test_silent_camera_stops_the_robot_within_a_second(node, robot):
    assert _moving(robot.twists_since(time.monotonic() - 0.3)), "the robot should be driving to the goal"
    robot.camera_on.clear()
    silenced = time.monotonic()
    try:
        robot.wait_for(lambda: robot.twists_since(silenced + 1.0), 5, "Twists after the camera stopped")
        late = robot.twists_since(silenced + 1.0)
        assert late and not _moving(late), "still moving a second after the camera went silent"
    finally:
        robot.camera_on.set()
    restarted = time.monotonic()
    robot.wait_for(lambda: _moving(robot.twists_since(restarted)), 5, "driving again once images are back")


def test_goal_in_robot_frame_is_expressed_in_odom(node, robot):
    sent = robot.send_goal([2.0, 1.0, 0.0], frame="base")
    _, path = robot.wait_for(lambda: robot.paths_since(sent + 0.05), 10, "a Path")[-1]
    assert path.header.frame_id == "odom"
    np.testing.assert_allclose(
        robot.m.path_poses(path)[-1, :2], se2.compose(POSE, np.array([2.0, 1.0, 0.0]))[:2], atol=1e-3
    )


def test_goal_in_unknown_frame_stops_the_robot(node, robot):
    _, log_path = node
    assert _moving(robot.twists_since(time.monotonic() - 0.3))
    sent = robot.send_goal([4.0, 0.0, 0.0], frame="map")
    robot.wait_for(lambda: robot.twists_since(sent + 0.3), 5, "Twists after the refused goal")
    assert not _moving(robot.twists_since(sent + 0.3))
    refusals = [line for line in log_path.read_text().splitlines() if "refused" in line]
    assert (
        len(refusals) == 1 and "'map'" in refusals[0] and "'odom'" in refusals[0] and "'base'" in refusals[0]
    )


def test_arrival_stops_the_robot_and_clears_the_goal(node, robot):
    _, log_path = node
    goal = np.array([4.0, -1.0, 0.0])
    sent = robot.send_goal(goal)
    robot.wait_for(lambda: _moving(robot.twists_since(sent)), 10, "driving to the new goal")
    with robot.lock:
        robot.pose = np.array([goal[0] - 0.2, goal[1] + 0.1, 0.2])  # the robot got there
    arrived = time.monotonic()
    time.sleep(0.5)
    with robot.lock:
        robot.pose = POSE.copy()  # and is moved away again: the goal stays cleared
    time.sleep(0.8)
    assert not _moving(robot.twists_since(arrived + 0.3))
    assert "goal reached" in log_path.read_text()


def test_sigint_sends_zero_and_ends_within_two_seconds(node, robot):
    process, log_path = node
    robot.send_goal([5.0, 0.5, 0.3])
    sent = time.monotonic()
    robot.wait_for(lambda: _moving(robot.twists_since(sent)), 10, "driving")
    process.send_signal(signal.SIGINT)
    interrupted = time.monotonic()
    process.wait(timeout=5)
    assert time.monotonic() - interrupted < 2.0
    assert process.returncode == 0, log_path.read_text()
    time.sleep(0.2)
    last = robot.twists_since(interrupted)
    assert last and not np.abs(last[-1][1]).max() > 1e-6  # the last word is zero velocity

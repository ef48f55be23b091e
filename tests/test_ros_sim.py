"""A straight-line episode over ROS: limo-sim-ros (open world) driven by limo-ros, recorded with Debian's
``rosbag record``, and the recording converted into a LiMo dataset with the documented topic YAML.

Everything runs as separate processes on a real ``rosmaster`` (free loopback port), all with their default
topics: this is also the check that the two commands' defaults match.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
import warnings
from pathlib import Path

import numpy as np
import pytest

from lerobot_limo import se2
from lerobot_limo.ros.config import (
    CMD_VEL_TOPIC,
    EVENTS_TOPIC,
    PATH_TOPIC,
    SimTopics,
    camera_info_topic_beside,
)
from lerobot_limo.ros.rospy_env import INSTALL_COMMAND, local_master, ros_available

REPO = Path(__file__).resolve().parents[1]
WHY_NOT = ros_available() or (None if shutil.which("rosbag") else "rosbag is not installed")
pytestmark = pytest.mark.skipif(WHY_NOT is not None, reason=f"ROS 1 missing; install with: {INSTALL_COMMAND}")
SEED = 1  # an open-world episode whose goal is 4.9 m away


def _stop(process: subprocess.Popen, timeout: float = 10.0) -> None:
    if process.poll() is None:
        process.send_signal(signal.SIGINT)
        try:
            process.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            process.kill()
            process.wait()


def run_episode(work: Path, policy: list[str], sim: list[str], recorded: list[str]) -> dict:
    """limo-sim-ros (``sim`` flags) driven by limo-ros (``policy`` flags) on a fresh rosmaster, everything
    recorded by ``rosbag record``; both with their default topics."""
    bag = work / "run.bag"
    with local_master(work / "ros_home") as ros_env:
        env = {**os.environ, **ros_env, "HF_HUB_OFFLINE": "1"}
        env["PYTHONPATH"] = f"{REPO}{os.pathsep}{os.environ.get('PYTHONPATH', '')}"
        logs = {name: open(work / f"{name}.log", "wb") for name in ("sim", "node", "record")}  # noqa: SIM115
        record = subprocess.Popen(
            ["rosbag", "record", "-O", str(bag), *recorded],
            env=env,
            stdout=logs["record"],
            stderr=subprocess.STDOUT,
        )
        node = subprocess.Popen(
            [sys.executable, "-m", "lerobot_limo.cli.ros", *policy, "--policy.device=cpu"],
            env=env,
            stdout=logs["node"],
            stderr=subprocess.STDOUT,
        )
        simulator = subprocess.Popen(
            [
                sys.executable,
                "-m",
                "lerobot_limo.cli.sim_ros",
                *sim,
                f"--output_json={work / 'episodes.json'}",
            ],
            env=env,
            stdout=logs["sim"],
            stderr=subprocess.STDOUT,
        )
        try:
            simulator.wait(timeout=300)
        finally:
            _stop(simulator)
            time.sleep(0.5)  # the last odometry and events reach the recorder
            _stop(node)
            _stop(record, timeout=20)
            # rosbag's recorder (a child of the rosbag command) closes the bag just after the command exits
            deadline = time.monotonic() + 20
            while not bag.is_file() and time.monotonic() < deadline:
                time.sleep(0.2)
            for log in logs.values():
                log.close()
    text = {name: (work / f"{name}.log").read_text() for name in logs}
    assert simulator.returncode == 0, text["sim"]
    assert bag.is_file(), text["record"]
    return {
        "work": work,
        "bag": bag,
        "episodes": json.loads((work / "episodes.json").read_text()),
        "logs": text,
    }


@pytest.fixture(scope="module")
def episode(tmp_path_factory):
    topics = SimTopics()
    recorded = [
        topics.image,
        camera_info_topic_beside(topics.image),
        topics.odometry,
        "/tf",
        "/tf_static",
        PATH_TOPIC,
        CMD_VEL_TOPIC,
        EVENTS_TOPIC,
    ]
    return run_episode(
        tmp_path_factory.mktemp("ros_episode"),
        ["--policy.type=limo_straight_line"],
        ["--env.difficulty=open", f"--seed={SEED}", "--env.episode_time_s=40", "--start_delay_s=2"],
        recorded,
    )


def test_straight_line_episode_arrives_over_ros(episode):
    (record,) = episode["episodes"]
    assert record["outcome"] == "success", episode["logs"]["sim"] + episode["logs"]["node"]
    assert record["final_distance_m"] <= 1.0 and record["distance_driven_m"] > 2.0
    assert "arrived" in episode["logs"]["sim"]
    from lerobot_limo.ros.rospy_env import import_rospy

    import_rospy()
    with warnings.catch_warnings():  # Debian's rosbag has Python 2 era escape sequences
        warnings.simplefilter("ignore", SyntaxWarning)
        import rosbag

    paths, twists, events = [], [], []
    with rosbag.Bag(str(episode["bag"])) as bag:
        for topic, msg, _ in bag.read_messages(topics=[PATH_TOPIC, CMD_VEL_TOPIC, EVENTS_TOPIC]):
            if topic == PATH_TOPIC:
                paths.append(msg)
            elif topic == CMD_VEL_TOPIC:
                twists.append([msg.linear.x, msg.linear.y, msg.angular.z])
            else:
                events.append(json.loads(msg.data))
    assert [e["event"] for e in events] == ["start", "arrived"]
    assert len(paths) >= 5 and all(p.header.frame_id == "odom" and len(p.poses) == 50 for p in paths)
    goal = np.array(record["goal"])
    end = paths[0].poses[-1].pose.position
    np.testing.assert_allclose([end.x, end.y], goal[:2], atol=1e-3)  # the first plan ends at the goal
    assert np.abs(np.array(twists)).max() > 0.3  # it drove
    assert np.abs(np.array(twists[-1])).max() < 1e-6  # and the last command is zero velocity


def test_recorded_run_converts_into_a_dataset(episode, tmp_path):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    from lerobot_limo.cli import convert

    root = tmp_path / "dataset"
    args = [
        "--source.type=bags",
        f"--source.path={episode['bag']}",
        f"--source.topics={REPO / 'configs' / 'limo_sim_ros_topics.yaml'}",
        "--writer.with_elevation=false",
        "--writer.image_height=32",
        "--writer.image_width=48",
        "--repo_id=test/limo_sim_ros",
        f"--root={root}",
        "--progress=false",
    ]
    assert convert.main(args) == 0
    dataset = LeRobotDataset("test/limo_sim_ros", root=root)
    assert dataset.num_frames >= 10
    states = np.asarray(dataset.hf_dataset.with_format("numpy")["observation.state"], dtype=np.float64)
    (record,) = episode["episodes"]
    start, goal = np.array(record["start"]), np.array(record["goal"])
    # The dataset's poses are the episode's: from the start towards the goal (odom = the world frame).
    assert np.linalg.norm(states[0, :2] - start[:2]) < 0.5
    assert np.linalg.norm(states[:, :2] - goal[:2], axis=1).min() < 1.5
    assert np.abs(se2.relative(states[0], start)[2]) < 0.2


def test_planner_episode_over_ros_plans_on_the_elevation_map(tmp_path):
    """limo_planner through limo-ros, on the GridMaps limo-sim-ros publishes: it reaches a goal on a mixed
    world (seed 2) where the straight line to the goal runs into an obstacle.

    The episode runs in real time beside the rest of the suite on 2 cores: at the released planner's budget
    (MPPI 512 x 15) a replan took about 0.5 s there and the robot once drove into the box on a stale path;
    the labeller's CPU budget (128 x 8) replans several times as often."""
    run = run_episode(
        tmp_path,
        [
            "--policy.type=limo_planner",
            "--policy.planner.population_size=128",
            "--policy.planner.num_iterations=8",
        ],
        ["--env.difficulty=mixed", "--seed=2", "--env.episode_time_s=60", "--start_delay_s=2"],
        [EVENTS_TOPIC, SimTopics().elevation],
    )
    (record,) = run["episodes"]
    assert record["outcome"] == "success", run["logs"]["sim"] + run["logs"]["node"]
    assert "stale: none" in run["logs"]["node"]  # the elevation map arrived in time


def test_side_camera_checkpoint_plans_on_the_three_cameras(tmp_path):
    """A LiMo checkpoint (``--policy.path``) with front, left and right cameras: limo-sim-ros renders the
    three (``--env.cameras``), limo-ros subscribes to the three and publishes Paths planned on them."""
    from limo_policy_helpers import save_tiny_checkpoint

    checkpoint = save_tiny_checkpoint(tmp_path / "checkpoint", cameras=("front", "left", "right"))
    topics = SimTopics()
    cameras = [topics.image, topics.image_left, topics.image_right]
    run = run_episode(
        tmp_path,
        [f"--policy.path={checkpoint}"],
        [
            "--env.difficulty=open",
            f"--seed={SEED}",
            "--env.cameras=[front,left,right]",
            "--env.episode_time_s=5",
        ],
        [*cameras, PATH_TOPIC],
    )
    assert all(topic in run["logs"]["node"].split("planning on ")[1].splitlines()[0] for topic in cameras)
    from lerobot_limo.ros.rospy_env import import_rospy

    import_rospy()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", SyntaxWarning)
        import rosbag

    with rosbag.Bag(str(run["bag"])) as bag:
        counts = {topic: bag.get_message_count(topic) for topic in [*cameras, PATH_TOPIC]}
        paths = [msg for _, msg, _ in bag.read_messages(topics=[PATH_TOPIC])]
    assert all(counts[topic] >= 20 for topic in cameras), counts  # 10 Hz each
    assert counts[PATH_TOPIC] >= 3 and all(p.header.frame_id == "odom" and len(p.poses) == 50 for p in paths)

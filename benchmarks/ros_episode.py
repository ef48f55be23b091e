"""One limo-sim-ros episode driven by limo-ros over a real ROS 1 master, recorded with ``rosbag record``,
then drawn: the camera view at the middle of the run with the Path limo-ros published for it, and the
bird's-eye view of the world with the driven trajectory, every published Path and the goal.

    .venv/bin/python benchmarks/ros_episode.py --difficulty mixed --seed 4 --output docs/ros_episode.png

Prints the episode's record (outcome, time, distance, SPL) and the replanning rate seen in the bag.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import time
import warnings
from pathlib import Path

import numpy as np

from lerobot_limo import se2
from lerobot_limo.envs import worlds
from lerobot_limo.ros.config import (
    CMD_VEL_TOPIC,
    EVENTS_TOPIC,
    PATH_TOPIC,
    SimTopics,
    camera_info_topic_beside,
)
from lerobot_limo.ros.rospy_env import import_rospy, local_master
from lerobot_limo.runtime.pictures import draw_camera_panel
from lerobot_limo.sim.robot import BASE_HEIGHT_ABOVE_GROUND_M, grandtour_camera

REPO = Path(__file__).resolve().parents[1]


def run_episode(work: Path, args) -> tuple[Path, dict]:
    topics = SimTopics()
    recorded = [topics.image, camera_info_topic_beside(topics.image), topics.odometry, "/tf", "/tf_static"]
    recorded += [PATH_TOPIC, CMD_VEL_TOPIC, EVENTS_TOPIC]
    bag, episodes = work / "run.bag", work / "episodes.json"
    with local_master(work / "ros_home") as ros_env:
        env = {**os.environ, **ros_env, "HF_HUB_OFFLINE": "1"}
        env["PYTHONPATH"] = f"{REPO}{os.pathsep}{os.environ.get('PYTHONPATH', '')}"
        log = open(work / "processes.log", "wb")  # noqa: SIM115
        procs = [
            subprocess.Popen(
                ["rosbag", "record", "-O", str(bag), *recorded], env=env, stdout=log, stderr=log
            ),
            subprocess.Popen(
                [sys.executable, "-m", "lerobot_limo.cli.ros", *args.policy.split()],
                env=env,
                stdout=log,
                stderr=log,
            ),
        ]
        sim = subprocess.Popen(
            [
                sys.executable,
                "-m",
                "lerobot_limo.cli.sim_ros",
                f"--env.difficulty={args.difficulty}",
                f"--seed={args.seed}",
                "--start_delay_s=2",
                f"--output_json={episodes}",
            ],  # fmt: skip
            env=env,
            stdout=log,
            stderr=log,
        )
        sim.wait(timeout=600)
        time.sleep(0.5)
        for proc in reversed(procs):
            proc.send_signal(signal.SIGINT)
            proc.wait(timeout=30)
        deadline = time.monotonic() + 20  # rosbag's recorder closes the bag just after the command exits
        while not bag.is_file() and time.monotonic() < deadline:
            time.sleep(0.2)
        log.close()
    return bag, json.loads(episodes.read_text())[0]


def read_bag(bag: Path, image_topic: str, odom_topic: str):
    import_rospy()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", SyntaxWarning)
        import rosbag

    from lerobot_limo.ros import messages

    images, odometry, paths = [], [], []
    with rosbag.Bag(str(bag)) as reader:
        for topic, msg, _ in reader.read_messages(topics=[image_topic, odom_topic, PATH_TOPIC]):
            stamp = messages.stamp_s(msg.header.stamp)
            if topic == image_topic:
                images.append((stamp, msg))
            elif topic == odom_topic:
                odometry.append((stamp, messages.pose_se2(msg.pose.pose)))
            else:
                paths.append((stamp, messages.path_poses(msg)))
    return images, odometry, paths


def draw(bag: Path, record: dict, args, output: Path) -> dict:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from lerobot_limo.ros import messages

    topics = SimTopics()
    images, odometry, paths = read_bag(bag, topics.image, topics.odometry)
    track = np.array([p for _, p in odometry])
    goal, start = np.array(record["goal"]), np.array(record["start"])
    # The camera view: the Path planned at the middle of the run, on the image it was planned on.
    path_stamp, path_odom = paths[len(paths) // 2]
    image_stamp, image_msg = min(images, key=lambda item: abs(item[0] - path_stamp))
    rgb = messages.decode_image(image_msg, topics.image)[1]
    times = np.array([t for t, _ in odometry])
    pose = track[int(np.argmin(np.abs(times - image_stamp)))]
    camera = grandtour_camera("hdr_front", rgb.shape[:2])
    local_path = se2.relative(np.broadcast_to(pose, path_odom.shape), path_odom)
    panel = draw_camera_panel(
        rgb, camera, local_path[None], se2.relative(pose, goal)[None], -BASE_HEIGHT_ABOVE_GROUND_M
    )

    world = worlds.make_world(record["world_seed"], 24.0, args.difficulty)
    terrain = world.top_rgb.copy()
    terrain[world.obstacle] = (terrain[world.obstacle] * 0.45).astype(np.uint8)
    x0, x1, y0, y1 = worlds.extent(world)
    fig, (ax_cam, ax_map) = plt.subplots(1, 2, figsize=(12, 5.2), gridspec_kw={"width_ratios": [1.45, 1]})
    ax_cam.imshow(panel)
    ax_cam.set_title(
        f"front camera at t = {image_stamp - times[0]:.1f} s, with the Path limo-ros planned on it"
    )
    ax_cam.axis("off")
    ax_map.imshow(terrain.transpose(1, 0, 2), origin="lower", extent=(x0, x1, y0, y1))
    for _, path in paths:
        ax_map.plot(path[:, 0], path[:, 1], color="tab:blue", alpha=0.25, lw=1)
    ax_map.plot(
        path_odom[:, 0], path_odom[:, 1], color="tab:blue", lw=2, label="Path (the one in the camera view)"
    )
    ax_map.plot(track[:, 0], track[:, 1], color="gold", lw=2.5, label="driven (odometry)")
    ax_map.plot(*start[:2], "o", color="black", label="start")
    ax_map.add_patch(plt.Circle(goal[:2], 1.0, fill=False, color="red", lw=2, label="goal (1 m radius)"))
    margin = 3.0
    lo = np.minimum(track[:, :2].min(0), goal[:2]) - margin
    hi = np.maximum(track[:, :2].max(0), goal[:2]) + margin
    side = float((hi - lo).max())
    centre = (lo + hi) / 2
    ax_map.set_xlim(centre[0] - side / 2, centre[0] + side / 2)
    ax_map.set_ylim(centre[1] - side / 2, centre[1] + side / 2)
    ax_map.set_xlabel("odom x (m)")
    ax_map.set_ylabel("odom y (m)")
    ax_map.legend(loc="lower right", fontsize=8)
    planning_s = paths[-1][0] - paths[0][0]  # from the first Path (goal received) to the last
    ax_map.set_title(
        f"{args.difficulty} world {record['world_seed']}: {record['outcome']} after {record['time_s']:.1f} s, "
        f"{len(paths)} Paths"
    )
    fig.tight_layout()
    output.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(output, dpi=110)
    return {"paths": len(paths), "paths_per_s": round((len(paths) - 1) / max(planning_s, 1e-9), 2)}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--difficulty", default="mixed")
    parser.add_argument("--seed", type=int, default=4)
    parser.add_argument("--policy", default="--policy.type=limo_straight_line", help="limo-ros policy flags")
    parser.add_argument("--output", type=Path, default=REPO / "docs" / "ros_episode.png")
    args = parser.parse_args()
    work = Path(os.environ.get("TMPDIR", "/tmp")) / f"limo_ros_episode_{os.getpid()}"
    work.mkdir(parents=True)
    bag, record = run_episode(work, args)
    stats = draw(bag, record, args, args.output)
    print(json.dumps({"record": record, **stats, "bag": str(bag), "picture": str(args.output)}, indent=1))


if __name__ == "__main__":
    main()

"""limo-ros over a real ROS 1 master: image-to-Path latency and the replanning rate it achieves.

A ``rosmaster`` on a free loopback port; ``limo-ros`` as its own process with the default LiMo architecture
(DINOv2 ViT-S/14 + 4-layer decoder) and random weights (``--policy.type=limo
--policy.pretrained_backbone=``: nothing is downloaded), fp32 and bf16 (``--policy.use_amp=true``) one after
the other; this process is the robot: it publishes a 1920 x 1280 JPEG (sensor_msgs/CompressedImage, a view
of a synthetic world, re-stamped each time) at ``--camera_hz``, odometry at 50 Hz and one goal, and listens
to the Paths.

- latency: a Path's arrival time minus its ``header.stamp``, which limo-ros sets to the stamp of the image
  it planned on, i.e. camera message out -> Path in, over ROS: transport, JPEG decoding, resizing, the
  network, publishing (and the wait for the next replanning slot);
- replan rate: Paths per second over the measurement window (target: ``--rate_hz`` = 6, the paper's).

    flock /tmp/limo-bench.lock .venv/bin/python benchmarks/ros_latency.py --threads 2 --seconds 40
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np

from lerobot_limo.envs import worlds
from lerobot_limo.ros.rospy_env import import_rospy, local_master

REPO = Path(__file__).resolve().parents[1]
IMAGE_HW = (1280, 1920)


def _cpuinfo_lines() -> list[str]:
    try:
        return Path("/proc/cpuinfo").read_text().splitlines()
    except OSError:
        return []


def cpu_flags() -> str:
    try:
        flags = next(line for line in _cpuinfo_lines() if line.startswith("flags")).split()
    except StopIteration:
        return "unknown"
    wanted = ("avx2", "avx512f", "avx512_bf16", "amx_bf16", "amx_tile")
    return ", ".join(f"{f}={'yes' if f in flags else 'no'}" for f in wanted)


def cpu_name() -> str:
    try:
        return (
            next(line for line in open("/proc/cpuinfo") if line.startswith("model name"))
            .split(":")[1]
            .strip()
        )
    except (OSError, StopIteration):
        return platform.processor() or "unknown"


def camera_jpeg() -> bytes:
    """A 1920 x 1280 JPEG of a synthetic world as the GrandTour front camera sees it."""
    import cv2

    world = worlds.make_world(3, 24.0, "mixed")
    image = worlds.make_renderer(world, IMAGE_HW).render(np.array([0.0, 0.0, 0.3]), 0.6)
    ok, buf = cv2.imencode(".jpg", image, [cv2.IMWRITE_JPEG_QUALITY, 90])
    assert ok
    return buf.tobytes()


class Robot:
    """Publishes the camera, odometry and a goal; records every Path's latency."""

    def __init__(self, jpeg: bytes, camera_hz: float):
        from lerobot_limo.ros import messages
        from lerobot_limo.ros.config import NodeTopics

        self.m, self.rospy = messages, messages.rospy
        from geometry_msgs.msg import PoseStamped
        from nav_msgs.msg import Odometry, Path
        from sensor_msgs.msg import CompressedImage

        topics = NodeTopics()
        self.jpeg, self.period = jpeg, 1.0 / camera_hz
        self.stop = threading.Event()
        self.lock = threading.Lock()
        self.arrivals: list[tuple[float, float]] = []  # (arrival wall s, latency ms)
        self.image_pub = self.rospy.Publisher(topics.image, CompressedImage, queue_size=1)
        self.odom_pub = self.rospy.Publisher(topics.odometry, Odometry, queue_size=10)
        self.goal_pub = self.rospy.Publisher(topics.goal, PoseStamped, queue_size=1, latch=True)
        self.rospy.Subscriber(topics.path, Path, self._on_path, queue_size=10)
        for target in (self._camera, self._odometry):
            threading.Thread(target=target, daemon=True).start()

    def _on_path(self, msg) -> None:
        now = self.rospy.Time.now()
        with self.lock:
            self.arrivals.append((now.to_sec(), (now - msg.header.stamp).to_sec() * 1e3))

    def _camera(self) -> None:
        from sensor_msgs.msg import CompressedImage

        next_tick = time.monotonic()
        while not self.stop.is_set():
            msg = CompressedImage(format="jpeg", data=self.jpeg)
            msg.header.frame_id, msg.header.stamp = "hdr_front", self.rospy.Time.now()
            self.image_pub.publish(msg)
            next_tick += self.period
            time.sleep(max(0.0, next_tick - time.monotonic()))

    def _odometry(self) -> None:
        while not self.stop.is_set():
            stamp = self.rospy.Time.now()
            self.odom_pub.publish(
                self.m.odometry_message(np.zeros(3), np.zeros(3), 0.57, "odom", "base", stamp)
            )
            time.sleep(0.02)

    def send_goal(self) -> None:
        from geometry_msgs.msg import PoseStamped

        msg = PoseStamped(pose=self.m.se2_pose(np.array([4.0, 1.0, 0.0])))
        msg.header.frame_id, msg.header.stamp = "odom", self.rospy.Time.now()
        self.goal_pub.publish(msg)

    def window(self, t0: float, t1: float) -> list[float]:
        with self.lock:
            return [lat for t, lat in self.arrivals if t0 <= t < t1]


def measure(robot: Robot, ros_env: dict, case: str, args, log_dir: Path) -> dict:
    policy = {
        "fp32": ["--policy.type=limo", "--policy.pretrained_backbone=", "--policy.use_amp=false"],
        "bf16": ["--policy.type=limo", "--policy.pretrained_backbone=", "--policy.use_amp=true"],
        "straight_line": ["--policy.type=limo_straight_line"],  # no network: the ROS side's own cost
    }[case]
    command = [sys.executable, "-m", "lerobot_limo.cli.ros", *policy, "--policy.device=cpu"]
    command += [f"--threads={args.threads}", f"--rate_hz={args.rate_hz}", "--stale_s=2.0"]
    env = {**os.environ, **ros_env, "HF_HUB_OFFLINE": "1"}
    if case == "bf16":
        # bf16 itself, also where the CPU only emulates it: plain use_amp falls back to fp32 there
        # (lerobot_limo/cpu_features.py), which would time fp32 twice.
        env.setdefault("LIMO_CPU_BF16", "force")
    env["PYTHONPATH"] = f"{REPO}{os.pathsep}{os.environ.get('PYTHONPATH', '')}"
    log = open(log_dir / f"limo-ros-{case}.log", "wb")  # noqa: SIM115
    node = subprocess.Popen(command, env=env, stdout=log, stderr=subprocess.STDOUT)
    try:
        deadline = time.monotonic() + 300
        robot.send_goal()
        while not robot.window(0, float("inf")) or len(robot.arrivals) < args.warmup_paths:
            if node.poll() is not None or time.monotonic() > deadline:
                raise RuntimeError(f"limo-ros ({case}) produced no paths; see {log.name}")
            time.sleep(0.2)
        load = os.getloadavg()[0]
        t0 = robot.rospy.Time.now().to_sec()
        time.sleep(args.seconds)
        t1 = robot.rospy.Time.now().to_sec()
        latencies = robot.window(t0, t1)
    finally:
        node.send_signal(2)
        node.wait(timeout=30)
        log.close()
        with robot.lock:
            robot.arrivals.clear()
    return {
        "case": case,
        "paths": len(latencies),
        "replans_per_s": len(latencies) / (t1 - t0),
        "latency_median_ms": statistics.median(latencies),
        "latency_p90_ms": float(np.percentile(latencies, 90)),
        "load_1min_at_start": load,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--threads", type=int, default=2, help="torch CPU threads of limo-ros")
    parser.add_argument("--seconds", type=float, default=40.0, help="measurement window per case")
    parser.add_argument("--rate_hz", type=float, default=6.0, help="limo-ros --rate_hz")
    parser.add_argument("--camera_hz", type=float, default=10.0, help="camera frame rate")
    parser.add_argument("--warmup_paths", type=int, default=5, help="paths before the window opens")
    parser.add_argument("--cases", default="fp32,bf16,straight_line", help="fp32, bf16, straight_line")
    parser.add_argument("--output", type=Path, default=None, help="JSON of the results")
    args = parser.parse_args()
    jpeg = camera_jpeg()
    work = Path(os.environ.get("TMPDIR", "/tmp")) / f"limo_ros_bench_{os.getpid()}"
    with local_master(work) as ros_env:
        os.environ.update(ros_env)
        import_rospy().init_node("limo_bench_robot", anonymous=True, disable_signals=True)
        robot = Robot(jpeg, args.camera_hz)
        results = [measure(robot, ros_env, case, args, work) for case in args.cases.split(",")]
        robot.stop.set()
    summary = {
        "cpu": cpu_name(),
        "cores": os.cpu_count(),
        "cpu_flags": cpu_flags(),
        "threads": args.threads,
        "image": f"{IMAGE_HW[1]}x{IMAGE_HW[0]} JPEG, {len(jpeg) / 1024:.0f} KiB, {args.camera_hz:g} Hz",
        "rate_hz": args.rate_hz,
        "seconds": args.seconds,
        "results": results,
    }
    print(json.dumps(summary, indent=1))
    print("\n| precision | replans/s (target 6) | image-to-Path median ms | p90 ms | paths | load (1 min) |")
    print("|---|---|---|---|---|---|")
    for r in results:
        print(
            f"| {r['case']} | {r['replans_per_s']:.2f} | {r['latency_median_ms']:.0f} | {r['latency_p90_ms']:.0f} "
            f"| {r['paths']} | {r['load_1min_at_start']:.1f} |"
        )
    if args.output:
        args.output.write_text(json.dumps(summary, indent=1))


if __name__ == "__main__":
    main()

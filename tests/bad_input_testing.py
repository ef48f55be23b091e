"""Helpers of the bad-input tests: one small recording written as ROS 1, ROS 2 sqlite3 or ROS 2 mcap.

The recording is :class:`convert_testing.Recording` (arc trajectory, JPEG front camera, state-estimator
odometry ``odom -> base``, DLIO odometry of the LiDAR, GridMaps, /tf_static); ``mapping()`` is a topic YAML for
it that uses the state estimator (child frame = base frame), so no transform is involved unless a test asks.
"""

from __future__ import annotations

import copy
import textwrap
from pathlib import Path

import yaml
from convert_testing import Recording, write_ros1_mission, write_ros2_mission

FORMATS = ("ros1", "sqlite3", "mcap")
FRONT = "/boxi/hdr/front/image_raw/compressed"
FRONT_INFO = "/boxi/hdr/front/camera_info"
STATE = "/anymal/state_estimator/odometry"
DLIO = "/boxi/dlio/lidar_map_odometry"
MAPS = "/anymal/elevation_mapping/elevation_map_raw"

MAPPING = {
    "cameras": {"front": {"topic": FRONT, "camera_info": FRONT_INFO}},
    "poses": {"odom": {"type": "odometry", "topic": STATE, "base_frame": "base"}},
    "pose": "odom",
    "elevation": {"topic": MAPS, "layer": "elevation", "pose": "odom"},
}


def mapping(**changes) -> dict:
    """A deep copy of :data:`MAPPING` with top-level keys replaced (``None`` removes a key)."""
    out = copy.deepcopy(MAPPING)
    for key, value in changes.items():
        if value is None:
            out.pop(key, None)
        else:
            out[key] = value
    return out


def write_yaml(path: Path, raw: dict) -> Path:
    path.write_text(yaml.safe_dump(raw))
    return path


def small_recording(**kw) -> Recording:
    kw.setdefault("duration_s", 3.0)
    kw.setdefault("map_hz", 2.0)
    kw.setdefault("image_hw", (32, 48))
    kw.setdefault("map_cells", 60)
    return Recording(**kw)


def write_bag(folder: Path, fmt: str, rec: Recording | None = None, extra=None) -> Path:
    """The recording as one ROS 1 ``.bag`` file or one rosbag2 folder; returns what BagMission opens.

    ``extra(typestore)`` may return more ``(topic, msgtype, t_abs, msg)`` messages to write.
    """
    rec = rec or small_recording()
    if extra is not None:
        rec.extra["messages"] = extra
    folder.mkdir(parents=True, exist_ok=True)
    if fmt == "ros1":
        write_ros1_mission(folder / "run", rec, mission="run", split_bags=False)
        return folder / "run" / "run_all.bag"
    if fmt not in ("sqlite3", "mcap"):
        raise ValueError(fmt)
    return write_ros2_mission(folder / f"run_{fmt}", rec, storage=fmt)


def convert_args(source: Path, topics: Path, root: Path, *more: str) -> list[str]:
    return [
        "--source.type=bags",
        f"--source.path={source}",
        f"--source.topics={topics}",
        "--repo_id=test/bad",
        f"--root={root}",
        "--writer.image_height=32",
        "--writer.image_width=48",
        "--progress=false",
        *more,
    ]


def broken_odometry(rules: list[tuple[float, float, str]], topic: str = STATE):
    """An ``extra["edit"]`` hook: odometry on ``topic`` in ``[a, b]`` s gets ``kind`` ("nan_q", "zero_q", "nan_p")."""
    from dataclasses import replace

    def edit(ts, msg_topic, t_rel, msg):
        if msg_topic != topic:
            return msg
        for a, b, kind in rules:
            if a - 1e-6 <= t_rel <= b + 1e-6:
                T = ts.types
                pose = msg.pose.pose
                if kind == "nan_p":
                    pose = replace(pose, position=T["geometry_msgs/msg/Point"](x=float("nan"), y=0.0, z=0.0))
                else:
                    v = float("nan") if kind == "nan_q" else 0.0
                    quat = T["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=v, w=v)
                    pose = replace(pose, orientation=quat)
                return replace(msg, pose=replace(msg.pose, pose=pose))
        return msg

    return edit


def damage(path: Path, fraction: float, size: int) -> Path:
    """Overwrite ``size`` bytes with zeros at ``fraction`` of the bag's data file (ROS 1 .bag, .db3, .mcap)."""
    data = path if path.is_file() else next(f for f in path.iterdir() if f.suffix in (".db3", ".mcap"))
    raw = bytearray(data.read_bytes())
    offset = int(fraction * len(raw))
    raw[offset : offset + size] = bytes(size)
    data.write_bytes(bytes(raw))
    return data


# A limo-convert whose labeller blocks after printing LABELLING: the partial dataset exists and the target's
# lock is held meanwhile. Run as ``python -c BLOCKING_CONVERT_SCRIPT <limo-convert flags>``.
BLOCKING_CONVERT_SCRIPT = textwrap.dedent(
    """
    import signal, sys, time
    import numpy as np
    from lerobot_limo.cli import convert as cli
    from lerobot_limo.pipeline import convert as pipeline

    def blocking_labeller(cfg):
        def label_frame(elevation):
            print("LABELLING", flush=True)  # the partial dataset exists now
            time.sleep(120)
            n = len(elevation)
            return np.zeros((n, 1, 3), np.float32), np.zeros((n, 1, 50, 3), np.float32)
        return label_frame

    # Ctrl-C as in a terminal: a test run started in the background (`make test &`, a CI runner) inherits
    # SIGINT ignored, and Python then installs no KeyboardInterrupt handler of its own.
    signal.signal(signal.SIGINT, signal.default_int_handler)
    pipeline.make_labeller = blocking_labeller
    sys.exit(cli.main(sys.argv[1:]))
    """
)

"""The bag files of one mission: opening them, their topic index, and reads that a damage cannot cut short.

:class:`BagFiles` reads ROS1 bags (one or several ``.bag`` files) and rosbag2 folders (sqlite3 or mcap
storage) with rosbags; grid_map_msgs is registered from :mod:`converters.ros_types` when a bag does not embed
it. Every read is checked against the bags' own index: a read that stops early is an error naming the bag
(or, with ``keep_readable``, a count of lost messages in the mission's read log).

The message helpers below decode what every reader needs: a message's stamp and a raw ``sensor_msgs/Image``.
"""

from __future__ import annotations

import logging
from collections.abc import Iterator
from pathlib import Path

import numpy as np
from rosbags.highlevel import AnyReader

from converters import ros_types
from converters.mission import MissionError, ReadLog

logger = logging.getLogger(__name__)

ODOMETRY_TYPES = {"nav_msgs/msg/Odometry"}
POSE_STAMPED_TYPES = {"geometry_msgs/msg/PoseStamped", "geometry_msgs/msg/PoseWithCovarianceStamped"}
COMPRESSED_IMAGE_TYPE = "sensor_msgs/msg/CompressedImage"
RAW_IMAGE_TYPE = "sensor_msgs/msg/Image"
CAMERA_INFO_TYPE = "sensor_msgs/msg/CameraInfo"

# --------------------------------------------------------------------------------------------------------
# Message helpers


def stamp_s(msg, fallback_ns: int) -> float:
    """The message's header stamp in seconds (a GridMap's ``info.header``), else the bag time."""
    header = getattr(msg, "header", None)
    if header is None and hasattr(msg, "info"):
        header = getattr(msg.info, "header", None)
    if header is not None:
        ns = ros_types.stamp_to_ns(header.stamp)
        if ns > 0:
            return ns * 1e-9
    return fallback_ns * 1e-9


def raw_image_rgb(msg, topic: str) -> np.ndarray:
    """A ``sensor_msgs/Image`` (rgb8, bgr8, rgba8, bgra8, mono8) as (H, W, 3) uint8 RGB."""
    enc = msg.encoding.lower()
    channels = {"rgb8": 3, "bgr8": 3, "rgba8": 4, "bgra8": 4, "mono8": 1, "8uc1": 1, "8uc3": 3}
    if enc not in channels:
        raise MissionError(
            f"topic {topic}: sensor_msgs/Image encoding {msg.encoding!r} is not supported; "
            f"expected one of {sorted(channels)}"
        )
    c = channels[enc]
    data = np.asarray(msg.data, dtype=np.uint8)
    rows = data[: msg.height * msg.step].reshape(msg.height, msg.step)
    img = rows[:, : msg.width * c].reshape(msg.height, msg.width, c)
    if c == 1:
        return np.repeat(img, 3, axis=2)
    if enc.startswith("bgr") or enc == "8uc3":
        img = img[..., 2::-1] if c == 3 else img[..., [2, 1, 0]]
    return np.ascontiguousarray(img[..., :3])


def bag_error_context(paths: list[Path]) -> str:
    return ", ".join(str(p) for p in paths)


# --------------------------------------------------------------------------------------------------------
# The files


class BagFiles:
    """The bag files of one mission, with their topic index.

    Args:
        paths: ``.bag`` files of one mission, or one rosbag2 folder (each must exist).
        mission: the mission's name, for error messages.
        read_log: where skipped and lost messages are counted (the mission's read log).
        keep_readable: a bag that ends before its index/metadata says is an error; with this, the messages
            read before the damage are kept and the lost ones counted in ``read_log``.
    """

    def __init__(self, paths: list[Path], mission: str, read_log: ReadLog, keep_readable: bool = False):
        self.paths = paths
        self.mission = mission
        self.read_log = read_log
        self.keep_readable = keep_readable
        self.is_ros2 = any(p.is_dir() or p.suffix != ".bag" for p in paths)
        self._typestore = ros_types.ros2_typestore() if self.is_ros2 else ros_types.ros1_typestore()
        #: ``{topic: message type}`` of every topic in the bags
        self.present = self._read_topic_list()

    def _open(self, paths: list[Path] | None = None) -> AnyReader:
        paths = paths or self.paths
        try:
            reader = AnyReader(paths, default_typestore=self._typestore)
            reader.open()
        except Exception as err:  # rosbags raises several types for unreadable files
            hint = (
                "; a ROS1 bag that was not closed cleanly needs `rosbag reindex`" if not self.is_ros2 else ""
            )
            raise MissionError(
                f"cannot open {bag_error_context(paths)}: {type(err).__name__}: {err} (truncated or corrupt "
                f"bag?{hint})"
            ) from None
        return reader

    def _read_topic_list(self) -> dict[str, str]:
        # Each bag file on its own, so that a read later opens only the files holding its topics: opening a
        # ROS1 bag parses its whole index, which for GrandTour's map and image bags costs far more than
        # reading a small odometry topic.
        present: dict[str, str] = {}
        self._counts: dict[str, int] = {}
        self._topic_paths: dict[str, list[Path]] = {}
        for path in self.paths:
            reader = self._open([path])
            try:
                for conn in reader.connections:
                    present[conn.topic] = conn.msgtype
                    self._counts[conn.topic] = self._counts.get(conn.topic, 0) + max(int(conn.msgcount), 0)
                    self._topic_paths.setdefault(conn.topic, []).append(path)
            except Exception as err:  # a damaged index can fail here rather than in open()
                raise MissionError(
                    f"cannot read the topic index of {path}: {err} (truncated or corrupt bag?)"
                ) from None
            finally:
                reader.close()
        return present

    def count(self, topic: str) -> int | None:
        """Messages the bags' index lists on ``topic`` (None if it is not in the bags)."""
        return self._counts.get(topic)

    def topic_listing(self) -> str:
        return "\n  ".join(f"{t} [{m}]" for t, m in sorted(self.present.items())) or "(none)"

    def _paths_for(self, topics: list[str]) -> list[Path]:
        wanted = {p for t in topics for p in self._topic_paths.get(t, [])}
        return [p for p in self.paths if p in wanted]

    def require(self, topic: str, role: str, types: set[str] | None = None) -> str:
        """The message type of ``topic``; an error naming the role if it is absent or of another type."""
        if topic not in self.present:
            raise MissionError(
                f"mission {self.mission}: topic {topic} ({role}) is not in {bag_error_context(self.paths)}; "
                f"topics present:\n  {self.topic_listing()}"
            )
        msgtype = self.present[topic]
        if types is not None and msgtype not in types:
            raise MissionError(
                f"mission {self.mission}: topic {topic} ({role}) has type {msgtype}, expected one of {sorted(types)}"
            )
        return msgtype

    def messages(self, topics: list[str]) -> Iterator[tuple[str, int, object]]:
        """Deserialized ``(topic, bag_time_ns, msg)`` of ``topics`` in bag-time order; errors name the bag.

        The bags' own index (ROS1) or metadata (rosbag2) says how many messages each topic holds; a read
        that yields fewer (a damaged chunk, a file cut short) is a :class:`MissionError` naming the bag and
        the bag time where reading stopped, or with ``keep_readable`` a count of lost messages in the read
        log. A message that does not deserialize is dropped and counted with its time.
        """
        paths = self._paths_for(topics)
        if not paths:
            return
        reader = self._open(paths)
        read, last_ns, failure = 0, None, None
        try:
            conns = [c for c in reader.connections if c.topic in topics]
            if not conns:
                return
            expected = sum(max(int(c.msgcount), 0) for c in conns)
            iterator = reader.messages(connections=conns)
            while True:
                try:
                    conn, t_ns, raw = next(iterator)
                except StopIteration:
                    break
                except Exception as err:  # rosbags and its storage plugins raise many types on damage
                    failure = f"{type(err).__name__}: {err}"
                    break
                read += 1
                last_ns = t_ns
                try:
                    msg = reader.deserialize(raw, conn.msgtype)
                except Exception:
                    self.read_log.add(
                        f"undecodable {conn.msgtype} messages on {conn.topic} dropped", 1, [t_ns * 1e-9]
                    )
                    continue
                yield conn.topic, t_ns, msg
        finally:
            reader.close()
        if failure is not None or read < expected:
            where = f"bag time {last_ns * 1e-9:.3f} s" if last_ns is not None else "its first message"
            what = (
                f"reading {bag_error_context(paths)} stopped at {where}: {read} of the {expected} messages "
                f"its index lists on {sorted({c.topic for c in conns})} were read"
                + (f" ({failure})" if failure else "")
            )
            if not self.keep_readable:
                raise MissionError(
                    f"mission {self.mission}: {what}; the bag is truncated or corrupt (pass "
                    "--source.keep_readable=true to convert the part before the damage)"
                )
            logger.warning("mission %s: %s; keeping the readable part", self.mission, what)
            self.read_log.add(f"messages lost to a damaged bag: {what}", expected - read)

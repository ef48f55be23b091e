"""Any ROS1 or ROS2 recording as a :class:`~converters.mission.Mission`, through a topic-mapping YAML.

The YAML says which topics carry what (the GrandTour preset is ``configs/grandtour_topics.yaml``)::

    cameras:                      # at least the key camera "front"; left/right optional
      front: {topic: /cam/image/compressed, camera_info: /cam/camera_info}   # CompressedImage or Image
    poses:                        # named pose sources
      odom:
        type: odometry            # odometry (nav_msgs/Odometry) | pose_stamped | tf
        topic: /odom              # for odometry / pose_stamped
        parent_frame: odom        # for tf (and pose_stamped when the header frame is empty)
        child_frame: base_link    # for tf and pose_stamped; odometry uses the message's child_frame_id
        base_frame: base_link     # the robot base; when the pose is of another frame, /tf_static gives the
                                  # exact 3-D chain; without it ``correction`` (the base pose [x, y, yaw]
                                  # in the pose's child frame) is applied in the plane
        correction: [0.0, 0.0, 0.0]
    pose: odom                    # the source of observation.state and the teleop labels
    elevation:                    # optional
      topic: /elevation_map       # grid_map_msgs/GridMap
      layer: elevation
      pose: odom                  # a pose source giving the base in the map's header frame
    tf_topic: /tf
    tf_static_topic: /tf_static

ROS1 bags (one or several ``.bag`` files) and rosbag2 folders (sqlite3 or mcap storage) are read with
rosbags; grid_map_msgs is registered from :mod:`converters.ros_types` when a bag does not embed it.
"""

from __future__ import annotations

import logging
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import yaml
from rosbags.highlevel import AnyReader

from converters import ros_types
from converters.mission import (
    CameraInfo,
    ElevationMap,
    ImageRecord,
    MapRecord,
    Mission,
    MissionError,
    PoseTrack,
    Record,
)
from lerobot_limo.dataset_schema import CAMERAS
from lerobot_limo.transforms import TfTree, matrix_from_pose, matrix_from_se2, se2_from_matrix

logger = logging.getLogger(__name__)

POSE_TYPES = ("odometry", "pose_stamped", "tf")
ODOMETRY_TYPES = {"nav_msgs/msg/Odometry"}
POSE_STAMPED_TYPES = {"geometry_msgs/msg/PoseStamped", "geometry_msgs/msg/PoseWithCovarianceStamped"}
COMPRESSED_IMAGE_TYPE = "sensor_msgs/msg/CompressedImage"
RAW_IMAGE_TYPE = "sensor_msgs/msg/Image"


# --------------------------------------------------------------------------------------------------------
# Topic mapping


@dataclass
class CameraTopics:
    """Args: topic: image topic (CompressedImage or Image). camera_info: its CameraInfo topic (optional)."""

    topic: str
    camera_info: str | None = None


@dataclass
class PoseSource:
    """One way of getting the base pose over time.

    Args:
        type: "odometry" (nav_msgs/Odometry), "pose_stamped" (geometry_msgs/PoseStamped or
            PoseWithCovarianceStamped) or "tf" (a chain parent_frame -> child_frame over /tf and /tf_static).
        topic: message topic (odometry, pose_stamped).
        parent_frame: fixed frame of a tf chain; for pose_stamped, used when the header frame is empty.
        child_frame: moving frame of a tf chain or of a pose_stamped; odometry reads child_frame_id.
        base_frame: the robot base frame the dataset poses refer to.
        correction: ``[x, y, yaw]`` of the base in the source's child frame, applied in the plane when
            /tf_static does not connect the child frame to ``base_frame`` (GrandTour DLIO: yaw -pi/2).
    """

    type: str = "odometry"
    topic: str | None = None
    parent_frame: str | None = None
    child_frame: str | None = None
    base_frame: str = "base"
    correction: tuple[float, float, float] = (0.0, 0.0, 0.0)


@dataclass
class ElevationTopics:
    """Args: topic: grid_map_msgs/GridMap topic. layer: layer name. pose: pose source in the map's frame."""

    topic: str
    layer: str = "elevation"
    pose: str | None = None


@dataclass
class TopicConfig:
    """A topic mapping (see the module docstring for the YAML layout)."""

    cameras: dict[str, CameraTopics]
    poses: dict[str, PoseSource]
    pose: str
    elevation: ElevationTopics | None = None
    tf_topic: str = "/tf"
    tf_static_topic: str = "/tf_static"
    source_file: str = field(default="", repr=False)

    @classmethod
    def from_yaml(cls, path: str | Path) -> TopicConfig:
        path = Path(path)
        if not path.is_file():
            raise FileNotFoundError(f"topic mapping {path} does not exist")
        try:
            raw = yaml.safe_load(path.read_text())
        except yaml.YAMLError as err:
            raise ValueError(f"topic mapping {path} is not valid YAML: {err}") from None
        return cls.from_dict(raw, str(path))

    @classmethod
    def from_dict(cls, raw: dict, where: str = "<dict>") -> TopicConfig:
        def fail(msg: str):
            raise ValueError(f"topic mapping {where}: {msg}")

        if not isinstance(raw, dict):
            fail(f"expected a mapping at the top level, got {type(raw).__name__}")
        known = {"cameras", "poses", "pose", "elevation", "tf_topic", "tf_static_topic"}
        if unknown := set(raw) - known:
            fail(f"unknown keys {sorted(unknown)}; expected some of {sorted(known)}")
        cams = raw.get("cameras") or fail("'cameras' is required (at least 'front')")
        if not isinstance(cams, dict):
            fail("'cameras' must map camera names to {topic, camera_info}")
        cameras = {}
        for name, spec in cams.items():
            if name not in CAMERAS:
                fail(f"camera {name!r} is not one of {CAMERAS}")
            if isinstance(spec, str):
                spec = {"topic": spec}
            if not isinstance(spec, dict) or "topic" not in spec:
                fail(f"cameras.{name} needs a 'topic'")
            cameras[name] = CameraTopics(topic=spec["topic"], camera_info=spec.get("camera_info"))
        poses_raw = raw.get("poses") or fail("'poses' is required (at least one named pose source)")
        poses = {}
        for name, spec in poses_raw.items():
            if not isinstance(spec, dict):
                fail(f"poses.{name} must be a mapping")
            extra = set(spec) - set(PoseSource.__dataclass_fields__)
            if extra:
                fail(f"poses.{name}: unknown keys {sorted(extra)}")
            src = PoseSource(**{k: v for k, v in spec.items() if k != "correction"})
            if "correction" in spec:
                corr = spec["correction"]
                if not (isinstance(corr, list | tuple) and len(corr) == 3):
                    fail(f"poses.{name}.correction must be [x, y, yaw], got {corr!r}")
                src.correction = tuple(float(c) for c in corr)
            if src.type not in POSE_TYPES:
                fail(f"poses.{name}.type is {src.type!r}; expected one of {POSE_TYPES}")
            if src.type in ("odometry", "pose_stamped") and not src.topic:
                fail(f"poses.{name} ({src.type}) needs a 'topic'")
            if src.type == "tf" and not (src.parent_frame and src.child_frame):
                fail(f"poses.{name} (tf) needs 'parent_frame' and 'child_frame'")
            poses[name] = src
        pose = raw.get("pose") or next(iter(poses))
        if pose not in poses:
            fail(f"'pose' is {pose!r}, not one of the pose sources {sorted(poses)}")
        elevation = None
        if raw.get("elevation"):
            el = raw["elevation"]
            if not isinstance(el, dict) or "topic" not in el:
                fail("'elevation' needs a 'topic' (and optionally 'layer', 'pose')")
            elevation = ElevationTopics(
                topic=el["topic"], layer=el.get("layer", "elevation"), pose=el.get("pose")
            )
            if elevation.pose is not None and elevation.pose not in poses:
                fail(f"elevation.pose is {elevation.pose!r}, not one of the pose sources {sorted(poses)}")
        return cls(
            cameras=cameras,
            poses=poses,
            pose=pose,
            elevation=elevation,
            tf_topic=raw.get("tf_topic", "/tf"),
            tf_static_topic=raw.get("tf_static_topic", "/tf_static"),
            source_file=where,
        )


# --------------------------------------------------------------------------------------------------------
# Message helpers


def _stamp_s(msg, fallback_ns: int) -> float:
    header = getattr(msg, "header", None)
    if header is None and hasattr(msg, "info"):
        header = getattr(msg.info, "header", None)
    if header is not None:
        ns = ros_types.stamp_to_ns(header.stamp)
        if ns > 0:
            return ns * 1e-9
    return fallback_ns * 1e-9


def _raw_image_rgb(msg, topic: str) -> np.ndarray:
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
# The reader


class BagMission(Mission):
    """A mission in ROS1 bag files or one rosbag2 folder, read through a :class:`TopicConfig`."""

    source = "bags"

    def __init__(self, paths: list[Path] | Path, topics: TopicConfig, name: str | None = None):
        paths = [Path(p) for p in ([paths] if isinstance(paths, str | Path) else paths)]
        if not paths:
            raise MissionError("no bag files given")
        for p in paths:
            if not p.exists():
                raise MissionError(f"bag {p} does not exist")
        self.paths = paths
        self.topics = topics
        self.name = name or mission_name_for(paths)
        self.is_ros2 = any(p.is_dir() or p.suffix != ".bag" for p in paths)
        self._typestore = ros_types.ros2_typestore() if self.is_ros2 else ros_types.ros1_typestore()
        self._present = self._read_topic_list()
        self.cameras = tuple(
            c for c in CAMERAS if c in topics.cameras and topics.cameras[c].topic in self._present
        )
        self._tf: dict[str, TfTree] = {}
        self._camera_info: dict[str, CameraInfo | None] = {}

    # ---- opening and errors

    def _open(self, paths: list[Path] | None = None) -> AnyReader:
        paths = paths or self.paths
        try:
            reader = AnyReader(paths, default_typestore=self._typestore)
            reader.open()
        except Exception as err:  # rosbags raises several types for unreadable files
            raise MissionError(
                f"cannot open {bag_error_context(paths)}: {err} (truncated or corrupt bag? a ROS1 bag that "
                "was not closed cleanly needs `rosbag reindex`)"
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
                for topic, info in reader.topics.items():
                    present[topic] = info.msgtype
                    self._counts[topic] = self._counts.get(topic, 0) + int(info.msgcount)
                    self._topic_paths.setdefault(topic, []).append(path)
            finally:
                reader.close()
        return present

    def _paths_for(self, topics: list[str]) -> list[Path]:
        wanted = {p for t in topics for p in self._topic_paths.get(t, [])}
        return [p for p in self.paths if p in wanted]

    def expected_frames(self, camera: str = "front") -> int | None:
        cam = self.topics.cameras.get(camera)
        return self._counts.get(cam.topic) if cam is not None else None

    def _require(self, topic: str, role: str, types: set[str] | None = None) -> str:
        if topic not in self._present:
            listing = "\n  ".join(f"{t} [{m}]" for t, m in sorted(self._present.items()))
            raise MissionError(
                f"mission {self.name}: topic {topic} ({role}) is not in {bag_error_context(self.paths)}; "
                f"topics present:\n  {listing}"
            )
        msgtype = self._present[topic]
        if types is not None and msgtype not in types:
            raise MissionError(
                f"mission {self.name}: topic {topic} ({role}) has type {msgtype}, expected one of {sorted(types)}"
            )
        return msgtype

    def _messages(self, topics: list[str]) -> Iterator[tuple[str, int, object]]:
        """Deserialized ``(topic, bag_time_ns, msg)`` of ``topics`` in bag-time order; errors name the bag."""
        paths = self._paths_for(topics)
        if not paths:
            return
        reader = self._open(paths)
        try:
            conns = [c for c in reader.connections if c.topic in topics]
            if not conns:
                return
            iterator = reader.messages(connections=conns)
            while True:
                try:
                    conn, t_ns, raw = next(iterator)
                except StopIteration:
                    return
                except Exception as err:
                    raise MissionError(
                        f"mission {self.name}: reading {bag_error_context(paths)} failed while reading "
                        f"{topics}: {err} (truncated or corrupt bag?)"
                    ) from None
                try:
                    msg = reader.deserialize(raw, conn.msgtype)
                except Exception as err:
                    raise MissionError(
                        f"mission {self.name}: message on {conn.topic} at bag time {t_ns * 1e-9:.3f} s cannot be "
                        f"decoded as {conn.msgtype}: {err}"
                    ) from None
                yield conn.topic, t_ns, msg
        finally:
            reader.close()

    # ---- poses

    def tf_tree(self, static_only: bool = False) -> TfTree:
        """The TF tree of /tf_static (and /tf unless ``static_only``: a dense /tf is costly to read)."""
        key = "static" if static_only else "full"
        if key not in self._tf:
            tree = TfTree()
            wanted = (
                (self.topics.tf_static_topic,)
                if static_only
                else (self.topics.tf_topic, self.topics.tf_static_topic)
            )
            for topic, _, msg in self._messages([t for t in wanted if t in self._present]):
                for tr in msg.transforms:
                    t, q = tr.transform.translation, tr.transform.rotation
                    tree.add(
                        tr.header.frame_id,
                        tr.child_frame_id,
                        ros_types.stamp_to_ns(tr.header.stamp) * 1e-9,
                        matrix_from_pose(np.array([t.x, t.y, t.z]), np.array([q.x, q.y, q.z, q.w])),
                        is_static=topic == self.topics.tf_static_topic,
                    )
            self._tf[key] = tree
        return self._tf[key]

    def _pose_source_track(self, name: str) -> PoseTrack:
        src = self.topics.poses[name]
        if src.type == "tf":
            try:
                times, mats = self.tf_tree().chain_track(src.parent_frame, src.child_frame)
            except KeyError as err:
                raise MissionError(f"mission {self.name}: pose source {name!r}: {err.args[0]}") from None
            child, parent = src.child_frame, src.parent_frame
        else:
            types = ODOMETRY_TYPES if src.type == "odometry" else POSE_STAMPED_TYPES
            self._require(src.topic, f"pose source {name!r}", types)
            times_l, poses_l = [], []
            child, parent = src.child_frame, src.parent_frame
            for _, t_ns, msg in self._messages([src.topic]):
                pose = msg.pose.pose if hasattr(msg.pose, "pose") else msg.pose
                p, q = pose.position, pose.orientation
                times_l.append(_stamp_s(msg, t_ns))
                poses_l.append((p.x, p.y, p.z, q.x, q.y, q.z, q.w))
                if src.type == "odometry":
                    child = child or msg.child_frame_id
                parent = parent or msg.header.frame_id
            if not times_l:
                raise MissionError(f"mission {self.name}: pose topic {src.topic} has no messages")
            poses = np.asarray(poses_l, dtype=np.float64)
            try:
                mats = matrix_from_pose(poses[:, :3], poses[:, 3:])  # one vectorised call for the whole topic
            except ValueError as err:
                raise MissionError(f"mission {self.name}: pose topic {src.topic}: {err}") from None
            times = np.asarray(times_l)
        child = (child or src.base_frame).lstrip("/")
        mats = mats @ self._child_to_base(name, child, src)
        track = PoseTrack.from_samples(times, se2_from_matrix(mats), (parent or "").lstrip("/"), source=name)
        if len(track) < 2:
            raise MissionError(f"mission {self.name}: pose source {name!r} has fewer than two usable samples")
        return track

    def _child_to_base(self, name: str, child: str, src: PoseSource) -> np.ndarray:
        """``T_child_base``: exact from /tf_static when it connects the frames, else the planar correction."""
        if child == src.base_frame.lstrip("/"):
            return np.eye(4)
        exact = (
            self.tf_tree(static_only=True).static_transform(child, src.base_frame)
            if self._has_tf_static()
            else None
        )
        if exact is not None:
            logger.info("pose source %s: using /tf_static chain %s -> %s", name, child, src.base_frame)
            return exact
        return matrix_from_se2(np.asarray(src.correction, dtype=np.float64))

    def _has_tf_static(self) -> bool:
        return self.topics.tf_static_topic in self._present

    def pose_track(self) -> PoseTrack:
        return self._pose_source_track(self.topics.pose)

    def map_pose_track(self) -> PoseTrack | None:
        if self.topics.elevation is None:
            return None
        return self._pose_source_track(self.topics.elevation.pose or self.topics.pose)

    def has_elevation(self) -> bool:
        return self.topics.elevation is not None and self.topics.elevation.topic in self._present

    # ---- cameras and maps

    def camera_info(self, camera: str) -> CameraInfo | None:
        if camera not in self._camera_info:
            info_topic = self.topics.cameras[camera].camera_info if camera in self.topics.cameras else None
            info = None
            if info_topic and info_topic in self._present:
                for _, _, msg in self._messages([info_topic]):
                    info = CameraInfo(
                        width=int(msg.width),
                        height=int(msg.height),
                        K=np.asarray(getattr(msg, "k", getattr(msg, "K", None)), dtype=float).reshape(3, 3),
                        D=np.asarray(getattr(msg, "d", getattr(msg, "D", None)), dtype=float),
                        distortion_model=str(msg.distortion_model),
                        frame_id=str(msg.header.frame_id),
                    )
                    break
            self._camera_info[camera] = info
        return self._camera_info[camera]

    def records(self, cameras: tuple[str, ...], with_elevation: bool) -> Iterator[Record]:
        topic_to_camera = {}
        for cam in cameras:
            if cam not in self.topics.cameras:
                raise MissionError(
                    f"mission {self.name}: camera {cam!r} is not mapped in {self.topics.source_file}"
                )
            topic = self.topics.cameras[cam].topic
            self._require(topic, f"camera {cam}", {COMPRESSED_IMAGE_TYPE, RAW_IMAGE_TYPE})
            topic_to_camera[topic] = cam
        map_topic = None
        if with_elevation:
            if self.topics.elevation is None:
                raise MissionError(f"mission {self.name}: no 'elevation' topic in {self.topics.source_file}")
            map_topic = self.topics.elevation.topic
            self._require(map_topic, "elevation map", {ros_types.GRIDMAP_TYPE})
        counts = dict.fromkeys(cameras, 0)
        map_count = 0
        for topic, t_ns, msg in self._messages(list(topic_to_camera) + ([map_topic] if map_topic else [])):
            stamp = _stamp_s(msg, t_ns)
            if topic == map_topic:
                yield MapRecord(stamp, map_count, self._map_decoder(msg))
                map_count += 1
                continue
            cam = topic_to_camera[topic]
            payload = bytes(msg.data) if hasattr(msg, "format") else _raw_image_rgb(msg, topic)
            yield ImageRecord(cam, stamp, counts[cam], payload)
            counts[cam] += 1

    def _map_decoder(self, msg):
        layer = self.topics.elevation.layer
        topic = self.topics.elevation.topic

        def decode() -> ElevationMap:
            try:
                grid, frame_id = ros_types.decode_gridmap_layer(msg, layer)
            except (KeyError, ValueError) as err:
                raise MissionError(f"mission {self.name}: elevation topic {topic}: {err.args[0]}") from None
            return ElevationMap(_stamp_s(msg, 0), grid, frame_id.lstrip("/"))

        return decode

    def description(self) -> dict:
        return {
            "paths": [str(p) for p in self.paths],
            "ros_version": 2 if self.is_ros2 else 1,
            "topic_mapping": self.topics.source_file,
            "cameras": {c: self.topics.cameras[c].topic for c in self.cameras},
            "pose": self.topics.pose,
            "pose_topic": self.topics.poses[self.topics.pose].topic,
            "elevation_topic": self.topics.elevation.topic if self.topics.elevation else None,
            "elevation_layer": self.topics.elevation.layer if self.topics.elevation else None,
        }


def mission_name_for(paths: list[Path]) -> str:
    """A mission's name: the bag's (or rosbag2 folder's) stem, or the folder holding several bags."""
    paths = [Path(p) for p in paths]
    return paths[0].stem if len(paths) == 1 else paths[0].parent.name


def find_bag_missions(path: Path) -> list[list[Path]]:
    """Group a path into missions: a .bag file, a rosbag2 folder, a folder of .bag files, or a folder of those."""
    path = Path(path)
    if not path.exists():
        raise MissionError(f"source path {path} does not exist")
    if path.is_file():
        return [[path]]
    if (path / "metadata.yaml").is_file():
        return [[path]]
    bags = sorted(path.glob("*.bag"))
    if bags:
        return [bags]
    missions = []
    for sub in sorted(p for p in path.iterdir() if p.is_dir()):
        missions.extend(find_bag_missions(sub) if any(sub.iterdir()) else [])
    if not missions:
        raise MissionError(f"no ROS1 .bag files or rosbag2 folders (metadata.yaml) under {path}")
    return missions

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
                                  # exact 3-D chain, else /tf, else ``correction`` (the base pose [x, y, yaw]
                                  # in the pose's child frame, applied in the plane); with none: an error
        correction: [0.0, 0.0, 0.0]
    pose: odom                    # the source of observation.state and the teleop labels
    elevation:                    # optional
      topic: /elevation_map       # grid_map_msgs/GridMap
      layer: elevation
      pose: odom                  # a pose source giving the base in the map's header frame
    tf_topic: /tf                 # optional (these are the defaults, read when present); a topic named
    tf_static_topic: /tf_static   # here must be in the bags

Every key is checked (an unknown one is an error naming the closest valid key) and every topic named must be
in the bags. ROS1 bags (one or several ``.bag`` files) and rosbag2 folders (sqlite3 or mcap storage) are read with
rosbags; grid_map_msgs is registered from :mod:`converters.ros_types` when a bag does not embed it.
"""

from __future__ import annotations

import difflib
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
    UndecodableMessage,
)
from lerobot_limo.dataset_schema import CAMERAS
from lerobot_limo.transforms import (
    TfTree,
    interpolate_transforms,
    matrix_from_pose,
    matrix_from_se2,
    pose_sample_problems,
    se2_from_matrix,
)

logger = logging.getLogger(__name__)

POSE_TYPES = ("odometry", "pose_stamped", "tf")
ODOMETRY_TYPES = {"nav_msgs/msg/Odometry"}
POSE_STAMPED_TYPES = {"geometry_msgs/msg/PoseStamped", "geometry_msgs/msg/PoseWithCovarianceStamped"}
COMPRESSED_IMAGE_TYPE = "sensor_msgs/msg/CompressedImage"
RAW_IMAGE_TYPE = "sensor_msgs/msg/Image"
CAMERA_INFO_TYPE = "sensor_msgs/msg/CameraInfo"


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
            neither /tf_static nor /tf connects the child frame to ``base_frame`` (GrandTour DLIO: yaw
            -pi/2). Without a chain and without a correction a child frame other than ``base_frame`` is an
            error: using the sensor's pose as the base's would rotate every goal.
    """

    type: str = "odometry"
    topic: str | None = None
    parent_frame: str | None = None
    child_frame: str | None = None
    base_frame: str = "base"
    correction: tuple[float, float, float] | None = None


@dataclass
class ElevationTopics:
    """Args: topic: grid_map_msgs/GridMap topic. layer: layer name. pose: pose source in the map's frame."""

    topic: str
    layer: str = "elevation"
    pose: str | None = None


TOP_LEVEL_KEYS = ("cameras", "poses", "pose", "elevation", "tf_topic", "tf_static_topic")
CAMERA_KEYS = ("topic", "camera_info")
POSE_KEYS = tuple(PoseSource.__dataclass_fields__)
ELEVATION_KEYS = ("topic", "layer", "pose")
DEFAULT_TF_TOPIC = "/tf"
DEFAULT_TF_STATIC_TOPIC = "/tf_static"


def closest_key_hint(key, valid) -> str:
    """``"did you mean 'x'? "`` for the valid key closest to ``key`` (difflib), or ``""`` if none is close."""
    close = difflib.get_close_matches(str(key), [str(v) for v in valid], n=1, cutoff=0.5)
    return f"did you mean {close[0]!r}? " if close else ""


@dataclass
class TopicConfig:
    """A topic mapping (see the module docstring for the YAML layout).

    Every key is checked (an unknown one is an error naming the closest valid key), and a BagMission checks
    that every topic named here is in the bags. ``tf_topic``/``tf_static_topic`` default to /tf and
    /tf_static, which may be absent; naming one in the YAML makes it required.
    """

    cameras: dict[str, CameraTopics]
    poses: dict[str, PoseSource]
    pose: str
    elevation: ElevationTopics | None = None
    tf_topic: str = DEFAULT_TF_TOPIC
    tf_static_topic: str = DEFAULT_TF_STATIC_TOPIC
    named_tf_topics: tuple[str, ...] = ()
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

        def check_keys(spec: dict, valid: tuple[str, ...], prefix: str) -> None:
            for key in spec:
                if key not in valid:
                    fail(
                        f"unknown key {prefix}{key}; {closest_key_hint(key, valid)}valid keys: {list(valid)}"
                    )

        def topic_name(value, key: str, required: bool = True) -> str | None:
            if value is None and not required:
                return None
            if not isinstance(value, str) or not value.strip():
                fail(f"{key} must be a topic name, got {value!r}")
            return value

        if not isinstance(raw, dict):
            fail(f"expected a mapping at the top level, got {type(raw).__name__}")
        check_keys(raw, TOP_LEVEL_KEYS, "")
        cams = raw.get("cameras") or fail("'cameras' is required (at least 'front')")
        if not isinstance(cams, dict):
            fail("'cameras' must map camera names to {topic, camera_info}")
        cameras = {}
        for name, spec in cams.items():
            if name not in CAMERAS:
                fail(
                    f"camera {name!r} is not one of {CAMERAS}; {closest_key_hint(name, CAMERAS)}".rstrip("; ")
                )
            if isinstance(spec, str):
                spec = {"topic": spec}
            if not isinstance(spec, dict) or "topic" not in spec:
                fail(f"cameras.{name} needs a 'topic'")
            check_keys(spec, CAMERA_KEYS, f"cameras.{name}.")
            cameras[name] = CameraTopics(
                topic=topic_name(spec["topic"], f"cameras.{name}.topic"),
                camera_info=topic_name(
                    spec.get("camera_info"), f"cameras.{name}.camera_info", required=False
                ),
            )
        if "front" not in cameras:
            fail(f"'cameras' needs the key camera 'front'; it has {sorted(cameras)}")
        poses_raw = raw.get("poses") or fail("'poses' is required (at least one named pose source)")
        if not isinstance(poses_raw, dict):
            fail("'poses' must map pose source names to {type, topic, ...}")
        poses = {}
        for name, spec in poses_raw.items():
            if not isinstance(spec, dict):
                fail(f"poses.{name} must be a mapping")
            check_keys(spec, POSE_KEYS, f"poses.{name}.")
            src = PoseSource(**{k: v for k, v in spec.items() if k != "correction"})
            if spec.get("correction") is not None:
                corr = spec["correction"]
                if not (
                    isinstance(corr, list | tuple)
                    and len(corr) == 3
                    and all(isinstance(c, int | float) and np.isfinite(c) for c in corr)
                ):
                    fail(f"poses.{name}.correction must be [x, y, yaw] (finite numbers), got {corr!r}")
                src.correction = tuple(float(c) for c in corr)
            if src.type not in POSE_TYPES:
                fail(
                    f"poses.{name}.type is {src.type!r}; {closest_key_hint(src.type, POSE_TYPES)}expected one of {POSE_TYPES}"
                )
            if src.type in ("odometry", "pose_stamped"):
                src.topic = topic_name(src.topic, f"poses.{name}.topic ({src.type})")
            if src.type == "tf" and not (src.parent_frame and src.child_frame):
                fail(f"poses.{name} (tf) needs 'parent_frame' and 'child_frame'")
            for key in ("parent_frame", "child_frame", "base_frame"):
                value = getattr(src, key)
                if value is not None and not (isinstance(value, str) and value.strip("/ ")):
                    fail(f"poses.{name}.{key} must be a frame name, got {value!r}")
            poses[name] = src
        pose = raw.get("pose") or next(iter(poses))
        if pose not in poses:
            fail(f"'pose' is {pose!r}, not one of the pose sources {sorted(poses)}")
        elevation = None
        if raw.get("elevation") is not None:
            el = raw["elevation"]
            if not isinstance(el, dict) or "topic" not in el:
                fail("'elevation' needs a 'topic' (and optionally 'layer', 'pose')")
            check_keys(el, ELEVATION_KEYS, "elevation.")
            elevation = ElevationTopics(
                topic=topic_name(el["topic"], "elevation.topic"),
                layer=el.get("layer", "elevation"),
                pose=el.get("pose"),
            )
            if not isinstance(elevation.layer, str) or not elevation.layer:
                fail(f"elevation.layer must be a layer name, got {elevation.layer!r}")
            if elevation.pose is not None and elevation.pose not in poses:
                fail(f"elevation.pose is {elevation.pose!r}, not one of the pose sources {sorted(poses)}")
        named_tf = tuple(
            topic_name(raw[k], k) for k in ("tf_topic", "tf_static_topic") if raw.get(k) is not None
        )
        return cls(
            cameras=cameras,
            poses=poses,
            pose=pose,
            elevation=elevation,
            tf_topic=raw.get("tf_topic") or DEFAULT_TF_TOPIC,
            tf_static_topic=raw.get("tf_static_topic") or DEFAULT_TF_STATIC_TOPIC,
            named_tf_topics=named_tf,
            source_file=where,
        )

    def named_topics(self) -> dict[str, str]:
        """``{topic: role}`` of every topic this mapping names (each must be in the bags)."""
        out = {}
        for name, cam in self.cameras.items():
            out[cam.topic] = f"camera {name}"
            if cam.camera_info:
                out[cam.camera_info] = f"camera_info of camera {name}"
        for name, src in self.poses.items():
            if src.topic:
                out[src.topic] = f"pose source {name!r}"
        if self.elevation is not None:
            out[self.elevation.topic] = "elevation map"
        for topic in self.named_tf_topics:
            out[topic] = "tf topic named in the mapping"
        return out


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
    """A mission in ROS1 bag files or one rosbag2 folder, read through a :class:`TopicConfig`.

    Args:
        paths: ``.bag`` files of one mission, or one rosbag2 folder.
        topics: the topic mapping.
        name: mission name (default: from the paths).
        require_named_topics: every topic the mapping names must be in the bags (a user's YAML); the
            GrandTour preset names all three cameras and checks only the topics a conversion uses.
        keep_readable: a bag that ends before its index/metadata says (truncated, corrupt) is an error; with
            this, the messages read before the damage are kept and the lost ones counted in the report.
    """

    source = "bags"

    def __init__(
        self,
        paths: list[Path] | Path,
        topics: TopicConfig,
        name: str | None = None,
        require_named_topics: bool = True,
        keep_readable: bool = False,
    ):
        paths = [Path(p) for p in ([paths] if isinstance(paths, str | Path) else paths)]
        if not paths:
            raise MissionError("no bag files given")
        for p in paths:
            if not p.exists():
                raise MissionError(f"bag {p} does not exist")
        self.paths = paths
        self.topics = topics
        self.name = name or mission_name_for(paths)
        self.keep_readable = keep_readable
        self.is_ros2 = any(p.is_dir() or p.suffix != ".bag" for p in paths)
        self._typestore = ros_types.ros2_typestore() if self.is_ros2 else ros_types.ros1_typestore()
        _ = self.read_log  # created here, before two threads use it
        self._present = self._read_topic_list()
        if require_named_topics:
            self._check_named_topics()
        self.cameras = tuple(
            c for c in CAMERAS if c in topics.cameras and topics.cameras[c].topic in self._present
        )
        self._tf: dict[str, TfTree] = {}
        self._tracks: dict[str, PoseTrack] = {}
        self._camera_info: dict[str, CameraInfo | None] = {}

    # ---- opening and errors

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

    def _topic_listing(self) -> str:
        return "\n  ".join(f"{t} [{m}]" for t, m in sorted(self._present.items())) or "(none)"

    def _check_named_topics(self) -> None:
        missing = {t: role for t, role in self.topics.named_topics().items() if t not in self._present}
        if missing:
            named = ", ".join(f"{t} ({role})" for t, role in missing.items())
            raise MissionError(
                f"mission {self.name}: {named} named in {self.topics.source_file} "
                f"{'is' if len(missing) == 1 else 'are'} not in {bag_error_context(self.paths)}; "
                f"topics present:\n  {self._topic_listing()}"
            )

    def _paths_for(self, topics: list[str]) -> list[Path]:
        wanted = {p for t in topics for p in self._topic_paths.get(t, [])}
        return [p for p in self.paths if p in wanted]

    def expected_frames(self, camera: str = "front") -> int | None:
        cam = self.topics.cameras.get(camera)
        return self._counts.get(cam.topic) if cam is not None else None

    def _require(self, topic: str, role: str, types: set[str] | None = None) -> str:
        if topic not in self._present:
            raise MissionError(
                f"mission {self.name}: topic {topic} ({role}) is not in {bag_error_context(self.paths)}; "
                f"topics present:\n  {self._topic_listing()}"
            )
        msgtype = self._present[topic]
        if types is not None and msgtype not in types:
            raise MissionError(
                f"mission {self.name}: topic {topic} ({role}) has type {msgtype}, expected one of {sorted(types)}"
            )
        return msgtype

    def _messages(self, topics: list[str]) -> Iterator[tuple[str, int, object]]:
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
                    f"mission {self.name}: {what}; the bag is truncated or corrupt (pass "
                    "--source.keep_readable=true to convert the part before the damage)"
                )
            logger.warning("mission %s: %s; keeping the readable part", self.name, what)
            self.read_log.add(f"messages lost to a damaged bag: {what}", expected - read)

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
            for topic, t_ns, msg in self._messages([t for t in wanted if t in self._present]):
                for tr in msg.transforms:
                    t, q = tr.transform.translation, tr.transform.rotation
                    translation, quat = np.array([t.x, t.y, t.z]), np.array([q.x, q.y, q.z, q.w])
                    problems = [r for r, m in pose_sample_problems(translation, quat).items() if m[0]]
                    if problems:
                        self.read_log.add(f"transforms on {topic} dropped: {problems[0]}", 1, [t_ns * 1e-9])
                        continue
                    tree.add(
                        tr.header.frame_id,
                        tr.child_frame_id,
                        ros_types.stamp_to_ns(tr.header.stamp) * 1e-9,
                        matrix_from_pose(translation, quat),
                        is_static=topic == self.topics.tf_static_topic,
                    )
            self._tf[key] = tree
        return self._tf[key]

    def _pose_source_track(self, name: str) -> PoseTrack:
        # Read once: the state and the map poses often share a source (and its drops are counted once).
        if name not in self._tracks:
            self._tracks[name] = self._read_pose_source(name)
        return self._tracks[name]

    def _read_pose_source(self, name: str) -> PoseTrack:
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
            times = np.asarray(times_l)
            keep = np.ones(len(times), dtype=bool)
            for reason, mask in pose_sample_problems(poses[:, :3], poses[:, 3:]).items():
                if mask.any():
                    self.read_log.add(
                        f"pose samples dropped (pose source {name!r}, {src.topic}): {reason}",
                        int(mask.sum()),
                        times[mask],
                    )
                    keep &= ~mask
            if keep.sum() < 2:
                raise MissionError(
                    f"mission {self.name}: pose topic {src.topic} has {int(keep.sum())} usable of {len(times)} "
                    "samples (the others have NaN positions or invalid quaternions)"
                )
            times, poses = times[keep], poses[keep]
            mats = matrix_from_pose(poses[:, :3], poses[:, 3:])  # one vectorised call for the whole topic
        child = (child or src.base_frame).lstrip("/")
        times, mats = self._to_base(name, child, src, times, mats)
        track = PoseTrack.from_samples(times, se2_from_matrix(mats), (parent or "").lstrip("/"), source=name)
        if len(track) < 2:
            raise MissionError(f"mission {self.name}: pose source {name!r} has fewer than two usable samples")
        return track

    def _to_base(
        self, name: str, child: str, src: PoseSource, times: np.ndarray, mats: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """Poses of ``child`` -> poses of the base: ``T_parent_base = T_parent_child T_child_base``.

        ``T_child_base`` comes from /tf_static (exact, 3-D), else from /tf (interpolated at each pose time;
        poses outside the /tf chain's time span are dropped and counted), else from the YAML's planar
        ``correction``; with none of them, a child frame other than the base frame is an error.
        """
        base = src.base_frame.lstrip("/")
        if child == base:
            return times, mats
        if self.topics.tf_static_topic in self._present:
            exact = self.tf_tree(static_only=True).static_transform(child, base)
            if exact is not None:
                logger.info(
                    "pose source %s: using %s chain %s -> %s", name, self.topics.tf_static_topic, child, base
                )
                return times, mats @ exact
        tree = None
        if self.topics.tf_topic in self._present:
            tree = self.tf_tree()
            try:
                tf_times, tf_mats = tree.chain_track(child, base)
            except KeyError:
                tf_times = None
            if tf_times is not None and len(tf_times):
                inside = (times >= tf_times[0]) & (times <= tf_times[-1])
                if (~inside).any():
                    self.read_log.add(
                        f"pose samples dropped (pose source {name!r}): outside the time span of the "
                        f"{self.topics.tf_topic} chain {child} -> {base}",
                        int((~inside).sum()),
                        times[~inside],
                    )
                times, mats = times[inside], mats[inside]
                logger.info(
                    "pose source %s: using %s chain %s -> %s", name, self.topics.tf_topic, child, base
                )
                return times, mats @ interpolate_transforms(tf_times, tf_mats, times)
        if src.correction is not None:
            return times, mats @ matrix_from_se2(np.asarray(src.correction, dtype=np.float64))
        if tree is None:
            tree = (
                self.tf_tree(static_only=True) if self.topics.tf_static_topic in self._present else TfTree()
            )
        edges = tree.edges()
        read = [t for t in (self.topics.tf_static_topic, self.topics.tf_topic) if t in self._present]
        found = (
            f"transforms found in {read}: {edges}"
            if edges
            else f"no transforms found (tf topics in the bags: {read or 'none'})"
        )
        raise MissionError(
            f"mission {self.name}: pose source {name!r} gives the pose of frame {child!r}, but the base frame "
            f"is {base!r} and no transform connects {child!r} to {base!r}; {found}. Record the transform, "
            f"name the right tf topics, or set poses.{name}.correction: [x, y, yaw] (the base pose in {child!r})"
        )

    def pose_track(self) -> PoseTrack:
        return self._pose_source_track(self.topics.pose)

    def map_pose_track(self) -> PoseTrack | None:
        if self.topics.elevation is None:
            return None
        return self._pose_source_track(self.topics.elevation.pose or self.topics.pose)

    def has_elevation(self) -> bool:
        return self.topics.elevation is not None and self.topics.elevation.topic in self._present

    def elevation_problem(self) -> str:
        if self.topics.elevation is None:
            return f"the topic mapping {self.topics.source_file} has no 'elevation' section"
        return (
            f"the elevation topic {self.topics.elevation.topic} is not in {bag_error_context(self.paths)}; "
            f"topics present:\n  {self._topic_listing()}"
        )

    # ---- cameras and maps

    def camera_info(self, camera: str) -> CameraInfo | None:
        """Intrinsics from the camera's first decodable CameraInfo message (None if the mapping names none)."""
        if camera not in self._camera_info:
            info_topic = self.topics.cameras[camera].camera_info if camera in self.topics.cameras else None
            info = None
            if info_topic:
                self._require(info_topic, f"camera_info of camera {camera}", {CAMERA_INFO_TYPE})
                for _, t_ns, msg in self._messages([info_topic]):
                    try:
                        info = CameraInfo(
                            width=int(msg.width),
                            height=int(msg.height),
                            K=np.asarray(getattr(msg, "k", getattr(msg, "K", None)), dtype=float).reshape(
                                3, 3
                            ),
                            D=np.asarray(getattr(msg, "d", getattr(msg, "D", None)), dtype=float),
                            distortion_model=str(msg.distortion_model),
                            frame_id=str(msg.header.frame_id),
                        )
                    except (TypeError, ValueError):
                        self.read_log.add(
                            f"unusable CameraInfo messages on {info_topic} skipped", 1, [t_ns * 1e-9]
                        )
                        continue
                    break
                if info is None:
                    raise MissionError(
                        f"mission {self.name}: camera_info topic {info_topic} has no usable message"
                    )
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
            info_topic = self.topics.cameras[cam].camera_info
            if info_topic:
                self._require(info_topic, f"camera_info of camera {cam}", {CAMERA_INFO_TYPE})
            else:
                self.read_log.add(
                    f"camera {cam}: no camera_info topic in the mapping, intrinsics not recorded"
                )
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
            if hasattr(msg, "format"):
                payload = bytes(msg.data)
            else:
                try:
                    payload = _raw_image_rgb(msg, topic)
                except MissionError:
                    raise
                except Exception:  # a damaged Image: sizes that do not match its data
                    self.read_log.add(f"undecodable {RAW_IMAGE_TYPE} messages on {topic} dropped", 1, [stamp])
                    continue
            yield ImageRecord(cam, stamp, counts[cam], payload)
            counts[cam] += 1

    def _map_decoder(self, msg):
        layer = self.topics.elevation.layer
        topic = self.topics.elevation.topic

        def decode() -> ElevationMap:
            try:
                grid, frame_id = ros_types.decode_gridmap_layer(msg, layer)
            except KeyError as err:  # the mapping names a layer the maps do not have: the whole mission
                raise MissionError(f"mission {self.name}: elevation topic {topic}: {err.args[0]}") from None
            except Exception as err:  # one damaged map: the frames it would serve get an unknown map
                raise UndecodableMessage(f"elevation map on {topic}: {err}") from None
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

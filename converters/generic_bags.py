"""Any ROS1 or ROS2 recording as a :class:`~converters.mission.Mission`, through a topic-mapping YAML.

The YAML (:mod:`converters.topic_config`, the GrandTour preset ``configs/grandtour_topics.yaml``) says which
topics carry the cameras, the pose sources and the elevation maps; every topic it names must be in the bags.
The bags are read by :class:`converters.bag_files.BagFiles` (ROS1 bags and rosbag2 folders, reads checked
against the bags' index) and the base poses resolved by :class:`converters.bag_poses.BagPoses` (pose
sources moved to the base frame through TF). This module assembles them into the records a conversion reads.
"""

from __future__ import annotations

import logging
from collections.abc import Iterator
from pathlib import Path

import numpy as np

from converters import ros_types
from converters.bag_files import (
    CAMERA_INFO_TYPE,
    COMPRESSED_IMAGE_TYPE,
    RAW_IMAGE_TYPE,
    BagFiles,
    bag_error_context,
    raw_image_rgb,
    stamp_s,
)
from converters.bag_poses import BagPoses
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
from converters.topic_config import TopicConfig
from lerobot_limo.dataset_schema import CAMERAS
from lerobot_limo.transforms import TfTree

__all__ = ["BagMission", "TopicConfig", "find_bag_missions", "mission_name_for"]

logger = logging.getLogger(__name__)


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
        # the read log is created here, before two threads use it
        self._files = BagFiles(paths, self.name, self.read_log, keep_readable)
        self.is_ros2 = self._files.is_ros2
        self._present = self._files.present
        self._poses = BagPoses(self._files, topics, self.read_log)
        if require_named_topics:
            self._check_named_topics()
        self.cameras = tuple(
            c for c in CAMERAS if c in topics.cameras and topics.cameras[c].topic in self._present
        )
        self._camera_info: dict[str, CameraInfo | None] = {}

    # ---- topics

    def _check_named_topics(self) -> None:
        missing = {t: role for t, role in self.topics.named_topics().items() if t not in self._present}
        if missing:
            named = ", ".join(f"{t} ({role})" for t, role in missing.items())
            raise MissionError(
                f"mission {self.name}: {named} named in {self.topics.source_file} "
                f"{'is' if len(missing) == 1 else 'are'} not in {bag_error_context(self.paths)}; "
                f"topics present:\n  {self._files.topic_listing()}"
            )

    def expected_frames(self, camera: str = "front") -> int | None:
        cam = self.topics.cameras.get(camera)
        return self._files.count(cam.topic) if cam is not None else None

    def time_span(self, camera: str = "front") -> tuple[float, float] | None:
        """Bag times of the first and last message of the bags holding ``camera``'s topic (their index)."""
        cam = self.topics.cameras.get(camera)
        if cam is None or cam.topic not in self._present:
            return None
        reader = self._files._open(self._files._paths_for([cam.topic]))
        try:
            return reader.start_time * 1e-9, reader.end_time * 1e-9
        finally:
            reader.close()

    # ---- poses

    def tf_tree(self, static_only: bool = False) -> TfTree:
        """The TF tree of /tf_static (and /tf unless ``static_only``: a dense /tf is costly to read)."""
        return self._poses.tf_tree(static_only)

    def pose_track(self) -> PoseTrack:
        return self._poses.track(self.topics.pose)

    def map_pose_track(self) -> PoseTrack | None:
        if self.topics.elevation is None:
            return None
        return self._poses.track(self.topics.elevation.pose or self.topics.pose)

    def has_elevation(self) -> bool:
        return self.topics.elevation is not None and self.topics.elevation.topic in self._present

    def elevation_problem(self) -> str:
        if self.topics.elevation is None:
            return f"the topic mapping {self.topics.source_file} has no 'elevation' section"
        return (
            f"the elevation topic {self.topics.elevation.topic} is not in {bag_error_context(self.paths)}; "
            f"topics present:\n  {self._files.topic_listing()}"
        )

    # ---- cameras and maps

    def camera_info(self, camera: str) -> CameraInfo | None:
        """Intrinsics from the camera's first decodable CameraInfo message (None if the mapping names none)."""
        if camera not in self._camera_info:
            info_topic = self.topics.cameras[camera].camera_info if camera in self.topics.cameras else None
            info = None
            if info_topic:
                self._files.require(info_topic, f"camera_info of camera {camera}", {CAMERA_INFO_TYPE})
                for _, t_ns, msg in self._files.messages([info_topic]):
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
            self._files.require(topic, f"camera {cam}", {COMPRESSED_IMAGE_TYPE, RAW_IMAGE_TYPE})
            info_topic = self.topics.cameras[cam].camera_info
            if info_topic:
                self._files.require(info_topic, f"camera_info of camera {cam}", {CAMERA_INFO_TYPE})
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
            self._files.require(map_topic, "elevation map", {ros_types.GRIDMAP_TYPE})
        counts = dict.fromkeys(cameras, 0)
        map_count = 0
        for topic, t_ns, msg in self._files.messages(
            list(topic_to_camera) + ([map_topic] if map_topic else [])
        ):
            stamp = stamp_s(msg, t_ns)
            if topic == map_topic:
                yield MapRecord(stamp, map_count, self._map_decoder(msg))
                map_count += 1
                continue
            cam = topic_to_camera[topic]
            if hasattr(msg, "format"):
                payload = bytes(msg.data)
            else:
                try:
                    payload = raw_image_rgb(msg, topic)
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
            return ElevationMap(stamp_s(msg, 0), grid, frame_id.lstrip("/"))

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

"""The topic-mapping YAML of a ROS recording: which topics carry the cameras, poses and elevation maps.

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

Every key is checked (an unknown one is an error naming the closest valid key). :class:`TopicConfig` only
checks the mapping itself; whether its topics are in a recording is checked by the reader
(:class:`converters.generic_bags.BagMission`).
"""

from __future__ import annotations

import difflib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import yaml

from lerobot_limo.dataset_schema import CAMERAS

POSE_TYPES = ("odometry", "pose_stamped", "tf")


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

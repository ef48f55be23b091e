"""Base poses from a mission's bags: pose sources read, their frames resolved to the base through TF.

A pose source of the topic mapping (:class:`converters.topic_config.PoseSource`) is an odometry topic, a
pose-stamped topic or a TF chain. Its poses are of some frame (a sensor's, often); :meth:`BagPoses.track`
moves them to the robot base with ``T_parent_base = T_parent_child T_child_base``, taking ``T_child_base``
from /tf_static (exact, 3-D), else /tf (interpolated), else the mapping's planar ``correction``, else it
refuses with the transforms it found.
"""

from __future__ import annotations

import logging

import numpy as np

from converters import ros_types
from converters.bag_files import ODOMETRY_TYPES, POSE_STAMPED_TYPES, BagFiles, stamp_s
from converters.mission import MissionError, PoseTrack, ReadLog
from converters.topic_config import PoseSource, TopicConfig
from lerobot_limo.transforms import (
    TfTree,
    interpolate_transforms,
    matrix_from_pose,
    matrix_from_se2,
    pose_sample_problems,
    se2_from_matrix,
)

logger = logging.getLogger(__name__)


class BagPoses:
    """The pose sources and TF trees of one mission's bags, each read once.

    Args:
        files: the mission's bags.
        topics: the topic mapping naming the pose sources and the tf topics.
        read_log: where dropped pose samples and transforms are counted (the mission's read log).
    """

    def __init__(self, files: BagFiles, topics: TopicConfig, read_log: ReadLog):
        self.files = files
        self.topics = topics
        self.mission = files.mission
        self.read_log = read_log
        self._tf: dict[str, TfTree] = {}
        self._tracks: dict[str, PoseTrack] = {}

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
            for topic, t_ns, msg in self.files.messages([t for t in wanted if t in self.files.present]):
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

    def track(self, name: str) -> PoseTrack:
        """The base's pose track from the pose source ``name`` of the mapping."""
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
                raise MissionError(f"mission {self.mission}: pose source {name!r}: {err.args[0]}") from None
            child, parent = src.child_frame, src.parent_frame
        else:
            types = ODOMETRY_TYPES if src.type == "odometry" else POSE_STAMPED_TYPES
            self.files.require(src.topic, f"pose source {name!r}", types)
            times_l, poses_l = [], []
            child, parent = src.child_frame, src.parent_frame
            for _, t_ns, msg in self.files.messages([src.topic]):
                pose = msg.pose.pose if hasattr(msg.pose, "pose") else msg.pose
                p, q = pose.position, pose.orientation
                times_l.append(stamp_s(msg, t_ns))
                poses_l.append((p.x, p.y, p.z, q.x, q.y, q.z, q.w))
                if src.type == "odometry":
                    child = child or msg.child_frame_id
                parent = parent or msg.header.frame_id
            if not times_l:
                raise MissionError(f"mission {self.mission}: pose topic {src.topic} has no messages")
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
                    f"mission {self.mission}: pose topic {src.topic} has {int(keep.sum())} usable of {len(times)} "
                    "samples (the others have NaN positions or invalid quaternions)"
                )
            times, poses = times[keep], poses[keep]
            mats = matrix_from_pose(poses[:, :3], poses[:, 3:])  # one vectorised call for the whole topic
        child = (child or src.base_frame).lstrip("/")
        times, mats = self._to_base(name, child, src, times, mats)
        track = PoseTrack.from_samples(times, se2_from_matrix(mats), (parent or "").lstrip("/"), source=name)
        if len(track) < 2:
            raise MissionError(
                f"mission {self.mission}: pose source {name!r} has fewer than two usable samples"
            )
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
        if self.topics.tf_static_topic in self.files.present:
            exact = self.tf_tree(static_only=True).static_transform(child, base)
            if exact is not None:
                logger.info(
                    "pose source %s: using %s chain %s -> %s", name, self.topics.tf_static_topic, child, base
                )
                return times, mats @ exact
        tree = None
        if self.topics.tf_topic in self.files.present:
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
                self.tf_tree(static_only=True)
                if self.topics.tf_static_topic in self.files.present
                else TfTree()
            )
        edges = tree.edges()
        read = [t for t in (self.topics.tf_static_topic, self.topics.tf_topic) if t in self.files.present]
        found = (
            f"transforms found in {read}: {edges}"
            if edges
            else f"no transforms found (tf topics in the bags: {read or 'none'})"
        )
        raise MissionError(
            f"mission {self.mission}: pose source {name!r} gives the pose of frame {child!r}, but the base frame "
            f"is {base!r} and no transform connects {child!r} to {base!r}; {found}. Record the transform, "
            f"name the right tf topics, or set poses.{name}.correction: [x, y, yaw] (the base pose in {child!r})"
        )

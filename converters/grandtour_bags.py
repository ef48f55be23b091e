"""GrandTour ROS1 bags: a mission folder of ``<mission>_<name>.bag`` files (docs/DESIGN.md section 6).

The topics, types and frames are those of the GrandTour release; the mapping is the generic reader's
(:mod:`converters.generic_bags`) with GrandTour's preset (`converters.grandtour_topics`), which
``configs/grandtour_topics.yaml`` spells out for users who want to edit it. Only the bags that carry a needed topic are opened (a mission has 34).
"""

from __future__ import annotations

from pathlib import Path

from rosbags.rosbag1 import Reader as Reader1

from converters.generic_bags import BagMission, TopicConfig
from converters.grandtour_topics import GRANDTOUR_TOPICS
from converters.mission import MissionError

POSE_SOURCES = ("dlio", "state_estimator")


def grandtour_topics(pose_source: str = "dlio", elevation_layer: str = "elevation") -> TopicConfig:
    """The GrandTour mapping with the chosen pose source ("dlio" or "state_estimator") and map layer."""
    if pose_source not in POSE_SOURCES:
        raise ValueError(f"GrandTour pose_source must be one of {POSE_SOURCES}, got {pose_source!r}")
    raw = {**GRANDTOUR_TOPICS, "pose": pose_source}
    raw["elevation"] = {**GRANDTOUR_TOPICS["elevation"], "layer": elevation_layer}
    return TopicConfig.from_dict(raw, where="grandtour preset")


def mission_name_of(bag: Path) -> str:
    """``2024-11-02-17-18-32_hdr_front.bag`` -> ``2024-11-02-17-18-32``."""
    return bag.name.split("_", 1)[0]


class GrandTourBagMission(BagMission):
    """One GrandTour mission folder (or any folder of ``<mission>_<name>.bag`` files of a single mission)."""

    source = "grandtour_bags"

    def __init__(
        self,
        folder: Path,
        pose_source: str = "dlio",
        elevation_layer: str = "elevation",
        keep_readable: bool = False,
    ):
        folder = Path(folder)
        topics = grandtour_topics(pose_source, elevation_layer)
        bags = sorted(folder.glob("*.bag"))
        if not bags:
            raise MissionError(f"GrandTour mission folder {folder} holds no .bag files")
        names = {mission_name_of(b) for b in bags}
        if len(names) > 1:
            raise MissionError(f"{folder} mixes bags of several missions: {sorted(names)}")
        # The preset names all three cameras; a conversion checks the topics it uses (cameras asked for,
        # their camera_info, the pose source, the maps unless --writer.with_elevation=false).
        super().__init__(
            self._needed_bags(bags, topics),
            topics,
            name=names.pop(),
            require_named_topics=False,
            keep_readable=keep_readable,
        )

    @staticmethod
    def _needed_bags(bags: list[Path], topics: TopicConfig) -> list[Path]:
        wanted = {c.topic for c in topics.cameras.values()} | {c.camera_info for c in topics.cameras.values()}
        wanted |= {p.topic for p in topics.poses.values() if p.topic}
        wanted |= {topics.tf_topic, topics.tf_static_topic}
        if topics.elevation is not None:
            wanted.add(topics.elevation.topic)
        needed = []
        for bag in bags:
            try:
                with Reader1(bag) as reader:
                    present = {c.topic for c in reader.connections}
            except Exception as err:
                raise MissionError(
                    f"cannot open bag {bag}: {err} (truncated or corrupt? `rosbag reindex` repairs unindexed bags)"
                ) from None
            if present & wanted:
                needed.append(bag)
        if not needed:
            raise MissionError(f"no bag in {bags[0].parent} carries any GrandTour topic ({sorted(wanted)})")
        return needed


def find_grandtour_missions(path: Path) -> list[Path]:
    """Mission folders under ``path``: itself if it holds .bag files, else its sub-folders that do."""
    path = Path(path)
    if not path.is_dir():
        raise MissionError(f"GrandTour source {path} is not a folder")
    if any(path.glob("*.bag")):
        return [path]
    missions = sorted(p for p in path.iterdir() if p.is_dir() and any(p.glob("*.bag")))
    if not missions:
        raise MissionError(f"no GrandTour mission folders (with <mission>_<name>.bag files) under {path}")
    return missions

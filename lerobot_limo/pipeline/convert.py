"""The conversion pipeline: mission sources -> a LiMo LeRobotDataset, with geometric labels if asked.

The library behind ``limo-convert`` (and the demo's conversion stage): :class:`ConvertConfig` holds every
option (the command's flags are its fields; the writer's own `WriterConfig` is nested as ``--writer.*``,
not copied), :func:`convert` runs it. It sits above both the converters
(readers and the dataset writer, layer 2) and planning (the MPPI labeller, layer 3), and joins them: the
writer gets the labeller's ``label_frame`` hook, so ``converters/`` never imports planning
(docs/ARCHITECTURE.md).
"""

from __future__ import annotations

import contextlib
import functools
import logging
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import draccus

from converters.mission import AssemblyConfig, Mission, MissionError, TimeWindow
from converters.teleop import TeleopConfig
from converters.to_lerobot import (
    LabelFrameFn,
    LimoDatasetWriter,
    MissionReport,
    MissionSplit,
    WriterConfig,
)
from lerobot_limo.locking import lock_target
from lerobot_limo.planning.config import GeometricLabelConfig, PlannerConfig
from lerobot_limo.scaleout.config import ExecutorConfig

if TYPE_CHECKING:
    from lerobot_limo.planning.labeller import GeometricLabeller

logger = logging.getLogger(__name__)


@dataclass
class SourceConfig(draccus.ChoiceRegistry):
    """Where the missions are. ``path``: one mission or a folder of missions."""

    path: Path | None = None

    def missions(self) -> list[tuple[str, Callable[[], Mission]]]:
        """``(mission name, opener)`` for each mission under ``path``; missions are opened one at a time."""
        raise NotImplementedError


@SourceConfig.register_subclass("grandtour_bags")
@dataclass
class GrandTourBagsSource(SourceConfig):
    """GrandTour ROS1 bags: mission folders of ``<mission>_<name>.bag`` files.

    Args:
        pose_source: "dlio" (DLIO LiDAR odometry, base pose via /tf_static or the yaw correction) or
            "state_estimator" (ANYmal state estimator, odom frame).
        elevation_layer: GridMap layer holding heights ("elevation", "elevation_inpainted", ...).
        keep_readable: a bag that ends before its index says (truncated or corrupt) is an error; with this,
            the messages before the damage are converted and the lost ones counted in the summary.
    """

    pose_source: str = "dlio"
    elevation_layer: str = "elevation"
    keep_readable: bool = False

    def missions(self) -> list[tuple[str, Callable[[], Mission]]]:
        from converters.grandtour_bags import GrandTourBagMission, find_grandtour_missions, mission_name_of

        return [
            (
                mission_name_of(sorted(p.glob("*.bag"))[0]),
                functools.partial(
                    GrandTourBagMission,
                    p,
                    self.pose_source,
                    self.elevation_layer,
                    keep_readable=self.keep_readable,
                ),
            )
            for p in find_grandtour_missions(self.path)
        ]


@SourceConfig.register_subclass("grandtour_zarr")
@dataclass
class GrandTourZarrSource(SourceConfig):
    """The GrandTour Hugging Face zarr layout: ``<mission>/{data,images,metadata}`` (tars extracted or not).

    Args:
        pose_topic: odometry group under data/ ("dlio_map_odometry" or a state-estimator group).
        elevation_topic: group under data/ with robot-centric maps (``<group>/elevation``), one per front
            image; missing groups give unknown maps.
    """

    pose_topic: str = "dlio_map_odometry"
    elevation_topic: str = "elevation_map"

    def missions(self) -> list[tuple[str, Callable[[], Mission]]]:
        from converters.grandtour_zarr import GrandTourZarrMission, find_zarr_missions

        return [
            (p.name, functools.partial(GrandTourZarrMission, p, self.pose_topic, self.elevation_topic))
            for p in find_zarr_missions(self.path)
        ]


@SourceConfig.register_subclass("bags")
@dataclass
class BagsSource(SourceConfig):
    """Generic ROS1 bags or rosbag2 folders (sqlite3 / mcap).

    Args:
        topics: the topic-mapping YAML (configs/grandtour_topics.yaml shows the layout); every key is checked
            and every topic it names must be in the bags.
        keep_readable: a bag that ends before its index/metadata says (truncated or corrupt) is an error;
            with this, the messages before the damage are converted and the lost ones counted in the summary.
    """

    topics: Path | None = None
    keep_readable: bool = False

    def missions(self) -> list[tuple[str, Callable[[], Mission]]]:
        from converters.generic_bags import BagMission, TopicConfig, find_bag_missions, mission_name_for

        if self.topics is None:
            raise ValueError(
                "--source.type=bags needs --source.topics=<topic mapping YAML> (see configs/grandtour_topics.yaml)"
            )
        topics = TopicConfig.from_yaml(self.topics)
        return [
            (
                mission_name_for(paths),
                functools.partial(BagMission, paths, topics, keep_readable=self.keep_readable),
            )
            for paths in find_bag_missions(self.path)
        ]


@dataclass
class GeometricConfig(GeometricLabelConfig):
    """Geometric (MPPI) goal slots filled during conversion (the options of limo-label's --geometric.*).

    ``goals_per_frame`` defaults to 0 here: no planner runs and slot 0 (teleop) is the only slot; add
    geometric slots now (paper: 10) or later with limo-label, which gives the same labels for a seed.
    """

    goals_per_frame: int = 0


@dataclass
class ConvertConfig:
    """``limo-convert`` options.

    Args:
        source: reader and path (``--source.type``, ``--source.path``, reader options).
        repo_id: dataset id, ``user/name``.
        root: output folder; default ``$HF_LEROBOT_HOME/<repo_id>``.
        push_to_hub: upload when done (with a dataset card describing schema, frames and units).
        private: create the hub repository private.
        overwrite: replace an existing dataset at ``root`` (only a LeRobot/LiMo dataset or an empty folder;
            anything else is refused).
        writer: how frames become the dataset (``--writer.image_height``, ``--writer.image_width``,
            ``--writer.cameras='[front,left,right]'``, ``--writer.with_elevation``, ``--writer.fps``,
            ``--writer.max_episode_frames``, ``--writer.decode_workers``, ``--writer.vcodec``, ...).
        assembly: how records become frames (``--assembly.elevation_tolerance_s``: the nearest map within
            this time of an image is used, else the map is unknown; ``--assembly.reorder_window_s``:
            messages whose header stamps run up to this far behind the recording order are put back in
            order, later ones are dropped and counted: raise it for maps published with a lag;
            ``--assembly.camera_tolerance_s``: side-camera pairing).
        split_file: YAML of mission splits (configs/grandtour_split.yaml); missions not listed get its default.
        split: one split for every mission (overrides split_file).
        missions: convert only these mission names.
        skip_failed_missions: record a failing mission's error and go on (default: stop, write nothing).
        teleop: teleop sampling (``--teleop.variant=paper|released``).
        geometric: geometric goal slots (``--geometric.goals_per_frame``, ``--geometric.seed``, ...), filled by
            the MPPI labeller during conversion.
        planner: MPPI and traversability parameters of the labeller (as limo-label's ``--planner.*``).
        device: where the labeller plans: "cpu" or "cuda" (or "cuda:N").
        progress: show progress bars.
        executor: scale-out over datatrove tasks (``--executor.type=local|slurm``, ``--executor.tasks``,
            ``--executor.workers``, ``--executor.shard_s``, slurm fields): one shard per mission or per time
            window of one, then one merge into ``root``;
            rerunning resumes (lerobot_limo/scaleout, the README's "Scale-out").
    """

    source: SourceConfig = field(default_factory=GrandTourBagsSource)
    repo_id: str = "local/limo_dataset"
    root: Path | None = None
    push_to_hub: bool = False
    private: bool = False
    overwrite: bool = False
    writer: WriterConfig = field(default_factory=WriterConfig)
    assembly: AssemblyConfig = field(default_factory=AssemblyConfig)
    split_file: Path | None = None
    split: str | None = None
    missions: list[str] | None = None
    skip_failed_missions: bool = False
    teleop: TeleopConfig = field(default_factory=TeleopConfig)
    geometric: GeometricConfig = field(default_factory=GeometricConfig)
    planner: PlannerConfig = field(default_factory=PlannerConfig)
    device: str = "cpu"
    progress: bool = True
    executor: ExecutorConfig = field(default_factory=ExecutorConfig)

    def __post_init__(self):
        if self.source.path is None:
            raise ValueError("--source.path is required (a mission, or a folder of missions)")
        if self.assembly.key_camera not in self.writer.cameras:
            raise ValueError(
                f"--writer.cameras={self.writer.cameras} must include the key camera "
                f"--assembly.key_camera={self.assembly.key_camera}"
            )
        if self.geometric.goals_per_frame < 0:
            raise ValueError(
                f"--geometric.goals_per_frame must be >= 0, got {self.geometric.goals_per_frame}"
            )

    def output_root(self) -> Path:
        if self.root is not None:
            return Path(self.root)
        from lerobot.utils.constants import HF_LEROBOT_HOME

        return Path(HF_LEROBOT_HOME) / self.repo_id


def make_labeller(cfg: ConvertConfig) -> GeometricLabeller | None:
    """The geometric labeller's ``label_frame`` hook, or None when no geometric slots are requested."""
    if cfg.geometric.goals_per_frame == 0:
        return None
    from lerobot_limo.planning.labeller import check_device  # torch: imported only to label

    return cfg.geometric.make_labeller(cfg.planner, check_device(cfg.device))


class LabellingProgress:
    """A ``label_frame`` hook with its own progress bar ("labelling": frames, labelled, plans, reached).

    Labelling is the slow part of a conversion with geometric slots (K MPPI plans per frame); without a bar
    of its own, minutes pass after the reading bar ends with nothing shown. The total is not known ahead
    (it is the frames the writer keeps), so the bar counts frames and shows the rate.
    """

    def __init__(self, label_frame: LabelFrameFn, show: bool = True):
        self.label_frame = label_frame
        self.show = show
        self.bar = None  # opened at the first batch: a run refused before labelling shows no bar

    def __call__(self, elevation):
        if self.bar is None:
            from tqdm import tqdm

            self.bar = tqdm(desc="labelling", unit="frame", disable=not self.show, dynamic_ncols=True)
        out = self.label_frame(elevation)
        self.bar.update(len(elevation))
        summary = getattr(self.label_frame, "summary", None)
        if summary is not None:  # frames labelled (others skipped: maps too unknown), plans that reach
            reached = f"{100 * summary.plans_reached / summary.plans:.0f}%" if summary.plans else "-"
            self.bar.set_postfix(labelled=summary.frames_labelled, plans=summary.plans, reached=reached)
        return out

    def __getattr__(self, name):  # metadata(), summary, ...: the wrapped hook's own (or none)
        if name in ("label_frame", "bar", "show"):
            raise AttributeError(name)
        return getattr(self.label_frame, name)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()


def select_missions(cfg: ConvertConfig) -> list[tuple[str, str, Callable[[], Mission]]]:
    """``(name, split, opener)`` of every mission to convert, in dataset order: the source's missions, only
    those of ``--missions`` if given, each with its split (``--split``, else ``--split_file``); missions the
    split file excludes are left out. The scale-out plans its shards from the same selection."""
    splits = MissionSplit.from_yaml(cfg.split_file) if cfg.split_file else MissionSplit()
    if cfg.split:
        splits = MissionSplit(default=cfg.split)
    missions = cfg.source.missions()
    if cfg.missions:
        wanted = set(cfg.missions)
        unknown = wanted - {name for name, _ in missions}
        if unknown:
            raise MissionError(
                f"--missions {sorted(unknown)} not found under {cfg.source.path}; "
                f"found {[name for name, _ in missions]}"
            )
        missions = [(name, opener) for name, opener in missions if name in wanted]
    selected = []
    for name, opener in missions:
        split = splits.split_of(name)
        if split is None:
            logger.info("mission %s is excluded by %s", name, cfg.split_file)
            continue
        selected.append((name, split, opener))
    return selected


def convert(
    cfg: ConvertConfig,
    label_frame: LabelFrameFn | None = None,
    windows: dict[str, TimeWindow] | None = None,
) -> tuple[Path, list[MissionReport]]:
    """Run a conversion; returns the dataset folder and the per-mission reports.

    ``windows``: per mission name, only the frames of that time window (a scale-out shard).

    The target's lock (`lerobot_limo.locking`) is held from before anything is written until the dataset is
    in place: a second run on the same ``--root`` stops at once, naming this one.
    """
    if label_frame is None:
        label_frame = make_labeller(cfg)
    missions = select_missions(cfg)
    labeller = label_frame
    if label_frame is not None:
        label_frame = LabellingProgress(label_frame, show=cfg.progress)
    from tqdm import tqdm

    root = cfg.output_root()
    with (
        contextlib.closing(label_frame) if label_frame is not None else contextlib.nullcontext(),
        lock_target(root),
        LimoDatasetWriter(
            cfg.repo_id,
            root,
            cfg.writer,
            overwrite=cfg.overwrite,
            geometric_goals_per_frame=cfg.geometric.goals_per_frame,
            label_frame=label_frame,
            teleop=cfg.teleop,
            assembly=cfg.assembly,
            show_progress=cfg.progress,
            skip_failed_missions=cfg.skip_failed_missions,
        ) as writer,
    ):
        for name, split, open_mission in tqdm(
            missions, desc="missions", unit="mission", disable=not cfg.progress or len(missions) < 2
        ):
            try:
                mission = open_mission()
            except MissionError as err:
                if not cfg.skip_failed_missions:
                    raise
                writer.record_failed_mission(name, split, str(err))
                continue
            writer.add_mission(mission, split, (windows or {}).get(name))
    from lerobot_limo.planning.labeller import GeometricLabeller  # torch: imported here, not for --help

    if isinstance(labeller, GeometricLabeller):
        logger.info("geometric labelling:\n%s", labeller.summary.format())
    return root, writer.reports

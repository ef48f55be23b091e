"""Shards of a scaled-out conversion: where they live, how a finished one is recognised, how one is made.

Layout of the work folder (``--executor.work_dir``)::

    plan.json                     the shards (mission, split, time window), in dataset order, and the settings
                                  fingerprints
    convert/<shard>/              one LiMo dataset per shard (teleop slot only, elevation stored)
    convert/<shard>.done.json     written after the shard was validated: its fingerprint, window, frames, episodes
    convert/<shard>.failed.json   the shard's error, when its conversion failed
    label/<shard>/ ...            the same for the geometric labelling stage (when --geometric.goals_per_frame > 0)
    logs/<stage>/                 datatrove's logs, stats and completion files

A shard is a whole mission (``<shard>`` = the mission's name) or, with ``--executor.shard_s``, one time
window of it (``<mission>@<window>``, :mod:`lerobot_limo.scaleout.windows`).

A shard counts as finished only when its ``.done.json`` exists, names the current settings and still matches
the folder (:func:`validate_shard`); everything else is (re)made. Shards are written by the converter and
by limo-label's ``label_dataset``, both of which write beside the target and rename when complete, so an
interrupted task never leaves a half shard behind a marker.

Labelling is a stage of its own so that every frame gets the labels a one-process run gives (paper IV-B,
docs/DESIGN.md section 4): each frame's random stream is seeded by its index in the final dataset, which is
known only once every shard is converted (the frame offset of a shard is the number of frames of the
shards before it).
"""

from __future__ import annotations

import hashlib
import json
import logging
import traceback
from dataclasses import asdict, dataclass, replace
from datetime import UTC, datetime
from pathlib import Path

import numpy as np

from converters.mission import MissionError, TimeWindow
from lerobot_limo.io_utils import LIMO_FRAMES_FILE, LIMO_META_FILE, json_default, write_json

logger = logging.getLogger(__name__)

CONVERT, LABEL = "convert", "label"
STAGES = (CONVERT, LABEL)

# ConvertConfig fields that do not change what a shard holds (where it goes, how it is shown or run).
_NOT_IN_SHARD = {
    "executor",
    "root",
    "repo_id",
    "push_to_hub",
    "private",
    "overwrite",
    "progress",
    "skip_failed_missions",
    "missions",
    "split",
    "split_file",
    "geometric",
    "planner",
    "device",
}
# WriterConfig (``--writer.*``) fields that set only how fast a shard is made, not what it holds.
_WRITER_NOT_IN_SHARD = {"decode_workers", "prefetch_frames"}


class ShardError(RuntimeError):
    """A shard folder that is not a complete LiMo dataset."""


def _digest(data) -> str:
    return hashlib.sha256(json.dumps(data, sort_keys=True, default=json_default).encode()).hexdigest()[:16]


def convert_fingerprint(cfg) -> str:
    """What a conversion shard depends on: the source reader and every conversion setting."""
    settings = {k: v for k, v in asdict(cfg).items() if k not in _NOT_IN_SHARD}
    settings["writer"] = {k: v for k, v in settings["writer"].items() if k not in _WRITER_NOT_IN_SHARD}
    settings["source_type"] = type(cfg.source).__name__
    return _digest(settings)


def label_fingerprint(cfg) -> str:
    """What a labelling shard depends on besides its frame offset: the conversion, goals and planner."""
    return _digest(
        {
            "convert": convert_fingerprint(cfg),
            "geometric": asdict(cfg.geometric),
            "planner": asdict(cfg.planner),
        }
    )


@dataclass(frozen=True)
class PlannedMission:
    """One shard of the plan: a mission, its split, and which of its time windows (all of it by default).

    Args:
        name: the mission.
        split: its split.
        window: index of this window in the mission.
        windows: windows of the mission (1: the shard is the whole mission).
        first_cell: the window's first cell of the episode grid, None: from the mission's start.
        end_cell: the cell after the window, None: to the mission's end.
        origin_s: the start of the mission's episode grid (`converters.mission.grid_origin`).
    """

    name: str
    split: str
    window: int = 0
    windows: int = 1
    first_cell: int | None = None
    end_cell: int | None = None
    origin_s: float = 0.0

    @property
    def key(self) -> str:
        """The shard's name in the work folder."""
        return self.name if self.windows == 1 else f"{self.name}@{self.window:04d}"

    def time_window(self, cell_s: float) -> TimeWindow | None:
        """The converter's window, None for a whole mission."""
        if self.first_cell is None and self.end_cell is None:
            return None
        return TimeWindow(cell_s, self.first_cell, self.end_cell, self.origin_s)

    @property
    def window_fields(self) -> list:
        """How a marker names the window: ``[first_cell, end_cell]`` (None: open), with the grid's origin
        for a window of a cut mission."""
        if self.windows == 1:
            return [self.first_cell, self.end_cell]
        return [self.first_cell, self.end_cell, self.origin_s]


class ShardLayout:
    """Paths of one work folder."""

    def __init__(self, work_dir: str | Path):
        self.work_dir = Path(work_dir)

    @property
    def plan_file(self) -> Path:
        return self.work_dir / "plan.json"

    def shard(self, stage: str, mission: str) -> Path:
        return self.work_dir / stage / mission

    def marker(self, stage: str, mission: str) -> Path:
        return self.work_dir / stage / f"{mission}.done.json"

    def failure(self, stage: str, mission: str) -> Path:
        return self.work_dir / stage / f"{mission}.failed.json"

    def logs(self, stage: str, logging_dir: Path | None = None) -> Path:
        return (Path(logging_dir) if logging_dir else self.work_dir / "logs") / stage

    # ---- the plan: missions in dataset order, written once by the command that launches the tasks

    def write_plan(self, missions: list[PlannedMission], cfg) -> None:
        self.work_dir.mkdir(parents=True, exist_ok=True)
        write_json(
            self.plan_file,
            {
                "missions": [asdict(m) for m in missions],
                "shard_s": cfg.executor.shard_s,
                "convert_fingerprint": convert_fingerprint(cfg),
                "label_fingerprint": label_fingerprint(cfg),
                "goals_per_frame": cfg.geometric.goals_per_frame,
            },
        )

    def read_plan(self) -> list[PlannedMission]:
        if not self.plan_file.is_file():
            raise FileNotFoundError(
                f"{self.plan_file} not found: {self.work_dir} is not a scale-out work folder"
            )
        return [PlannedMission(**m) for m in json.loads(self.plan_file.read_text())["missions"]]

    # ---- markers

    def read_marker(self, stage: str, mission: str) -> dict | None:
        path = self.marker(stage, mission)
        if not path.is_file():
            return None
        try:
            return json.loads(path.read_text())
        except ValueError:
            return None

    def read_failure(self, stage: str, mission: str) -> dict | None:
        path = self.failure(stage, mission)
        return json.loads(path.read_text()) if path.is_file() else None

    def finished(
        self,
        stage: str,
        mission: str,
        fingerprint: str,
        frame_offset: int | None = None,
        window: list | None = None,
    ) -> dict | None:
        """The marker of a finished shard made with these settings (offset and time window), else None.

        ``mission`` is the shard's name (:attr:`PlannedMission.key`); ``window`` its ``[first_cell,
        end_cell]`` (default: the whole mission).
        """
        marker = self.read_marker(stage, mission)
        if marker is None or marker.get("fingerprint") != fingerprint:
            return None
        if frame_offset is not None and marker.get("frame_offset") != frame_offset:
            return None
        if marker.get("window", [None, None]) != (window or [None, None]):
            return None
        if marker.get("empty"):
            return marker  # a window that kept no frame: no folder
        try:
            summary = validate_shard(self.shard(stage, mission))
        except ShardError as err:
            logger.warning(
                "shard %s/%s is marked done but is not valid any more (%s); redoing it", stage, mission, err
            )
            return None
        if summary["frames"] != marker.get("frames") or summary["episodes"] != marker.get("episodes"):
            return None
        return marker


def validate_shard(folder: str | Path) -> dict:
    """Check that ``folder`` is a complete LiMo dataset; returns ``{frames, episodes, goal_slots}``.

    Cheap (metadata only): info.json, limo.json and the frames table agree on frames and episodes, the
    data files hold that many rows, every video file the episodes point to exists.
    """
    import pyarrow.parquet as pq

    folder = Path(folder)
    try:
        info = json.loads((folder / "meta" / "info.json").read_text())
        limo = json.loads((folder / LIMO_META_FILE).read_text())
    except (OSError, ValueError) as err:
        raise ShardError(f"{folder}: no readable meta/info.json and {LIMO_META_FILE} ({err})") from None
    frames, episodes = int(info.get("total_frames", -1)), int(info.get("total_episodes", -1))
    if frames <= 0 or episodes <= 0:
        raise ShardError(f"{folder}: no frames ({frames}) or episodes ({episodes})")
    if len(limo.get("episodes", [])) != episodes:
        raise ShardError(
            f"{folder}: {LIMO_META_FILE} lists {len(limo.get('episodes', []))} episodes, info.json {episodes}"
        )
    try:
        rows = sum(pq.ParquetFile(p).metadata.num_rows for p in sorted((folder / "data").rglob("*.parquet")))
        frame_rows = pq.ParquetFile(folder / LIMO_FRAMES_FILE).metadata.num_rows
        episode_table = pq.read_table(sorted((folder / "meta" / "episodes").rglob("*.parquet")))
    except (OSError, ValueError) as err:
        raise ShardError(f"{folder}: unreadable parquet ({err})") from None
    if rows != frames or frame_rows != frames:
        raise ShardError(
            f"{folder}: data holds {rows} rows and {LIMO_FRAMES_FILE} {frame_rows}, info.json {frames}"
        )
    video_keys = [k for k, ft in info["features"].items() if ft.get("dtype") == "video"]
    for key in video_keys:
        chunks = episode_table.column(f"videos/{key}/chunk_index").to_pylist()
        files = episode_table.column(f"videos/{key}/file_index").to_pylist()
        for c, f in set(zip(chunks, files, strict=True)):
            path = folder / info["video_path"].format(video_key=key, chunk_index=c, file_index=f)
            if not path.is_file():
                raise ShardError(f"{folder}: video file {path} is missing")
    return {"frames": frames, "episodes": episodes, "goal_slots": int(limo.get("num_goal_slots", 1))}


def _error_text(err: BaseException) -> str:
    return f"{type(err).__name__}: {err}"


def _write_done(
    layout: ShardLayout, stage: str, mission: PlannedMission, fingerprint: str, empty: bool = False, **extra
) -> dict:
    summary = (
        {"frames": 0, "episodes": 0, "goal_slots": None}
        if empty
        else validate_shard(layout.shard(stage, mission.key))
    )
    marker = {
        "mission": mission.name,
        "split": mission.split,
        "stage": stage,
        "fingerprint": fingerprint,
        "window": mission.window_fields,
        **({"empty": True} if empty else {}),
        **summary,
        **extra,
        "finished_at": datetime.now(UTC).isoformat(timespec="seconds"),
    }
    layout.failure(stage, mission.key).unlink(missing_ok=True)
    write_json(layout.marker(stage, mission.key), marker)
    return marker


def _write_failure(layout: ShardLayout, stage: str, mission: PlannedMission, err: BaseException) -> dict:
    failure = {
        "mission": mission.name,
        "split": mission.split,
        "stage": stage,
        "window": mission.window_fields,
        "error": _error_text(err),
        "traceback": traceback.format_exc(limit=8),
        "failed_at": datetime.now(UTC).isoformat(timespec="seconds"),
    }
    layout.work_dir.joinpath(stage).mkdir(parents=True, exist_ok=True)
    write_json(layout.failure(stage, mission.key), failure)
    logger.error("%s of shard %s failed: %s", stage, mission.key, failure["error"])
    return failure


def shard_convert_config(cfg, mission: PlannedMission, root: Path):
    """The one-process ``limo-convert`` settings that write ``mission`` alone into ``root``."""
    from lerobot_limo.scaleout.config import ExecutorConfig

    return replace(
        cfg,
        root=root,
        missions=[mission.name],
        split=mission.split,
        split_file=None,
        overwrite=True,  # only a shard folder this stage owns and has not marked done
        push_to_hub=False,
        skip_failed_missions=False,
        progress=False,
        geometric=replace(cfg.geometric, goals_per_frame=0),
        executor=ExecutorConfig(),
    )


#: the writer's error when a conversion kept no frame (a time window in a recording gap, say)
NO_FRAMES_KEPT = "no frames kept in any mission"


def convert_mission_shard(cfg, layout: ShardLayout, mission: PlannedMission, convert_fn) -> dict:
    """Convert one shard (a mission or a time window of it) unless it is finished; returns its marker.
    Raises on failure. A window that keeps no frame is finished and empty (no folder)."""
    fingerprint = convert_fingerprint(cfg)
    if (
        marker := layout.finished(CONVERT, mission.key, fingerprint, window=mission.window_fields)
    ) is not None:
        return marker
    layout.marker(CONVERT, mission.key).unlink(missing_ok=True)
    root = layout.shard(CONVERT, mission.key)
    window = mission.time_window(cfg.writer.episode_cell_s)
    shard_cfg = shard_convert_config(cfg, mission, root)
    try:
        _, reports = (
            convert_fn(shard_cfg) if window is None else convert_fn(shard_cfg, windows={mission.name: window})
        )
    except MissionError as err:
        if window is None or not str(err).startswith(NO_FRAMES_KEPT):
            raise
        logger.info("window %s keeps no frame: %s", mission.key, str(err).splitlines()[0])
        return _write_done(layout, CONVERT, mission, fingerprint, empty=True, report=None)
    entry = json.loads((root / LIMO_META_FILE).read_text())["missions"].get(mission.name, {})
    return _write_done(
        layout,
        CONVERT,
        mission,
        fingerprint,
        report=reports[0].to_dict() if reports else None,
        window_record=entry.get("window"),
    )


class OffsetFrameIds:
    """A `GeometricLabeller` seen through a frame-id offset: a shard's frame k is frame ``offset + k`` of the
    merged dataset, so its random stream (``default_rng([seed, frame id])``) is the one-process run's."""

    def __init__(self, labeller, offset: int):
        self.labeller, self.offset = labeller, int(offset)

    @property
    def goals_per_frame(self) -> int:
        return self.labeller.goals_per_frame

    @property
    def summary(self):
        return self.labeller.summary

    def label(self, elevation, frame_ids):
        return self.labeller.label(elevation, np.asarray(frame_ids, dtype=np.int64) + self.offset)

    def metadata(self) -> dict:
        return self.labeller.metadata()


def converted_missions(layout: ShardLayout, shards: list[PlannedMission], cfg) -> dict[str, list[dict]]:
    """The convert markers of each mission whose every shard is finished (in dataset order)."""
    fingerprint, markers, unfinished = convert_fingerprint(cfg), {}, set()
    for m in shards:
        marker = layout.finished(CONVERT, m.key, fingerprint, window=m.window_fields)
        if marker is None:
            unfinished.add(m.name)
        else:
            markers.setdefault(m.name, []).append(marker)
    return {name: found for name, found in markers.items() if name not in unfinished}


def frame_offsets(layout: ShardLayout, missions: list[PlannedMission], cfg) -> dict[str, int]:
    """Index of each converted shard's first frame in the merged dataset, by shard name (the shards of a
    mission with an unfinished or failed shard are left out, as that mission is)."""
    converted = converted_missions(layout, missions, cfg)
    offsets, total = {}, 0
    for m in missions:
        if m.name not in converted:
            continue
        marker = converted[m.name][m.window]
        offsets[m.key] = total
        total += marker["frames"]
    return offsets


def convert_is_empty(layout: ShardLayout, mission: PlannedMission) -> bool:
    return bool((layout.read_marker(CONVERT, mission.key) or {}).get("empty"))


def label_mission_shard(cfg, layout: ShardLayout, mission: PlannedMission, frame_offset: int) -> dict:
    """Label one converted shard with K geometric goals unless it is finished; returns its marker."""
    from lerobot_limo.pipeline.label import label_dataset
    from lerobot_limo.planning.labeller import check_device

    fingerprint = label_fingerprint(cfg)
    key = mission.key
    if (marker := layout.finished(LABEL, key, fingerprint, frame_offset, mission.window_fields)) is not None:
        return marker
    layout.marker(LABEL, key).unlink(missing_ok=True)
    if convert_is_empty(layout, mission):
        return _write_done(layout, LABEL, mission, fingerprint, empty=True, frame_offset=frame_offset)
    labeller = cfg.geometric.make_labeller(cfg.planner, check_device(cfg.device))
    report = label_dataset(
        layout.shard(CONVERT, key),
        layout.shard(LABEL, key),
        OffsetFrameIds(labeller, frame_offset),
        output_repo_id=cfg.repo_id,
        overwrite=True,
        show_progress=False,
    )
    # The one-process converter counts the slots the labeller left empty in the mission's notes; so do we.
    summary = report.summary
    empty = (summary.frames - summary.frames_labelled) * labeller.goals_per_frame + summary.slots_dropped
    meta_file = layout.shard(LABEL, key) / LIMO_META_FILE
    meta = json.loads(meta_file.read_text())
    for entry in meta.get("missions", {}).values():
        if "counts" in entry:
            entry["counts"].setdefault("notes", {})["geometric slots left empty by the labeller"] = int(empty)
    write_json(meta_file, meta)
    return _write_done(
        layout, LABEL, mission, fingerprint, frame_offset=frame_offset, labeller=summary.to_dict()
    )


def run_stage_for_rank(
    stage: str, cfg, layout: ShardLayout, rank: int, world_size: int, convert_fn=None
) -> dict:
    """The work of one datatrove task: its shards (``i % world_size == rank``) of one stage.

    A shard that fails is recorded in ``<stage>/<shard>.failed.json`` (mission, window, error, traceback)
    and the task goes on with its other shards, so one corrupt mission fails only its own shards.
    """
    missions = layout.read_plan()
    mine = [m for i, m in enumerate(missions) if i % world_size == rank]
    offsets = frame_offsets(layout, missions, cfg) if stage == LABEL else {}
    counts = {"done": 0, "failed": 0, "skipped": 0}
    for mission in mine:
        if stage == LABEL and mission.key not in offsets:
            counts["skipped"] += 1  # its mission's conversion failed
            continue
        try:
            if stage == CONVERT:
                convert_mission_shard(cfg, layout, mission, convert_fn)
            else:
                label_mission_shard(cfg, layout, mission, offsets[mission.key])
            counts["done"] += 1
        except Exception as err:  # recorded for the report; the other missions go on
            _write_failure(layout, stage, mission, err)
            counts["failed"] += 1
    return counts

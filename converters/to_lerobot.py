"""Missions -> a LiMo LeRobotDataset (v3, schema of :mod:`lerobot_limo.dataset_schema`), written atomically.

Per kept key-camera frame the writer stores the image(s) resized to ``image_hw`` (video), the base pose at
the image time (``observation.state``, interpolated), the teleop sample in goal slot 0, optional geometric
goals in slots 1..K (filled by a ``label_frame`` hook, batched over frames), and the robot-centric elevation
map (nearest map within the tolerance, else all NaN).

Streaming and memory: a reader thread (:class:`converters.prefetch.Prefetch`) reads records once, in time
order, up to ``prefetch_frames`` frames ahead, decoding JPEGs at reduced size in a pool; a row stage thread
(:class:`converters.frame_rows.FrameRows`: poses, teleop, map crops, the ``label_frame`` plans) runs
``ROW_BATCHES_AHEAD`` batches ahead, so the labeller plans while this thread adds and saves frames; video is
encoded as frames are added (:mod:`converters.lerobot_writing`). Per mission only LeRobot's episode buffer
grows, capped by ``max_episode_frames`` (longer segments are cut on a time grid of the recording's clock).

Safety: everything is written to ``.<name>.partial`` beside the target and renamed onto the target only
after ``finalize()``; an exception or Ctrl-C removes the partial folder, so the target never holds a
half-written dataset. An existing target is refused unless ``overwrite=True``.

Configuration: `converters.writer_config.WriterConfig`; reports `converters.reports`; upload `converters.hub`.

Extra metadata: ``meta/limo.json`` (schema version, goal slots, per-episode mission, split, segment and time
range, per-mission source, topics and counts) and ``meta/limo_frames.parquet`` (per frame: episode, frame
index, source time and source image index, teleop validity).
"""

from __future__ import annotations

import json
import logging
import shutil
import signal
import sys
import threading
import time
from collections import Counter
from concurrent.futures import ThreadPoolExecutor
from dataclasses import asdict
from pathlib import Path

import numpy as np
from tqdm import tqdm

from converters.frame_rows import FrameRow, FrameRows
from converters.hub import dataset_card_text, load_limo_metadata, push_limo_dataset
from converters.mission import (
    AssemblyConfig,
    DropCounter,
    Mission,
    MissionError,
    TimeWindow,
    assemble_frames,
    grid_origin,
    time_cell,
)
from converters.mission_split import MissionSplit
from converters.prefetch import Prefetch
from converters.reports import MissionReport, check_frames_read, format_summary
from converters.teleop import TeleopConfig
from converters.writer_config import LabelFrameFn, WriterConfig
from lerobot_limo import dataset_schema as schema
from lerobot_limo.io_utils import (
    LEROBOT_INFO_FILE,
    LIMO_FRAMES_FILE,
    LIMO_META_FILE,
    check_overwritable,
    json_default,
    replace_folder,
)
from lerobot_limo.video_backend import video_backend

#: The writer's public names, with those of its configuration, reports and upload that callers import from
#: here (``from converters.to_lerobot import LimoDatasetWriter, WriterConfig``).
__all__ = [
    "TERMINATION_SIGNALS",
    "ConversionInterrupted",
    "LabelFrameFn",
    "LimoDatasetWriter",
    "MissionReport",
    "MissionSplit",
    "WriterConfig",
    "dataset_card_text",
    "format_summary",
    "load_limo_metadata",
    "push_limo_dataset",
]

logger = logging.getLogger(__name__)

#: Batches of rows the row stage (poses, teleop, map crops, geometric labels) may hold ahead of the writer
#: thread: enough that the labeller never waits for the writer, few enough to bound the memory (a batch of
#: 16 frames holds about 10 MB of images and maps).
ROW_BATCHES_AHEAD = 4


#: Signals that end a conversion cleanly (the partial folder is removed, an old dataset stays in place).
#: SIGINT already raises KeyboardInterrupt; SIGTERM (kill, systemd, a batch scheduler) and SIGHUP (a closed
#: terminal or SSH session) would otherwise end the process without any cleanup.
TERMINATION_SIGNALS = tuple(getattr(signal, name) for name in ("SIGTERM", "SIGHUP") if hasattr(signal, name))


class ConversionInterrupted(KeyboardInterrupt):
    """A termination signal arrived during a conversion; nothing was written at the target."""

    def __init__(self, signum: int):
        self.signum = signum
        super().__init__(f"interrupted by {signal.Signals(signum).name}; nothing was written")


class LimoDatasetWriter:
    """Writes missions into one LiMo LeRobotDataset.

    Usage::

        with LimoDatasetWriter("me/limo_gt", Path("out"), WriterConfig(cameras=["front", "left"])) as w:
            w.add_mission(mission, split="train")
        # leaving the block finalizes and moves the dataset onto the target; an exception discards it.

    Args:
        repo_id: dataset id (``user/name``), recorded in the metadata and used by --push_to_hub.
        root: target folder; must not exist unless ``overwrite``.
        config: how frames become the dataset (`WriterConfig`; default: its defaults).
        overwrite: replace an existing dataset at ``root`` (only a LeRobot/LiMo dataset or an empty folder).
        geometric_goals_per_frame: K geometric goal slots after the teleop slot (G = 1 + K), filled by
            ``label_frame`` (see :data:`LabelFrameFn`) from each frame's elevation map, one call per batch
            of up to ``config.batch_size`` frames. With K > 0 and no hook the slots stay empty.
        label_frame: the geometric labeller's hook, or None.
        teleop: teleop sampling (docs/DESIGN.md section 3).
        assembly: how records become frames: key camera, pairing tolerances and the reorder window.
        show_progress: tqdm progress bars.
        skip_failed_missions: on a read error (corrupt bag, missing topic) record it in the mission's report
            and go on with the next mission; episodes it completed before the error are kept. Default: raise,
            so nothing is written at the target.
    """

    def __init__(
        self,
        repo_id: str,
        root: str | Path,
        config: WriterConfig | None = None,
        *,
        overwrite: bool = False,
        geometric_goals_per_frame: int = 0,
        label_frame: LabelFrameFn | None = None,
        teleop: TeleopConfig | None = None,
        assembly: AssemblyConfig | None = None,
        show_progress: bool = True,
        skip_failed_missions: bool = False,
    ):
        self.repo_id = repo_id
        self.root = Path(root)
        self.config = config if config is not None else WriterConfig()
        self.overwrite = overwrite
        if geometric_goals_per_frame < 0:
            raise ValueError(f"geometric_goals_per_frame must be >= 0, got {geometric_goals_per_frame}")
        self.geometric_goals_per_frame = int(geometric_goals_per_frame)
        self.label_frame = label_frame
        self.teleop = teleop if teleop is not None else TeleopConfig()
        self.assembly = assembly if assembly is not None else AssemblyConfig()
        self.show_progress = show_progress
        self.skip_failed_missions = skip_failed_missions
        if self.assembly.key_camera not in self.config.cameras:
            raise ValueError(
                f"cameras {self.config.cameras} must include the key camera {self.assembly.key_camera!r}"
            )
        self.reports: list[MissionReport] = []
        self.timings: Counter = Counter()
        self._episodes: list[dict] = []
        self._frame_rows: dict[str, list] = {
            k: []
            for k in ("episode_index", "frame_index", "source_time_s", "source_image_index", "teleop_valid")
        }
        self._missions: dict[str, dict] = {}
        self._dataset = None
        self._finalized = False
        self._signalled: int | None = None  # a termination signal that arrived inside the `with` block
        target = self.root
        if target.exists() and not overwrite:
            raise FileExistsError(
                f"{target} already exists; pass overwrite=True (CLI: --overwrite=true) to replace it, or pick another --root"
            )
        if overwrite:
            # Only a dataset (or an empty folder) may be replaced: never a folder of someone's own files.
            check_overwritable(target, (LEROBOT_INFO_FILE, LIMO_META_FILE))
        self.partial_root = target.parent / f".{target.name}.partial"
        if self.partial_root.exists():
            logger.warning("removing %s left by an interrupted conversion", self.partial_root)
            shutil.rmtree(self.partial_root)
        target.parent.mkdir(parents=True, exist_ok=True)
        self._segment_size = 0
        self._segment_last_stamp = -np.inf
        self._segment_rows: list[tuple[float, int, bool]] = []
        self._segment_index = 0
        self._cell_origin = 0.0
        self._current: tuple[str, str] | None = None
        key, k = self.assembly.key_camera, self.geometric_goals_per_frame
        self._rows = FrameRows(self.config, self.teleop, key, k, self.label_frame, self.timings)

    @property
    def num_goal_slots(self) -> int:
        """G = 1 + K: the teleop slot, then the geometric ones."""
        return 1 + self.geometric_goals_per_frame

    # ---- context manager

    def __enter__(self) -> LimoDatasetWriter:
        self._old_handlers = {}
        self._old_unraisablehook = None
        if threading.current_thread() is threading.main_thread():  # handlers can only be set there
            for signum in TERMINATION_SIGNALS:
                self._old_handlers[signum] = signal.signal(signum, self._on_signal)
            self._old_unraisablehook = sys.unraisablehook
            sys.unraisablehook = self._on_unraisable
        return self

    def _on_unraisable(self, unraisable) -> None:
        # A signal's exception lost in a finaliser would print a traceback ("Exception ignored in ..."); it is
        # raised again at the next frame (`_on_signal`) and the command says it in one line: note it quietly.
        if isinstance(unraisable.exc_value, ConversionInterrupted):
            logger.debug("a termination signal's exception was lost in %r; raised again at the next frame",
                         unraisable.object)  # fmt: skip
            return
        self._old_unraisablehook(unraisable)

    def _on_signal(self, signum, _frame) -> None:
        # Python runs the handler wherever the main thread is, a finaliser (``__del__``) included, where the
        # exception is only printed ("Exception ignored in ...") and the conversion would go on: remember the
        # signal, so the next frame raises it again (`_raise_if_signalled`) and the end does not finalize.
        self._signalled = signum
        raise ConversionInterrupted(signum)

    def _raise_if_signalled(self) -> None:
        if self._signalled is not None:
            raise ConversionInterrupted(self._signalled)

    def __exit__(self, exc_type, exc, tb) -> None:
        swallowed = exc_type is None and self._signalled is not None
        try:
            if exc_type is None and not swallowed:
                self.finalize()
            else:
                # A second signal must not cut the clean-up short (it would leave the partial folder).
                for signum in self._old_handlers:
                    signal.signal(signum, signal.SIG_IGN)
                self.abort()
        finally:
            for signum, handler in self._old_handlers.items():
                signal.signal(signum, handler)
            self._old_handlers = {}
            if self._old_unraisablehook is not None:
                sys.unraisablehook, self._old_unraisablehook = self._old_unraisablehook, None
        if swallowed:  # the signal's exception was lost where it was raised: nothing was written, say so
            raise ConversionInterrupted(self._signalled)

    # ---- dataset creation

    def _ensure_dataset(self):
        if self._dataset is not None:
            return self._dataset
        from lerobot.configs.video import RGBEncoderConfig

        from converters.lerobot_writing import LimoLeRobotDataset

        cfg = self.config
        features = schema.limo_features(self.num_goal_slots, cfg.image_hw, cfg.cameras, cfg.with_elevation)
        self._dataset = LimoLeRobotDataset.create(
            repo_id=self.repo_id,
            fps=cfg.fps,
            features=features,
            root=self.partial_root,
            robot_type="anymal_d",
            use_videos=True,
            streaming_encoding=True,
            rgb_encoder=RGBEncoderConfig(vcodec=cfg.vcodec, preset=cfg.encoder_preset),
            encoder_threads=cfg.encoder_threads,
            video_backend=video_backend(),  # chosen without LeRobot's noisy torchcodec probe
        )
        return self._dataset

    # ---- missions

    def add_mission(
        self, mission: Mission, split: str = "train", window: TimeWindow | None = None
    ) -> MissionReport:
        """Convert one mission into one or more episodes (contiguous segments). Returns its report.
        ``window`` (cells of ``config.episode_cell_s``): only its frames (`lerobot_limo.scaleout.windows`)."""
        cfg = self.config
        if window is not None and window.cell_s != cfg.episode_cell_s:
            raise ValueError(
                f"a {window.cell_s} s window grid; episodes are cut every {cfg.episode_cell_s} s"
            )
        if self._finalized:
            raise RuntimeError("the writer is finalized; create a new one")
        report = MissionReport(mission=mission.name, split=split)
        self.reports.append(report)
        if mission.name in self._missions:
            raise ValueError(f"mission {mission.name} was already added to this dataset")
        need_map = cfg.with_elevation or self.label_frame is not None
        read_maps = need_map and mission.has_elevation()
        drops = DropCounter()
        read_drops = DropCounter()  # counted by the reader thread (a Counter is not safe to share)
        read_notes = Counter()  # likewise
        row_drops, row_notes = DropCounter(), Counter()  # counted by the row stage's thread
        progress = tqdm(
            desc=f"{mission.name}",
            total=mission.expected_frames(self.assembly.key_camera),
            unit="frame",
            disable=not self.show_progress,
            leave=False,
        )

        def on_read():
            report.frames_read += 1
            progress.update(1)

        track = None
        try:
            if need_map and not read_maps:  # all-NaN maps would pass for data and label nothing
                raise MissionError(
                    f"mission {mission.name}: {mission.elevation_problem()}\n(convert with "
                    "--writer.with_elevation=false and no geometric slots to store no maps)"
                )
            missing = [c for c in cfg.cameras if c not in mission.cameras]
            if missing:
                raise MissionError(
                    f"mission {mission.name} has no {missing} camera(s); it provides {mission.cameras}"
                )
            self._current = (mission.name, split)
            self._segment_index = 0
            self._cell_origin = (
                window.origin_s
                if window is not None
                else grid_origin(mission.time_span(self.assembly.key_camera), cfg.fps)
            )
            self._rows.start_mission()
            with ThreadPoolExecutor(max_workers=max(1, cfg.decode_workers)) as pool:

                def decoded_frames():
                    cameras = tuple(cfg.cameras)
                    records = mission.records(cameras, read_maps)
                    frames = assemble_frames(
                        records, cameras, read_maps, self.assembly, read_drops, on_read, window
                    )
                    return self._rows.decoded(frames, pool, mission, read_drops, read_notes)

                # Reading and decoding go on while this thread reads the pose tracks and creates the
                # dataset; the row stage (incl. the labeller) runs batches ahead while this one adds frames
                # and saves episodes (LeRobot's stats and parquet writing are single-threaded).
                reader = Prefetch(
                    decoded_frames, maxsize=cfg.prefetch_frames, name=f"limo-read-{mission.name}"
                )
                reader.start()
                row_stage = None
                try:
                    track = mission.pose_track()
                    map_track = mission.map_pose_track() if read_maps else None
                    self._ensure_dataset()  # before the first plan: the partial folder exists from here

                    def row_batches(track=track, map_track=map_track):
                        return self._rows.batches(reader, mission, track, map_track, row_notes, row_drops)

                    row_stage = Prefetch(
                        row_batches, maxsize=ROW_BATCHES_AHEAD, name=f"limo-rows-{mission.name}"
                    )
                    for rows in row_stage:
                        self._write_rows(rows, report, drops)
                finally:
                    if row_stage is not None:
                        # not waiting out a planner batch on an error or Ctrl-C (the stage writes nothing)
                        row_stage.close(join_timeout_s=1.0)
                        self.timings["wait_rows_s"] += row_stage.wait_s
                    reader.close()
                    self.timings["wait_reader_s"] += reader.wait_s
            self._close_segment(report, drops)
        except MissionError as err:
            if not self.skip_failed_missions:
                raise
            logger.error("skipping the rest of mission %s: %s", mission.name, err)
            report.error = str(err)
            self._drop_open_segment(report, drops, "mission failed before the end of this segment")
        finally:
            progress.close()
            camera_infos = self._camera_infos(mission)
            mission.close()
        log = mission.read_log
        for counter in (drops, read_drops, row_drops):
            report.dropped.update(counter)
        for notes in (read_notes, row_notes, log.counts):
            report.notes.update(notes)
        report.times.update({k: list(v) for k, v in log.times.items()})
        windowed = window is not None and not window.whole  # reads a part: the scale-out checks the count
        listed = mission.expected_frames(self.assembly.key_camera)
        report.error = check_frames_read(
            report.frames_read,
            None if windowed else listed,
            report.error,
            report.notes,
            self.assembly.key_camera,
        )
        self._missions[mission.name] = {
            "split": split,
            "source": mission.source,
            **mission.description(),
            "camera_info": camera_infos,
            "pose_frame": track.frame_id if track is not None else None,
            "pose_source": track.source if track is not None else None,
            "counts": report.to_dict(),
        }
        if windowed:
            self._missions[mission.name]["window"] = window.record(log.counts, listed)
        return report

    def record_failed_mission(self, name: str, split: str, error: str) -> MissionReport:
        """Record a mission that could not be opened (``skip_failed_missions``): in the summary and metadata."""
        report = MissionReport(mission=name, split=split, error=error)
        self.reports.append(report)
        self._missions[name] = {"split": split, "counts": report.to_dict()}
        logger.error("skipping mission %s: %s", name, error)
        return report

    def _write_rows(self, rows: list[FrameRow], report: MissionReport, drops: DropCounter) -> None:
        t_add = time.perf_counter()
        for row in rows:
            self._add(row, report, drops)
        self.timings["add_frame_s"] += time.perf_counter() - t_add

    def _camera_infos(self, mission: Mission) -> dict:
        out = {}
        for cam in self.config.cameras:
            try:
                info = mission.camera_info(cam) if cam in mission.cameras else None
            except MissionError:
                info = None
            out[cam] = info.to_dict() if info is not None else None
        return out

    # ---- episodes

    def _add(self, item: FrameRow, report: MissionReport, drops: DropCounter) -> None:
        self._raise_if_signalled()
        cfg = self.config
        if self._segment_size:
            # LeRobot's ``timestamp`` is frame_index / fps. An episode goes on only while that stays within
            # half a frame period of the source time since its first frame, so delta_timestamps pick the
            # frames they name: a dropped (or never recorded) frame starts a new episode. Long segments
            # are cut on the grid of WriterConfig.max_episode_frames (the scale-out's windows: whole cells).
            period = 1.0 / cfg.fps
            cell_s, origin = cfg.episode_cell_s, self._cell_origin
            new_cell = time_cell(item.stamp, cell_s, origin) != time_cell(
                self._segment_rows[0][0], cell_s, origin
            )
            elapsed = item.stamp - self._segment_rows[0][0]
            gap = item.stamp - self._segment_last_stamp > cfg.max_frame_gap_s
            off_timing = abs(elapsed - self._segment_size * period) > 0.5 * period
            if new_cell:
                pass  # a grid cut (not noted): a window's first episode cannot see the cell before
            elif gap:
                report.notes["new episode after a time gap"] += 1
            elif off_timing:
                report.notes[
                    f"new episode: a frame missing (dropped or not recorded) or more than half a frame period "
                    f"off the {cfg.fps} Hz timing"
                ] += 1
            if gap or off_timing or new_cell:
                self._close_segment(report, drops)
        ds = self._ensure_dataset()
        frame = {
            schema.STATE_KEY: item.state,
            schema.GOAL_KEY: item.goals,
            schema.GOAL_SOURCE_KEY: item.sources,
            schema.ACTION_KEY: item.paths,
            "task": schema.DEFAULT_TASK,
        }
        for cam, rgb in item.images.items():
            frame[schema.image_key(cam)] = rgb
        if cfg.with_elevation:
            frame[schema.ELEVATION_KEY] = item.elevation
        ds.add_frame(frame)
        self._segment_rows.append((item.stamp, item.index, item.teleop_valid))
        self._segment_size += 1
        self._segment_last_stamp = item.stamp

    def _drop_open_segment(self, report: MissionReport, drops: DropCounter, reason: str) -> None:
        if self._segment_size and self._dataset is not None:
            self._dataset.clear_episode_buffer()
            drops.drop(reason, self._segment_size)
        self._segment_size, self._segment_rows, self._segment_last_stamp = 0, [], -np.inf

    def _close_segment(self, report: MissionReport, drops: DropCounter) -> None:
        if not self._segment_size:
            return
        ds = self._dataset
        size = self._segment_size
        rows = self._segment_rows
        self._segment_size, self._segment_rows, self._segment_last_stamp = 0, [], -np.inf
        if size < self.config.min_episode_frames:
            ds.clear_episode_buffer()
            drops.drop(
                f"segment shorter than {self.config.min_episode_frames} frames (LeRobot stats need 2+)", size
            )
            return
        t = time.perf_counter()
        episode_index = ds.meta.total_episodes
        ds.save_episode()
        self.timings["save_episode_s"] += time.perf_counter() - t
        mission, split = self._current
        self._episodes.append(
            {
                "episode_index": episode_index,
                "mission": mission,
                "split": split,
                "segment": self._segment_index,
                "start_time_s": rows[0][0],
                "end_time_s": rows[-1][0],
                "num_frames": size,
            }
        )
        self._segment_index += 1
        for frame_index, (stamp, index, valid) in enumerate(rows):
            self._frame_rows["episode_index"].append(episode_index)
            self._frame_rows["frame_index"].append(frame_index)
            self._frame_rows["source_time_s"].append(stamp)
            self._frame_rows["source_image_index"].append(index)
            self._frame_rows["teleop_valid"].append(valid)
        report.frames_kept += size
        report.episodes += 1

    # ---- finish

    def limo_metadata(self) -> dict:
        cfg = self.config
        splits: dict[str, list[str]] = {}
        for episode in self._episodes:  # missions that gave at least one episode
            names = splits.setdefault(episode["split"], [])
            if episode["mission"] not in names:
                names.append(episode["mission"])
        return {
            "schema_version": schema.SCHEMA_VERSION,
            "repo_id": self.repo_id,
            "num_goal_slots": self.num_goal_slots,
            "geometric_goals_per_frame": self.geometric_goals_per_frame,
            "geometric_labelled": self.label_frame is not None and self.geometric_goals_per_frame > 0,
            # A labeller that can describe itself (lerobot_limo.planning.labeller) records its parameters
            # and counts, as limo-label does.
            **(
                {"geometric_labelling": {**self.label_frame.metadata(), "tool": "limo-convert"}}
                if hasattr(self.label_frame, "metadata") and self.geometric_goals_per_frame > 0
                else {}
            ),
            "cameras": list(cfg.cameras),
            "image_hw": list(cfg.image_hw),
            "with_elevation": cfg.with_elevation,
            "fps": cfg.fps,
            "teleop": asdict(self.teleop),
            "assembly": asdict(self.assembly),
            "frames": {
                "state": "base pose [x, y, yaw] in the mission's odometry frame (m, rad)",
                "goal": "robot frame at the image time: x forward, y left, yaw counter-clockwise (m, rad)",
                "action": "50 waypoints [x, y, yaw], 0.1 s apart (time-warped when the goal is nearer than 5 s)",
                "elevation": "robot-centric yaw-aligned 200 x 200 x 0.04 m, [x_idx, y_idx], cell (0,0) at (-4, -4) m, NaN unknown",
            },
            "splits": splits,
            "episodes": self._episodes,
            "missions": self._missions,
        }

    def finalize(self) -> Path:
        """Finish the dataset and move it onto the target. Raises if no frame was kept (nothing written)."""
        if self._finalized:
            return self.root
        self._finalized = True
        if self._dataset is None or not self._episodes:
            self._discard()
            raise MissionError(
                "no frames kept in any mission; nothing written.\n" + format_summary(self.reports)
            )
        try:
            self._dataset.finalize()
            meta = self.limo_metadata()
            (self.partial_root / LIMO_META_FILE).write_text(json.dumps(meta, indent=2, default=json_default))
            self._write_frames_table()
        except BaseException:
            self._discard()
            raise
        target = self.root
        if target.exists():  # overwrite was asked for and allowed (checked at construction)
            check_overwritable(target, (LEROBOT_INFO_FILE, LIMO_META_FILE))  # it may have changed since
        # The two renames of a replacement must not be split by a signal (it would leave only the old copy
        # aside); signals that arrive meanwhile are delivered right after.
        blocked = {signal.SIGINT, *TERMINATION_SIGNALS}
        previous = signal.pthread_sigmask(signal.SIG_BLOCK, blocked)
        try:
            replace_folder(self.partial_root, target)
        finally:
            signal.pthread_sigmask(signal.SIG_SETMASK, previous)
        return target

    def _write_frames_table(self) -> None:
        import pyarrow as pa
        import pyarrow.parquet as pq

        table = pa.table(
            {
                "episode_index": pa.array(self._frame_rows["episode_index"], pa.int64()),
                "frame_index": pa.array(self._frame_rows["frame_index"], pa.int64()),
                "source_time_s": pa.array(self._frame_rows["source_time_s"], pa.float64()),
                "source_image_index": pa.array(self._frame_rows["source_image_index"], pa.int64()),
                "teleop_valid": pa.array(self._frame_rows["teleop_valid"], pa.bool_()),
            }
        )
        pq.write_table(table, self.partial_root / LIMO_FRAMES_FILE)

    def abort(self) -> None:
        """Discard everything written so far (the target is untouched)."""
        self._finalized = True
        self._discard()

    def _discard(self) -> None:
        if self._dataset is not None:
            try:
                if self._dataset.writer is not None and self._dataset.writer.episode_buffer is not None:
                    self._dataset.clear_episode_buffer()
                self._dataset.finalize()
            except Exception:  # best effort: the folder is removed below anyway
                logger.debug("finalize during abort failed", exc_info=True)
        if self.partial_root.exists():
            shutil.rmtree(self.partial_root, ignore_errors=True)

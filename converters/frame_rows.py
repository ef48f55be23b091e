"""Frames of a mission -> dataset rows: images decoded ahead, the pose, the goal slots and the elevation map.

:class:`FrameRows` does, per batch of assembled frames (:func:`converters.mission.assemble_frames`), what
the writer stores: the base pose at the image time (interpolated; a frame without one is dropped), the
teleop sample in goal slot 0 (:mod:`converters.teleop`), the robot-centric elevation map (nearest map
within the tolerance, else all NaN) and the geometric goals in slots 1..K from the ``label_frame`` hook.
It also refuses a key camera whose rate is not the dataset's fps. JPEGs are decoded in a thread pool, ahead
of use, at reduced size. The episodes and files are the writer's (:mod:`converters.to_lerobot`).
"""

from __future__ import annotations

import logging
import time
from collections import Counter, deque
from collections.abc import Iterable, Iterator
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass

import numpy as np

from converters.mission import (
    DropCounter,
    Frame,
    Mission,
    MissionError,
    UndecodableMessage,
    decode_image,
    image_size,
    reduction_factor,
)
from converters.teleop import TeleopConfig, teleop_samples
from converters.writer_config import LabelFrameFn, WriterConfig
from lerobot_limo import dataset_schema as schema
from lerobot_limo.gridmap import robot_centric_crop

logger = logging.getLogger(__name__)


@dataclass
class FrameRow:
    """A frame ready to be added: everything but the LeRobot bookkeeping."""

    stamp: float
    index: int
    images: dict[str, np.ndarray]
    state: np.ndarray
    elevation: np.ndarray | None
    goals: np.ndarray
    sources: np.ndarray
    paths: np.ndarray
    teleop_valid: bool


class FrameRows:
    """Turns the frames of a mission into :class:`FrameRow` s (see the module docstring).

    Args:
        config: the writer's configuration (image size, cameras, elevation, fps, pose gap, decoding).
        teleop: teleop sampling.
        key_camera: the camera that defines frames (its rate is checked against ``config.fps``).
        geometric_goals_per_frame: K geometric slots after the teleop slot, filled by ``label_frame``.
        label_frame: the labeller's hook, or None (the geometric slots stay empty).
        timings: a Counter the stage times (seconds) are added to (the writer's ``timings``).
    """

    def __init__(
        self,
        config: WriterConfig,
        teleop: TeleopConfig,
        key_camera: str,
        geometric_goals_per_frame: int,
        label_frame: LabelFrameFn | None,
        timings: Counter,
    ):
        self.config = config
        self.teleop = teleop
        self.key_camera = key_camera
        self.geometric_goals_per_frame = geometric_goals_per_frame
        self.label_frame = label_frame
        self.timings = timings
        self.start_mission()

    def start_mission(self) -> None:
        """Forget the frame intervals seen so far (each mission's rate is checked on its own)."""
        self._intervals: list[float] = []
        self._rate_checked = False

    def decoded(
        self,
        frames: Iterator[Frame],
        pool: ThreadPoolExecutor,
        mission: Mission,
        drops: DropCounter,
        notes: Counter,
    ):
        """Decode images ahead of use in the pool; yields ``(frame, {camera: rgb})`` in order."""
        cfg = self.config
        reductions: dict[str, int] = {}
        in_flight: deque[tuple[Frame, dict[str, Future]]] = deque()
        lookahead = max(8, 8 * cfg.decode_workers * len(cfg.cameras))

        def reduction_for(cam: str, payload) -> int:
            if cam not in reductions:
                info = mission.camera_info(cam)
                hw = (info.height, info.width) if info is not None and info.width > 0 else None
                if hw is None:
                    try:
                        hw = image_size(payload)
                    except ValueError:
                        return 1
                reductions[cam] = reduction_factor(hw, cfg.image_hw)
            return reductions[cam]

        def pop():
            frame, futures = in_flight.popleft()
            t = time.perf_counter()
            try:
                images = {c: f.result() for c, f in futures.items()}
            except ValueError:
                drops.drop("undecodable image")
                return None
            finally:
                self.timings["wait_decode_s"] += time.perf_counter() - t
            return frame, images

        for frame in frames:
            if frame.elevation is not None:
                try:
                    frame.elevation.get()  # decode the picked map here, ahead of the writer thread
                except UndecodableMessage as err:
                    logger.warning("mission %s: %s", mission.name, err)
                    notes["elevation unknown: the nearest map is undecodable"] += 1
                    frame.elevation, frame.elevation_undecodable = None, True
            futures = {
                cam: pool.submit(decode_image, payload, cfg.image_hw, reduction_for(cam, payload))
                for cam, payload in frame.images.items()
            }
            in_flight.append((frame, futures))
            if len(in_flight) > lookahead and (item := pop()) is not None:
                yield item
        while in_flight:
            if (item := pop()) is not None:
                yield item

    def batches(
        self, frames: Iterable, mission: Mission, track, map_track, notes: Counter, drops: DropCounter
    ) -> Iterator[list[FrameRow]]:
        """The rows of ``frames`` (``(frame, images)`` in order), one list per batch of ``config.batch_size``.

        Run by the writer's row stage, a thread of its own between the reader and the writer thread: the
        poses, teleop labels, map crops and the labeller's plans of the next batches are made while the
        writer thread adds and saves the current ones. Its notes and drops go to ``notes`` and ``drops``,
        counters of its own (the writer merges them into the mission's report).
        """
        batch: list = []
        for item in frames:
            batch.append(item)
            if len(batch) >= self.config.batch_size:
                yield self.rows(batch, mission, track, map_track, notes, drops)
                batch = []
        if batch:
            yield self.rows(batch, mission, track, map_track, notes, drops)

    def rows(
        self, batch, mission: Mission, track, map_track, notes: Counter, drops: DropCounter
    ) -> list[FrameRow]:
        """The rows of one batch of ``(frame, images)``, in order; frames without a pose are dropped."""
        cfg = self.config
        t_start = time.perf_counter()
        stamps = np.array([f.stamp for f, _ in batch])
        ids = np.array([f.index for f, _ in batch])
        states, ok = track.at(stamps, max_gap_s=cfg.max_pose_gap_s)
        if not ok.all():
            drops.drop("no pose at the image time (outside the odometry or across a gap)", int((~ok).sum()))
            keep = np.flatnonzero(ok)
            batch = [batch[k] for k in keep]
            stamps, ids, states = stamps[keep], ids[keep], states[keep]
        if not batch:
            return []
        self._check_frame_rate(stamps, mission)
        teleop = teleop_samples(track, stamps, ids, mission.name, self.teleop, cfg.max_pose_gap_s)
        for reason in teleop.reasons:
            if reason is not None:
                notes[f"teleop slot empty: {reason}"] += 1

        elevation = None
        if cfg.with_elevation or self.label_frame is not None:
            elevation = self._elevation_batch(batch, stamps, map_track, notes)
        n, slots = len(batch), 1 + self.geometric_goals_per_frame
        goals = np.zeros((n, slots, 3), dtype=np.float32)
        sources = np.full((n, slots), schema.SOURCE_EMPTY, dtype=np.int64)
        paths = np.zeros((n, slots, schema.NUM_WAYPOINTS, 3), dtype=np.float32)
        goals[:, schema.TELEOP_SLOT] = teleop.goals
        paths[:, schema.TELEOP_SLOT] = teleop.paths
        sources[teleop.valid, schema.TELEOP_SLOT] = schema.SOURCE_TELEOP
        if self.geometric_goals_per_frame > 0 and self.label_frame is not None:
            self._label(elevation, goals, sources, paths, notes)
        self.timings["labels_and_maps_s"] += time.perf_counter() - t_start

        return [
            FrameRow(
                stamp=float(stamps[k]),
                index=int(ids[k]),
                images=images,
                state=states[k].astype(np.float32),
                elevation=elevation[k] if (elevation is not None and cfg.with_elevation) else None,
                goals=goals[k],
                sources=sources[k],
                paths=paths[k],
                teleop_valid=bool(teleop.valid[k]),
            )
            for k, (_frame, images) in enumerate(batch)
        ]

    def _check_frame_rate(self, stamps: np.ndarray, mission: Mission) -> None:
        """A key camera at another rate than ``fps`` would make every frame an episode split (or, before
        those splits, every LeRobot timestamp wrong): refuse it early, naming the rate to pass."""
        if self._rate_checked:
            return
        self._intervals.extend(np.diff(stamps).tolist())
        if len(self._intervals) < 8:
            return
        self._rate_checked = True
        period = float(np.median(self._intervals))
        fps = self.config.fps
        if abs(period * fps - 1.0) > 0.25:
            raise MissionError(
                f"mission {mission.name}: the {self.key_camera} camera runs at about "
                f"{1.0 / period:.2f} Hz but the dataset fps is {fps}; pass --writer.fps={round(1.0 / period)} "
                "(LeRobot's timestamps are frame_index / fps)"
            )

    def _elevation_batch(self, batch, stamps, map_track, notes: Counter) -> np.ndarray:
        n = len(batch)
        out = np.full((n, *schema.ELEVATION_SHAPE), np.nan, dtype=np.float32)
        map_poses, map_ok = (None, np.zeros(n, bool))
        if map_track is not None:
            map_poses, map_ok = map_track.at(stamps, max_gap_s=self.config.max_pose_gap_s)
        for k, (frame, _) in enumerate(batch):
            if frame.elevation is None:
                if frame.elevation_undecodable:
                    continue  # counted by the reader
                notes["elevation unknown: no map within the tolerance"] += 1
                continue
            emap = frame.elevation.get()
            if emap.robot_centric:
                out[k] = emap.grid.data
                continue
            if (
                map_track is not None
                and emap.frame_id
                and map_track.frame_id
                and emap.frame_id != map_track.frame_id
            ):
                raise MissionError(
                    f"elevation map frame {emap.frame_id!r} differs from the frame of the map pose source "
                    f"{map_track.source!r} ({map_track.frame_id!r}); set elevation.pose to a source in {emap.frame_id!r}"
                )
            if not map_ok[k]:
                notes["elevation unknown: no map-frame pose at the image time"] += 1
                continue
            out[k] = robot_centric_crop(emap.grid, map_poses[k])
        return out

    def _label(self, elevation, goals, sources, paths, notes: Counter) -> None:
        k_geo = self.geometric_goals_per_frame
        t = time.perf_counter()
        geo_goals, geo_paths = self.label_frame(elevation)
        self.timings["label_frame_s"] += time.perf_counter() - t
        geo_goals, geo_paths = np.asarray(geo_goals, np.float32), np.asarray(geo_paths, np.float32)
        n = len(elevation)
        if geo_goals.shape != (n, k_geo, 3) or geo_paths.shape != (n, k_geo, schema.NUM_WAYPOINTS, 3):
            raise ValueError(
                f"label_frame returned goals {geo_goals.shape} and paths {geo_paths.shape}; expected "
                f"({n}, {k_geo}, 3) and ({n}, {k_geo}, {schema.NUM_WAYPOINTS}, 3)"
            )
        filled = np.isfinite(geo_goals).all(-1) & np.isfinite(geo_paths).all((-1, -2))
        notes["geometric slots left empty by the labeller"] += int((~filled).sum())
        goals[:, 1:] = np.where(filled[..., None], geo_goals, 0.0)
        paths[:, 1:] = np.where(filled[..., None, None], geo_paths, 0.0)
        sources[:, 1:] = np.where(filled, schema.SOURCE_GEOMETRIC, schema.SOURCE_EMPTY)

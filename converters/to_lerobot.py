"""Missions -> a LiMo LeRobotDataset (v3, schema of :mod:`lerobot_limo.dataset_schema`), written atomically.

Per kept key-camera frame the writer stores the image(s) resized to ``image_hw`` (video), the base pose at
the image time (``observation.state``, interpolated), the teleop sample in goal slot 0, optional geometric
goals in slots 1..K (filled by a ``label_frame`` hook, batched over frames), and the robot-centric elevation
map (nearest map within the tolerance, else all NaN).

Streaming and memory: records are read once, in time order, with bounded buffers, by a reader thread that
runs up to ``prefetch_frames`` frames ahead of the writer; JPEGs are decoded at reduced size in a thread
pool; video is encoded while frames are added, by :mod:`converters.lerobot_writing` (LeRobot's writer with a
streaming encoder that never drops a frame, and cheaper exact stats). The only per-mission growth is
LeRobot's episode buffer, capped by ``max_episode_frames`` (a longer segment continues in a new episode of
the same mission).

Safety: everything is written to ``.<name>.partial`` beside the target and renamed onto the target only
after ``finalize()``; an exception or Ctrl-C removes the partial folder, so the target never holds a
half-written dataset. An existing target is refused unless ``overwrite=True``.

Extra metadata: ``meta/limo.json`` (schema version, goal slots, per-episode mission, split, segment and time
range, per-mission source, topics and counts) and ``meta/limo_frames.parquet`` (per frame: episode, frame
index, source time and source image index, teleop validity).
"""

from __future__ import annotations

import contextlib
import json
import logging
import queue
import shutil
import signal
import threading
import time
from collections import Counter, deque
from collections.abc import Callable, Iterator
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
from tqdm import tqdm

from converters.mission import (
    AssemblyConfig,
    DropCounter,
    Frame,
    Mission,
    MissionError,
    UndecodableMessage,
    assemble_frames,
    decode_image,
    image_size,
    reduction_factor,
)
from converters.teleop import TeleopConfig, teleop_samples
from lerobot_limo import dataset_schema as schema
from lerobot_limo.gridmap import robot_centric_crop
from lerobot_limo.io_utils import (
    LEROBOT_INFO_FILE,
    LIMO_FRAMES_FILE,
    LIMO_META_FILE,
    check_overwritable,
    json_default,
    replace_folder,
)
from lerobot_limo.video_backend import video_backend

logger = logging.getLogger(__name__)

#: Signals that end a conversion cleanly (the partial folder is removed, an old dataset stays in place).
#: SIGINT already raises KeyboardInterrupt; SIGTERM (kill, systemd, a batch scheduler) and SIGHUP (a closed
#: terminal or SSH session) would otherwise end the process without any cleanup.
TERMINATION_SIGNALS = tuple(getattr(signal, name) for name in ("SIGTERM", "SIGHUP") if hasattr(signal, name))


class ConversionInterrupted(KeyboardInterrupt):
    """A termination signal arrived during a conversion; nothing was written at the target."""

    def __init__(self, signum: int):
        self.signum = signum
        super().__init__(f"interrupted by {signal.Signals(signum).name}; nothing was written")


#: ``label_frame(elevation (B, 200, 200) float32 NaN = unknown) -> (goals (B, K, 3), paths (B, K, 50, 3))``
#: in the robot frame. A goal row containing NaN marks a slot the labeller could not fill (left empty).
#: The labeller owns its randomness (its own seed), so the writer passes none.
LabelFrameFn = Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]]


@dataclass
class WriterConfig:
    """How frames become a LiMo dataset: stored images and maps, episodes, batching and encoding.

    Set beside it, each in one place: the dataset's identity (``--repo_id``, ``--root``, ``--overwrite``),
    its geometric goal slots (``--geometric.goals_per_frame``), the teleop sampling (``--teleop.*``) and how
    records become frames (``--assembly.*``); `LimoDatasetWriter` takes them as arguments.

    Args:
        image_height: stored image height in pixels (the LiMo model's input: 308).
        image_width: stored image width in pixels (the LiMo model's input: 476).
        cameras: cameras to store, e.g. ``'[front,left,right]'``; must include the key camera (front),
            which defines frames.
        with_elevation: store the robot-centric elevation maps ``observation.elevation`` (limo-label and
            limo-eval need them).
        fps: dataset frame rate; the key camera must run at it (GrandTour cameras: 10 Hz).
        max_pose_gap_s: a frame whose pose would be interpolated across a larger odometry gap is dropped.
        max_frame_gap_s: a larger gap between kept frames starts a new episode (contiguous segments).
        min_episode_frames: shorter segments are dropped (LeRobot's stats break on one-frame episodes).
        max_episode_frames: longer segments are split into several episodes of the mission; bounds the
            memory of LeRobot's episode buffer.
        batch_size: frames per labelling / processing batch.
        decode_workers: threads decoding JPEGs (cv2 releases the GIL).
        prefetch_frames: decoded frames the reader thread may hold ahead of the writer.
        vcodec: video codec of LeRobot's encoder ("libsvtav1", "h264", ...).
        encoder_threads: threads of each video encoder (SVT-AV1's ``lp``); unset lets the codec decide.
    """

    image_height: int = schema.DEFAULT_IMAGE_HW[0]
    image_width: int = schema.DEFAULT_IMAGE_HW[1]
    cameras: list[str] = field(default_factory=lambda: ["front"])
    with_elevation: bool = True
    fps: int = 10
    max_pose_gap_s: float = 0.5
    max_frame_gap_s: float = 0.5
    min_episode_frames: int = 2
    max_episode_frames: int = 500
    batch_size: int = 16
    decode_workers: int = 2
    prefetch_frames: int = 256
    vcodec: str = "libsvtav1"
    encoder_threads: int | None = None

    def __post_init__(self):
        self.cameras = list(self.cameras)
        for cam in self.cameras:
            schema.image_key(cam)  # validates the name
        if min(self.image_hw) < 8:
            raise ValueError(
                f"--writer.image_height / --writer.image_width must be at least 8 pixels, got {self.image_hw}"
            )
        for name in ("fps", "batch_size", "prefetch_frames"):
            if getattr(self, name) < 1:
                raise ValueError(f"--writer.{name} must be >= 1, got {getattr(self, name)}")
        if self.min_episode_frames < 2:
            raise ValueError(
                "--writer.min_episode_frames must be >= 2 (one-frame episodes break LeRobot's stats), "
                f"got {self.min_episode_frames}"
            )
        if self.max_episode_frames < self.min_episode_frames:
            raise ValueError(
                f"--writer.max_episode_frames ({self.max_episode_frames}) < --writer.min_episode_frames "
                f"({self.min_episode_frames})"
            )

    @property
    def image_hw(self) -> tuple[int, int]:
        """The stored image size (height, width)."""
        return (int(self.image_height), int(self.image_width))


@dataclass
class MissionReport:
    """What happened to one mission: frames read, kept, and drops / notes by reason."""

    mission: str
    split: str
    frames_read: int = 0
    frames_kept: int = 0
    episodes: int = 0
    dropped: Counter = field(default_factory=Counter)
    notes: Counter = field(default_factory=Counter)
    #: source times (s) of what a note counts, where the reader knows them (the first few per reason)
    times: dict[str, list[float]] = field(default_factory=dict)
    error: str | None = None

    def to_dict(self) -> dict:
        return {
            "mission": self.mission,
            "split": self.split,
            "frames_read": self.frames_read,
            "frames_kept": self.frames_kept,
            "episodes": self.episodes,
            "dropped": dict(self.dropped),
            "notes": dict(self.notes),
            "times": {k: list(v) for k, v in self.times.items()},
            "error": self.error,
        }


@dataclass
class MissionSplit:
    """Which split each mission belongs to (a split YAML: ``default``, ``<split>: [missions]``, ``exclude``)."""

    default: str = "train"
    assignments: dict[str, str] = field(default_factory=dict)
    exclude: set[str] = field(default_factory=set)

    @classmethod
    def from_yaml(cls, path: str | Path) -> MissionSplit:
        import yaml

        path = Path(path)
        if not path.is_file():
            raise FileNotFoundError(f"split file {path} does not exist")
        raw = yaml.safe_load(path.read_text()) or {}
        if not isinstance(raw, dict):
            raise ValueError(f"split file {path}: expected a mapping of split name -> list of missions")
        default = str(raw.pop("default", "train"))
        exclude = {str(m) for m in (raw.pop("exclude", None) or [])}
        assignments: dict[str, str] = {}
        for split, missions in raw.items():
            if not isinstance(missions, list):
                raise ValueError(f"split file {path}: '{split}' must list mission names, got {missions!r}")
            for m in missions:
                if str(m) in assignments:
                    raise ValueError(
                        f"split file {path}: mission {m} is in both {assignments[str(m)]} and {split}"
                    )
                assignments[str(m)] = str(split)
        return cls(default, assignments, exclude)

    def split_of(self, mission: str) -> str | None:
        """The mission's split, or None if it is excluded."""
        if mission in self.exclude:
            return None
        return self.assignments.get(mission, self.default)


def format_summary(reports: list[MissionReport]) -> str:
    """A human-readable table of frames read / kept / dropped (with reasons) per mission."""
    lines = []
    total_read = total_kept = 0
    for r in reports:
        total_read += r.frames_read
        total_kept += r.frames_kept
        status = f"ERROR: {r.error}" if r.error else f"{r.episodes} episode(s)"
        lines.append(f"{r.mission} [{r.split}]: read {r.frames_read}, kept {r.frames_kept}, {status}")
        for reason, n in sorted(r.dropped.items(), key=lambda kv: -kv[1]):
            lines.append(f"    dropped {n:6d}: {reason}")
        for reason, n in sorted(r.notes.items(), key=lambda kv: -kv[1]):
            lines.append(f"    note    {n:6d}: {reason}")
            if r.times.get(reason):
                shown = ", ".join(f"{t:.3f}" for t in r.times[reason])
                more = " ..." if n > len(r.times[reason]) else ""
                lines.append(f"                  at source time {shown}{more} s")
    lines.append(f"total: read {total_read} frames, kept {total_kept}, dropped {total_read - total_kept}")
    return "\n".join(lines)


@dataclass
class _Processed:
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


class _Prefetch:
    """Iterates ``make_iterator()`` in a background thread, at most ``maxsize`` items ahead.

    An exception in the thread is raised in the consumer at the point the item would have come; ``close()``
    stops the thread and closes its iterator (so bag readers are closed in the thread that opened them).
    """

    def __init__(self, make_iterator: Callable[[], Iterator], maxsize: int, name: str):
        self._queue: queue.Queue = queue.Queue(maxsize=maxsize)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, args=(make_iterator,), daemon=True, name=name)
        self.wait_s = 0.0  # time the consumer waited for items

    def _put(self, item) -> bool:
        while not self._stop.is_set():
            try:
                self._queue.put(item, timeout=0.2)
                return True
            except queue.Full:
                continue
        return False

    def _run(self, make_iterator) -> None:
        iterator = None
        try:
            iterator = make_iterator()
            for item in iterator:
                if not self._put(("item", item)):
                    return
            self._put(("end", None))
        except BaseException as err:  # handed to the consumer
            self._put(("error", err))
        finally:
            close = getattr(iterator, "close", None)
            if close is not None:
                with contextlib.suppress(Exception):
                    close()

    def start(self) -> None:
        self._thread.start()

    def __iter__(self):
        if self._thread.ident is None:  # not started yet
            self._thread.start()
        while True:
            t = time.perf_counter()
            kind, value = self._queue.get()
            self.wait_s += time.perf_counter() - t
            if kind == "item":
                yield value
            elif kind == "end":
                return
            else:
                raise value

    def close(self) -> None:
        self._stop.set()
        with contextlib.suppress(queue.Empty):
            while True:
                self._queue.get_nowait()
        if self._thread.is_alive():
            self._thread.join()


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
        self._current: tuple[str, str] | None = None

    @property
    def num_goal_slots(self) -> int:
        """G = 1 + K: the teleop slot, then the geometric ones."""
        return 1 + self.geometric_goals_per_frame

    # ---- context manager

    def __enter__(self) -> LimoDatasetWriter:
        self._old_handlers = {}
        if threading.current_thread() is threading.main_thread():  # handlers can only be set there
            for signum in TERMINATION_SIGNALS:
                self._old_handlers[signum] = signal.signal(signum, self._on_signal)
        return self

    def _on_signal(self, signum, _frame) -> None:
        raise ConversionInterrupted(signum)

    def __exit__(self, exc_type, exc, tb) -> None:
        try:
            if exc_type is None:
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
            rgb_encoder=RGBEncoderConfig(vcodec=cfg.vcodec),
            encoder_threads=cfg.encoder_threads,
            video_backend=video_backend(),  # chosen without LeRobot's noisy torchcodec probe
        )
        return self._dataset

    # ---- missions

    def add_mission(self, mission: Mission, split: str = "train") -> MissionReport:
        """Convert one mission into one or more episodes (contiguous segments). Returns its report."""
        if self._finalized:
            raise RuntimeError("the writer is finalized; create a new one")
        cfg = self.config
        report = MissionReport(mission=mission.name, split=split)
        self.reports.append(report)
        if mission.name in self._missions:
            raise ValueError(f"mission {mission.name} was already added to this dataset")
        need_map = cfg.with_elevation or self.label_frame is not None
        read_maps = need_map and mission.has_elevation()
        drops = DropCounter()
        read_drops = DropCounter()  # counted by the reader thread (a Counter is not safe to share)
        read_notes = Counter()  # likewise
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
            self._intervals: list[float] = []
            self._rate_checked = False
            with ThreadPoolExecutor(max_workers=max(1, cfg.decode_workers)) as pool:

                def decoded_frames():
                    cameras = tuple(cfg.cameras)
                    records = mission.records(cameras, read_maps)
                    frames = assemble_frames(records, cameras, read_maps, self.assembly, read_drops, on_read)
                    return self._decoded(frames, pool, mission, read_drops, read_notes)

                # Reading, assembling and decoding run in a thread ahead of this one: they go on while this
                # thread reads the pose tracks, creates the dataset (LeRobot's imports), adds frames and
                # saves episodes (LeRobot's stats and parquet writing are single-threaded).
                reader = _Prefetch(
                    decoded_frames, maxsize=cfg.prefetch_frames, name=f"limo-read-{mission.name}"
                )
                reader.start()
                try:
                    track = mission.pose_track()
                    map_track = mission.map_pose_track() if read_maps else None
                    self._ensure_dataset()
                    batch: list[tuple[Frame, dict[str, np.ndarray]]] = []
                    for frame, images in reader:
                        batch.append((frame, images))
                        if len(batch) >= cfg.batch_size:
                            self._write_batch(batch, mission, track, map_track, report, drops)
                            batch = []
                    if batch:
                        self._write_batch(batch, mission, track, map_track, report, drops)
                finally:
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
        report.dropped.update(drops)
        report.dropped.update(read_drops)
        report.notes.update(read_notes)
        log = mission.read_log
        report.notes.update(log.counts)
        report.times.update({k: list(v) for k, v in log.times.items()})
        expected = mission.expected_frames(self.assembly.key_camera)
        if report.error is None and expected is not None and report.frames_read != expected:
            # Never fewer frames than the recording holds with nothing said (the reader names its reasons).
            report.notes[
                f"{self.assembly.key_camera} images listed by the recording's index: {expected}, read: "
                f"{report.frames_read}"
            ] += 1
        if report.frames_read == 0 and report.error is None:
            report.error = "no key-camera images in the mission"
        self._missions[mission.name] = {
            "split": split,
            "source": mission.source,
            **mission.description(),
            "camera_info": camera_infos,
            "pose_frame": track.frame_id if track is not None else None,
            "pose_source": track.source if track is not None else None,
            "counts": report.to_dict(),
        }
        return report

    def record_failed_mission(self, name: str, split: str, error: str) -> MissionReport:
        """Record a mission that could not be opened (``skip_failed_missions``): in the summary and metadata."""
        report = MissionReport(mission=name, split=split, error=error)
        self.reports.append(report)
        self._missions[name] = {"split": split, "counts": report.to_dict()}
        logger.error("skipping mission %s: %s", name, error)
        return report

    def _camera_infos(self, mission: Mission) -> dict:
        out = {}
        for cam in self.config.cameras:
            try:
                info = mission.camera_info(cam) if cam in mission.cameras else None
            except MissionError:
                info = None
            out[cam] = info.to_dict() if info is not None else None
        return out

    def _decoded(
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

    def _write_batch(
        self, batch, mission: Mission, track, map_track, report: MissionReport, drops: DropCounter
    ):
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
            return
        self._check_frame_rate(stamps, mission)
        teleop = teleop_samples(track, stamps, ids, mission.name, self.teleop, cfg.max_pose_gap_s)
        for reason in teleop.reasons:
            if reason is not None:
                report.notes[f"teleop slot empty: {reason}"] += 1

        elevation = None
        if cfg.with_elevation or self.label_frame is not None:
            elevation = self._elevation_batch(batch, stamps, map_track, report)
        n, slots = len(batch), self.num_goal_slots
        goals = np.zeros((n, slots, 3), dtype=np.float32)
        sources = np.full((n, slots), schema.SOURCE_EMPTY, dtype=np.int64)
        paths = np.zeros((n, slots, schema.NUM_WAYPOINTS, 3), dtype=np.float32)
        goals[:, schema.TELEOP_SLOT] = teleop.goals
        paths[:, schema.TELEOP_SLOT] = teleop.paths
        sources[teleop.valid, schema.TELEOP_SLOT] = schema.SOURCE_TELEOP
        if self.geometric_goals_per_frame > 0 and self.label_frame is not None:
            self._label(elevation, goals, sources, paths, report)
        self.timings["labels_and_maps_s"] += time.perf_counter() - t_start

        t_add = time.perf_counter()
        for k, (_frame, images) in enumerate(batch):
            item = _Processed(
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
            self._add(item, report, drops)
        self.timings["add_frame_s"] += time.perf_counter() - t_add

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
                f"mission {mission.name}: the {self.assembly.key_camera} camera runs at about "
                f"{1.0 / period:.2f} Hz but the dataset fps is {fps}; pass --writer.fps={round(1.0 / period)} "
                "(LeRobot's timestamps are frame_index / fps)"
            )

    def _elevation_batch(self, batch, stamps, map_track, report) -> np.ndarray:
        n = len(batch)
        out = np.full((n, *schema.ELEVATION_SHAPE), np.nan, dtype=np.float32)
        map_poses, map_ok = (None, np.zeros(n, bool))
        if map_track is not None:
            map_poses, map_ok = map_track.at(stamps, max_gap_s=self.config.max_pose_gap_s)
        for k, (frame, _) in enumerate(batch):
            if frame.elevation is None:
                if frame.elevation_undecodable:
                    continue  # counted by the reader
                report.notes["elevation unknown: no map within the tolerance"] += 1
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
                report.notes["elevation unknown: no map-frame pose at the image time"] += 1
                continue
            out[k] = robot_centric_crop(emap.grid, map_poses[k])
        return out

    def _label(self, elevation, goals, sources, paths, report) -> None:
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
        report.notes["geometric slots left empty by the labeller"] += int((~filled).sum())
        goals[:, 1:] = np.where(filled[..., None], geo_goals, 0.0)
        paths[:, 1:] = np.where(filled[..., None, None], geo_paths, 0.0)
        sources[:, 1:] = np.where(filled, schema.SOURCE_GEOMETRIC, schema.SOURCE_EMPTY)

    # ---- episodes

    def _add(self, item: _Processed, report: MissionReport, drops: DropCounter) -> None:
        cfg = self.config
        if self._segment_size:
            # LeRobot's ``timestamp`` is frame_index / fps. An episode goes on only while that stays within
            # half a frame period of the source time since its first frame, so delta_timestamps pick the
            # frames they name: a dropped (or never recorded) frame starts a new episode.
            period = 1.0 / cfg.fps
            elapsed = item.stamp - self._segment_rows[0][0]
            gap = item.stamp - self._segment_last_stamp > cfg.max_frame_gap_s
            off_timing = abs(elapsed - self._segment_size * period) > 0.5 * period
            if gap:
                report.notes["new episode after a time gap"] += 1
            elif off_timing:
                report.notes[
                    f"new episode: a frame missing (dropped or not recorded) or more than half a frame period "
                    f"off the {cfg.fps} Hz timing"
                ] += 1
            if gap or off_timing or self._segment_size >= cfg.max_episode_frames:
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


def load_limo_metadata(root: str | Path) -> dict:
    """``meta/limo.json`` of a converted dataset."""
    path = Path(root) / LIMO_META_FILE
    if not path.is_file():
        raise FileNotFoundError(f"{path} not found: {root} is not a LiMo dataset written by limo-convert")
    return json.loads(path.read_text())


def dataset_card_text(meta: dict) -> str:
    """Markdown for the hub dataset card: schema, frames, units, missions and splits."""
    slots = meta["num_goal_slots"]
    h, w = meta["image_hw"]
    split_lines = "\n".join(
        f"- **{s}**: {len(ms)} mission(s): {', '.join(sorted(ms))}" for s, ms in meta["splits"].items()
    )
    cams = ", ".join(f"`observation.images.{c}`" for c in meta["cameras"])
    n_frames = sum(e["num_frames"] for e in meta["episodes"])
    return f"""A [LiMo](https://arxiv.org/abs/2601.17815) goal-conditioned navigation dataset (LiMo schema version \
{meta["schema_version"]}), converted with `limo-convert` from lerobot-limo.

{len(meta["episodes"])} episodes, {n_frames} frames at {meta["fps"]} Hz. One frame is one camera frame carrying \
{slots} goal slot(s): slot 0 the teleoperation sample (the recorded future), slots 1..{slots - 1} geometric \
(planner) goals.

| feature | dtype, shape | meaning |
|---|---|---|
| {cams} | video ({h}, {w}, 3) | RGB camera images |
| `observation.state` | float32 (3,) | {meta["frames"]["state"]} |
| `observation.goal` | float32 ({slots}, 3) | goals [x, y, yaw], {meta["frames"]["goal"]} |
| `observation.goal_source` | int64 ({slots},) | 0 teleop, 1 geometric, -1 empty slot |
| `action` | float32 ({slots}, 50, 3) | path per goal: {meta["frames"]["action"]}, robot frame |
{"| `observation.elevation` | float32 (200, 200) | " + meta["frames"]["elevation"] + " |" if meta["with_elevation"] else ""}

Units: metres, radians, seconds. Teleop sampling: variant `{meta["teleop"]["variant"]}`.
`meta/limo.json` records the mission, split and time range of every episode and the source topics;
`meta/limo_frames.parquet` the source time of every frame.

Splits:
{split_lines}
"""


def push_limo_dataset(root: str | Path, repo_id: str | None = None, private: bool | None = None) -> None:
    """Upload a converted dataset with a dataset card documenting schema, frames and units."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    meta = load_limo_metadata(root)
    dataset = LeRobotDataset(repo_id or meta["repo_id"], root=root, video_backend=video_backend())
    dataset.push_to_hub(
        tags=["LiMo", "navigation", "GrandTour", "lerobot-limo"],
        private=private,
        dataset_description=dataset_card_text(meta),
        paper="https://arxiv.org/abs/2601.17815",
        url="https://github.com/leggedrobotics/less-is-more",
    )

"""The Mission interface every reader implements, and the frame assembly shared by all of them.

A mission reader (GrandTour bags, GrandTour zarr, generic ROS1/ROS2 bags) exposes:

- pose tracks: the robot base pose ``[x, y, yaw]`` over time, in the mission's odometry frame
  (:meth:`Mission.pose_track`) and in the elevation maps' frame (:meth:`Mission.map_pose_track`). Tracks
  are small (tens of floats per second) and are loaded whole.
- a record stream (:meth:`Mission.records`): camera images (still encoded: JPEG bytes or a raw array) and
  elevation maps (decoded lazily), in the order the recording stores them. Images are never all loaded at
  once: :func:`assemble_frames` consumes the stream with buffers bounded by a time window.
- camera intrinsics (:meth:`Mission.camera_info`) and the topics used (recorded in the dataset metadata).

:func:`assemble_frames` turns the stream into :class:`Frame` objects, one per key-camera image: it restores
time order inside a window (out-of-order messages), drops what arrives later than the window (clock jumps
backwards), and pairs each key image with the nearest side-camera image and elevation map within their
tolerances. Every drop is counted by reason in :class:`DropCounter`.
"""

from __future__ import annotations

import heapq
import itertools
import math
import threading
from abc import ABC, abstractmethod
from collections import Counter, deque
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field

import cv2
import numpy as np

from lerobot_limo import se2
from lerobot_limo.gridmap import GridMap


class MissionError(RuntimeError):
    """A mission cannot be read: missing topic, corrupt file, no usable data. The message says which."""


class UndecodableMessage(ValueError):
    """One message (a map, an image) cannot be decoded: it is dropped and counted, the mission goes on."""


@dataclass
class CameraInfo:
    """Intrinsics of one camera (sensor_msgs/CameraInfo or the zarr ``camera_info`` attribute)."""

    width: int
    height: int
    K: np.ndarray  # (3, 3)
    D: np.ndarray  # (n,)
    distortion_model: str
    frame_id: str = ""

    def to_dict(self) -> dict:
        return {
            "width": int(self.width),
            "height": int(self.height),
            "K": np.asarray(self.K, dtype=float).reshape(3, 3).tolist(),
            "D": np.asarray(self.D, dtype=float).reshape(-1).tolist(),
            "distortion_model": self.distortion_model,
            "frame_id": self.frame_id,
        }


@dataclass
class PoseTrack:
    """Base poses ``(N, 3)`` ``[x, y, yaw]`` at strictly increasing ``times`` (N,) seconds, in ``frame_id``."""

    times: np.ndarray
    poses: np.ndarray
    frame_id: str
    source: str = ""

    @classmethod
    def from_samples(cls, times, poses, frame_id: str, source: str = "") -> PoseTrack:
        """Sort by time and drop duplicate stamps (out-of-order or repeated odometry messages)."""
        times = np.asarray(times, dtype=np.float64).reshape(-1)
        poses = np.asarray(poses, dtype=np.float64).reshape(-1, 3)
        if len(times) != len(poses):
            raise ValueError(f"pose track {source!r}: {len(times)} times but {len(poses)} poses")
        order = np.argsort(times, kind="stable")
        times, poses = times[order], poses[order]
        keep = np.ones(len(times), dtype=bool)
        keep[1:] = np.diff(times) > 0
        finite = np.isfinite(poses).all(axis=1) & np.isfinite(times)
        keep &= finite
        return cls(times[keep], poses[keep], frame_id, source)

    def __len__(self) -> int:
        return len(self.times)

    def at(self, query_times: np.ndarray, max_gap_s: float = np.inf) -> tuple[np.ndarray, np.ndarray]:
        """Interpolated poses ``(Q, 3)`` at ``query_times`` and a mask ``(Q,)`` of valid ones.

        A query is valid when it lies inside the track and the two samples around it are at most
        ``max_gap_s`` apart (interpolating across a recording gap would invent motion).
        """
        q = np.asarray(query_times, dtype=np.float64).reshape(-1)
        out = np.full((len(q), 3), np.nan)
        if len(self.times) < 2:
            return out, np.zeros(len(q), dtype=bool)
        upper = np.searchsorted(self.times, q, side="left").clip(1, len(self.times) - 1)
        gap = self.times[upper] - self.times[upper - 1]
        valid = (q >= self.times[0]) & (q <= self.times[-1]) & (gap <= max_gap_s)
        if valid.any():
            out[valid] = se2.interpolate_poses(self.times, self.poses, q[valid])
        return out, valid

    def nearest(self, query_times: np.ndarray) -> np.ndarray:
        """Poses of the nearest samples (no interpolation; the released LiMo code's behaviour)."""
        q = np.asarray(query_times, dtype=np.float64)
        upper = np.searchsorted(self.times, q).clip(1, len(self.times) - 1)
        pick_lower = np.abs(q - self.times[upper - 1]) <= np.abs(self.times[upper] - q)
        return self.poses[np.where(pick_lower, upper - 1, upper)]


@dataclass
class ElevationMap:
    """One elevation map: a :class:`GridMap` axis-aligned with ``frame_id``, or already robot-centric."""

    stamp: float
    grid: GridMap
    frame_id: str
    robot_centric: bool = False


@dataclass
class ImageRecord:
    """One camera message. ``payload`` is encoded bytes (JPEG/PNG) or an RGB ``(H, W, 3)`` uint8 array."""

    camera: str
    stamp: float
    index: int  # position in this camera's stream (stable id of the source image)
    payload: bytes | np.ndarray


@dataclass
class MapRecord:
    """One elevation-map message, decoded on first use (most maps are never picked)."""

    stamp: float
    index: int
    decode: Callable[[], ElevationMap] | None
    _decoded: ElevationMap | None = field(default=None, repr=False)

    def get(self) -> ElevationMap:
        if self._decoded is None:
            self._decoded = self.decode()
            self.decode = None  # let go of the raw message (every layer) once the wanted one is decoded
        return self._decoded


Record = ImageRecord | MapRecord

#: times listed per reason in a report (the count is always complete)
MAX_LISTED_TIMES = 20


class ReadLog:
    """What a reader dropped or noticed while reading, by human-readable reason, with the times involved.

    Thread-safe: a mission's pose tracks are read in the writer's thread while its records stream in the
    reader thread. The writer copies the counts into the mission's report (notes) and summary.
    """

    def __init__(self):
        self._lock = threading.Lock()
        self.counts: Counter = Counter()
        self.times: dict[str, list[float]] = {}

    def add(self, reason: str, n: int = 1, times=()) -> None:
        with self._lock:
            self.counts[reason] += int(n)
            listed = self.times.setdefault(reason, []) if len(times) else None
            if listed is not None:
                room = MAX_LISTED_TIMES - len(listed)
                listed.extend(round(float(t), 3) for t in list(times)[: max(room, 0)])


def grid_origin(span: tuple[float, float] | None, fps: float) -> float:
    """Where a mission's episode grid starts: half a frame period before the first time of its key camera
    in the recording's index (``span``, :meth:`Mission.time_span`; 0 when unknown), so that frames lie
    between grid lines, not on them. One function for the one-process writer and the scale-out's window
    plan, so both cut on the same grid."""
    return float(span[0]) - 0.5 / fps if span is not None else 0.0


class Mission(ABC):
    """A recorded mission as the converter needs it. Subclasses: the readers in ``converters/``."""

    #: mission name (GrandTour: the timestamp ``2024-11-02-17-18-32``)
    name: str
    #: reader type, e.g. "grandtour_bags"
    source: str
    #: cameras this mission provides ("front", "left", "right")
    cameras: tuple[str, ...]

    @abstractmethod
    def pose_track(self) -> PoseTrack:
        """Base pose in the mission's odometry frame (``observation.state`` and teleop labels)."""

    @abstractmethod
    def map_pose_track(self) -> PoseTrack | None:
        """Base pose in the elevation maps' frame; None if the maps are already robot-centric or absent."""

    @abstractmethod
    def records(self, cameras: tuple[str, ...], with_elevation: bool) -> Iterator[Record]:
        """Images of ``cameras`` and (if asked) elevation maps, roughly in time order, streamed."""

    @abstractmethod
    def camera_info(self, camera: str) -> CameraInfo | None:
        """Intrinsics of ``camera``, if the mission records them."""

    def has_elevation(self) -> bool:
        return True

    def elevation_problem(self) -> str:
        """Why :meth:`has_elevation` is False (names what is missing), for the error message."""
        return "the mission has no elevation maps"

    def expected_frames(self, camera: str = "front") -> int | None:
        """Number of images of ``camera`` if cheaply known (for progress bars), else None."""
        return None

    def time_span(self, camera: str = "front") -> tuple[float, float] | None:
        """About the first and last time (s) of ``camera``'s images, from the recording's index or metadata
        (no image read), else None. The scale-out plans time windows from it; a window's edges need not
        match the recording (the first window starts at minus infinity, the last ends at plus infinity)."""
        return None

    def description(self) -> dict:
        """Source details recorded in the dataset metadata (path, topics, frames)."""
        return {}

    def close(self) -> None:  # noqa: B027 - optional hook
        """Release open files."""

    @property
    def read_log(self) -> ReadLog:
        """Messages and samples the reader dropped (undecodable, invalid poses, lost to a damaged file)."""
        log = self.__dict__.get("_read_log")
        if log is None:
            log = self.__dict__["_read_log"] = ReadLog()
        return log


# --------------------------------------------------------------------------------------------------------
# Frame assembly


class DropCounter(Counter):
    """Counts dropped frames (and other events) by human-readable reason."""

    def drop(self, reason: str, n: int = 1) -> None:
        self[reason] += n


@dataclass
class Frame:
    """One key-camera image with its matched side images and elevation map (None: none within tolerance)."""

    stamp: float
    index: int
    images: dict[str, bytes | np.ndarray]
    elevation: MapRecord | None
    elevation_undecodable: bool = False  # the nearest map could not be decoded (counted by the writer)


@dataclass
class AssemblyConfig:
    """How records become frames.

    Args:
        key_camera: the camera that defines frames (LiMo: "front").
        reorder_window_s: messages may arrive up to this much later than their stamp order; later ones are
            dropped (clock jump backwards or badly out-of-order recording).
        camera_tolerance_s: a side-camera image is paired with a key image when their stamps differ by at
            most this much.
        elevation_tolerance_s: the nearest elevation map is used when within this much of the image time,
            otherwise the frame's map is unknown (all NaN).
    """

    key_camera: str = "front"
    reorder_window_s: float = 1.0
    camera_tolerance_s: float = 0.05
    elevation_tolerance_s: float = 0.25


def time_cell(stamp: float, cell_s: float, origin_s: float = 0.0) -> int:
    """The cell of the time grid ``origin_s + k * cell_s`` (seconds) holding ``stamp``.

    Episodes never span two cells (the writer cuts a segment where its frames cross a grid line) and a
    scale-out time window is a range of whole cells, so a window holds whole episodes whatever frames are
    dropped, and a windowed conversion writes the episodes of a one-process run. The one definition keeps
    the writer's cuts and the windows' edges on the same floating-point grid.
    """
    return math.floor((stamp - origin_s) / cell_s)


@dataclass(frozen=True)
class TimeWindow:
    """The frames of one scale-out shard: key images whose time cell (:func:`time_cell`) lies in
    ``[first_cell, end_cell)``; None leaves that side open (the mission's first or last window).

    Args:
        cell_s: the episode grid (``WriterConfig.episode_cell_s``: max_episode_frames / fps seconds).
        first_cell: the first cell of the window, or None (from the mission's start).
        end_cell: the cell after the window, or None (to the mission's end).
        origin_s: where the grid starts: the mission's :func:`grid_origin`.
    """

    cell_s: float
    first_cell: int | None = None
    end_cell: int | None = None
    origin_s: float = 0.0

    def holds(self, stamp: float) -> bool:
        """Whether this window owns a frame or message at ``stamp`` (non-finite: the first window)."""
        if not math.isfinite(stamp):
            return self.first_cell is None
        cell = time_cell(stamp, self.cell_s, self.origin_s)
        return (self.first_cell is None or cell >= self.first_cell) and (
            self.end_cell is None or cell < self.end_cell
        )

    @property
    def start_s(self) -> float:
        return -math.inf if self.first_cell is None else self.origin_s + self.first_cell * self.cell_s

    @property
    def end_s(self) -> float:
        return math.inf if self.end_cell is None else self.origin_s + self.end_cell * self.cell_s

    @property
    def whole(self) -> bool:
        """The window holds the whole mission."""
        return self.first_cell is None and self.end_cell is None


def _reorder(
    records: Iterator[Record], window_s: float, drops: DropCounter, window: TimeWindow | None = None
) -> Iterator[Record]:
    """Yield records in stamp order, holding at most ``window_s`` of stream in a heap.

    With a time ``window`` a drop is counted only when the window owns the dropped message's time, so the
    windows of a mission, which all read the stream from its start, count each drop once.
    """
    heap: list[tuple[float, int, Record]] = []
    counter = itertools.count()
    newest = -np.inf
    last_out = -np.inf
    for rec in records:
        if not np.isfinite(rec.stamp):
            if window is None or window.holds(rec.stamp):
                drops.drop("message with a non-finite stamp")
            continue
        if rec.stamp < last_out:
            kind = f"{rec.camera} image" if isinstance(rec, ImageRecord) else "elevation map"
            if window is None or window.holds(rec.stamp):
                drops.drop(f"{kind} stamped earlier than the reorder window (clock jump back / out of order)")
            continue
        newest = max(newest, rec.stamp)
        heapq.heappush(heap, (rec.stamp, next(counter), rec))
        while heap and heap[0][0] <= newest - window_s:
            last_out = heap[0][0]
            yield heapq.heappop(heap)[2]
    while heap:
        yield heapq.heappop(heap)[2]


class _NearestMatcher:
    """Holds a sorted aux stream's recent items; answers nearest-within-tolerance once it is safe to."""

    def __init__(self, tolerance_s: float):
        self.tolerance_s = tolerance_s
        self.items: deque = deque()
        self.newest = -np.inf
        self.ended = False

    def push(self, stamp: float, item) -> None:
        self.items.append((stamp, item))
        self.newest = max(self.newest, stamp)

    def ready_for(self, t: float) -> bool:
        return self.ended or self.newest > t + self.tolerance_s

    def nearest(self, t: float):
        while self.items and self.items[0][0] < t - self.tolerance_s:
            self.items.popleft()  # too old for this and every later key frame
        best, best_dt = None, np.inf
        for stamp, item in self.items:
            dt = abs(stamp - t)
            if dt <= self.tolerance_s and dt < best_dt:
                best, best_dt = item, dt
            if stamp > t + self.tolerance_s:
                break
        return best


def assemble_frames(
    records: Iterator[Record],
    cameras: tuple[str, ...],
    with_elevation: bool,
    config: AssemblyConfig,
    drops: DropCounter,
    on_key_image: Callable[[], None] | None = None,
    window: TimeWindow | None = None,
) -> Iterator[Frame]:
    """Group a record stream into frames; memory is bounded by the reorder window and tolerances.

    ``on_key_image`` is called once per key-camera image read (for progress bars and "frames read").

    With a time ``window`` (a scale-out shard) only the key images the window owns become frames, and are
    counted as read. The stream is still read from its start and put in order exactly as a whole-mission
    run does (so the reorder window drops the same messages); side images and maps are kept from the
    pairing tolerance before the window, and reading stops once the ordered stream is past its end by
    that tolerance: every frame of the window is paired as in a one-process run.
    """
    key = config.key_camera
    if key not in cameras:
        raise ValueError(f"key camera {key!r} must be among the cameras {cameras}")
    side = [c for c in cameras if c != key]
    matchers = {c: _NearestMatcher(config.camera_tolerance_s) for c in side}
    map_matcher = _NearestMatcher(config.elevation_tolerance_s) if with_elevation else None
    pending: deque[ImageRecord] = deque()
    last_key_stamp = -np.inf

    def resolve_ready(final: bool) -> Iterator[Frame]:
        while pending:
            head = pending[0]
            waiting = [m for m in matchers.values() if not (final or m.ready_for(head.stamp))]
            if map_matcher is not None and not (final or map_matcher.ready_for(head.stamp)):
                waiting.append(map_matcher)
            if waiting:
                return
            pending.popleft()
            images = {key: head.payload}
            missing = None
            for cam, matcher in matchers.items():
                match = matcher.nearest(head.stamp)
                if match is None:
                    missing = cam
                    break
                images[cam] = match.payload
            if missing is not None:
                drops.drop(f"no {missing} image within {config.camera_tolerance_s} s")
                continue
            elevation = map_matcher.nearest(head.stamp) if map_matcher is not None else None
            yield Frame(head.stamp, head.index, images, elevation)

    def counted(stream: Iterator[Record]) -> Iterator[Record]:
        for rec in stream:
            is_key = isinstance(rec, ImageRecord) and rec.camera == key
            if on_key_image is not None and is_key and (window is None or window.holds(rec.stamp)):
                on_key_image()
            yield rec

    margin = max(config.camera_tolerance_s, config.elevation_tolerance_s) + 1e-3
    for rec in _reorder(counted(records), config.reorder_window_s, drops, window):
        if window is not None and not window.whole:
            if rec.stamp > window.end_s + margin:
                break  # ordered: nothing later pairs with a frame of this window
            is_key = isinstance(rec, ImageRecord) and rec.camera == key
            if (is_key and not window.holds(rec.stamp)) or rec.stamp < window.start_s - margin:
                continue
        if isinstance(rec, ImageRecord):
            if rec.camera == key:
                if rec.stamp == last_key_stamp:
                    drops.drop("duplicate image stamp")
                    continue
                last_key_stamp = rec.stamp
                pending.append(rec)
            elif rec.camera in matchers:
                matchers[rec.camera].push(rec.stamp, rec)
        elif map_matcher is not None:
            map_matcher.push(rec.stamp, rec)
        yield from resolve_ready(final=False)
    for m in matchers.values():
        m.ended = True
    if map_matcher is not None:
        map_matcher.ended = True
    yield from resolve_ready(final=True)


# --------------------------------------------------------------------------------------------------------
# Images

_REDUCED_FLAGS = {1: cv2.IMREAD_COLOR, 2: cv2.IMREAD_REDUCED_COLOR_2, 4: cv2.IMREAD_REDUCED_COLOR_4}
_REDUCED_FLAGS[8] = cv2.IMREAD_REDUCED_COLOR_8


def reduction_factor(source_hw: tuple[int, int] | None, target_hw: tuple[int, int]) -> int:
    """The largest JPEG decode reduction (1, 2, 4, 8) that still yields at least ``target_hw`` pixels."""
    if source_hw is None:
        return 1
    factor = 1
    for f in (2, 4, 8):
        if source_hw[0] // f >= target_hw[0] and source_hw[1] // f >= target_hw[1]:
            factor = f
    return factor


def decode_image(payload: bytes | np.ndarray, target_hw: tuple[int, int], reduction: int = 1) -> np.ndarray:
    """RGB ``(H, W, 3)`` uint8 at ``target_hw`` from encoded bytes (reduced-size JPEG decoding) or an array."""
    if isinstance(payload, np.ndarray):
        rgb = payload
    else:
        buf = np.frombuffer(payload, dtype=np.uint8)
        try:
            bgr = cv2.imdecode(buf, _REDUCED_FLAGS[reduction])
        except cv2.error as err:  # damaged headers can make OpenCV raise instead of returning None
            raise ValueError(f"image payload of {len(payload)} bytes could not be decoded: {err}") from None
        if bgr is None:
            raise ValueError(f"image payload of {len(payload)} bytes could not be decoded")
        if bgr.ndim != 3 or bgr.shape[2] != 3:
            raise ValueError(f"image payload decodes to shape {bgr.shape}, not a colour image")
        rgb = cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)
    h, w = target_hw
    if rgb.shape[:2] != (h, w):
        # Area averaging only pays off for large factors; reduced decoding already did most of the shrink.
        large = rgb.shape[0] > 1.5 * h or rgb.shape[1] > 1.5 * w
        rgb = cv2.resize(rgb, (w, h), interpolation=cv2.INTER_AREA if large else cv2.INTER_LINEAR)
    return np.ascontiguousarray(rgb)


def image_size(payload: bytes | np.ndarray) -> tuple[int, int]:
    """``(H, W)`` of an image payload (a full decode for encoded bytes: call it once per camera)."""
    if isinstance(payload, np.ndarray):
        return payload.shape[:2]
    try:
        img = cv2.imdecode(np.frombuffer(payload, dtype=np.uint8), cv2.IMREAD_UNCHANGED)
    except cv2.error:
        img = None
    if img is None:
        raise ValueError(f"image payload of {len(payload)} bytes could not be decoded")
    return img.shape[:2]

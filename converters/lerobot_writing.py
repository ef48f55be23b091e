"""LeRobot's dataset writer, tuned for offline conversion.

:class:`LimoLeRobotDataset` is a ``LeRobotDataset`` whose episodes are written exactly as LeRobot writes them
(same parquet, videos, metadata and stats keys), with these changes for converting recordings rather than
recording live:

- Video frames are never dropped. LeRobot's streaming encoder drops a frame when its queue stays full for
  0.1 s (right for a live robot that must not stall); a converter that reads faster than AV1 encodes would
  silently lose frames. :class:`BlockingVideoEncoder` applies back-pressure instead.
- Image stats come from exact per-channel histograms (256 bins of uint8 values) of the same pixels LeRobot
  samples, many times cheaper than LeRobot's running 5000-bin histograms and exact rather than estimated.
- ``observation.elevation`` stats ignore unknown (NaN) cells. LeRobot's stats of a map with any unknown cell
  are NaN everywhere; ours keep LeRobot's layout (reduced over every axis but the last) over known cells,
  with quantiles over the frames LeRobot samples for image stats.
- ``observation.goal`` and ``action`` stats cover the goal slots that hold a sample
  (``observation.goal_source != -1``); LeRobot's would average in the zeros of empty slots.
- LeRobot's ``embed_images`` pass, a per-row ``datasets.map`` that only changes image-typed columns, is
  skipped when the dataset has no image-typed features (a LiMo dataset stores images as video), and the
  short-lived ``datasets.Dataset`` of an episode gets a random fingerprint instead of a hash of its data.

The encoder comes through LeRobot's ``_build_streaming_encoder`` hook. The stats and the episode table have
no hook in LeRobot 0.6.1: :class:`OfflineDatasetWriter` runs LeRobot's own ``save_episode`` code with those
few names bound to ours (:func:`_with_globals`). Nothing process-wide is replaced, so any other
``LeRobotDataset`` written in the same process, in any thread, is written exactly as LeRobot writes it.

:func:`replace_feature_values` writes a copy of a dataset with new values for existing features (what
limo-label needs and ``lerobot.datasets.dataset_tools`` cannot do), with the same stats.
"""

from __future__ import annotations

import contextlib
import functools
import logging
import os
import queue
import shutil
import tempfile
import threading
import types
from fractions import Fraction
from pathlib import Path

import datasets
import numpy as np
from lerobot.configs.video import DepthEncoderConfig, RGBEncoderConfig, rgb_encoder_defaults
from lerobot.datasets.compute_stats import (
    DEFAULT_QUANTILES,
    auto_downsample_height_width,
    compute_episode_stats,
)
from lerobot.datasets.dataset_writer import DatasetWriter
from lerobot.datasets.io_utils import embed_images
from lerobot.datasets.lerobot_dataset import LeRobotDataset

from lerobot_limo import dataset_schema as schema

logger = logging.getLogger(__name__)

#: features whose NaN entries mean "unknown" and are left out of the stats
NAN_AWARE_STATS_KEYS = (schema.ELEVATION_KEY,)
#: features with one row per goal slot, whose stats cover the slots that hold a sample
SLOTTED_STATS_KEYS = (schema.GOAL_KEY, schema.ACTION_KEY)


def _quantile_key(q: float) -> str:
    return f"q{int(q * 100):02d}"  # as LeRobot's RunningQuantileStats names them


def _linear_quantiles(order_statistic, count: np.ndarray, quantiles: list[float]) -> dict[str, np.ndarray]:
    """numpy's "linear" quantiles of F columns of ``count`` values each, from their order statistics.

    ``order_statistic(ranks)`` returns, for integer ranks (F,), the values (F,) of that rank in each column.
    """
    out = {}
    for q in quantiles:
        pos = q * (count - 1)
        lo = np.floor(pos).astype(np.int64)
        hi = np.minimum(lo + 1, count - 1)
        v_lo, v_hi = order_statistic(lo), order_statistic(hi)
        out[_quantile_key(q)] = v_lo + (pos - lo) * (v_hi - v_lo)
    return out


# ---------------------------------------------------------------- image stats


class ImageHistogramStats:
    """Exact per-channel stats of uint8 images, accumulated as 256-bin histograms.

    ``update`` takes one (H, W, C) uint8 frame and counts the pixels LeRobot's streaming encoder uses for
    its stats (``auto_downsample_height_width``: every pixel of images under 300 px, else a regular stride).
    ``statistics`` returns LeRobot's stats keys (min, max, mean, std, count, q01 ... q99) with shape (C,) in
    pixel units (0..255); ``count`` is the number of frames. Quantiles follow numpy's default ("linear")
    definition over all counted pixels of all frames.
    """

    def __init__(self, channels: int = 3, quantiles: list[float] | None = None):
        self.quantiles = list(DEFAULT_QUANTILES if quantiles is None else quantiles)
        self.histogram = np.zeros((channels, 256), dtype=np.int64)
        self.frames = 0

    def update(self, image: np.ndarray) -> None:
        import cv2  # calcHist releases the GIL and is ~2x faster than np.bincount here

        # The pixels LeRobot's own streaming encoder takes for stats: a stride bringing the long side to ~150.
        image = np.ascontiguousarray(
            auto_downsample_height_width(image.transpose(2, 0, 1)).transpose(1, 2, 0)
        )
        for c in range(self.histogram.shape[0]):
            self.histogram[c] += cv2.calcHist([image], [c], None, [256], [0, 256])[:, 0].astype(np.int64)
        self.frames += 1

    def statistics(self) -> dict[str, np.ndarray]:
        if self.frames < 1:
            raise ValueError("no frames: cannot compute image stats")
        values = np.arange(256, dtype=np.float64)
        hist = self.histogram.astype(np.float64)
        n = hist.sum(axis=1)
        mean = hist @ values / n
        var = np.maximum(hist @ values**2 / n - mean**2, 0.0)
        present = self.histogram > 0
        stats = {
            "min": present.argmax(axis=1).astype(np.float64),
            "max": (255 - present[:, ::-1].argmax(axis=1)).astype(np.float64),
            "mean": mean,
            "std": np.sqrt(var),
            "count": np.array([self.frames]),
        }
        cumulative = self.histogram.cumsum(axis=1)

        def value_of_rank(ranks: np.ndarray) -> np.ndarray:  # the pixel value at each channel's rank
            pairs = zip(cumulative, ranks, strict=True)
            return np.array([np.searchsorted(cum, r, side="right") for cum, r in pairs], dtype=np.float64)

        stats.update(_linear_quantiles(value_of_rank, self.histogram.sum(axis=1), self.quantiles))
        return stats


# ---------------------------------------------------------------- NaN-aware feature stats


def nan_aware_feature_stats(
    values: np.ndarray, quantiles: list[float] | None = None
) -> dict[str, np.ndarray]:
    """LeRobot's stats of a numeric feature, over its known (not NaN) entries only.

    ``values`` is (N, ..., F); like LeRobot's ``compute_episode_stats`` for a non-1-D feature, every axis but
    the last is reduced, so each stat has shape (F,) and ``count`` is N. A column with no known entry gets
    NaN stats. min, max, mean and std are exact over all N frames; the quantiles are exact (numpy's "linear"
    definition) over the frames LeRobot samples for image stats (``sample_indices``: every frame up to 100,
    then about N^0.75), which keeps the sort that quantiles need off most of a long episode.
    """
    from lerobot.datasets.compute_stats import sample_indices

    quantiles = list(DEFAULT_QUANTILES if quantiles is None else quantiles)
    values = np.asarray(values)
    num_features = values.shape[-1]
    flat = values.reshape(-1, num_features)
    unknown = np.isnan(flat)
    count = flat.shape[0] - unknown.sum(axis=0)
    empty = count == 0
    safe_count = np.maximum(count, 1)
    zeroed = np.where(unknown, np.float32(0), flat)
    mean = np.add.reduce(zeroed, axis=0, dtype=np.float64) / safe_count  # float64 accumulation, no copy
    mean_sq = np.add.reduce(np.square(zeroed), axis=0, dtype=np.float64) / safe_count
    stats = {
        "min": np.fmin.reduce(flat, axis=0).astype(np.float64),  # fmin / fmax skip NaN
        "max": np.fmax.reduce(flat, axis=0).astype(np.float64),
        "mean": mean,
        "std": np.sqrt(np.maximum(mean_sq - mean**2, 0.0)),
        "count": np.array([values.shape[0]]),
    }

    sample = values[sample_indices(values.shape[0])].reshape(-1, num_features)
    columns = np.ascontiguousarray(sample.T, dtype=np.float32)
    columns.sort(axis=1)  # NaN sorts last
    known_in_sample = np.maximum((~np.isnan(columns)).sum(axis=1), 1)
    rows = np.arange(num_features)
    stats.update(
        _linear_quantiles(lambda ranks: columns[rows, ranks].astype(np.float64), known_in_sample, quantiles)
    )
    for key, value in stats.items():
        if key != "count":
            value[empty] = np.nan
    return stats


def _empty_feature_stats(num_features: int, quantiles: list[float]) -> dict[str, np.ndarray]:
    """Stats of a feature with no value in an episode: the identity of LeRobot's ``aggregate_stats``.

    ``count`` 0 gives mean, std and quantiles no weight; min +inf and max -inf leave the other episodes'
    extremes unchanged (NaN would make the dataset's stats NaN).
    """
    zeros = np.zeros(num_features)
    stats = {
        "min": np.full(num_features, np.inf),
        "max": np.full(num_features, -np.inf),
        "mean": zeros.copy(),
        "std": zeros.copy(),
        "count": np.array([0]),
    }
    stats.update({_quantile_key(q): zeros.copy() for q in quantiles})
    return stats


def slotted_feature_stats(
    values: np.ndarray, valid: np.ndarray, quantiles: list[float] | None = None
) -> dict[str, np.ndarray]:
    """LeRobot's stats of a slotted feature over its valid slots only.

    ``values`` is (N, G, ..., F) (``observation.goal`` (N, G, 3), ``action`` (N, G, 50, 3)) and ``valid``
    (N, G) marks the slots that hold a sample (``observation.goal_source != -1``). Empty slots store zeros;
    counting them would pull every stat towards 0 (docs/DESIGN.md section 7). Each stat has LeRobot's layout,
    shape (F,), computed by LeRobot's own ``get_feature_stats`` over the valid slots' values; ``count`` is the
    number of valid slots, so that LeRobot's count-weighted ``aggregate_stats`` over episodes is exact. An
    episode without a valid slot gets :func:`_empty_feature_stats`.
    """
    from lerobot.datasets.compute_stats import get_feature_stats

    quantiles = list(DEFAULT_QUANTILES if quantiles is None else quantiles)
    values, valid = np.asarray(values), np.asarray(valid, dtype=bool)
    valid = valid.reshape(len(valid), -1)  # LeRobot stores a (1,) feature as (N,) in an episode buffer
    if valid.shape != values.shape[:2]:
        raise ValueError(f"slot mask {valid.shape} does not match values {values.shape} (N, G, ...)")
    picked = values[valid]  # (M, ..., F)
    num_slots, num_features = picked.shape[0], values.shape[-1]
    if num_slots == 0:
        return _empty_feature_stats(num_features, quantiles)
    # Rows of F values, as LeRobot's RunningQuantileStats sees an (N, ..., F) feature; done here so that
    # one valid slot still gives (F,) stats.
    stats = get_feature_stats(
        picked.reshape(-1, num_features), axis=0, keepdims=False, quantile_list=quantiles
    )
    stats["count"] = np.array([num_slots])
    return stats


def limo_episode_stats(episode_data: dict, features: dict, quantile_list: list[float] | None = None) -> dict:
    """LeRobot's ``compute_episode_stats``, with LiMo's features described by their meaning.

    - :data:`NAN_AWARE_STATS_KEYS` (the elevation map): over known cells (:func:`nan_aware_feature_stats`);
    - :data:`SLOTTED_STATS_KEYS` (goals and paths): over the slots whose ``observation.goal_source`` is not
      empty (:func:`slotted_feature_stats`), when the episode carries its goal sources.

    Every other feature goes through LeRobot's ``compute_episode_stats`` unchanged.
    """
    special = {k for k in (*NAN_AWARE_STATS_KEYS, *SLOTTED_STATS_KEYS) if k in episode_data}
    if schema.GOAL_SOURCE_KEY not in episode_data:
        special -= set(SLOTTED_STATS_KEYS)
    stats = compute_episode_stats(
        {k: v for k, v in episode_data.items() if k not in special}, features, quantile_list
    )
    for key in special:
        if key in NAN_AWARE_STATS_KEYS:
            stats[key] = nan_aware_feature_stats(np.asarray(episode_data[key]), quantile_list)
        else:
            valid = np.asarray(episode_data[schema.GOAL_SOURCE_KEY]) != schema.SOURCE_EMPTY
            stats[key] = slotted_feature_stats(episode_data[key], valid, quantile_list)
    return {k: stats[k] for k in episode_data if k in stats}  # LeRobot's key order


def _embed_images_if_any(dataset):
    """LeRobot's ``embed_images``, skipped when no column needs embedding (the pass would change nothing)."""
    from datasets.features.features import require_storage_embed  # embed_table_storage's own test

    if any(require_storage_embed(f) for f in dataset.features.values()):
        return embed_images(dataset)
    return dataset


class _EpisodeTable(datasets.Dataset):
    """The short-lived ``datasets.Dataset`` of one episode, with a random cache fingerprint.

    ``datasets`` otherwise hashes all of its data for a fingerprint (about 0.7 s for 500 frames with
    elevation maps, as long as building it); the table only lives until its rows are written to parquet.
    """

    def __init__(self, arrow_table, info=None, split=None, indices_table=None, fingerprint=None):
        from datasets.fingerprint import generate_random_fingerprint

        fingerprint = fingerprint or generate_random_fingerprint()
        super().__init__(arrow_table, info, split, indices_table, fingerprint)


def _with_globals(method, **names):
    """LeRobot's ``method`` itself (same code object), with the module-level ``names`` it calls resolved to
    other objects, for this copy only.

    LeRobot 0.6.1 offers no hook for episode stats or for the episode table (``DatasetWriter`` calls the
    module functions ``compute_episode_stats`` and ``embed_images`` and builds ``datasets.Dataset``
    directly). Swapping those module attributes would change them for every dataset in the process, other
    threads included; a copy of the method with its own globals changes nothing outside this subclass. If a
    LeRobot upgrade stops using one of the names, this raises at import instead of silently doing nothing.
    """
    code = method.__code__
    unused = sorted(set(names) - set(code.co_names))
    if unused:
        raise ImportError(
            f"lerobot's {method.__qualname__} no longer refers to {unused}: converters/lerobot_writing.py "
            "was written against lerobot 0.6.1 and needs updating for this version"
        )
    scope = {**method.__globals__, **names}
    copy = types.FunctionType(code, scope, method.__name__, method.__defaults__, method.__closure__)
    copy.__kwdefaults__ = method.__kwdefaults__
    return functools.update_wrapper(copy, method)


class OfflineDatasetWriter(DatasetWriter):
    """LeRobot's ``DatasetWriter`` running its own ``save_episode``, with LiMo's stats
    (:func:`limo_episode_stats`), ``embed_images`` skipped when no column is an image and an unhashed
    episode table. Nothing else differs; it adds no state.
    """

    save_episode = _with_globals(DatasetWriter.save_episode, compute_episode_stats=limo_episode_stats)
    _save_episode_data = _with_globals(
        DatasetWriter._save_episode_data,
        embed_images=_embed_images_if_any,
        datasets=types.SimpleNamespace(Dataset=_EpisodeTable),
    )


# ---------------------------------------------------------------- video encoding


class _EncoderThread(threading.Thread):
    """Encodes the frames of one camera for one episode into an MP4; accumulates the image stats."""

    _SENTINEL = object()

    def __init__(self, path: Path, fps: int, encoder: RGBEncoderConfig, threads: int | None, maxsize: int):
        super().__init__(daemon=True, name=f"limo-encoder-{path.stem}")
        self.path = path
        self.fps = fps
        self.encoder = encoder
        self.codec_threads = threads
        self.frames: queue.Queue = queue.Queue(maxsize=maxsize)
        self.stats = ImageHistogramStats()
        self.error: BaseException | None = None
        self.count = 0
        self._cancel = threading.Event()

    def run(self) -> None:
        import av

        container = stream = None
        try:
            while True:
                image = self.frames.get()
                if image is self._SENTINEL or self._cancel.is_set():
                    break
                if container is None:
                    self.path.parent.mkdir(parents=True, exist_ok=True)
                    container = av.open(str(self.path), "w")
                    stream = container.add_stream(
                        self.encoder.vcodec,
                        self.fps,
                        options=self.encoder.get_codec_options(self.codec_threads, as_strings=True),
                    )
                    stream.pix_fmt = self.encoder.pix_fmt
                    stream.height, stream.width = image.shape[:2]
                    stream.time_base = Fraction(1, self.fps)
                frame = av.VideoFrame.from_ndarray(image, format="rgb24")
                frame.pts = self.count
                frame.time_base = Fraction(1, self.fps)
                for packet in stream.encode(frame):
                    container.mux(packet)
                self.stats.update(image)
                self.count += 1
            if stream is not None and not self._cancel.is_set():
                for packet in stream.encode():
                    container.mux(packet)
        except BaseException as err:  # reported to the producer by feed_frame / finish
            self.error = err
            self._drain()
        finally:
            if container is not None:
                with contextlib.suppress(Exception):
                    container.close()

    def _drain(self) -> None:
        # Unblock a producer waiting on a full queue after a failure.
        with contextlib.suppress(queue.Empty):
            while True:
                self.frames.get_nowait()

    def put(self, image: np.ndarray) -> None:
        while True:
            if self.error is not None or not self.is_alive():
                raise RuntimeError(f"video encoder for {self.path.name} stopped: {self.error!r}")
            try:
                self.frames.put(image, timeout=0.5)
                return
            except queue.Full:
                continue

    def finish(self) -> None:
        if self.is_alive():
            self.frames.put(self._SENTINEL)
        self.join()
        if self.error is not None:
            raise RuntimeError(f"video encoding of {self.path.name} failed: {self.error!r}") from self.error

    def cancel(self) -> None:
        self._cancel.set()
        self._drain()
        with contextlib.suppress(queue.Full):
            self.frames.put_nowait(self._SENTINEL)
        self.join(timeout=30)


class BlockingVideoEncoder:
    """Drop-in for LeRobot's ``StreamingVideoEncoder`` that never drops a frame.

    One encoder thread per camera and episode (PyAV releases the GIL while encoding); ``feed_frame`` blocks
    while the camera's queue is full and raises if its encoder failed. Frames must be (H, W, 3) uint8 RGB
    and must not be modified after they are fed (they are queued without a copy). Depth cameras are not
    supported (LiMo datasets have none).
    """

    def __init__(
        self,
        fps: int,
        rgb_encoder: RGBEncoderConfig | None = None,
        queue_maxsize: int = 30,
        encoder_threads: int | None = None,
    ):
        self.fps = fps
        self.rgb_encoder = rgb_encoder or rgb_encoder_defaults()
        self.queue_maxsize = max(1, queue_maxsize)
        self.encoder_threads = encoder_threads
        self._threads: dict[str, _EncoderThread] = {}

    def start_episode(self, video_keys: list[str], temp_dir: Path, depth_video_keys: list[str] | None = None):
        if depth_video_keys:
            raise ValueError(f"BlockingVideoEncoder does not encode depth videos ({depth_video_keys})")
        if self._threads:
            self.cancel_episode()
        for key in video_keys:
            folder = Path(tempfile.mkdtemp(dir=temp_dir))
            path = folder / f"{key.replace('/', '_')}_streaming.mp4"
            thread = _EncoderThread(
                path, self.fps, self.rgb_encoder, self.encoder_threads, self.queue_maxsize
            )
            thread.start()
            self._threads[key] = thread

    def feed_frame(self, video_key: str, image: np.ndarray) -> None:
        if video_key not in self._threads:
            raise RuntimeError(f"no episode is being encoded for {video_key}; call start_episode() first")
        image = np.asarray(image)
        if image.dtype != np.uint8 or image.ndim != 3 or image.shape[2] != 3:
            raise ValueError(
                f"{video_key}: expected an (H, W, 3) uint8 RGB image, got {image.dtype} {image.shape}"
            )
        self._threads[video_key].put(image)

    def finish_episode(self) -> dict[str, tuple[Path, dict | None]]:
        """Wait for every camera's video; returns ``{key: (mp4 path, stats in 0..255 or None)}``."""
        if not self._threads:
            raise RuntimeError("no episode to finish")
        threads, self._threads = self._threads, {}
        try:
            for thread in threads.values():
                thread.finish()
        except BaseException:
            for thread in threads.values():
                thread.cancel()
                shutil.rmtree(thread.path.parent, ignore_errors=True)
            raise
        return {key: (t.path, t.stats.statistics() if t.count >= 2 else None) for key, t in threads.items()}

    def cancel_episode(self) -> None:
        threads, self._threads = self._threads, {}
        for thread in threads.values():
            thread.cancel()
            shutil.rmtree(thread.path.parent, ignore_errors=True)

    def close(self) -> None:
        self.cancel_episode()


# ---------------------------------------------------------------- dataset


class LimoLeRobotDataset(LeRobotDataset):
    """A ``LeRobotDataset`` for offline conversion: never drops video frames, cheaper exact stats.

    Uses LeRobot's one extension point, ``_build_streaming_encoder``, for the encoder. ``create`` and
    ``resume`` build LeRobot's ``DatasetWriter`` by name (no factory to override), so the writer they built
    is given the :class:`OfflineDatasetWriter` subclass, which has the same state.
    """

    @staticmethod
    def _build_streaming_encoder(
        fps: int,
        rgb_encoder: RGBEncoderConfig | None,
        depth_encoder: DepthEncoderConfig | None,
        encoder_queue_maxsize: int,
        encoder_threads: int | None,
    ) -> BlockingVideoEncoder:
        return BlockingVideoEncoder(fps, rgb_encoder, encoder_queue_maxsize, encoder_threads)

    @classmethod
    def create(cls, *args, **kwargs) -> LimoLeRobotDataset:
        return _with_offline_writer(super().create(*args, **kwargs))

    @classmethod
    def resume(cls, *args, **kwargs) -> LimoLeRobotDataset:
        return _with_offline_writer(super().resume(*args, **kwargs))


def _with_offline_writer(dataset: LimoLeRobotDataset) -> LimoLeRobotDataset:
    if type(dataset.writer) is not DatasetWriter:
        raise TypeError(f"expected LeRobot's DatasetWriter, got {type(dataset.writer).__name__}")
    dataset.writer.__class__ = OfflineDatasetWriter
    return dataset


# ---------------------------------------------------------------- new values for existing features


class DatasetFormatError(ValueError):
    """A dataset file does not hold what its ``meta/info.json`` declares (the message says what and where)."""


#: the files of a LeRobot v3 dataset that `replace_feature_values` writes anew; the rest is copied
REWRITTEN_META_FILES = ("meta/info.json", "meta/stats.json")


def feature_column(table, key: str, shape: tuple[int, ...], where: Path) -> np.ndarray:
    """A fixed-shape column of a LeRobot data parquet table as numpy ``(N, *shape)`` (nested lists flattened)."""
    import pyarrow as pa

    column = table.column(key).combine_chunks()
    if isinstance(column, pa.ExtensionArray):
        column = column.storage
    if column.null_count:
        raise DatasetFormatError(f"{where}: column {key} has {column.null_count} null rows")
    values = column
    while (
        pa.types.is_list(values.type)
        or pa.types.is_fixed_size_list(values.type)
        or pa.types.is_large_list(values.type)
    ):
        values = values.flatten()
    flat = values.to_numpy(zero_copy_only=False)
    n = len(table)
    if flat.size != n * int(np.prod(shape)):
        raise DatasetFormatError(
            f"{where}: column {key} holds {flat.size} values for {n} rows; expected shape {list(shape)} per row"
        )
    return flat.reshape(n, *shape)


def _link_or_copy(src: Path, dst: Path, link: bool) -> None:
    dst.parent.mkdir(parents=True, exist_ok=True)
    if link:
        try:
            os.link(src, dst)
            return
        except OSError:  # another filesystem, or links not supported: copy instead
            pass
    shutil.copy2(src, dst)


def _with_columns(table, columns: dict, schema_metadata: dict[bytes, bytes]):
    """``table`` with the named columns replaced in place (same order) and its schema metadata updated."""
    import pyarrow as pa

    fields = [
        pa.field(name, columns[name].type) if name in columns else table.schema.field(name)
        for name in table.column_names
    ]
    arrays = [columns.get(name, table.column(name)) for name in table.column_names]
    metadata = {**(table.schema.metadata or {}), **schema_metadata}
    return pa.Table.from_arrays(arrays, schema=pa.schema(fields, metadata=metadata))


def replace_feature_values(
    source_root: str | Path,
    target_root: str | Path,
    features: dict[str, dict],
    new_values,
    link_videos: bool = True,
) -> dict[str, dict]:
    """Write a copy of the LeRobot (v3) dataset at ``source_root`` into the new folder ``target_root`` in
    which existing features take new values, possibly of a new shape. Returns the new dataset stats.

    ``features`` maps each replaced feature to its new description (dtype, shape, names); ``new_values(table,
    path)`` is called once per data file, in order, with its pyarrow table and returns ``{feature: (N,
    *shape) array}`` for its N rows. Everything else is kept byte for byte (videos hard-linked when
    ``link_videos``, copied across filesystems). Rewritten: the data files (replaced columns typed as
    LeRobot types them, one row group per episode as LeRobot writes them), the replaced features' stats in
    ``meta/episodes`` (:func:`limo_episode_stats`, so LeRobot's ``compute_episode_stats`` wherever LiMo
    adds nothing) and in ``meta/stats.json`` (LeRobot's ``aggregate_stats`` over the episodes), and the
    feature shapes in ``meta/info.json``.

    Why not ``lerobot.datasets.dataset_tools`` (0.6.1): ``modify_features`` refuses to add a feature that
    exists, and removing then adding copies the dataset twice and leaves the new features without stats
    (it keeps the old stats of the features it already knew, per episode and in stats.json);
    ``recompute_stats`` rewrites stats.json only, with LeRobot's pooled stats (empty goal slots counted as
    zeros, NaN for any map with an unknown cell). None of them can "replace the values of existing
    features"; this writer does only that, with LeRobot's own io and stats helpers.
    """
    import pyarrow as pa
    import pyarrow.parquet as pq
    from lerobot.datasets.compute_stats import aggregate_stats
    from lerobot.datasets.feature_utils import get_hf_features_from_features
    from lerobot.datasets.io_utils import (
        load_info,
        load_stats,
        write_info,
        write_stats,
        write_table_one_row_group_per_episode,
    )

    source_root, target_root = Path(source_root), Path(target_root)
    info = load_info(source_root)
    unknown = sorted(set(features) - set(info.features))
    if unknown:
        raise DatasetFormatError(f"{source_root} has no feature(s) {unknown} to replace")
    info.features = {
        key: ({**ft, **features[key], "shape": tuple(features[key]["shape"])} if key in features else ft)
        for key, ft in info.features.items()
    }
    all_features = {key: {**ft, "shape": tuple(ft["shape"])} for key, ft in info.features.items()}
    hf_features = get_hf_features_from_features(
        {key: ft for key, ft in all_features.items() if ft["dtype"] != "video"}
    )
    replaced_hf = datasets.Features({key: hf_features[key] for key in features})
    schema_metadata = hf_features.arrow_schema.metadata  # LeRobot's "huggingface" features entry
    data_files = sorted((source_root / "data").glob("*/*.parquet"))
    episode_files = sorted((source_root / "meta" / "episodes").glob("*/*.parquet"))
    if not data_files or not episode_files:
        raise DatasetFormatError(f"{source_root} holds no data or no meta/episodes parquet files")

    rewritten = {source_root / p for p in REWRITTEN_META_FILES} | set(data_files) | set(episode_files)
    for src in sorted(p for p in source_root.rglob("*") if p.is_file()):
        if src not in rewritten:
            rel = src.relative_to(source_root)
            _link_or_copy(src, target_root / rel, link=link_videos and rel.parts[0] == "videos")

    episode_stats: dict[int, dict] = {}
    for data_file in data_files:
        table = pq.read_table(data_file)
        values = new_values(table, data_file)
        if set(values) != set(features):
            raise ValueError(f"new_values returned {sorted(values)}; expected {sorted(features)}")
        for key, value in values.items():
            expected = (len(table), *all_features[key]["shape"])
            if tuple(np.shape(value)) != expected:
                raise ValueError(
                    f"new_values for {data_file}: {key} has shape {np.shape(value)}, expected {expected}"
                )
        columns = datasets.Dataset.from_dict(
            {key: values[key] for key in features}, features=replaced_hf
        ).with_format("arrow")[:]
        out_file = target_root / data_file.relative_to(source_root)
        out_file.parent.mkdir(parents=True, exist_ok=True)
        write_table_one_row_group_per_episode(
            _with_columns(table, {key: columns.column(key) for key in features}, schema_metadata), out_file
        )
        stats_input = dict(values)
        if set(SLOTTED_STATS_KEYS) & set(features) and schema.GOAL_SOURCE_KEY not in stats_input:
            source_shape = all_features[schema.GOAL_SOURCE_KEY]["shape"]
            stats_input[schema.GOAL_SOURCE_KEY] = feature_column(
                table, schema.GOAL_SOURCE_KEY, source_shape, data_file
            )
        episode_index = table.column("episode_index").to_numpy()
        for ep in np.unique(episode_index).tolist():
            if ep in episode_stats:
                raise DatasetFormatError(f"{data_file}: episode {ep} also appears in an earlier data file")
            rows = episode_index == ep
            stats = limo_episode_stats({k: v[rows] for k, v in stats_input.items()}, all_features)
            episode_stats[ep] = {key: stats[key] for key in features}

    for episode_file in episode_files:
        table = pq.read_table(episode_file)
        eps = table.column("episode_index").to_pylist()
        absent = [e for e in eps if e not in episode_stats]
        if absent:
            raise DatasetFormatError(
                f"{episode_file}: episode(s) {absent[:5]} have no rows in {source_root}/data"
            )
        columns = {}
        for key in features:
            for stat in episode_stats[eps[0]][key]:
                name = f"stats/{key}/{stat}"
                if name in table.column_names:
                    rows = [np.asarray(episode_stats[e][key][stat]).tolist() for e in eps]
                    columns[name] = pa.array(rows, type=table.schema.field(name).type)
        out_file = target_root / episode_file.relative_to(source_root)
        out_file.parent.mkdir(parents=True, exist_ok=True)
        pq.write_table(_with_columns(table, columns, {}), out_file)

    stats = load_stats(source_root) or {}
    stats.update(aggregate_stats([episode_stats[e] for e in sorted(episode_stats)]))
    write_stats(stats, target_root)
    write_info(info, target_root)
    return stats

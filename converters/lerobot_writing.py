"""LeRobot's dataset writer, tuned for offline conversion.

:class:`LimoLeRobotDataset` is a ``LeRobotDataset`` whose episodes are written exactly as LeRobot writes them
(same parquet, videos, metadata and stats keys), with four changes for converting recordings rather than
recording live:

- Video frames are never dropped. LeRobot's streaming encoder drops a frame when its queue stays full for
  0.1 s (right for a live robot that must not stall); a converter that reads faster than AV1 encodes would
  silently lose frames. :class:`BlockingVideoEncoder` applies back-pressure instead.
- Image stats come from exact per-channel histograms (256 bins of uint8 values) of the same pixels LeRobot
  samples, many times cheaper than LeRobot's running 5000-bin histograms and exact rather than estimated.
- ``observation.elevation`` stats ignore unknown (NaN) cells. LeRobot's stats of a map with any unknown cell
  are NaN everywhere; ours keep LeRobot's layout (reduced over every axis but the last) over known cells,
  with quantiles over the frames LeRobot samples for image stats.
- LeRobot's ``embed_images`` pass, a per-row ``datasets.map`` that only changes image-typed columns, is
  skipped when the dataset has no image-typed features (a LiMo dataset stores images as video), and the
  short-lived ``datasets.Dataset`` of an episode gets a random fingerprint instead of a hash of its data.

The last two are applied only inside :meth:`LimoLeRobotDataset.save_episode`, by swapping the functions
that LeRobot's writer module and ``datasets`` look up, and restored afterwards.
"""

from __future__ import annotations

import contextlib
import logging
import queue
import shutil
import tempfile
import threading
from collections.abc import Iterator
from fractions import Fraction
from pathlib import Path

import numpy as np
from lerobot.configs.video import DepthEncoderConfig, RGBEncoderConfig, rgb_encoder_defaults
from lerobot.datasets import dataset_writer as _lerobot_writer
from lerobot.datasets.compute_stats import (
    DEFAULT_QUANTILES,
    auto_downsample_height_width,
    compute_episode_stats,
)
from lerobot.datasets.lerobot_dataset import LeRobotDataset

from lerobot_limo import dataset_schema as schema

logger = logging.getLogger(__name__)

#: features whose NaN entries mean "unknown" and are left out of the stats
NAN_AWARE_STATS_KEYS = (schema.ELEVATION_KEY,)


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


def limo_episode_stats(episode_data: dict, features: dict, quantile_list: list[float] | None = None) -> dict:
    """``compute_episode_stats`` with NaN-aware stats for :data:`NAN_AWARE_STATS_KEYS`."""
    special = {k: episode_data[k] for k in NAN_AWARE_STATS_KEYS if k in episode_data}
    rest = {k: v for k, v in episode_data.items() if k not in special}
    stats = compute_episode_stats(rest, features, quantile_list)
    for key, data in special.items():
        stats[key] = nan_aware_feature_stats(np.asarray(data), quantile_list)
    return stats


_ORIGINAL_EMBED_IMAGES = _lerobot_writer.embed_images


def _embed_images_if_any(dataset):
    """LeRobot's ``embed_images``, skipped when no column needs embedding (the pass would change nothing)."""
    from datasets.features.features import require_storage_embed  # embed_table_storage's own test

    if any(require_storage_embed(f) for f in dataset.features.values()):
        return _ORIGINAL_EMBED_IMAGES(dataset)
    return dataset


@contextlib.contextmanager
def _episode_save_shortcuts() -> Iterator[None]:
    import datasets.arrow_dataset as hf_arrow_dataset
    from datasets.fingerprint import generate_random_fingerprint

    saved = (
        _lerobot_writer.compute_episode_stats,
        _lerobot_writer.embed_images,
        hf_arrow_dataset.generate_fingerprint,
    )
    _lerobot_writer.compute_episode_stats = limo_episode_stats
    _lerobot_writer.embed_images = _embed_images_if_any
    # The episode's in-memory datasets.Dataset only lives until its table is written; hashing all its data
    # for a cache fingerprint (datasets' default) costs more than building it.
    hf_arrow_dataset.generate_fingerprint = lambda dataset: generate_random_fingerprint()
    try:
        yield
    finally:
        (
            _lerobot_writer.compute_episode_stats,
            _lerobot_writer.embed_images,
            hf_arrow_dataset.generate_fingerprint,
        ) = saved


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
    """A ``LeRobotDataset`` for offline conversion: never drops video frames, cheaper exact stats."""

    @staticmethod
    def _build_streaming_encoder(
        fps: int,
        rgb_encoder: RGBEncoderConfig | None,
        depth_encoder: DepthEncoderConfig | None,
        encoder_queue_maxsize: int,
        encoder_threads: int | None,
    ) -> BlockingVideoEncoder:
        return BlockingVideoEncoder(fps, rgb_encoder, encoder_queue_maxsize, encoder_threads)

    def save_episode(self, episode_data: dict | None = None, parallel_encoding: bool = True) -> None:
        with _episode_save_shortcuts():
            super().save_episode(episode_data, parallel_encoding)

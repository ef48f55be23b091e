"""A video encoder for offline conversion that never drops a frame, with exact image stats.

LeRobot's streaming encoder drops a frame when its queue stays full for 0.1 s (right for a live robot that
must not stall); a converter that reads faster than AV1 encodes would silently lose frames.
:class:`BlockingVideoEncoder` applies back-pressure instead, and counts each frame's pixels into
:class:`converters.episode_stats.ImageHistogramStats`. It is built through LeRobot's encoder hook
(:class:`converters.lerobot_writing.LimoLeRobotDataset`).
"""

from __future__ import annotations

import contextlib
import queue
import shutil
import tempfile
import threading
from fractions import Fraction
from pathlib import Path

import numpy as np
from lerobot.configs.video import RGBEncoderConfig, rgb_encoder_defaults

from converters.episode_stats import ImageHistogramStats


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

"""How frames become a LiMo dataset: `WriterConfig` (limo-convert's ``--writer.*``) and the labeller hook's type."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from lerobot_limo import dataset_schema as schema

#: ``label_frame(elevation (B, 200, 200) float32 NaN = unknown) -> (goals (B, K, 3), paths (B, K, 50, 3))``
#: in the robot frame. A goal row containing NaN marks a slot the labeller could not fill (left empty).
#: The labeller owns its randomness (its own seed), so the writer passes none.
LabelFrameFn = Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]]

#: x264's and x265's speed presets, fastest first.
X264_PRESETS = (
    "ultrafast", "superfast", "veryfast", "faster", "fast", "medium", "slow", "slower", "veryslow", "placebo"
)  # fmt: skip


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
            memory of LeRobot's episode buffer. The cuts lie on a time grid of the recording's clock, not
            counted from the segment's start: a segment is cut where its frames cross a multiple of
            ``max_episode_frames / fps`` seconds (``episode_cell_s``) after the mission's start (half a
            frame before the first time of its key camera in the recording's index), so an episode never
            spans a grid line. An episode holds at most this many frames, one more where the camera's
            timing jitters across a grid line (a cut there would leave a one-frame episode to drop). The
            scale-out's time windows (``--executor.shard_s``) are whole grid cells, so a windowed
            conversion cuts the episodes a one-process run cuts.
        batch_size: frames per labelling / processing batch.
        decode_workers: threads decoding JPEGs (cv2 releases the GIL).
        prefetch_frames: decoded frames the reader thread may hold ahead of the writer.
        vcodec: video codec of LeRobot's encoder ("libsvtav1", "h264", ...).
        video_preset: the encoder's speed preset: x264/x265 names ("ultrafast" ... "veryslow") for h264
            and hevc, 0-13 for libsvtav1; unset: LeRobot's default for the codec (SVT-AV1 12, x264
            "medium"). The video is a small part of a LiMo dataset (the elevation maps are most of it), and
            at LeRobot's default the encoder is half of the conversion's CPU; benchmarks/video_codecs.py
            measures the settings side by side (CPU per frame, size, decode time, PSNR).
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
    video_preset: str | None = None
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

        self._check_video_preset()

    def _check_video_preset(self) -> None:
        preset = self.video_preset
        if preset is None:
            return
        if self.vcodec == "libsvtav1":
            if not (str(preset).isdigit() and 0 <= int(preset) <= 13):
                raise ValueError(f"--writer.video_preset for libsvtav1 must be 0-13, got {preset!r}")
        elif self.vcodec in ("h264", "hevc", "libx264", "libx265") and preset not in X264_PRESETS:
            raise ValueError(
                f"--writer.video_preset for {self.vcodec} must be one of {', '.join(X264_PRESETS)}, got {preset!r}"
            )

    @property
    def encoder_preset(self) -> int | str | None:
        """The preset as LeRobot's encoder config takes it (SVT-AV1's as an integer)."""
        if self.video_preset is not None and self.vcodec == "libsvtav1":
            return int(self.video_preset)
        return self.video_preset

    @property
    def episode_cell_s(self) -> float:
        """Seconds of one cell of the episode grid (see ``max_episode_frames``)."""
        return self.max_episode_frames / self.fps

    @property
    def image_hw(self) -> tuple[int, int]:
        """The stored image size (height, width)."""
        return (int(self.image_height), int(self.image_width))

"""LeRobot's dataset writer, tuned for offline conversion.

:class:`LimoLeRobotDataset` is a ``LeRobotDataset`` whose episodes are written exactly as LeRobot writes them
(same parquet, videos, metadata and stats keys), with these changes for converting recordings rather than
recording live:

- Video frames are never dropped, and image stats are exact histograms
  (:class:`converters.video_encoding.BlockingVideoEncoder`, built through LeRobot's encoder hook
  ``_build_streaming_encoder``).
- Episode stats are LiMo's (:func:`converters.episode_stats.limo_episode_stats`): unknown elevation cells
  and empty goal slots left out.
- LeRobot's ``embed_images`` pass, a per-row ``datasets.map`` that only changes image-typed columns, is
  skipped when the dataset has no image-typed features (a LiMo dataset stores images as video), and the
  short-lived ``datasets.Dataset`` of an episode gets a random fingerprint instead of a hash of its data.

The stats and the episode table have no hook in LeRobot: :class:`OfflineDatasetWriter` runs LeRobot's own
``save_episode`` code with those few names bound to ours (:func:`lerobot_limo.lerobot_compat.with_module_steps`,
which states what it replaces and why). Nothing process-wide is replaced, so any other ``LeRobotDataset``
written in the same process, in any thread, is written exactly as LeRobot writes it.
"""

from __future__ import annotations

import logging
import types

import datasets
from lerobot.configs.video import DepthEncoderConfig, RGBEncoderConfig
from lerobot.datasets.dataset_writer import DatasetWriter
from lerobot.datasets.io_utils import embed_images
from lerobot.datasets.lerobot_dataset import LeRobotDataset

from converters.episode_stats import limo_episode_stats
from converters.video_encoding import BlockingVideoEncoder
from lerobot_limo.lerobot_compat import use_writer_class, with_module_steps

logger = logging.getLogger(__name__)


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


class OfflineDatasetWriter(DatasetWriter):
    """LeRobot's ``DatasetWriter`` running its own ``save_episode``, with LiMo's stats
    (:func:`limo_episode_stats`), ``embed_images`` skipped when no column is an image and an unhashed
    episode table. Nothing else differs; it adds no state.
    """

    save_episode = with_module_steps(DatasetWriter.save_episode, compute_episode_stats=limo_episode_stats)
    _save_episode_data = with_module_steps(
        DatasetWriter._save_episode_data,
        embed_images=_embed_images_if_any,
        datasets=types.SimpleNamespace(Dataset=_EpisodeTable),
    )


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
    use_writer_class(dataset, OfflineDatasetWriter)
    return dataset

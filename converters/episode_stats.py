"""LiMo's episode stats: LeRobot's stats keys and layout, with the features described by their meaning.

- Image stats come from exact per-channel histograms (256 bins of uint8 values) of the same pixels LeRobot
  samples, many times cheaper than LeRobot's running 5000-bin histograms and exact rather than estimated
  (:class:`ImageHistogramStats`, fed by the video encoder).
- ``observation.elevation`` stats ignore unknown (NaN) cells. LeRobot's stats of a map with any unknown cell
  are NaN everywhere; ours keep LeRobot's layout (reduced over every axis but the last) over known cells,
  with quantiles over the frames LeRobot samples for image stats (:func:`nan_aware_feature_stats`).
- ``observation.goal`` and ``action`` stats cover the goal slots that hold a sample
  (``observation.goal_source != -1``); LeRobot's would average in the zeros of empty slots
  (:func:`slotted_feature_stats`).

:func:`limo_episode_stats` is the drop-in for LeRobot's ``compute_episode_stats`` that the writer
(:mod:`converters.lerobot_writing`) and limo-label's rewrite (:mod:`converters.feature_rewrite`) use.
"""

from __future__ import annotations

import numpy as np
from lerobot.datasets.compute_stats import (
    DEFAULT_QUANTILES,
    auto_downsample_height_width,
    compute_episode_stats,
)

from lerobot_limo import dataset_schema as schema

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

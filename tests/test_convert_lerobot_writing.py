"""converters/lerobot_writing.py (with episode_stats.py, video_encoding.py): the conversion-tuned
LeRobotDataset writes what LeRobot writes, drops no frame."""

from __future__ import annotations

import json

import numpy as np
import pyarrow.parquet as pq
import pytest

from converters import episode_stats, lerobot_writing
from converters.episode_stats import ImageHistogramStats, nan_aware_feature_stats, slotted_feature_stats
from converters.lerobot_writing import LimoLeRobotDataset
from converters.video_encoding import BlockingVideoEncoder
from lerobot_limo import dataset_schema as schema

QUANTILES = {"q01": 0.01, "q10": 0.10, "q50": 0.50, "q90": 0.90, "q99": 0.99}
HW = (32, 48)


def _decoded_frames(path) -> list[np.ndarray]:
    import av

    with av.open(str(path)) as container:
        return [f.to_ndarray(format="rgb24") for f in container.decode(container.streams.video[0])]


def test_image_histogram_stats_are_exact():
    rng = np.random.default_rng(0)
    frames = [rng.integers(20, 200, size=(*HW, 3), dtype=np.uint8) for _ in range(5)]
    frames[2][..., 1] = 255  # a saturated channel in one frame
    acc = ImageHistogramStats()
    for f in frames:
        acc.update(f)
    stats = acc.statistics()
    pixels = np.stack(frames).reshape(-1, 3).astype(np.float64)
    np.testing.assert_array_equal(stats["min"], pixels.min(0))
    np.testing.assert_array_equal(stats["max"], pixels.max(0))
    np.testing.assert_allclose(stats["mean"], pixels.mean(0), rtol=1e-12)
    np.testing.assert_allclose(stats["std"], pixels.std(0), rtol=1e-9)
    for key, q in QUANTILES.items():
        np.testing.assert_allclose(stats[key], np.quantile(pixels, q, axis=0), rtol=1e-12, err_msg=key)
    assert stats["count"].tolist() == [5]

    # Large images: the pixels LeRobot's streaming encoder samples (a stride of 3 for 480 columns).
    big = rng.integers(0, 256, size=(320, 480, 3), dtype=np.uint8)
    acc = ImageHistogramStats()
    acc.update(big)
    sampled = big[::3, ::3].reshape(-1, 3).astype(np.float64)
    np.testing.assert_allclose(acc.statistics()["mean"], sampled.mean(0), rtol=1e-12)
    np.testing.assert_allclose(acc.statistics()["q90"], np.quantile(sampled, 0.9, axis=0), rtol=1e-12)


def test_nan_aware_stats_match_numpy_and_keep_lerobots_layout():
    from lerobot.datasets.compute_stats import get_feature_stats

    rng = np.random.default_rng(1)
    maps = rng.normal(size=(7, 6, 5)).astype(np.float32)
    clean = get_feature_stats(maps, axis=0, keepdims=False)  # LeRobot, no NaN: reduce all but the last axis
    ours_clean = nan_aware_feature_stats(maps)
    assert {k: v.shape for k, v in ours_clean.items()} == {k: v.shape for k, v in clean.items()}
    for key in ("min", "max", "mean", "std"):
        np.testing.assert_allclose(ours_clean[key], clean[key], rtol=1e-5, atol=1e-6, err_msg=key)
    assert ours_clean["count"].tolist() == clean["count"].tolist() == [7]

    maps[:, :, 0] = np.nan  # a column never observed
    maps[::2, 1:4, 2] = np.nan  # partly unknown
    stats = nan_aware_feature_stats(maps)
    known = maps.reshape(-1, 5)[:, 1:].astype(np.float64)  # the columns with known entries
    assert np.isnan([stats[k][0] for k in ("min", "max", "mean", "std", *QUANTILES)]).all()
    np.testing.assert_allclose(stats["min"][1:], np.nanmin(known, 0), rtol=1e-6)
    np.testing.assert_allclose(stats["max"][1:], np.nanmax(known, 0), rtol=1e-6)
    np.testing.assert_allclose(stats["mean"][1:], np.nanmean(known, 0), rtol=1e-5)
    np.testing.assert_allclose(stats["std"][1:], np.nanstd(known, 0), rtol=1e-5)
    for key, q in QUANTILES.items():
        np.testing.assert_allclose(stats[key][1:], np.nanquantile(known, q, axis=0), rtol=1e-5, err_msg=key)


def test_slotted_stats_cover_valid_slots_only_in_lerobots_layout():
    from lerobot.datasets.compute_stats import aggregate_stats, get_feature_stats

    goals, sources = _slotted_goals()
    valid = sources != schema.SOURCE_EMPTY
    stats = slotted_feature_stats(goals, valid)
    real = goals[valid].astype(np.float64)  # (M, 3)
    lerobot = get_feature_stats(goals, axis=0, keepdims=False)  # what LeRobot computes: zeros included
    assert {k: v.shape for k, v in stats.items()} == {k: v.shape for k, v in lerobot.items()}
    np.testing.assert_allclose(stats["mean"], real.mean(0), rtol=1e-5)
    np.testing.assert_allclose(stats["std"], real.std(0), rtol=1e-4)
    np.testing.assert_allclose(stats["min"], real.min(0), rtol=1e-6)
    assert stats["count"].tolist() == [valid.sum()]
    assert abs(lerobot["mean"][0] - real[:, 0].mean()) > 0.5  # the bias this removes
    # All slots valid: exactly LeRobot's stats. Paths (N, G, 50, 3) reduce to (3,) like LeRobot's.
    np.testing.assert_allclose(slotted_feature_stats(goals, np.ones_like(valid))["q50"], lerobot["q50"])
    paths = goals[:, :, None, :] * np.linspace(0, 1, 50)[:, None].astype(np.float32)
    assert slotted_feature_stats(paths, valid)["mean"].shape == (3,)

    # Per-episode stats aggregate (LeRobot's aggregate_stats) to the stats of all valid slots, an episode
    # without any valid slot included.
    parts = [(goals[:6], valid[:6]), (goals[6:], valid[6:]), (goals[6:8], np.zeros_like(valid[6:8]))]
    total = aggregate_stats([{"g": slotted_feature_stats(g, v)} for g, v in parts])["g"]
    np.testing.assert_allclose(total["mean"], real.mean(0), rtol=1e-5)
    np.testing.assert_allclose(total["std"], real.std(0), rtol=1e-4)
    np.testing.assert_allclose(total["min"], real.min(0), rtol=1e-6)
    np.testing.assert_allclose(total["max"], real.max(0), rtol=1e-6)


def test_blocking_encoder_keeps_every_frame(tmp_path):
    # A queue of one frame: LeRobot's live encoder would drop frames fed faster than it encodes.
    encoder = BlockingVideoEncoder(fps=10, queue_maxsize=1)
    encoder.start_episode(["observation.images.front"], temp_dir=tmp_path)
    rng = np.random.default_rng(2)
    frames = [
        np.full((*HW, 3), 8 * k, dtype=np.uint8) + rng.integers(0, 3, (*HW, 3), dtype=np.uint8)
        for k in range(30)
    ]
    for f in frames:
        encoder.feed_frame("observation.images.front", f)
    ((path, stats),) = encoder.finish_episode().values()
    decoded = _decoded_frames(path)
    assert len(decoded) == len(frames)
    means = np.array([d.astype(float).mean() for d in decoded])
    np.testing.assert_allclose(means, [f.astype(float).mean() for f in frames], atol=3.0)
    assert stats["count"].tolist() == [30] and stats["max"].max() <= 255


def test_encoder_errors_are_clear(tmp_path):
    from lerobot.configs.video import RGBEncoderConfig

    encoder = BlockingVideoEncoder(fps=10)
    with pytest.raises(RuntimeError, match="start_episode"):
        encoder.feed_frame("observation.images.front", np.zeros((*HW, 3), np.uint8))
    encoder.start_episode(["observation.images.front"], temp_dir=tmp_path)
    with pytest.raises(ValueError, match=r"\(H, W, 3\) uint8"):
        encoder.feed_frame("observation.images.front", np.zeros((3, *HW), np.float32))
    encoder.cancel_episode()

    broken = BlockingVideoEncoder(fps=10, rgb_encoder=RGBEncoderConfig(vcodec="libsvtav1", pix_fmt="yuv420p"))
    broken.rgb_encoder.vcodec = "no_such_codec"  # fails when the encoder thread opens the stream
    broken.start_episode(["observation.images.front"], temp_dir=tmp_path)
    with pytest.raises(RuntimeError, match="observation.images.front"):
        for _ in range(100):
            broken.feed_frame("observation.images.front", np.zeros((*HW, 3), np.uint8))
        broken.finish_episode()
    assert not list(tmp_path.glob("*/*.mp4"))  # the failed episode's temporary video is removed


def _write(dataset_cls, root, maps, images, goals=None, sources=None, repo_id="test/writer"):
    """Two episodes (6 frames, then the rest); goals (N, G, 3) and sources (N, G) default to one teleop slot."""
    from lerobot.configs.video import RGBEncoderConfig

    n = len(images)
    if goals is None:
        goals = np.arange(n, dtype=np.float32)[:, None, None] * np.ones((1, 1, 3), np.float32)
        sources = np.zeros((n, 1), np.int64)
    slots = goals.shape[1]
    features = schema.limo_features(slots, HW, ("front",), with_elevation=True)
    ds = dataset_cls.create(
        repo_id=repo_id,
        fps=10,
        features=features,
        root=root,
        use_videos=True,
        streaming_encoding=True,
        rgb_encoder=RGBEncoderConfig(),
        video_backend="pyav",
    )
    for episode in (range(0, 6), range(6, n)):
        for k in episode:
            ds.add_frame(
                {
                    schema.STATE_KEY: np.array([k, -k, 0.1 * k], np.float32),
                    schema.GOAL_KEY: goals[k],
                    schema.GOAL_SOURCE_KEY: sources[k],
                    schema.ACTION_KEY: goals[k][:, None, :]
                    * np.linspace(0, 1, schema.NUM_WAYPOINTS)[:, None].astype(np.float32),
                    schema.ELEVATION_KEY: maps[k],
                    schema.image_key("front"): images[k],
                    "task": schema.DEFAULT_TASK,
                }
            )
        ds.save_episode()
    ds.finalize()
    return json.loads((root / "meta" / "stats.json").read_text())


def _inputs(n: int = 14, seed: int = 3):
    rng = np.random.default_rng(seed)
    maps = rng.normal(0.2, 0.05, size=(n, *schema.ELEVATION_SHAPE)).astype(np.float32)
    maps[:, :40] = np.nan  # unknown cells, as behind walls and beyond the map
    images = [rng.integers(0, 255, size=(*HW, 3), dtype=np.uint8) for _ in range(n)]
    return maps, images


def _slotted_goals(n: int = 14, slots: int = 3, seed: int = 4):
    """Goals around 3 m ahead; about half of the slots empty (zeros, source -1) as in a converted dataset."""
    rng = np.random.default_rng(seed)
    goals = rng.normal([3.0, 0.5, 0.2], [1.0, 1.0, 0.5], size=(n, slots, 3)).astype(np.float32)
    sources = np.where(rng.random((n, slots)) < 0.5, schema.SOURCE_GEOMETRIC, schema.SOURCE_EMPTY)
    sources[:, 0] = schema.SOURCE_TELEOP
    sources[6:, 0] = schema.SOURCE_EMPTY  # the second episode's teleop slot is empty everywhere
    goals[sources == schema.SOURCE_EMPTY] = 0.0
    return goals, sources.astype(np.int64)


def test_dataset_equals_lerobots_except_the_documented_stats(tmp_path):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    n = 14
    maps, images = _inputs(n)
    ours = _write(LimoLeRobotDataset, tmp_path / "ours", maps, images)
    theirs = _write(LeRobotDataset, tmp_path / "theirs", maps, images)

    data = {
        name: pq.read_table(next((tmp_path / name / "data").rglob("*.parquet")))
        for name in ("ours", "theirs")
    }
    # Same schema and rows: skipping embed_images changed nothing (LeRobot's table only adds the map's
    # datasets fingerprint to the schema metadata).
    assert data["ours"].schema.equals(data["theirs"].schema)
    meta = {name: json.loads(t.schema.metadata[b"huggingface"]) for name, t in data.items()}
    assert meta["ours"]["info"] == meta["theirs"]["info"]
    for column in data["ours"].column_names:
        a, b = (np.asarray(data[name].column(column).to_pylist(), dtype=float) for name in ("ours", "theirs"))
        np.testing.assert_array_equal(a, b, err_msg=column)  # NaN (unknown cells) compare equal here
    for key in (schema.STATE_KEY, schema.GOAL_KEY, schema.ACTION_KEY):
        for stat, value in theirs[key].items():
            np.testing.assert_allclose(ours[key][stat], value, rtol=1e-6, err_msg=f"{key} {stat}")

    # Elevation: LeRobot's stats are NaN as soon as one cell is unknown; ours cover the known cells.
    assert np.isnan(theirs[schema.ELEVATION_KEY]["mean"]).all()
    elev = {k: np.asarray(v) for k, v in ours[schema.ELEVATION_KEY].items()}
    assert elev["mean"].shape == np.asarray(theirs[schema.ELEVATION_KEY]["mean"]).shape == (200,)
    np.testing.assert_allclose(elev["mean"], np.nanmean(maps.reshape(-1, 200), axis=0), atol=1e-4)
    assert np.isfinite(elev["q50"]).all() and elev["count"].tolist() == [n]

    # Images: every frame encoded, stats per channel in [0, 1] like LeRobot's.
    video = next((tmp_path / "ours" / "videos").rglob("*.mp4"))
    assert len(_decoded_frames(video)) == n
    img = {k: np.asarray(v) for k, v in ours[schema.image_key("front")].items()}
    assert img["mean"].shape == np.asarray(theirs[schema.image_key("front")]["mean"]).shape == (3, 1, 1)
    pixels = np.stack(images).reshape(-1, 3) / 255.0
    np.testing.assert_allclose(img["mean"].ravel(), pixels.mean(0), rtol=1e-9)
    episodes = pq.read_table(next((tmp_path / "ours" / "meta" / "episodes").rglob("*.parquet"))).to_pylist()
    first = np.stack(images[:6]).reshape(-1, 3) / 255.0  # per-episode quantiles are exact
    q50 = np.asarray(episodes[0][f"stats/{schema.image_key('front')}/q50"], dtype=float).ravel()
    np.testing.assert_allclose(q50, np.quantile(first, 0.5, axis=0), rtol=1e-9)

    reloaded = LeRobotDataset("test/writer", root=tmp_path / "ours")
    assert len(reloaded) == n and tuple(reloaded[n - 1]["observation.images.front"].shape) == (3, *HW)


def test_dataset_goal_and_path_stats_count_only_filled_slots(tmp_path):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    maps, images = _inputs()
    goals, sources = _slotted_goals()
    ours = _write(LimoLeRobotDataset, tmp_path / "ours", maps, images, goals, sources)
    theirs = _write(LeRobotDataset, tmp_path / "theirs", maps, images, goals, sources)
    valid = sources != schema.SOURCE_EMPTY
    real = goals[valid].astype(np.float64)
    np.testing.assert_allclose(ours[schema.GOAL_KEY]["mean"], real.mean(0), rtol=1e-5)
    np.testing.assert_allclose(ours[schema.GOAL_KEY]["std"], real.std(0), rtol=1e-4)
    np.testing.assert_allclose(ours[schema.GOAL_KEY]["min"], real.min(0), rtol=1e-6)
    np.testing.assert_allclose(theirs[schema.GOAL_KEY]["mean"], goals.reshape(-1, 3).mean(0), rtol=1e-5)
    paths = real[:, None, :] * np.linspace(0, 1, schema.NUM_WAYPOINTS)[:, None]
    np.testing.assert_allclose(ours[schema.ACTION_KEY]["mean"], paths.reshape(-1, 3).mean(0), rtol=1e-5)
    assert ours[schema.GOAL_KEY]["count"] == [valid.sum()]
    # The goal sources and everything else keep LeRobot's stats.
    for key in (schema.GOAL_SOURCE_KEY, schema.STATE_KEY):
        for stat, value in theirs[key].items():
            np.testing.assert_allclose(ours[key][stat], value, rtol=1e-6, err_msg=f"{key} {stat}")
    episodes = pq.read_table(next((tmp_path / "ours" / "meta" / "episodes").rglob("*.parquet"))).to_pylist()
    np.testing.assert_allclose(
        episodes[1][f"stats/{schema.GOAL_KEY}/mean"], real[valid[:6].sum() :].mean(0), rtol=1e-5
    )


def test_an_ordinary_dataset_written_during_a_conversion_gets_lerobots_own_stats(tmp_path, monkeypatch):
    """A LeRobotDataset written in another thread while a conversion saves an episode is untouched by the
    converter's stats and shortcuts, and equals the same dataset written alone."""
    import threading

    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    maps, images = _inputs()
    goals, sources = _slotted_goals()
    inside_save, other_done = threading.Event(), threading.Event()
    nan_aware = episode_stats.nan_aware_feature_stats

    conversion = threading.current_thread()

    def paused_nan_aware_stats(*args, **kwargs):  # the conversion, halfway through its first save_episode
        if threading.current_thread() is conversion and not inside_save.is_set():
            inside_save.set()
            assert other_done.wait(timeout=120), "the ordinary dataset was not written"
        return nan_aware(*args, **kwargs)

    monkeypatch.setattr(episode_stats, "nan_aware_feature_stats", paused_nan_aware_stats)
    results, errors = {}, []

    def ordinary():
        try:
            assert inside_save.wait(timeout=120), "the conversion never saved an episode"
            results["concurrent"] = _write(
                LeRobotDataset, tmp_path / "concurrent", maps, images, goals, sources, "test/other"
            )
        except BaseException as err:  # reported by the main thread
            errors.append(err)
        finally:
            other_done.set()

    thread = threading.Thread(target=ordinary)
    thread.start()
    ours = _write(LimoLeRobotDataset, tmp_path / "ours", maps, images, goals, sources)
    thread.join()
    assert not errors, errors
    monkeypatch.undo()
    alone = _write(LeRobotDataset, tmp_path / "alone", maps, images, goals, sources, "test/other")

    concurrent = results["concurrent"]
    assert concurrent.keys() == alone.keys()
    for key, stats in alone.items():
        for stat, value in stats.items():
            np.testing.assert_allclose(concurrent[key][stat], value, rtol=1e-6, err_msg=f"{key} {stat}")
    # ... and they are LeRobot's, not the converter's: NaN elevation stats, empty slots counted.
    assert np.isnan(concurrent[schema.ELEVATION_KEY]["mean"]).all()
    assert not np.isnan(ours[schema.ELEVATION_KEY]["mean"]).any()
    assert not np.allclose(concurrent[schema.GOAL_KEY]["mean"], ours[schema.GOAL_KEY]["mean"])
    for name in ("concurrent", "alone"):  # the parquet was written by LeRobot's path (a hashed fingerprint)
        table = pq.read_table(next((tmp_path / name / "data").rglob("*.parquet")))
        assert json.loads(table.schema.metadata[b"huggingface"])["info"]["features"]


def test_writer_overrides_run_lerobots_own_code():
    from lerobot.datasets.dataset_writer import DatasetWriter

    # The subclass runs LeRobot's own code objects (lerobot_limo.lerobot_compat.with_module_steps; what it
    # relies on is checked in tests/test_lerobot_compat.py).
    writer = lerobot_writing.OfflineDatasetWriter
    assert writer.save_episode.__code__ is DatasetWriter.save_episode.__code__
    assert writer._save_episode_data.__code__ is DatasetWriter._save_episode_data.__code__


def test_prefetch_keeps_order_raises_in_place_and_closes_its_iterator():
    import threading

    from converters.prefetch import Prefetch

    assert list(Prefetch(lambda: iter(range(100)), maxsize=3, name="t")) == list(range(100))

    def failing():
        yield from range(5)
        raise ValueError("bag corrupt at message 5")

    got = []
    with pytest.raises(ValueError, match="message 5"):
        for item in Prefetch(failing, maxsize=2, name="t"):
            got.append(item)
    assert got == [0, 1, 2, 3, 4]

    closed = threading.Event()

    def endless():
        try:
            k = 0
            while True:
                yield k
                k += 1
        finally:
            closed.set()  # e.g. a bag reader's close(), run in the reader thread

    reader = Prefetch(endless, maxsize=2, name="t")
    for item in reader:
        if item == 3:
            break
    reader.close()  # the thread is blocked on the full queue: close must still stop it
    assert closed.is_set() and not reader._thread.is_alive()

"""D_GEO labelling of datasets: limo-convert --geometric.goals_per_frame, limo-label, limo-plan-viz.

One tiny synthetic GrandTour mission (lerobot_limo/sim) is converted twice, without and with
geometric slots; limo-label then labels the first one. Checked: teleop slot, images and every other column
unchanged, geometric slots filled (and equal to the ones made during conversion), stats consistent with the
data, LeRobotDataset loads the result, the input untouched, bad inputs refused with clear messages.
"""

from __future__ import annotations

import filecmp
import hashlib
import json
import shutil

import numpy as np
import pyarrow.parquet as pq
import pytest

from lerobot_limo import dataset_schema as schema
from lerobot_limo.cli import convert as convert_cli
from lerobot_limo.cli import label as label_cli
from lerobot_limo.cli import plan_viz
from lerobot_limo.pipeline.label import label_dataset
from lerobot_limo.planning import PlannerConfig, labeller
from lerobot_limo.sim.mission import generate_mission

K = 2
SMALL = {"population_size": 32, "num_iterations": 3, "num_headings": 8}
SMALL_FLAGS = [f"--planner.{k}={v}" for k, v in SMALL.items()]
DATA_FILE = "data/chunk-000/file-000.parquet"


def _convert(bags, root, *extra):
    args = [
        "--source.type=grandtour_bags",
        f"--source.path={bags}",
        "--repo_id=test/label_src",
        f"--root={root}",
        "--writer.image_height=32",
        "--writer.image_width=48",
        "--progress=false",
        "--teleop.variant=released",  # shorter goal times: most frames get a teleop sample
        "--writer.fps=2",  # the synthetic camera rate below
        *extra,
    ]
    assert convert_cli.main(args) == 0


def _tree_digest(root):
    return {
        str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(root.rglob("*"))
        if p.is_file()
    }


@pytest.fixture(scope="module")
def datasets(tmp_path_factory):
    out = tmp_path_factory.mktemp("label")
    mission = generate_mission(
        out / "syn",
        seed=4,
        duration_s=7.0,
        image_hw=(32, 48),
        camera_rate_hz=2.0,
        write_zarr=False,
        show_progress=False,
    )
    bags = mission.bag_dir.parent
    plain = out / "plain"
    _convert(bags, plain)
    # Conversion with geometric slots goes through the CLI's own labeller hook, with a small planner.
    converted = out / "converted"
    _convert(bags, converted, f"--geometric.goals_per_frame={K}", "--geometric.seed=5", *SMALL_FLAGS)
    before = _tree_digest(plain)
    labelled = out / "labelled"
    args = [
        f"--root={plain}",
        f"--new_root={labelled}",
        "--new_repo_id=test/label_geo",
        f"--geometric.goals_per_frame={K}",
        "--geometric.seed=5",
        "--batch_size=3",
        "--progress=false",
        *SMALL_FLAGS,
    ]
    assert label_cli.main(args) == 0
    return {"plain": plain, "converted": converted, "labelled": labelled, "before": before, "out": out}


def _table(root):
    return pq.read_table(root / DATA_FILE)


def _column_bits(table, name):
    """The column's type and raw values, flattened (NaN-safe: bits, not float comparison)."""
    import pyarrow as pa

    column = table.column(name).combine_chunks()
    if isinstance(column, pa.ExtensionArray):
        column = column.storage
    while pa.types.is_list(column.type) or pa.types.is_fixed_size_list(column.type):
        column = column.flatten()
    return str(table.schema.field(name).type), column.to_numpy(zero_copy_only=False).tobytes()


def _slots(root):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    ds = LeRobotDataset("test/x", root=root)
    hf = ds.hf_dataset.with_format("numpy")
    g = ds.features[schema.GOAL_KEY]["shape"][0]
    n = len(ds)
    return ds, {
        "goal": np.asarray(hf[schema.GOAL_KEY]).reshape(n, g, 3),
        "source": np.asarray(hf[schema.GOAL_SOURCE_KEY]).reshape(n, g),
        "action": np.asarray(hf[schema.ACTION_KEY]).reshape(n, g, schema.NUM_WAYPOINTS, 3),
    }


def test_convert_with_geometric_slots_fills_them(datasets):
    ds, slots = _slots(datasets["converted"])
    assert ds.features[schema.GOAL_KEY]["shape"] == (1 + K, 3)
    meta = json.loads((datasets["converted"] / "meta/limo.json").read_text())
    summary = meta["geometric_labelling"]["summary"]
    # A frame is labelled whole (all K slots) or skipped whole (its map is unknown near the robot).
    geometric = slots["source"][:, 1:] == schema.SOURCE_GEOMETRIC
    labelled = geometric.all(axis=1)
    assert (labelled | ~geometric.any(axis=1)).all()
    assert int(labelled.sum()) == summary["frames_labelled"] >= len(ds) // 2
    assert summary["frames"] == len(ds)
    assert len(ds) - summary["frames_labelled"] == sum(summary["frames_skipped"].values())
    assert (slots["source"][~labelled, 1:] == schema.SOURCE_EMPTY).all()  # skipped frames' slots: empty
    assert (slots["source"][:, 0] == schema.SOURCE_TELEOP).any()
    paths = slots["action"][labelled, 1:]
    assert np.abs(paths[:, :, 0, :2]).max() <= 0.1 + 1e-5  # paths start at the robot
    item = ds[0]
    assert tuple(item[schema.ACTION_KEY].shape) == (1 + K, schema.NUM_WAYPOINTS, 3)
    assert meta["geometric_labelled"] is True and meta["num_goal_slots"] == 1 + K
    geo = meta["geometric_labelling"]  # the labeller's parameters and counts, as limo-label records them
    assert geo["tool"] == "limo-convert" and geo["seed"] == 5 and geo["planner"]["population_size"] == 32
    assert geo["summary"]["plans"] == K * summary["frames_labelled"]


def test_label_keeps_teleop_columns_and_images_exactly(datasets):
    plain, labelled = datasets["plain"], datasets["labelled"]
    src, dst = _table(plain), _table(labelled)
    assert src.column_names == dst.column_names and len(src) == len(dst)
    for name in src.column_names:
        if name not in (schema.GOAL_KEY, schema.GOAL_SOURCE_KEY, schema.ACTION_KEY):
            assert _column_bits(dst, name) == _column_bits(src, name), name
    _, before = _slots(plain)
    ds, after = _slots(labelled)
    for key in ("goal", "source", "action"):
        np.testing.assert_array_equal(after[key][:, 0], before[key][:, 0])  # slot 0, bit for bit
    assert (before["source"][:, 0] == schema.SOURCE_TELEOP).any()
    # Videos are the same files (linked, not re-encoded) and decode to the same frames.
    src_videos = sorted((plain / "videos").rglob("*.mp4"))
    assert src_videos
    for video in src_videos:
        assert filecmp.cmp(video, labelled / video.relative_to(plain), shallow=False)
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    original = LeRobotDataset("test/x", root=plain)
    key = schema.image_key("front")
    for i in (0, len(ds) // 2, len(ds) - 1):
        assert (ds[i][key] == original[i][key]).all()
    # The input is untouched.
    assert _tree_digest(plain) == datasets["before"]


def test_label_fills_geometric_slots_like_conversion_does(datasets):
    ds, after = _slots(datasets["labelled"])
    assert ds.features[schema.GOAL_KEY]["shape"] == (1 + K, 3)
    assert ds.features[schema.GOAL_SOURCE_KEY]["shape"] == (1 + K,)
    assert ds.features[schema.ACTION_KEY]["shape"] == (1 + K, schema.NUM_WAYPOINTS, 3)
    labelled = (after["source"][:, 1:] == schema.SOURCE_GEOMETRIC).all(axis=1)
    assert labelled.sum() >= len(ds) // 2
    # Same seed, same maps, frame ids = dataset index: the labels made during conversion (other batch
    # size) and by limo-label agree.
    _, converted = _slots(datasets["converted"])
    np.testing.assert_array_equal(after["source"], converted["source"])  # the same frames skipped
    np.testing.assert_allclose(after["goal"][:, 1:], converted["goal"][:, 1:], atol=1e-6)
    np.testing.assert_allclose(after["action"][:, 1:], converted["action"][:, 1:], atol=1e-4)
    meta = json.loads((datasets["labelled"] / "meta/limo.json").read_text())
    geo = meta["geometric_labelling"]
    assert meta["repo_id"] == "test/label_geo" and meta["num_goal_slots"] == 1 + K
    assert geo["goals_per_frame"] == K and geo["seed"] == 5 and geo["planner"]["population_size"] == 32
    assert geo["summary"]["frames"] == len(ds) and geo["summary"]["frames_labelled"] == labelled.sum()
    assert geo["summary"]["plans"] == K * labelled.sum()
    assert geo["source_dataset"]["repo_id"] == "test/label_src"


def test_label_stats_match_the_data(datasets):
    from lerobot.datasets.compute_stats import compute_episode_stats

    ds, after = _slots(datasets["labelled"])
    stats = json.loads((datasets["labelled"] / "meta/stats.json").read_text())
    filled = after["source"] != schema.SOURCE_EMPTY
    assert not filled[:, 0].all()  # some teleop slots are empty: their zeros must not count
    for key, values in ((schema.GOAL_KEY, after["goal"]), (schema.ACTION_KEY, after["action"])):
        real = values[filled].reshape(-1, 3).astype(np.float64)  # the filled slots only
        np.testing.assert_allclose(stats[key]["mean"], real.mean(0), rtol=1e-5, atol=1e-6)
        np.testing.assert_allclose(stats[key]["min"], real.min(0))
        np.testing.assert_allclose(stats[key]["max"], real.max(0))
        np.testing.assert_allclose(stats[key]["std"], real.std(0), rtol=1e-4, atol=1e-6)
        assert stats[key]["count"] == [filled.sum()]
    np.testing.assert_allclose(stats[schema.GOAL_SOURCE_KEY]["mean"], after["source"].mean(0))
    # Unchanged features keep their stats.
    src_stats = json.loads((datasets["plain"] / "meta/stats.json").read_text())
    assert stats[schema.STATE_KEY] == src_stats[schema.STATE_KEY]
    # Per-episode stats in meta/episodes: LeRobot's own computation on the new data's filled slots.
    episodes = pq.read_table(datasets["labelled"] / "meta/episodes/chunk-000/file-000.parquet").to_pylist()
    features = {k: {**v, "shape": tuple(v["shape"])} for k, v in ds.meta.features.items()}
    episode_index = np.asarray(ds.hf_dataset.with_format("numpy")["episode_index"])
    for row in episodes:
        rows = episode_index == row["episode_index"]
        paths = after["action"][rows][filled[rows]]  # (M, 50, 3)
        expected = compute_episode_stats({schema.ACTION_KEY: paths}, features)[schema.ACTION_KEY]
        np.testing.assert_allclose(row[f"stats/{schema.ACTION_KEY}/mean"], expected["mean"], rtol=1e-6)
        np.testing.assert_allclose(row[f"stats/{schema.ACTION_KEY}/q50"], expected["q50"], rtol=1e-6)
        assert row[f"stats/{schema.ACTION_KEY}/count"] == [filled[rows].sum()]
        sources = compute_episode_stats({schema.GOAL_SOURCE_KEY: after["source"][rows]}, features)
        np.testing.assert_allclose(
            row[f"stats/{schema.GOAL_SOURCE_KEY}/mean"], sources[schema.GOAL_SOURCE_KEY]["mean"]
        )
    assert ds.meta.stats[schema.ACTION_KEY]["mean"].shape == (3,)


def test_label_exits_non_zero_naming_skip_reasons_when_nothing_is_labelled(datasets, tmp_path, capsys):
    from converters.feature_rewrite import replace_feature_values

    # The plain dataset with every map unknown (written with the same dataset editor limo-label uses).
    info = json.loads((datasets["plain"] / "meta/info.json").read_text())
    unknown = tmp_path / "unknown_maps"

    def all_nan(table, path):
        return {schema.ELEVATION_KEY: np.full((len(table), *schema.ELEVATION_SHAPE), np.nan, np.float32)}

    elevation = {schema.ELEVATION_KEY: info["features"][schema.ELEVATION_KEY]}
    replace_feature_values(datasets["plain"], unknown, elevation, all_nan)
    out = tmp_path / "geo"
    code = label_cli.main(
        [
            f"--root={unknown}",
            f"--new_root={out}",
            "--progress=false",
            f"--geometric.goals_per_frame={K}",
        ]
    )
    err = capsys.readouterr().err
    assert code == 1 and "could be labelled" in err and "too_unknown" in err, err
    assert not out.exists() and not (tmp_path / ".geo.partial").exists()


def test_label_refuses_bad_inputs_and_existing_output(datasets, tmp_path, capsys):
    plain, labelled = datasets["plain"], datasets["labelled"]

    def run(*args):
        code = label_cli.main([*args, "--progress=false", *SMALL_FLAGS])
        return code, capsys.readouterr().err

    code, err = run(f"--root={plain}", f"--new_root={labelled}")
    assert code == 1 and "already exists" in err and "--overwrite=true" in err
    code, err = run(f"--root={plain}", f"--new_root={plain}", "--overwrite=true")
    assert code == 1 and "overlap" in err
    code, err = run(f"--root={tmp_path / 'nothing'}", f"--new_root={tmp_path / 'o'}")
    assert code == 1 and "does not exist" in err
    code, err = run(f"--root={datasets['out'] / 'syn'}", f"--new_root={tmp_path / 'o'}")
    assert code == 1 and "is not a LeRobot dataset" in err and "meta/info.json" in err
    code, err = run(f"--root={plain}", f"--new_root={tmp_path / 'o'}", "--geometric.goals_per_frame=0")
    assert code == 1 and "goals_per_frame must be >= 1" in err
    code, err = run(f"--root={plain}", f"--new_root={tmp_path / 'o'}", "--planner.mode=slow")
    assert code == 1 and "mode must be 'fast' or 'exact'" in err

    # Only the metadata matters for these checks: copy meta/, then break it.
    def broken(name, edit):
        root = tmp_path / name
        shutil.copytree(plain / "meta", root / "meta")
        shutil.copytree(plain / "data", root / "data")
        info = json.loads((root / "meta/info.json").read_text())
        edit(info)
        (root / "meta/info.json").write_text(json.dumps(info))
        return root

    no_elevation = broken("no_elev", lambda info: info["features"].pop(schema.ELEVATION_KEY))
    code, err = run(f"--root={no_elevation}", f"--new_root={tmp_path / 'o'}")
    assert code == 1 and "has no observation.elevation" in err and "--writer.with_elevation=true" in err
    not_limo = broken("not_limo", lambda info: info["features"].pop(schema.GOAL_KEY))
    code, err = run(f"--root={not_limo}", f"--new_root={tmp_path / 'o'}")
    assert code == 1 and "is not a LiMo dataset" in err and "observation.goal" in err
    bad_shape = broken("bad_shape", lambda info: info["features"][schema.ACTION_KEY].update(shape=[1, 20, 3]))
    code, err = run(f"--root={bad_shape}", f"--new_root={tmp_path / 'o'}")
    assert code == 1 and "feature action has shape [1, 20, 3], expected [1, 50, 3]" in err
    assert not (tmp_path / "o").exists() and not (tmp_path / ".o.partial").exists()


def test_label_overwrite_replaces_and_failure_leaves_target(datasets, tmp_path, monkeypatch):
    target = tmp_path / "geo"
    small = labeller.make_label_frame(1, seed=0, planner_config=PlannerConfig(**SMALL))
    label_dataset(datasets["labelled"], target, small, show_progress=False)  # relabel: G 3 -> 2
    meta = json.loads((target / "meta/limo.json").read_text())
    assert meta["num_goal_slots"] == 2 and meta["geometric_labelling"]["replaced_geometric_slots"] == K
    digest = _tree_digest(target)

    def fail(*args, **kwargs):
        raise RuntimeError("planner exploded")

    again = labeller.make_label_frame(1, seed=1, planner_config=PlannerConfig(**SMALL))
    monkeypatch.setattr(again, "label", fail)
    with pytest.raises(RuntimeError, match="planner exploded"):
        label_dataset(datasets["plain"], target, again, overwrite=True, show_progress=False)
    assert _tree_digest(target) == digest  # the old dataset is still there, untouched
    assert not (tmp_path / ".geo.partial").exists()

    # --overwrite replaces a dataset or an empty folder, never anything else.
    thesis = tmp_path / "thesis"
    thesis.mkdir()
    (thesis / "chapter1.tex").write_text("precious")
    with pytest.raises(FileExistsError, match="refusing to delete"):
        label_dataset(datasets["plain"], thesis, small, overwrite=True, show_progress=False)
    assert (thesis / "chapter1.tex").read_text() == "precious" and len(list(thesis.iterdir())) == 1
    empty = tmp_path / "empty"
    empty.mkdir()
    label_dataset(datasets["plain"], empty, small, overwrite=True, show_progress=False)
    assert (empty / "meta/info.json").is_file()


def test_plan_viz_writes_a_png(datasets, tmp_path, capsys):
    out = tmp_path / "frame.png"
    args = [f"--root={datasets['labelled']}", "--episode_index=0", "--frame_index=1", f"--output={out}"]
    assert plan_viz.main([*args, "--replan=true", *SMALL_FLAGS]) == 0
    png = out.read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n"
    from PIL import Image

    image = Image.open(out)
    assert image.width > 600 and image.height > 600  # stored and re-planned pictures, stacked
    assert plan_viz.main([f"--root={datasets['labelled']}", "--index=999", f"--output={out}"]) == 1
    assert "--index=999 is out of range" in capsys.readouterr().err
    assert (
        plan_viz.main([f"--root={datasets['labelled']}", "--index=0", "--episode_index=0", f"--output={out}"])
        == 1
    )
    assert "pick the frame with --index=N" in capsys.readouterr().err


def test_training_view_drops_only_the_elevation_maps(datasets, tmp_path):
    """lerobot-train's copy (lerobot_limo/pipeline/training_view.py): every column but the maps, bit for
    bit, the same videos, the source untouched; a dataset without maps is used as it is."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    from lerobot_limo.pipeline.training_view import training_view

    source = datasets["converted"]
    before = _tree_digest(source)
    view = training_view(source, "test/label_src", tmp_path / "view")
    assert view == tmp_path / "view"
    assert _tree_digest(source) == before
    src, dst = _table(source), _table(view)
    assert schema.ELEVATION_KEY in src.column_names and schema.ELEVATION_KEY not in dst.column_names
    assert set(src.column_names) - set(dst.column_names) == {schema.ELEVATION_KEY}
    for name in dst.column_names:
        assert dst.column(name).equals(src.column(name)), name
    videos = sorted(p.relative_to(source) for p in source.rglob("*.mp4"))
    assert videos and videos == sorted(p.relative_to(view) for p in view.rglob("*.mp4"))
    loaded = LeRobotDataset("test/label_src", root=view)
    assert schema.ELEVATION_KEY not in loaded.meta.features and loaded[0]["action"].shape[-2:] == (50, 3)
    # Made again over a leftover copy; a view of the view is the view itself (nothing to drop).
    assert training_view(source, "test/label_src", tmp_path / "view") == tmp_path / "view"
    assert training_view(view, "test/label_src", tmp_path / "again") == view
    with pytest.raises(ValueError, match="elsewhere than its source"):
        training_view(source, "test/label_src", source)

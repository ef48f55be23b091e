"""The scale-out merge (lerobot_limo/scaleout/merge_files.py) for many small shards: files placed across
LeRobot's chunk folders, LeRobotDataset loads the result, every frame and decoded video frame is its shard's,
indices are contiguous, stats match a computation over all frames, and an interrupted merge changes nothing.

Three tiny missions are converted once (several episodes each); the merge's shards are copies of them in
some order, one with another task, which is valid input for the merge (it needs LiMo datasets of one
conversion's settings, not distinct missions).
"""

from __future__ import annotations

import hashlib
import json
import shutil

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from convert_testing import Recording, write_ros1_mission

from lerobot_limo.cli import convert as cli
from lerobot_limo.scaleout import merge_files
from lerobot_limo.scaleout.aggregate import Shard, aggregate_limo_shards

MISSIONS = ("2024-11-02-17-18-32", "2024-11-10-09-00-00", "2024-11-14-13-45-37")
OTHER_TASK = "follow the corridor"
CHUNKS = 4  # files per chunk folder: 13 shards fill four chunk folders
FRONT = "observation.images.front"


def _convert(missions, out):
    args = [
        "--source.type=grandtour_bags",
        f"--source.path={missions}",
        "--repo_id=test/merge",
        f"--root={out}",
        "--writer.image_height=32",
        "--writer.image_width=48",
        "--writer.max_episode_frames=8",  # three episodes per mission
        "--progress=false",
    ]
    assert cli.main(args) == 0


def _with_other_task(src, dst):
    """A copy of shard ``src`` whose one task is OTHER_TASK (its rows keep task_index 0)."""
    shutil.copytree(src, dst)
    pd.DataFrame({"task_index": [0]}, index=pd.Index([OTHER_TASK], name="task")).to_parquet(
        dst / "meta/tasks.parquet"
    )
    for path in (dst / "meta/episodes").glob("*/*.parquet"):
        table = pq.read_table(path)
        i = table.schema.get_field_index("tasks")
        tasks = pa.array([[OTHER_TASK]] * table.num_rows, type=table.schema.field("tasks").type)
        pq.write_table(table.set_column(i, table.schema.field("tasks"), tasks), path)


@pytest.fixture(scope="module")
def shards(tmp_path_factory):
    base = tmp_path_factory.mktemp("merge")
    roots = []
    for name in MISSIONS:
        write_ros1_mission(
            base / "missions" / name / name, Recording(duration_s=2.5, map_hz=2.0), mission=name
        )
        _convert(base / "missions" / name, base / "shards" / name)
        roots.append(base / "shards" / name)
    _with_other_task(roots[1], base / "shards" / "other-task")
    order = [0, 1, 2, 1, 0, 2, 2, 0, 1, 0, 2, 1]
    picked = [Shard(MISSIONS[i], roots[i]) for i in order]
    picked.insert(5, Shard("other-task", base / "shards" / "other-task"))
    return base, picked


def _load(root):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    return LeRobotDataset("test/merge", root=root, video_backend="pyav")


def _columns(ds):
    hf = ds.hf_dataset.with_format("numpy")
    return {k: np.asarray(hf[k]) for k in hf.column_names}


def _digest(folder):
    return {
        str(p.relative_to(folder)): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(folder.rglob("*"))
        if p.is_file()
    }


def _episodes(root):
    files = sorted((root / "meta/episodes").glob("*/*.parquet"))
    return pa.concat_tables([pq.read_table(f) for f in files]).to_pandas()


@pytest.fixture(scope="module")
def merged(shards):
    base, picked = shards
    before = {s.mission: _digest(s.root) for s in picked}
    out = aggregate_limo_shards(picked, base / "merged", "test/merge", chunks_size=CHUNKS, workers=2)
    assert {s.mission: _digest(s.root) for s in picked} == before  # the shards are left as they were
    return base, picked, out


def test_files_are_numbered_across_chunk_folders(merged):
    _, picked, out = merged
    for kind in ("data", f"videos/{FRONT}"):
        folders = sorted((out / kind).iterdir())
        files = [sorted(f.iterdir()) for f in folders]
        assert [f.name for f in folders] == [f"chunk-{i:03d}" for i in range(4)], kind
        assert [len(f) for f in files] == [4, 4, 4, 1], kind  # one file per shard, CHUNKS per folder
    episodes = _episodes(out)
    placed = episodes[["data/chunk_index", "data/file_index"]].drop_duplicates().to_numpy()
    assert [tuple(p) for p in placed] == [divmod(i, CHUNKS) for i in range(len(picked))]


def test_frames_and_decoded_video_are_the_shards(merged):
    _, picked, out = merged
    ds = _load(out)
    shard_ds = {s.root: _load(s.root) for s in picked}
    assert len(ds) == sum(len(d) for d in (shard_ds[s.root] for s in picked))
    columns = _columns(ds)
    np.testing.assert_array_equal(columns["index"], np.arange(len(ds)))
    episodes = _episodes(out)
    np.testing.assert_array_equal(episodes["episode_index"], np.arange(ds.meta.total_episodes))
    np.testing.assert_array_equal(episodes["dataset_from_index"][1:], episodes["dataset_to_index"][:-1])
    assert episodes["dataset_to_index"].iloc[-1] == len(ds)
    assert list(ds.meta.tasks.index) == ["navigate to the goal", OTHER_TASK]
    frame, episode, decoded = 0, 0, {}
    for shard in picked:
        src = shard_ds[shard.root]
        src_columns = _columns(src)
        rows = slice(frame, frame + len(src))
        for key, values in src_columns.items():
            expected = {"index": values + frame, "episode_index": values + episode}.get(key, values)
            if key == "task_index":
                expected = values + (1 if shard.mission == "other-task" else 0)
            np.testing.assert_array_equal(columns[key][rows], expected, err_msg=f"{shard.mission}/{key}")
        # Decoded video at each episode's first and last frame (where a wrong file or timestamp shows).
        bounds = src.meta.episodes.to_pandas()[["dataset_from_index", "dataset_to_index"]].to_numpy()
        for i in sorted({int(i) for a, b in bounds for i in (a, b - 1)}):
            if (shard.root, i) not in decoded:
                decoded[shard.root, i] = src[i]
            a, b = ds[frame + i], decoded[shard.root, i]
            assert a["task"] == b["task"] and int(a["index"]) == frame + i
            np.testing.assert_array_equal(a[FRONT].numpy(), b[FRONT].numpy())
        frame, episode = frame + len(src), episode + src.meta.total_episodes


def test_stats_equal_a_computation_over_all_frames(merged):
    _, _, out = merged
    ds = _load(out)
    columns = _columns(ds)
    for key in ("index", "episode_index", "task_index", "frame_index", "timestamp", "observation.state"):
        values = columns[key].reshape(len(ds), -1).astype(np.float64)
        stats = ds.meta.stats[key]
        for name, expected in (
            ("min", values.min(0)),
            ("max", values.max(0)),
            ("mean", values.mean(0)),
            ("std", values.std(0)),
        ):
            np.testing.assert_allclose(
                np.asarray(stats[name]).reshape(-1), expected, rtol=1e-5, atol=1e-6, err_msg=f"{key}/{name}"
            )
        assert int(np.asarray(stats["count"]).reshape(-1)[0]) == len(ds)


def test_equals_lerobots_own_aggregation(shards, tmp_path):
    """The reference: LeRobot's aggregate_datasets (videos concatenated) gives the same dataset."""
    _, picked = shards
    picked = picked[:6]  # the other task included
    out = aggregate_limo_shards(picked, tmp_path / "files", "test/merge", chunks_size=CHUNKS)
    reference = aggregate_limo_shards(picked, tmp_path / "reference", "test/merge", method="lerobot")
    a, b = _load(out), _load(reference)
    ca, cb = _columns(a), _columns(b)
    for key in ca:
        np.testing.assert_array_equal(ca[key], cb[key], err_msg=key)
    ea, eb = _episodes(out), _episodes(reference)
    placement = [c for c in ea.columns if c.startswith(("data/", "videos/", "meta/episodes/"))]
    same = [c for c in ea.columns if c not in placement]
    assert set(ea.columns) == set(eb.columns)
    for column in same:
        for x, y in zip(ea[column], eb[column], strict=True):
            x, y = np.asarray(x), np.asarray(y)
            if x.dtype.kind in "fiu":  # LeRobot recomputes every episode's task_index stats: 0 vs 4e-16
                np.testing.assert_allclose(x, y, rtol=0, atol=1e-12, err_msg=column)
            else:
                np.testing.assert_array_equal(x, y, err_msg=column)
    for key, stats in a.meta.stats.items():
        for name, value in stats.items():
            np.testing.assert_allclose(np.asarray(b.meta.stats[key][name]), np.asarray(value), err_msg=key)
    assert json.loads((out / "meta/limo.json").read_text()) == json.loads(
        (reference / "meta/limo.json").read_text()
    )
    assert pq.read_table(out / "meta/limo_frames.parquet").equals(
        pq.read_table(reference / "meta/limo_frames.parquet")
    )


def test_episodes_metadata_split_over_files(shards, tmp_path):
    _, picked = shards
    read = [merge_files.read_shard(s.mission, s.root) for s in picked]
    merge_files.merge_shard_files(read, tmp_path / "ds", chunks_size=2, episodes_file_size_in_mb=0.05)
    files = sorted((tmp_path / "ds/meta/episodes").glob("*/*.parquet"))
    assert len(files) > 2 and len({f.parent for f in files}) > 1
    episodes = _episodes(tmp_path / "ds")
    np.testing.assert_array_equal(episodes["episode_index"], np.arange(len(episodes)))
    from lerobot.datasets.lerobot_dataset import LeRobotDatasetMetadata

    meta = LeRobotDatasetMetadata("test/merge", root=tmp_path / "ds")
    assert meta.total_episodes == len(episodes) == len(meta.episodes)
    placed = [(r["meta/episodes/chunk_index"], r["meta/episodes/file_index"]) for _, r in episodes.iterrows()]
    for path, group in zip(files, sorted(set(placed)), strict=True):
        assert path.parent.name == f"chunk-{group[0]:03d}" and path.stem == f"file-{group[1]:03d}"


def test_interrupted_merge_leaves_the_target_as_it_was(shards, tmp_path, monkeypatch):
    _, picked = shards
    target = aggregate_limo_shards(picked[:3], tmp_path / "ds", "test/merge")
    before = _digest(target)
    calls = []
    real = merge_files._place_data_file

    def interrupted(*args):
        calls.append(args)
        if len(calls) == 4:
            raise KeyboardInterrupt
        return real(*args)

    monkeypatch.setattr(merge_files, "_place_data_file", interrupted)
    with pytest.raises(KeyboardInterrupt):
        aggregate_limo_shards(picked, target, "test/merge", workers=1)
    assert _digest(target) == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ds"]  # no staging folder left


def test_shards_of_other_settings_are_refused(shards, tmp_path):
    _, picked = shards
    other = tmp_path / "other"
    shutil.copytree(picked[1].root, other)
    info = json.loads((other / "meta/info.json").read_text())
    info["fps"] = 5
    (other / "meta/info.json").write_text(json.dumps(info))
    with pytest.raises(ValueError, match=r"shard odd has another fps than shard .*; shards of one merge"):
        aggregate_limo_shards([picked[0], Shard("odd", other)], tmp_path / "ds", "test/merge")
    info["fps"] = 10
    info["features"]["observation.state"]["names"] = ["a", "b", "c"]
    (other / "meta/info.json").write_text(json.dumps(info))
    with pytest.raises(
        ValueError, match=r"another features than .* \(differing in \['observation.state'\]\)"
    ):
        aggregate_limo_shards([picked[0], Shard("odd", other)], tmp_path / "ds", "test/merge")
    assert not (tmp_path / "ds").exists()

"""The conversion's row stage: the labeller plans in a thread of its own while the writer adds frames.

Checked: the labels made inside the pipeline equal, bit for bit, those of the same labeller run alone on the
stored maps batch by batch (each frame's random stream is seeded by its frame index); the writer thread adds
one batch while the labeller plans the next; an error inside the labeller's thread ends the conversion with
that one error and nothing written.
"""

from __future__ import annotations

import threading

import numpy as np
import pyarrow.parquet as pq
import pytest
from convert_testing import Recording, write_ros1_mission

from converters.grandtour_bags import GrandTourBagMission
from converters.to_lerobot import LimoDatasetWriter, WriterConfig
from lerobot_limo import dataset_schema as schema
from lerobot_limo.cli import convert as cli
from lerobot_limo.pipeline import convert as pipeline
from lerobot_limo.planning import PlannerConfig
from lerobot_limo.planning.labeller import GeometricLabeller

MISSION = "2024-11-18-13-22-14"
K = 2
BATCH = 4
SMALL_PLANNER = PlannerConfig(population_size=32, num_iterations=3, num_headings=8)


def _mission(tmp_path):
    return write_ros1_mission(tmp_path / "m", Recording(duration_s=4.0, map_hz=2.0), mission=MISSION)


def _writer(root, label_frame, batch_size=BATCH):
    small = WriterConfig(image_height=32, image_width=48, batch_size=batch_size)
    return LimoDatasetWriter(
        "test/speed",
        root,
        small,
        geometric_goals_per_frame=K,
        label_frame=label_frame,
        show_progress=False,
    )


def _column(table, name, shape):
    column = table.column(name).combine_chunks()
    storage = column.storage if hasattr(column, "storage") else column
    while hasattr(storage, "flatten") and storage.type.num_fields == 1:
        storage = storage.flatten()
    return storage.to_numpy(zero_copy_only=False).reshape(len(table), *shape)


def _no_dataset_left(root):
    assert not root.exists()
    assert not (root.parent / f".{root.name}.partial").exists()


class _ThreadRecorder:
    """A ``label_frame`` hook that notes the thread of each call and passes it on."""

    def __init__(self, inner):
        self.inner = inner
        self.threads: list[str] = []

    def __call__(self, elevation):
        self.threads.append(threading.current_thread().name)
        return self.inner(elevation)


def test_labels_inside_the_pipeline_equal_the_labeller_alone(tmp_path):
    root = tmp_path / "ds"
    hook = _ThreadRecorder(GeometricLabeller(K, seed=3, planner_config=SMALL_PLANNER))
    with _writer(root, hook) as writer:
        report = writer.add_mission(GrandTourBagMission(_mission(tmp_path)))
    assert report.frames_kept == report.frames_read > 2 * BATCH
    assert set(hook.threads) == {f"limo-rows-{MISSION}"}  # planned beside the writer thread, not in it

    table = pq.read_table(root / "data/chunk-000/file-000.parquet")
    n = len(table)
    maps = _column(table, schema.ELEVATION_KEY, schema.ELEVATION_SHAPE)
    goals = _column(table, schema.GOAL_KEY, (1 + K, 3))[:, 1:]
    paths = _column(table, schema.ACTION_KEY, (1 + K, schema.NUM_WAYPOINTS, 3))[:, 1:]
    sources = _column(table, schema.GOAL_SOURCE_KEY, (1 + K,))[:, 1:]
    frame_ids = table.column("index").to_numpy()

    # The same labeller run alone, in this thread, on the stored maps, in the writer's batches.
    alone = GeometricLabeller(K, seed=3, planner_config=SMALL_PLANNER)
    for start in range(0, n, BATCH):
        chunk = slice(start, start + BATCH)
        batch = alone.label(maps[chunk], frame_ids[chunk])
        filled = batch.filled
        assert (sources[chunk] == np.where(filled, schema.SOURCE_GEOMETRIC, schema.SOURCE_EMPTY)).all()
        np.testing.assert_array_equal(goals[chunk], np.where(filled[..., None], batch.goals, 0.0))
        np.testing.assert_array_equal(paths[chunk], np.where(filled[..., None, None], batch.paths, 0.0))
    assert alone.summary.plans == hook.inner.summary.plans > 0


def test_the_writer_adds_a_batch_while_the_labeller_plans_the_next(tmp_path):
    """Each side waits for the other: only a pipeline that overlaps them gets through."""
    second_plan_started, first_rows_added = threading.Event(), threading.Event()
    seen = {}

    def label_frame(elevation):
        label_frame.calls += 1
        if label_frame.calls == 2:
            second_plan_started.set()
            seen["rows added while planning"] = first_rows_added.wait(timeout=10)
        n = len(elevation)
        return np.zeros((n, K, 3), np.float32), np.zeros((n, K, schema.NUM_WAYPOINTS, 3), np.float32)

    label_frame.calls = 0
    with _writer(tmp_path / "ds", label_frame) as writer:
        write_rows = writer._write_rows

        def write_rows_waiting(rows, report, drops):
            if not first_rows_added.is_set():
                seen["planning while rows are added"] = second_plan_started.wait(timeout=10)
            write_rows(rows, report, drops)
            first_rows_added.set()

        writer._write_rows = write_rows_waiting
        writer.add_mission(GrandTourBagMission(_mission(tmp_path)))
    assert seen == {"planning while rows are added": True, "rows added while planning": True}


def _failing_labeller(fail_at: int, error: BaseException):
    calls = []

    def label_frame(elevation):
        calls.append(1)
        if len(calls) == fail_at:
            raise error
        n = len(elevation)
        return np.zeros((n, K, 3), np.float32), np.zeros((n, K, schema.NUM_WAYPOINTS, 3), np.float32)

    return label_frame


def test_an_error_in_the_labeller_thread_surfaces_once_and_writes_nothing(tmp_path):
    root = tmp_path / "ds"
    with (
        pytest.raises(RuntimeError, match="planner ran out of memory"),
        _writer(root, _failing_labeller(3, RuntimeError("planner ran out of memory"))) as writer,
    ):
        writer.add_mission(GrandTourBagMission(_mission(tmp_path)))
    _no_dataset_left(root)


def test_limo_convert_reports_a_labeller_error_in_one_line(tmp_path, capsys, monkeypatch):
    folder = _mission(tmp_path)
    root = tmp_path / "ds"
    monkeypatch.setattr(
        pipeline, "make_labeller", lambda cfg: _failing_labeller(2, RuntimeError("CUDA error: device lost"))
    )
    args = [
        "--source.type=grandtour_bags",
        f"--source.path={folder}",
        f"--root={root}",
        "--writer.image_height=32",
        "--writer.image_width=48",
        "--writer.batch_size=4",
        f"--geometric.goals_per_frame={K}",
        "--progress=false",
    ]
    assert cli.main(args) == 1
    err = capsys.readouterr().err
    lines = [line for line in err.splitlines() if line.startswith("limo-convert")]
    assert lines == ["limo-convert: error: CUDA error: device lost"], err
    assert "Traceback" not in err
    _no_dataset_left(root)

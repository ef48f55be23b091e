"""The scale-out's place stage (lerobot_limo/scaleout/place.py): shards' data rows written ahead at their
merged numbers, so that the final merge links every data file and writes metadata only.

A 9 s mission cut into 2 s windows and a short one (6 shards), converted without labelling: the merged
dataset equals the one-process run, the placed merge equals the merge that rewrites the rows itself, byte
for byte, a resume redoes only a deleted or stale placed shard, and slurm runs the place job array between
the last stage and the merge.
"""

from __future__ import annotations

import hashlib
import json
import shutil

import pytest
from convert_testing import Recording, write_ros1_mission
from test_scaleout import EPISODES_OF_10, _assert_same_frames, convert_args, fake_sbatch

from lerobot_limo.cli import convert as cli
from lerobot_limo.scaleout import merge_files
from lerobot_limo.scaleout.aggregate import Shard, aggregate_limo_shards
from lerobot_limo.scaleout.place import PLACE, placed_rows
from lerobot_limo.scaleout.shards import CONVERT, ShardLayout

LONG, SHORT = "2024-11-02-17-18-32", "2024-11-14-13-45-37"
# Two tasks run one after another in this process (datatrove's workers=1: no worker start-up to pay);
# worker processes are tests/test_scaleout.py's and the Slurm cluster's.
WINDOWED = ["--executor.type=local", "--executor.tasks=2", "--executor.workers=1", "--executor.shard_s=2"]


def _args(missions, out, *extra):
    return convert_args(missions, out, *EPISODES_OF_10, *extra)


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    base = tmp_path_factory.mktemp("place")
    write_ros1_mission(base / "missions" / LONG, Recording(duration_s=9.0, map_hz=2.0), mission=LONG)
    write_ros1_mission(base / "missions" / SHORT, Recording(duration_s=1.5, map_hz=2.0), mission=SHORT)
    serial, scaled = base / "serial", base / "scaled"
    assert cli.main(_args(base / "missions", serial)) == 0
    assert cli.main(_args(base / "missions", scaled, *WINDOWED)) == 0
    return base, serial, scaled, ShardLayout(base / ".scaled.scaleout")


def _shards(layout):
    """The merge's shards in dataset order (the windows that kept frames)."""
    return [
        Shard(m.name, layout.shard(CONVERT, m.key))
        for m in layout.read_plan()
        if not layout.read_marker(CONVERT, m.key).get("empty")
    ]


def _data_inodes(folder):
    return {p.stat().st_ino for p in (folder / "data").rglob("*.parquet")}


def _digest(folder, skip=("meta/limo.json",)):
    return {
        str(p.relative_to(folder)): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(folder.rglob("*"))
        if p.is_file() and str(p.relative_to(folder)) not in skip
    }


def test_placed_merge_equals_serial_and_links_every_data_file(runs):
    _, serial, scaled, layout = runs
    shards = _shards(layout)
    assert len(shards) >= 4
    _assert_same_frames(serial, scaled)  # frames, decoded video, stats, limo_frames
    placed = set()
    for shard in shards:
        assert layout.read_marker(PLACE, shard.root.name) is not None, shard.root.name
        placed |= _data_inodes(layout.shard(PLACE, shard.root.name))
    # The final merge rewrote no data file: each is a link to a placed one (one per shard here).
    assert _data_inodes(scaled) == placed and len(placed) == len(shards)


def test_placed_merge_equals_the_merge_that_rewrites(runs, tmp_path, monkeypatch):
    _, _, _, layout = runs
    shards = _shards(layout)
    rewritten = aggregate_limo_shards(shards, tmp_path / "rewritten", "test/scaleout", workers=1)

    def no_rewrite(*args):
        raise AssertionError("the final merge rewrote a data file")

    monkeypatch.setattr(merge_files, "_place_data_file", no_rewrite)
    placed = [placed_rows(layout, s) for s in shards]
    linked = aggregate_limo_shards(shards, tmp_path / "linked", "test/scaleout", placed=placed)
    assert _digest(linked) == _digest(rewritten)
    # A stale placed shard (made from another version of its shard) is rewritten by the merge itself.
    monkeypatch.undo()
    calls, real = [], merge_files._place_data_file
    monkeypatch.setattr(merge_files, "_place_data_file", lambda *a: calls.append(a) or real(*a))
    placed[2] = merge_files.PlacedRows(placed[2].folder, "another shard version")
    fallback = aggregate_limo_shards(shards, tmp_path / "fallback", "test/scaleout", placed=placed)
    assert [c[0].name for c in calls] == [shards[2].mission]
    assert _digest(fallback) == _digest(rewritten)


def _place_marks(layout, keys):
    return {k: layout.marker(PLACE, k).stat().st_mtime_ns for k in keys}


def test_resume_redoes_only_a_deleted_or_stale_placed_shard(runs):
    base, serial, scaled, layout = runs
    keys = [s.root.name for s in _shards(layout)]
    converted = {k: layout.marker(CONVERT, k).stat().st_mtime_ns for k in keys}
    before = _place_marks(layout, keys)
    shutil.rmtree(layout.shard(PLACE, keys[1]))  # a placed shard lost
    marker = json.loads(layout.marker(PLACE, keys[3]).read_text())
    marker["depends_digest"] = "0" * 16  # one made for another plan
    layout.marker(PLACE, keys[3]).write_text(json.dumps(marker))
    shutil.rmtree(scaled)
    assert cli.main(_args(base / "missions", scaled, *WINDOWED)) == 0
    after = _place_marks(layout, keys)
    assert {k for k in keys if after[k] != before[k]} == {keys[1], keys[3]}
    assert {k: layout.marker(CONVERT, k).stat().st_mtime_ns for k in keys} == converted
    _assert_same_frames(serial, scaled)
    placed = set().union(*(_data_inodes(layout.shard(PLACE, k)) for k in keys))
    assert _data_inodes(scaled) == placed


def test_slurm_runs_the_place_array_between_the_last_stage_and_the_merge(tmp_path, monkeypatch):
    write_ros1_mission(tmp_path / "missions" / SHORT, Recording(duration_s=1.5), mission=SHORT)
    fake_sbatch(tmp_path, monkeypatch)
    flags = ["--executor.type=slurm", "--executor.tasks=2", "--executor.partition=cpu"]
    assert cli.main(_args(tmp_path / "missions", tmp_path / "ds", *flags)) == 0
    jobs = {}  # job name -> (job id, sbatch arguments)
    for script in sorted(tmp_path.glob("job_*.sh")):
        if "launch_pickled_pipeline" in script.read_text():
            n = int(script.stem.split("_")[1])
            name = script.read_text().split("--job-name=")[1].split()[0]
            jobs[name] = (100 + n, (tmp_path / f"job_{n}.args").read_text())
    convert_id, _ = jobs["limo-convert-convert"]
    place_id, place_args = jobs["limo-convert-place"]
    _, aggregate_args = jobs["limo-convert-aggregate"]
    assert f"afterok:{convert_id}" in place_args and f"afterok:{place_id}" in aggregate_args

"""limo-convert --executor.shard_s: a mission cut into time windows converts and labels as its own shards
and merges into exactly the one-process dataset; a killed shard job is redone on resubmission, finished
shards are not; bad values are refused in one line.

Episodes are 10 frames (a 1 s grid at 10 Hz), windows 2 s: the 9 s mission becomes 5 window shards, and
the teleop goals of frames before a cut lie in the next window.
"""

from __future__ import annotations

import contextlib
import json
import os
import signal
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest
from convert_testing import Recording, write_ros1_mission
from test_scaleout import EPISODES_OF_10, FAST_PLANNER, _assert_same_frames, convert_args

from lerobot_limo.cli import convert as cli
from lerobot_limo.dataset_schema import SOURCE_GEOMETRIC, SOURCE_TELEOP
from lerobot_limo.scaleout.shards import CONVERT, LABEL, ShardLayout

LONG, SHORT = "2024-11-02-17-18-32", "2024-11-14-13-45-37"
# Two tasks run one after another in this process (datatrove's workers=1: no worker start-up to pay);
# worker processes are tests/test_scaleout.py's and the Slurm cluster's.
WINDOWED = ["--executor.type=local", "--executor.tasks=2", "--executor.workers=1", "--executor.shard_s=2"]
REPO = Path(__file__).resolve().parents[1]


def _args(missions, out, *extra):
    return convert_args(
        missions, out, *EPISODES_OF_10, "--geometric.goals_per_frame=1", *FAST_PLANNER, *extra
    )


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    base = tmp_path_factory.mktemp("windows")
    # Off the 1 s episode grid (so cuts counted from a segment's start would differ), and with a pose gap
    # across the last cut, at +8 s (frames dropped, an episode ended early).
    long = Recording(duration_s=9.0, map_hz=2.0, t0=1_700_000_000.4, odometry_gap=(7.3, 7.8))
    write_ros1_mission(base / "missions" / LONG, long, mission=LONG)
    write_ros1_mission(base / "missions" / SHORT, Recording(duration_s=1.5, map_hz=2.0), mission=SHORT)
    serial, windowed = base / "serial", base / "windowed"
    assert cli.main(_args(base / "missions", serial)) == 0
    assert cli.main(_args(base / "missions", windowed, *WINDOWED)) == 0
    return base, serial, windowed


def _keys(layout: ShardLayout) -> list[str]:
    return [m.key for m in layout.read_plan()]


def test_windows_equal_the_serial_conversion(runs):
    base, serial, windowed = runs
    layout = ShardLayout(base / ".windowed.scaleout")
    plan = layout.read_plan()
    long_windows = [m for m in plan if m.name == LONG]
    assert len(long_windows) >= 3 and [m.name for m in plan][-1] == SHORT
    assert long_windows[0].first_cell is None and long_windows[-1].end_cell is None
    a, _, columns = _assert_same_frames(serial, windowed)  # frames, videos, stats, limo_frames
    meta_a = json.loads((serial / "meta/limo.json").read_text())
    meta_b = json.loads((windowed / "meta/limo.json").read_text())
    for key in ("episodes", "splits", "missions", "num_goal_slots"):
        assert meta_b[key] == meta_a[key], key
    for key in ("frames", "frames_labelled", "plans", "plans_reached"):
        assert meta_b["geometric_labelling"]["summary"][key] == meta_a["geometric_labelling"]["summary"][key]
    # Each window shard holds whole episodes of the serial run; labels on both sides of every cut.
    sources = columns["observation.goal_source"].reshape(len(a), -1)
    offsets = [s["frame_offset"] for s in meta_b["scaleout"]["shards"]]
    shard_missions = [s["mission"] for s in meta_b["scaleout"]["shards"]]
    assert shard_missions.count(LONG) == len(long_windows)
    starts = set(np.flatnonzero(columns["frame_index"] == 0).tolist())
    cuts = offsets[1 : len(long_windows)]
    for cut in cuts:
        assert cut in starts  # a shard starts an episode
        assert (sources[cut - 10 : cut, 1:] == SOURCE_GEOMETRIC).any()
        assert (sources[cut : cut + 10, 1:] == SOURCE_GEOMETRIC).any()
    for cut in cuts[:2]:  # teleop goals past the cut: the next window's poses (later ones lie past the end)
        assert (sources[cut - 10 : cut, 0] == SOURCE_TELEOP).any()
    episodes = [e for e in meta_a["episodes"] if e["mission"] == LONG]
    assert max(e["num_frames"] for e in episodes) == 10 and min(e["num_frames"] for e in episodes) < 10
    assert meta_a["missions"][LONG]["counts"]["dropped"]  # the pose gap's frames


def test_killed_shard_job_is_redone_and_finished_shards_are_not(runs, tmp_path):
    base, serial, windowed = runs
    work = tmp_path / ".ds.scaleout"
    out = tmp_path / "ds"
    args = _args(base / "missions", out, *WINDOWED, "--executor.tasks=1", "--executor.workers=1")
    # A job killed (SIGKILL) in the middle of the second window: the first is finished, the others not.
    script = textwrap.dedent(
        f"""
        import os, signal, sys
        sys.path.insert(0, {str(REPO / "tests")!r})
        from converters import to_lerobot
        from lerobot_limo.cli import convert as cli
        add = to_lerobot.LimoDatasetWriter._add
        def dying_add(self, item, report, drops):
            if item.stamp >= 1_700_000_002.5:
                os.kill(os.getpid(), signal.SIGKILL)
            add(self, item, report, drops)
        to_lerobot.LimoDatasetWriter._add = dying_add
        sys.exit(cli.main({args!r}))
        """
    )
    log = tmp_path / "killed.log"
    with log.open("wb") as out_file:  # its own session: what it leaves (datatrove's manager) is ended below
        job = subprocess.Popen(
            [sys.executable, "-c", script], cwd=REPO, stdout=out_file, stderr=out_file, start_new_session=True
        )
        try:
            assert job.wait(timeout=300) == -signal.SIGKILL, log.read_text()[-2000:]
        finally:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(job.pid, signal.SIGKILL)
            job.wait()
    layout = ShardLayout(work)
    keys = _keys(layout)
    first, second = keys[0], keys[1]
    assert layout.read_marker(CONVERT, first) is not None and layout.read_marker(CONVERT, second) is None
    assert not out.exists()
    files = {p: p.stat().st_mtime_ns for p in layout.shard(CONVERT, first).rglob("*") if p.is_file()}
    marker = layout.marker(CONVERT, first).stat().st_mtime_ns
    # Resubmitted: the killed window and the rest are made, the finished one is left as it is.
    assert cli.main(args) == 0
    assert layout.marker(CONVERT, first).stat().st_mtime_ns == marker
    assert {p: p.stat().st_mtime_ns for p in files} == files
    assert all(layout.read_marker(LABEL, k) is not None for k in keys)
    _assert_same_frames(serial, out)
    # A finished label shard half deleted (a task killed while it was being replaced): only it is redone.
    label_marks = {k: layout.marker(LABEL, k).stat().st_mtime_ns for k in keys}
    victim = keys[2]
    next(layout.shard(LABEL, victim).joinpath("data").rglob("*.parquet")).unlink()
    assert cli.main(args) == 0
    now = {k: layout.marker(LABEL, k).stat().st_mtime_ns for k in keys}
    assert now[victim] != label_marks[victim]
    assert {k: v for k, v in now.items() if k != victim} == {
        k: v for k, v in label_marks.items() if k != victim
    }
    _assert_same_frames(serial, out)


@pytest.mark.parametrize(
    ("flags", "expected"),
    [
        (["--executor.type=local", "--executor.shard_s=-5"], "--executor.shard_s must be 0"),
        (["--executor.type=local", "--executor.shard_s=nan"], "--executor.shard_s must be 0"),
        (["--executor.shard_s=10"], "it needs --executor.type=local or slurm"),
        (["--executor.type=local", "--executor.shard_s=0.5"], "shorter than one episode cell"),
    ],
)
def test_bad_shard_s_is_one_clear_line(tmp_path, capsys, flags, expected):
    write_ros1_mission(tmp_path / "missions" / SHORT, Recording(duration_s=1.0), mission=SHORT)
    assert cli.main(_args(tmp_path / "missions", tmp_path / "ds", *flags)) == 1
    err = [line for line in capsys.readouterr().err.splitlines() if line.strip()]
    assert len(err) == 1 and expected in err[0], err
    assert not (tmp_path / "ds").exists()

"""limo-convert --executor.*: datatrove shards merged with LeRobot's aggregation equal the one-process run.

Missions are tiny GrandTour-format recordings (tests/convert_testing.py); the planner is cut down so that
labelling takes seconds (the labels still come from the real MPPI labeller, seeded per frame).
"""

from __future__ import annotations

import json
import os
import shutil
import stat

import numpy as np
import pyarrow.parquet as pq
import pytest
from convert_testing import Recording, write_ros1_mission

from lerobot_limo.cli import convert as cli
from lerobot_limo.dataset_schema import SOURCE_GEOMETRIC
from lerobot_limo.scaleout.shards import CONVERT, LABEL, ShardLayout

MISSIONS = ("2024-11-02-17-18-32", "2024-11-14-13-45-37")
BROKEN = "2024-11-10-09-00-00"  # sorts between the two good missions
FAST_PLANNER = [
    "--planner.population_size=16",
    "--planner.num_iterations=1",
    "--planner.num_headings=8",
    "--planner.geodesic_max_sweeps=2",
]
LOCAL = ["--executor.type=local", "--executor.tasks=2", "--executor.workers=2"]


EPISODES_OF_10 = ["--writer.max_episode_frames=10"]  # a 1 s episode grid: windows of a few seconds


def convert_args(missions, out, *extra):
    """limo-convert's flags for the small test missions (32 x 48 images, no progress bars)."""
    return [
        "--source.type=grandtour_bags",
        f"--source.path={missions}",
        "--repo_id=test/scaleout",
        f"--root={out}",
        "--writer.image_height=32",
        "--writer.image_width=48",
        "--progress=false",
        *extra,
    ]


def fake_sbatch(tmp_path, monkeypatch) -> None:
    """An ``sbatch`` on PATH that only records each job script (job_<n>.sh) and its flags (job_<n>.args)."""
    bin_dir = tmp_path / "bin"
    bin_dir.mkdir()
    sbatch = bin_dir / "sbatch"
    sbatch.write_text(
        "#!/bin/sh\n"
        f"n=$(ls {tmp_path}/job_*.sh 2>/dev/null | wc -l); n=$((n + 1))\n"
        f'for last; do :; done; cp "$last" {tmp_path}/job_$n.sh; echo "$@" > {tmp_path}/job_$n.args\n'
        'echo "Submitted batch job $((100 + n))"\n'
    )
    sbatch.chmod(sbatch.stat().st_mode | stat.S_IEXEC)
    monkeypatch.setenv("PATH", f"{bin_dir}{os.pathsep}{os.environ['PATH']}")


def _labelled(missions, out, *extra):
    return convert_args(missions, out, "--geometric.goals_per_frame=1", *FAST_PLANNER, *extra)


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    base = tmp_path_factory.mktemp("scaleout")
    for name in MISSIONS:
        write_ros1_mission(base / "missions" / name, Recording(duration_s=2.5, map_hz=2.0), mission=name)
    serial, scaled = base / "serial", base / "scaled"
    assert cli.main(_labelled(base / "missions", serial)) == 0
    assert cli.main(_labelled(base / "missions", scaled, *LOCAL)) == 0
    return base, serial, scaled


def _load(root):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    return LeRobotDataset("test/scaleout", root=root, video_backend="pyav")


def _columns(ds):
    hf = ds.hf_dataset.with_format("numpy")
    return {k: np.asarray(hf[k]) for k in hf.column_names}


def _assert_same_frames(root_a, root_b):
    a, b = _load(root_a), _load(root_b)
    assert (len(a), a.meta.total_episodes) == (len(b), b.meta.total_episodes)
    ca, cb = _columns(a), _columns(b)
    assert set(ca) == set(cb)
    for key in ca:
        np.testing.assert_array_equal(ca[key], cb[key], err_msg=key)
    for i in range(len(a)):  # decoded video, frame by frame: no frame shifted across the merge
        fa, fb = a[i], b[i]
        assert int(fa["index"]) == int(fb["index"]) == i
        np.testing.assert_allclose(
            fa["observation.images.front"].numpy(), fb["observation.images.front"].numpy(), atol=2 / 255
        )
    for key, stats in a.meta.stats.items():
        for name, value in stats.items():
            np.testing.assert_allclose(
                np.asarray(b.meta.stats[key][name]),
                np.asarray(value),
                rtol=1e-5,
                atol=1e-6,
                err_msg=f"{key}/{name}",
            )
    frames_a = pq.read_table(root_a / "meta/limo_frames.parquet")
    frames_b = pq.read_table(root_b / "meta/limo_frames.parquet")
    assert frames_a.equals(frames_b)
    return a, b, ca


def test_local_executor_equals_serial_conversion(runs):
    _, serial, scaled = runs
    a, b, columns = _assert_same_frames(serial, scaled)
    # The geometric labels are real (not all empty) and equal frame by frame (checked above).
    assert (columns["observation.goal_source"].reshape(len(a), -1)[:, 1:] == SOURCE_GEOMETRIC).sum() > 10
    assert b.meta.stats["index"]["max"].item() == len(b) - 1  # stats of the merged, not the shard, index
    meta_a = json.loads((serial / "meta/limo.json").read_text())
    meta_b = json.loads((scaled / "meta/limo.json").read_text())
    for key in ("episodes", "splits", "missions", "num_goal_slots", "cameras", "teleop", "assembly"):
        assert meta_b[key] == meta_a[key], key
    labelling_a, labelling_b = meta_a["geometric_labelling"], meta_b["geometric_labelling"]
    for key in ("goals_per_frame", "seed", "planner", "goal_sampling"):
        assert labelling_b[key] == labelling_a[key], key
    for key in ("frames", "frames_labelled", "plans", "plans_reached", "frames_skipped"):
        assert labelling_b["summary"][key] == labelling_a["summary"][key], key
    assert [s["mission"] for s in meta_b["scaleout"]["shards"]] == list(MISSIONS)


def _mtimes(layout, stage):
    return {m: layout.marker(stage, m).stat().st_mtime_ns for m in MISSIONS}


def test_rerun_skips_finished_shards(runs):
    base, serial, scaled = runs
    layout = ShardLayout(base / ".scaled.scaleout")
    converted, labelled = _mtimes(layout, CONVERT), _mtimes(layout, LABEL)
    info = (scaled / "meta/info.json").stat().st_mtime_ns
    # After completion: nothing is redone, the dataset is left as it is, exit 0 (also with other decoding
    # threads: they set how fast a shard is made, not what it holds).
    assert cli.main(_labelled(base / "missions", scaled, *LOCAL, "--writer.decode_workers=1")) == 0
    assert _mtimes(layout, CONVERT) == converted and _mtimes(layout, LABEL) == labelled
    assert (scaled / "meta/info.json").stat().st_mtime_ns == info
    # An interruption during the second mission's labelling: its shard never got its marker.
    shutil.rmtree(layout.shard(LABEL, MISSIONS[1]))
    layout.marker(LABEL, MISSIONS[1]).unlink()
    assert cli.main(_labelled(base / "missions", scaled, *LOCAL)) == 0
    assert _mtimes(layout, CONVERT) == converted
    now = _mtimes(layout, LABEL)
    assert now[MISSIONS[0]] == labelled[MISSIONS[0]] and now[MISSIONS[1]] != labelled[MISSIONS[1]]
    _assert_same_frames(serial, scaled)


def test_changed_settings_are_refused_for_the_same_work_dir(runs, capsys):
    base, _, scaled = runs
    assert cli.main(_labelled(base / "missions", scaled, *LOCAL, "--writer.fps=5")) == 1
    err = capsys.readouterr().err
    assert "other convert/label settings" in err and "--overwrite=true" in err


def test_corrupt_mission_fails_only_its_shard(runs, tmp_path, capsys):
    base, _, _ = runs
    missions = tmp_path / "missions"
    for name in MISSIONS:
        shutil.copytree(base / "missions" / name, missions / name)
    write_ros1_mission(missions / BROKEN, Recording(duration_s=3.0, map_hz=2.0), mission=BROKEN)
    bag = missions / BROKEN / f"{BROKEN}_hdr_front.bag"
    bag.write_bytes(bag.read_bytes()[: bag.stat().st_size // 2])
    out = tmp_path / "ds"
    layout = ShardLayout(tmp_path / ".ds.scaleout")
    assert cli.main(convert_args(missions, out, *LOCAL)) == 1
    err = capsys.readouterr().err
    assert f"mission {BROKEN}" in err and "truncated or corrupt" in err
    assert not out.exists()
    assert layout.read_failure(CONVERT, BROKEN)["mission"] == BROKEN
    finished = {m: layout.marker(CONVERT, m).stat().st_mtime_ns for m in MISSIONS}
    # Keeping the others: the finished shards are not redone, the broken mission is recorded.
    assert cli.main(convert_args(missions, out, *LOCAL, "--skip_failed_missions=true")) == 0
    assert {m: layout.marker(CONVERT, m).stat().st_mtime_ns for m in MISSIONS} == finished
    printed = capsys.readouterr().out
    assert f"{BROKEN} [train]: read 0, kept 0, ERROR" in printed
    meta = json.loads((out / "meta/limo.json").read_text())
    assert [e["mission"] for e in meta["episodes"]] == list(MISSIONS)
    assert "truncated or corrupt" in meta["missions"][BROKEN]["error"]
    assert meta["scaleout"]["failed_missions"] == [BROKEN]
    assert _load(out).meta.total_frames == sum(e["num_frames"] for e in meta["episodes"])


def test_slurm_submits_job_arrays_in_order(tmp_path, monkeypatch, capsys):
    for name in MISSIONS:  # only listed: nothing runs here, the jobs would
        write_ros1_mission(tmp_path / "missions" / name, Recording(duration_s=2.5), mission=name)
    fake_sbatch(tmp_path, monkeypatch)
    out = tmp_path / "ds"
    flags = [
        "--executor.type=slurm",
        "--executor.tasks=2",
        "--executor.partition=cpu",
        "--executor.label_partition=gpu",
        "--executor.gpus_per_task=1",
        "--executor.time=01:00:00",
        "--executor.cpus_per_task=3",
    ]
    assert cli.main(_labelled(tmp_path / "missions", out, *flags)) == 0
    assert "jobs submitted" in capsys.readouterr().out
    scripts = {  # the pipeline jobs (datatrove also submits a stats-merging job per stage)
        p.read_text().split("--job-name=")[1].split()[0]: p
        for p in sorted(tmp_path.glob("job_*.sh"))
        if "launch_pickled_pipeline" in p.read_text()
    }
    assert {"limo-convert-convert", "limo-convert-label", "limo-convert-aggregate"} <= set(scripts)
    convert_job = scripts["limo-convert-convert"].read_text()
    assert (
        "--partition=cpu" in convert_job
        and "--array=0-1" in convert_job
        and "--cpus-per-task=3" in convert_job
    )
    label_job = scripts["limo-convert-label"].read_text()
    assert "--partition=gpu" in label_job and "--gpus=1" in label_job
    args = {p.read_text() for p in tmp_path.glob("job_*.args")}
    assert any("--dependency=afterok:" in a for a in args)  # labelling waits for the conversion


def test_local_workers_preload_modules_that_exist(monkeypatch):
    """The forkserver skips a preload module it cannot import without a word, so a renamed module would
    silently cost every worker its imports again: each one must be importable."""
    import importlib.util

    import multiprocess

    from lerobot_limo.scaleout.pipeline import WORKER_PRELOAD, preload_local_workers

    asked = []
    monkeypatch.setattr(multiprocess, "set_forkserver_preload", asked.append)
    preload_local_workers()
    assert asked == [list(WORKER_PRELOAD)]
    missing = [m for m in WORKER_PRELOAD if m != "__main__" and importlib.util.find_spec(m) is None]
    assert not missing, missing

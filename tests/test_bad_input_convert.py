"""limo-convert's second-round bad-input contract (README "Bad-input contract"): one writer per target
folder (single process, --overwrite=true, the executor), signals ending a scaled-out run, a resume that
checks the merged output, and labelling progress."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest
from bad_input_testing import BLOCKING_CONVERT_SCRIPT, convert_args, mapping, write_bag, write_yaml

from lerobot_limo.cli import convert as cli
from lerobot_limo.locking import lock_path, lock_target
from lerobot_limo.scaleout.interrupts import descendants, process_alive

REPO_ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def source(tmp_path_factory):
    base = tmp_path_factory.mktemp("lock_source")
    return write_bag(base / "bags", "ros1"), write_yaml(base / "topics.yaml", mapping())


def _start_blocking(tmp_path, args):
    env = {**os.environ, "PYTHONPATH": str(REPO_ROOT), "HF_HUB_OFFLINE": "1"}
    proc = subprocess.Popen(
        [sys.executable, "-c", BLOCKING_CONVERT_SCRIPT, *args],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=env,
        cwd=tmp_path,
    )
    deadline, line = time.monotonic() + 120, ""
    while "LABELLING" not in line and time.monotonic() < deadline and proc.poll() is None:
        line = proc.stdout.readline()
    assert "LABELLING" in line, proc.stderr.read()
    return proc


def _one_line(err: str) -> str:
    lines = [line for line in err.strip().splitlines() if line.startswith("limo-convert")]
    assert len(lines) == 1 and "Traceback" not in err, err
    return lines[0]


def test_second_run_on_a_root_names_the_first_and_touches_nothing(tmp_path, capsys, source):
    bag, topics = source
    root = tmp_path / "ds"
    assert cli.main(convert_args(bag, topics, root)) == 0
    capsys.readouterr()
    info = (root / "meta/info.json").read_text()
    files = sorted(str(p.relative_to(root)) for p in root.rglob("*"))
    first = _start_blocking(
        tmp_path, convert_args(bag, topics, root, "--overwrite=true", "--geometric.goals_per_frame=1")
    )
    try:
        partial = tmp_path / ".ds.partial"
        assert partial.is_dir() and lock_path(root).is_file()
        for extra in (["--overwrite=true"], ["--overwrite=true", "--executor.type=local"]):
            code = cli.main(convert_args(bag, topics, root, *extra))
            line = _one_line(capsys.readouterr().err)
            assert code == 1
            assert f"limo-convert: error: {root} is being written by another run: pid {first.pid}" in line
            assert "started 20" in line and "--overwrite=true" in line  # its start time and command
            assert partial.is_dir()  # the first run's work is left alone
        first.send_signal(signal.SIGTERM)
        _, err = first.communicate(timeout=60)
        assert first.returncode == 128 + signal.SIGTERM, err
        assert "interrupted by SIGTERM" in err
    finally:
        if first.poll() is None:
            first.kill()
    # SIGTERM during an --overwrite=true run (also the ROS 1 case of test_bad_input.py's
    # test_termination_signal_leaves_no_partial_folder): lock and partial folder gone, the old dataset intact.
    assert not lock_path(root).exists() and not partial.exists()  # released on any exit
    assert (root / "meta/info.json").read_text() == info
    assert sorted(str(p.relative_to(root)) for p in root.rglob("*")) == files
    assert not (tmp_path / ".ds.scaleout").exists()  # the refused executor run left no work folder


def test_lock_of_a_dead_run_is_taken_over_with_a_note(tmp_path, capsys, caplog, source):
    bag, topics = source
    root = tmp_path / "ds"
    first = _start_blocking(tmp_path, convert_args(bag, topics, root, "--geometric.goals_per_frame=1"))
    first.kill()  # SIGKILL: no clean-up at all, the lock file and the partial folder stay
    first.wait(timeout=30)
    assert json.loads(lock_path(root).read_text())["pid"] == first.pid
    assert (tmp_path / ".ds.partial").is_dir()
    assert cli.main(convert_args(bag, topics, root)) == 0, capsys.readouterr().err
    assert f"taking over the lock of {root} left by pid {first.pid}" in caplog.text
    assert (root / "meta/info.json").is_file()
    assert not lock_path(root).exists() and not (tmp_path / ".ds.partial").exists()


def test_lock_is_reentrant_in_a_process_and_exclusive_across_processes(tmp_path):
    target = tmp_path / "x"
    probe = textwrap.dedent(
        f"""
        import sys
        from lerobot_limo.locking import lock_target, TargetLockedError
        try:
            with lock_target({str(target)!r}):
                print("ACQUIRED")
        except TargetLockedError as err:
            print("REFUSED", err)
        """
    )
    env = {**os.environ, "PYTHONPATH": str(REPO_ROOT)}

    def other_process() -> str:
        return subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, env=env).stdout

    with lock_target(target, purpose="test holder"):
        with lock_target(target):  # re-entrant: the executor's merge under the command's lock
            assert lock_path(target).is_file()
        assert lock_path(target).is_file()  # still held by the outer block
        out = other_process()
        assert out.startswith("REFUSED") and f"pid {os.getpid()}" in out and "(test holder)" in out
    assert not lock_path(target).exists()
    assert other_process().startswith("ACQUIRED")


# ---- the executor under signals: the whole run ends, workers included, nothing half-written is trusted

SCALE_MISSIONS = ("2024-11-02-17-18-32", "2024-11-14-13-45-37")
LOCAL = ["--executor.type=local", "--executor.tasks=2", "--executor.workers=2"]


@pytest.fixture(scope="module")
def missions(tmp_path_factory):
    from convert_testing import Recording, write_ros1_mission

    base = tmp_path_factory.mktemp("scale_missions")
    for name in SCALE_MISSIONS:  # long enough that the signal finds the conversion running
        write_ros1_mission(base / name, Recording(duration_s=10.0, map_hz=2.0), mission=name)
    return base


def _scaled_args(missions, root, *extra):
    return [
        "--source.type=grandtour_bags",
        f"--source.path={missions}",
        "--repo_id=test/scaleout",
        f"--root={root}",
        "--writer.image_height=32",
        "--writer.image_width=48",
        "--progress=false",
        *LOCAL,
        *extra,
    ]


def _assert_every_marker_has_its_shard(work: Path) -> None:
    """No completion marker without its finished shard: a rerun trusts only what is really there."""
    for marker in (work / "convert").glob("*.done.json"):
        assert (work / "convert" / marker.name.removesuffix(".done.json") / "meta/info.json").is_file(), (
            marker
        )


@pytest.mark.skipif(not Path("/proc").is_dir(), reason="needs /proc to follow the worker processes")
@pytest.mark.parametrize("signame", ["SIGTERM", "SIGINT"])
def test_signal_ends_the_scaled_run_with_its_workers(tmp_path, capsys, missions, signame):
    root = tmp_path / "ds"
    work = tmp_path / ".ds.scaleout"
    env = {**os.environ, "PYTHONPATH": str(REPO_ROOT), "HF_HUB_OFFLINE": "1"}
    proc = subprocess.Popen(
        [sys.executable, "-m", "lerobot_limo.cli.convert", *_scaled_args(missions, root)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=env,
        cwd=tmp_path,
        start_new_session=True,  # its own process group, as a terminal's foreground job
        # A suite started in the background (`make test &`, some CI runners) inherits SIGINT ignored, and
        # Python keeps an ignored SIGINT ignored: give the command the default Ctrl-C a terminal gives it.
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
    )
    try:
        deadline = time.monotonic() + 240
        while time.monotonic() < deadline and proc.poll() is None:
            if any((work / "convert").glob(".*.partial")):
                break
            time.sleep(0.2)
        assert proc.poll() is None, proc.communicate()[1][-3000:]
        assert any((work / "convert").glob(".*.partial")), "no shard was being written"
        time.sleep(0.5)
        family = set(descendants(proc.pid))
        assert family, "the run has no worker processes"
        started = time.monotonic()
        if signame == "SIGINT":
            os.killpg(proc.pid, signal.SIGINT)  # Ctrl-C reaches every process of the group
        else:
            proc.send_signal(signal.SIGTERM)
        _, err = proc.communicate(timeout=60)
        took = time.monotonic() - started
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    signum = getattr(signal, signame)
    assert proc.returncode == 128 + signum, err[-3000:]
    line = _one_line(err)
    assert line.startswith(f"limo-convert: interrupted by {signame}; nothing was written"), line
    assert "rerun the same command to resume" in line
    assert took < 30, took
    # Every worker ended on the pool's SIGTERM: the command's last resort (killing what is left 15 s after the
    # signal) was not needed. Under load the signal's exception was once lost in a finaliser and the worker
    # went on, its pool's clean-up waiting for it forever (converters/to_lerobot.py `_on_signal`).
    assert "had not ended" not in err, err[-3000:]
    deadline = time.monotonic() + 10
    while any(process_alive(p) for p in family) and time.monotonic() < deadline:
        time.sleep(0.2)
    assert not [p for p in family if process_alive(p)], "worker processes outlived the run"
    # Nothing half-written where a rerun would trust it: no partial folder, no marker without a shard.
    assert not root.exists() and not lock_path(root).exists()
    assert not list(tmp_path.rglob("*.partial")) and not list(tmp_path.rglob(".*.aggregate"))
    _assert_every_marker_has_its_shard(work)
    if signame == "SIGINT":
        return
    # The rerun resumes and completes.
    assert cli.main(_scaled_args(missions, root)) == 0, capsys.readouterr().err
    info = json.loads((root / "meta/info.json").read_text())
    assert info["total_frames"] > 0 and info["total_episodes"] >= len(SCALE_MISSIONS)


# ---- a resume checks the merged output it did not write in this run


@pytest.fixture(scope="module")
def small_missions(tmp_path_factory):
    from convert_testing import Recording, write_ros1_mission

    base = tmp_path_factory.mktemp("small_missions")
    for name in SCALE_MISSIONS:
        write_ros1_mission(base / name, Recording(duration_s=2.5, map_hz=2.0), mission=name)
    return base


def _rows(root: Path) -> int:
    import pyarrow.parquet as pq

    return sum(pq.ParquetFile(p).metadata.num_rows for p in (root / "data").rglob("*.parquet"))


def test_resume_redoes_a_merge_that_lost_or_changed_files(tmp_path, capsys, caplog, small_missions):
    root = tmp_path / "ds"
    args = _scaled_args(small_missions, root)
    assert cli.main(args) == 0, capsys.readouterr().err
    frames = json.loads((root / "meta/info.json").read_text())["total_frames"]
    assert _rows(root) == frames > 0
    untouched = (root / "meta/info.json").stat().st_mtime_ns
    assert cli.main(args) == 0  # nothing changed: nothing merged again
    assert (root / "meta/info.json").stat().st_mtime_ns == untouched
    assert "does not match its merge record" not in caplog.text

    def lose_a_data_file():
        next((root / "data").rglob("*.parquet")).unlink()

    def truncate_a_video():
        video = next((root / "videos").rglob("*.mp4"))
        video.write_bytes(video.read_bytes()[: video.stat().st_size // 2])

    def add_a_stray_video():
        first = next((root / "videos").rglob("*.mp4"))
        (first.parent / "file-999.mp4").write_bytes(first.read_bytes())

    for damage, reason in (
        (lose_a_data_file, "data holds"),
        (truncate_a_video, "changed size"),
        (add_a_stray_video, "not written by the merge"),
    ):
        damage()
        caplog.clear()
        assert cli.main(args) == 0, capsys.readouterr().err
        assert f"{root} does not match its merge record" in caplog.text and reason in caplog.text, caplog.text
        assert _rows(root) == frames  # every row is back
        assert not list(tmp_path.glob(".ds.aggregate")) and not lock_path(root).exists()


# ---- labelling inside limo-convert has its own progress bar


def test_labelling_inside_convert_shows_its_own_progress(tmp_path, capfd, source):
    import re

    bag, topics = source
    root = tmp_path / "ds"
    args = [a for a in convert_args(bag, topics, root) if a != "--progress=false"]
    planner = ["--planner.population_size=16", "--planner.num_iterations=1", "--planner.num_headings=8"]
    assert cli.main([*args, "--geometric.goals_per_frame=1", *planner]) == 0
    err = capfd.readouterr().err
    frames = json.loads((root / "meta/info.json").read_text())["total_frames"]
    counts = [int(n) for n in re.findall(r"labelling: (\d+)frame", err)]
    assert counts and counts[-1] == frames, err[-2000:]  # every kept frame was labelled, shown as it went
    assert "labelled=" in err and "plans=" in err

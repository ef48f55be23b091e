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
from bad_input_testing import convert_args, mapping, write_bag, write_yaml

from lerobot_limo.cli import convert as cli
from lerobot_limo.locking import lock_path, lock_target

REPO_ROOT = Path(__file__).resolve().parents[1]

# A limo-convert whose labeller blocks (the partial dataset exists and the lock is held meanwhile).
_BLOCKING_CONVERT = textwrap.dedent(
    """
    import signal, sys, time
    import numpy as np
    from lerobot_limo.cli import convert as cli
    from lerobot_limo.pipeline import convert as pipeline

    def blocking_labeller(cfg):
        def label_frame(elevation):
            print("LABELLING", flush=True)
            time.sleep(120)
            n = len(elevation)
            return np.zeros((n, 1, 3), np.float32), np.zeros((n, 1, 50, 3), np.float32)
        return label_frame

    signal.signal(signal.SIGINT, signal.default_int_handler)
    pipeline.make_labeller = blocking_labeller
    sys.exit(cli.main(sys.argv[1:]))
    """
)


@pytest.fixture(scope="module")
def source(tmp_path_factory):
    base = tmp_path_factory.mktemp("lock_source")
    return write_bag(base / "bags", "ros1"), write_yaml(base / "topics.yaml", mapping())


def _start_blocking(tmp_path, args):
    env = {**os.environ, "PYTHONPATH": str(REPO_ROOT), "HF_HUB_OFFLINE": "1"}
    proc = subprocess.Popen(
        [sys.executable, "-c", _BLOCKING_CONVERT, *args],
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
    finally:
        if first.poll() is None:
            first.kill()
    assert not lock_path(root).exists() and not partial.exists()  # released on any exit
    assert (root / "meta/info.json").read_text() == info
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

"""The command's signal handling in a scaled-out conversion, in the command and in a worker forked inside it."""

from __future__ import annotations

import os
import signal
import time

import pytest

from lerobot_limo.scaleout.interrupts import ScaleoutInterrupted, command_signals, process_alive


def test_a_signal_in_the_command_ends_the_block_naming_the_work_folder(tmp_path):
    resume = "rerun the same command to resume"
    # Not SIG_DFL: a suite started in the background (`make test &`) inherits SIGINT ignored.
    before = {signum: signal.getsignal(signum) for signum in (signal.SIGINT, signal.SIGTERM)}
    with pytest.raises(ScaleoutInterrupted, match=resume) as caught, command_signals(tmp_path):
        os.kill(os.getpid(), signal.SIGINT)
        time.sleep(5)
    assert caught.value.signum == signal.SIGINT and str(tmp_path) in str(caught.value)
    assert {signum: signal.getsignal(signum) for signum in before} == before  # the previous handlers are back


@pytest.mark.skipif(not hasattr(os, "fork"), reason="needs fork, as datatrove's local pool")
def test_a_worker_forked_inside_the_block_ignores_ctrl_c_and_ends_on_sigterm(tmp_path):
    # Before its first task a pool worker still has the command's handler: raising there once hung a Ctrl-C'd
    # run (the worker unwound the pool's loop, the command's clean-up waited on it).
    survived = tmp_path / "survived_ctrl_c"
    with command_signals(tmp_path):
        pid = os.fork()
        if pid == 0:
            try:
                os.kill(os.getpid(), signal.SIGINT)  # Ctrl-C reaches the whole process group
                time.sleep(0.2)
                survived.touch()
                os.kill(os.getpid(), signal.SIGTERM)  # the pool's terminate
                time.sleep(5)
            finally:
                os._exit(3)  # never back into pytest
        _, status = os.waitpid(pid, 0)
    assert survived.exists()
    assert os.WIFSIGNALED(status) and os.WTERMSIG(status) == signal.SIGTERM


# A worker that misses the pool's SIGTERM (it ignores it here) would keep datatrove's clean-up waiting forever:
# the command kills what is left of its run once the grace period after its signal has passed, unless the
# interrupted block is over by then. Run in a process of its own: the killer takes every process below the
# command, and below pytest are other tests'.
STRAGGLER = """
import os, signal, sys, time
from lerobot_limo.scaleout import interrupts
grace = interrupts.WORKERS_GRACE_S = float(sys.argv[1])
with interrupts.command_signals("work"):
    stubborn = os.fork()
    if stubborn == 0:
        signal.signal(signal.SIGTERM, signal.SIG_IGN)
        signal.signal(signal.SIGINT, signal.SIG_IGN)
        grandchild = os.fork()  # as a pool worker below the forkserver
        if grandchild:
            with open("grandchild.pid", "w") as f:
                f.write(str(grandchild))
        time.sleep(60)
        os._exit(0)
try:
    with interrupts.command_signals("work"):
        try:
            time.sleep(0.5)
            started = time.monotonic()
            os.kill(os.getpid(), signal.SIGTERM)
            time.sleep(10)
        finally:  # as datatrove's pool clean-up: it waits for its workers, without a timeout
            _, status = os.waitpid(stubborn, 0)
            waited = time.monotonic() - started
except interrupts.ScaleoutInterrupted:
    pass
# A clean-up that ends in time: a process of the caller's outlives the grace period.
bystander = os.fork()
if bystander == 0:
    time.sleep(60)
    os._exit(0)
try:
    with interrupts.command_signals("work"):
        os.kill(os.getpid(), signal.SIGTERM)
        time.sleep(10)
except interrupts.ScaleoutInterrupted:
    pass
time.sleep(grace + 1)
spared = os.waitpid(bystander, os.WNOHANG) == (0, 0)
os.kill(bystander, signal.SIGKILL)
os.waitpid(bystander, 0)
print(os.WTERMSIG(status) if os.WIFSIGNALED(status) else -1, spared, round(waited, 1))
"""


@pytest.mark.skipif(not os.path.isdir("/proc") or not hasattr(os, "fork"), reason="needs /proc and fork")
def test_processes_left_after_the_grace_period_are_killed(tmp_path):
    import subprocess
    import sys
    from pathlib import Path

    repo = Path(__file__).resolve().parents[1]
    env = {**os.environ, "PYTHONPATH": str(repo)}
    done = subprocess.run(
        [sys.executable, "-c", STRAGGLER, "1.0"], capture_output=True, text=True, env=env, cwd=tmp_path,
        timeout=120,
    )  # fmt: skip
    assert done.returncode == 0, done.stderr[-2000:]
    killed_by, spared, waited = done.stdout.split()
    assert int(killed_by) == signal.SIGKILL and spared == "True"
    assert 1.0 <= float(waited) < 8, waited
    assert done.stderr.count("had not ended 1 s after the signal; killing them") == 1  # not the bystander
    grandchild = int((tmp_path / "grandchild.pid").read_text())
    deadline = time.monotonic() + 10
    while time.monotonic() < deadline and process_alive(grandchild):
        time.sleep(0.1)
    assert not process_alive(grandchild), "the stubborn worker's own child outlived the run"

"""The command's signal handling in a scaled-out conversion, in the command and in a worker forked inside it."""

from __future__ import annotations

import os
import signal
import time

import pytest

from lerobot_limo.scaleout.interrupts import ScaleoutInterrupted, command_signals


def test_a_signal_in_the_command_ends_the_block_naming_the_work_folder(tmp_path):
    resume = "rerun the same command to resume"
    with pytest.raises(ScaleoutInterrupted, match=resume) as caught, command_signals(tmp_path):
        os.kill(os.getpid(), signal.SIGINT)
        time.sleep(5)
    assert caught.value.signum == signal.SIGINT and str(tmp_path) in str(caught.value)
    assert signal.getsignal(signal.SIGINT) is not signal.SIG_IGN  # the previous handlers are back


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

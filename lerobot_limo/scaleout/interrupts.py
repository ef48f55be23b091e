"""Signals during a scaled-out conversion: the whole run ends, workers included, within seconds.

The command's process (`command_signals`): SIGINT, SIGTERM and SIGHUP raise `ScaleoutInterrupted` (a
``ConversionInterrupted``, so limo-convert prints the one-process converter's line and exits 128 + signal)
wherever the run is; further signals are ignored while it cleans up. Unwinding out of datatrove's pool
terminates the workers (SIGTERM) and waits for them; the merge's staging folder is removed by its own
clean-up. Finished shards stay in the work folder (a rerun resumes from them); nothing unfinished carries a
completion marker, so a rerun never trusts a half-written shard.

A worker process (`worker_signals`, and before its first task the command's handler, which tells it apart by
its process id): SIGINT is ignored (a Ctrl-C reaches the whole process group; the
command ends the workers itself), SIGTERM and SIGHUP unwind the current mission (its writer removes its
partial folder) and end the worker quietly. On Linux a worker also gets SIGTERM when the process that
forked it dies (``PR_SET_PDEATHSIG``), so a killed command (even SIGKILL) leaves no orphaned worker.
"""

from __future__ import annotations

import contextlib
import logging
import os
import signal
import threading

from converters.to_lerobot import TERMINATION_SIGNALS, ConversionInterrupted

logger = logging.getLogger("limo-convert")

_ENDING_SIGNALS = (signal.SIGINT, *TERMINATION_SIGNALS)
_PR_SET_PDEATHSIG = 1


class ScaleoutInterrupted(ConversionInterrupted):
    """A signal ended a scaled-out conversion; nothing was written at the target."""

    def __init__(self, signum: int, work_dir=None):
        super().__init__(signum)
        if work_dir is not None:
            self.args = (
                f"{self.args[0]} (finished shards are kept in {work_dir}: rerun the same command to resume)",
            )


def _ignore_ending_signals() -> None:
    for signum in _ENDING_SIGNALS:
        signal.signal(signum, signal.SIG_IGN)


@contextlib.contextmanager
def command_signals(work_dir):
    """Turn SIGINT/SIGTERM/SIGHUP in the command's process into `ScaleoutInterrupted` for the block."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    command_pid = os.getpid()

    def on_signal(signum, _frame):
        if os.getpid() != command_pid:
            # A pool worker forked inside the block inherits this handler until its first task installs
            # `worker_signals`. Raising here would unwind datatrove's pool loop, maybe while it holds a queue
            # lock, and the command's clean-up would then wait on it forever: act as a worker would.
            if signum != signal.SIGINT:  # SIGTERM/SIGHUP from the pool or the command: end at once
                signal.signal(signum, signal.SIG_DFL)
                os.kill(os.getpid(), signum)
            return
        _ignore_ending_signals()  # the clean-up (terminating workers, removing staging) must not be cut short
        raise ScaleoutInterrupted(signum, work_dir)

    previous = {signum: signal.signal(signum, on_signal) for signum in _ENDING_SIGNALS}
    try:
        yield
    except ScaleoutInterrupted:
        raise
    except ConversionInterrupted as err:  # raised by a writer running in this process (one worker)
        raise ScaleoutInterrupted(err.signum, work_dir) from None
    except KeyboardInterrupt:
        raise ScaleoutInterrupted(signal.SIGINT, work_dir) from None
    finally:
        for signum, handler in previous.items():
            signal.signal(signum, handler)


def in_pool_worker() -> bool:
    """True in a worker process of datatrove's local pool (not in the command, not in a slurm job)."""
    try:
        import multiprocess
    except ImportError:  # datatrove brings it; without it there is no pool
        return False
    return multiprocess.parent_process() is not None


def _die_with_parent() -> None:
    try:
        import ctypes

        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(_PR_SET_PDEATHSIG, signal.SIGTERM, 0, 0, 0)
    except (OSError, AttributeError):  # not Linux: the command still terminates its pool on a signal
        return
    if os.getppid() == 1:  # the parent died before prctl took effect
        os.kill(os.getpid(), signal.SIGTERM)


def _silence_stderr() -> None:
    """An ending worker's clean-up makes the video encoder complain on stderr (SVT-AV1: "deinit called
    without sending EOS!"); the command prints the one line that matters."""
    with contextlib.suppress(OSError):
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, 2)
        os.close(devnull)


@contextlib.contextmanager
def worker_signals():
    """In a pool worker: ignore SIGINT, end quietly on SIGTERM/SIGHUP after the mission's clean-up."""
    if not in_pool_worker() or threading.current_thread() is not threading.main_thread():
        yield
        return

    def on_signal(signum, _frame):
        _ignore_ending_signals()
        _silence_stderr()
        raise ConversionInterrupted(signum)

    signal.signal(signal.SIGINT, signal.SIG_IGN)  # for the worker's life: the command ends it
    previous = {signum: signal.signal(signum, on_signal) for signum in TERMINATION_SIGNALS}
    _die_with_parent()
    try:
        yield
    except ConversionInterrupted as err:
        # The mission's writer has removed its partial folder while this unwound; the command reports the
        # interruption, so the worker ends without a traceback of its own (and without exit handlers,
        # which could wait on the pool's queues).
        logger.info("worker %d: interrupted by %s", os.getpid(), signal.Signals(err.signum).name)
        os._exit(128 + err.signum)
    finally:
        # An idle worker is ended by the pool (SIGTERM) when the stage is over: the default action, at once.
        for signum, handler in previous.items():
            signal.signal(signum, handler)

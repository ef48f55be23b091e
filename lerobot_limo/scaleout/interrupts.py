"""Signals during a scaled-out conversion: the whole run ends, workers included, within seconds.

The command's process (`command_signals`): SIGINT, SIGTERM and SIGHUP raise `ScaleoutInterrupted` (a
``ConversionInterrupted``, so limo-convert prints the one-process converter's line and exits 128 + signal)
wherever the run is; further signals are ignored while it cleans up. Unwinding out of datatrove's pool
terminates the workers (SIGTERM) and waits for them; the merge's staging folder is removed by its own
clean-up. Datatrove waits for its workers without a timeout, so whatever of the run is still alive
`WORKERS_GRACE_S` after the signal is killed (SIGKILL, with one warning line): the command always ends.
Finished shards stay in the work folder (a rerun resumes from them); nothing unfinished carries a completion
marker, so a rerun never trusts a half-written shard.

A worker process (`worker_signals`, and before its first task the command's handler, which tells it apart by
its process id): SIGINT is ignored (a Ctrl-C reaches the whole process group; the
command ends the workers itself), SIGTERM and SIGHUP unwind the current mission (its writer removes its
partial folder) and end the worker quietly, even when the signal's exception is lost on the way (Python may
run the handler inside a finaliser, which only prints it; the writer then raises it again at its next frame,
and the worker ends when its task does). On Linux a worker also gets SIGTERM when the process that
forked it dies (``PR_SET_PDEATHSIG``), so a killed command (even SIGKILL) leaves no orphaned worker.
"""

from __future__ import annotations

import contextlib
import logging
import os
import signal
import threading
from pathlib import Path

from converters.to_lerobot import TERMINATION_SIGNALS, ConversionInterrupted

logger = logging.getLogger("limo-convert")

_ENDING_SIGNALS = (signal.SIGINT, *TERMINATION_SIGNALS)
_PR_SET_PDEATHSIG = 1
WORKERS_GRACE_S = 15.0
"""After a signal, how long the command waits for the processes of its run before it kills them (SIGKILL). A
worker ends within a second of the pool's SIGTERM (its writer removes its partial folder); one that does not
would keep the pool's clean-up waiting forever (datatrove joins its workers without a timeout)."""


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
    finished = threading.Event()  # the block is over: nothing left to kill (the caller may go on living)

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
        _kill_stragglers_later(command_pid, WORKERS_GRACE_S, finished)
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
        finished.set()
        for signum, handler in previous.items():
            signal.signal(signum, handler)


def descendants(pid: int) -> list[int]:
    """The processes below ``pid`` (children, their children, ...), from /proc; [] where there is no /proc."""
    children: dict[int, list[int]] = {}
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:  # the command name (field 2) may hold spaces and parentheses: the parent pid follows the last ")"
            parent = int(stat.read_text().rsplit(")", 1)[1].split()[1])
        except (OSError, IndexError, ValueError):  # a process that ended meanwhile
            continue
        children.setdefault(parent, []).append(int(stat.parent.name))
    found, todo = [], [pid]
    while todo:
        for child in children.get(todo.pop(), []):
            found.append(child)
            todo.append(child)
    return found


def _kill_stragglers_later(command_pid: int, grace_s: float, finished: threading.Event) -> None:
    """In ``grace_s``, SIGKILL whatever still runs below the command, unless the interrupted block is over by
    then (``finished``: its clean-up returned; a library caller that goes on keeps its other processes). Once
    its workers are gone, datatrove's clean-up returns."""

    def kill_stragglers():
        if finished.wait(grace_s):
            return
        # Not the resource tracker: it never holds the clean-up up, and it unlinks the run's semaphores at exit.
        left = [
            pid for pid in descendants(command_pid) if process_alive(pid) and not _is_resource_tracker(pid)
        ]
        if not left:
            return
        logger.warning(
            "processes %s of the run had not ended %.0f s after the signal; killing them (their unfinished shards "
            "carry no completion marker, so a rerun redoes them)", left, grace_s,
        )  # fmt: skip
        for pid in left:
            with contextlib.suppress(ProcessLookupError, PermissionError):
                os.kill(pid, signal.SIGKILL)

    threading.Thread(target=kill_stragglers, name="limo-kill-stragglers", daemon=True).start()


def _is_resource_tracker(pid: int) -> bool:
    try:
        return b"resource_tracker" in Path(f"/proc/{pid}/cmdline").read_bytes()
    except OSError:
        return False


def process_alive(pid: int) -> bool:
    """True while ``pid`` runs (a zombie, ended but not yet reaped, is not alive); needs /proc."""
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] != "Z"
    except (OSError, IndexError):
        return False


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

    signalled: list[int] = []

    def on_signal(signum, _frame):
        _ignore_ending_signals()
        _silence_stderr()
        signalled.append(signum)  # in case the exception is lost where it is raised (a finaliser)
        raise ConversionInterrupted(signum)

    signal.signal(signal.SIGINT, signal.SIG_IGN)  # for the worker's life: the command ends it
    previous = {signum: signal.signal(signum, on_signal) for signum in TERMINATION_SIGNALS}
    _die_with_parent()
    try:
        yield
    except ConversionInterrupted as err:  # raised here or by the mission's writer (its own handler)
        signalled.append(err.signum)
    finally:
        # Interrupted, whether the exception got here or the task ended some other way after the signal: the
        # mission's writer has removed its partial folder while this unwound and the command reports the
        # interruption, so the worker ends without a traceback of its own (and without exit handlers,
        # which could wait on the pool's queues).
        if signalled:
            logger.info("worker %d: interrupted by %s", os.getpid(), signal.Signals(signalled[0]).name)
            os._exit(128 + signalled[0])
        # An idle worker is ended by the pool (SIGTERM) when the stage is over: the default action, at once.
        for signum, handler in previous.items():
            signal.signal(signum, handler)

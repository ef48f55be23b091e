"""The video decoding backend every LeRobotDataset of this package reads with.

LeRobot picks torchcodec when it can import it and otherwise falls back to PyAV
(``lerobot.utils.import_utils.get_safe_default_video_backend``). torchcodec loads FFmpeg's shared libraries
(libavutil, libavcodec, ...) from the system; where they are not installed, LeRobot's probe logs
torchcodec's whole loading traceback (one per FFmpeg version it tried) before falling back, on every
dataset it opens, although nothing is wrong: PyAV ships its own FFmpeg and decodes the same videos
(docs/DESIGN.md section 7).

`video_backend` makes the same choice without that noise: with no FFmpeg shared library on the system,
torchcodec cannot load, so PyAV is chosen without trying. When the libraries are there, LeRobot's own
probe runs, and a torchcodec that still fails to load (a version mismatch, a broken install) is a real
problem whose error it shows.
"""

from __future__ import annotations

import ctypes.util
import functools
import importlib.util
import logging

logger = logging.getLogger(__name__)

PYAV = "pyav"
TORCHCODEC = "torchcodec"

#: FFmpeg's shared libraries torchcodec links against (any FFmpeg 4 to 8)
FFMPEG_LIBRARIES = ("avutil", "avcodec", "avformat")


def ffmpeg_shared_libraries_found() -> bool:
    """True when the dynamic loader finds every one of FFmpeg's shared libraries torchcodec needs."""
    return all(ctypes.util.find_library(name) is not None for name in FFMPEG_LIBRARIES)


@functools.cache
def video_backend() -> str:
    """ "torchcodec" where it loads, else "pyav"; decided once per process (see the module docstring)."""
    if importlib.util.find_spec(TORCHCODEC) is None:
        return PYAV
    if not ffmpeg_shared_libraries_found():
        logger.debug("FFmpeg's shared libraries are not installed: decoding video with PyAV, not torchcodec")
        return PYAV
    from lerobot.utils.import_utils import get_safe_default_video_backend

    return get_safe_default_video_backend()


#: What LeRobot's probe (`get_safe_default_video_backend`) says when torchcodec cannot load.
_LEROBOT_PROBE_LOGGER = "lerobot.utils.import_utils"
_LEROBOT_PROBE_MESSAGE = "'torchcodec' is installed but cannot be loaded"


class _ExpectedTorchcodecFailure(logging.Filter):
    """Shortens LeRobot's torchcodec fallback warning to one line, once, where it is expected.

    LeRobot runs its probe whenever a ``DatasetConfig`` is built with its default backend (lerobot-train
    builds several while parsing, even with ``--dataset.video_backend=pyav``), and each failure logs
    torchcodec's loading traceback for every FFmpeg version it tried. Installed only where FFmpeg's shared
    libraries are absent, so the failure says nothing new; any other warning passes untouched.
    """

    def __init__(self):
        super().__init__()
        self.said = False

    def filter(self, record: logging.LogRecord) -> bool:
        if _LEROBOT_PROBE_MESSAGE not in str(record.msg):
            return True
        if self.said:
            return False
        self.said = True
        record.msg = (
            "torchcodec needs FFmpeg's shared libraries, which are not installed here: decoding video with "
            "PyAV (lerobot_limo/video_backend.py)"
        )
        record.args = ()
        record.levelno, record.levelname = logging.INFO, "INFO"
        return True


def expect_torchcodec_failure() -> bool:
    """Where torchcodec cannot load for want of FFmpeg, keep LeRobot's probe from printing its traceback.

    Adds `_ExpectedTorchcodecFailure` to LeRobot's ``lerobot.utils.import_utils`` logger (once); it
    changes that logger's torchcodec fallback warning only. Called by the plugin's registration module
    (`lerobot_policy_limo`), i.e. in LeRobot's commands; the library itself never calls it. Returns whether
    the filter is in place.
    """
    if importlib.util.find_spec(TORCHCODEC) is None or ffmpeg_shared_libraries_found():
        return False
    probe_logger = logging.getLogger(_LEROBOT_PROBE_LOGGER)
    if not any(isinstance(f, _ExpectedTorchcodecFailure) for f in probe_logger.filters):
        probe_logger.addFilter(_ExpectedTorchcodecFailure())
    return True

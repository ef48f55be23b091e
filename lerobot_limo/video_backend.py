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

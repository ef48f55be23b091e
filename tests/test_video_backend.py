"""lerobot_limo/video_backend.py: the decoding backend is chosen without torchcodec's traceback where
FFmpeg's shared libraries are missing, and LeRobot's own probe (with its errors) runs where they exist."""

from __future__ import annotations

import ctypes.util
import logging
import subprocess
import sys

import numpy as np
import pytest

from lerobot_limo import dataset_schema as schema
from lerobot_limo import video_backend as vb


@pytest.fixture(autouse=True)
def _fresh_choice():
    vb.video_backend.cache_clear()
    yield
    vb.video_backend.cache_clear()


def test_pyav_without_ffmpeg_libraries_and_without_probing(monkeypatch, caplog):
    import lerobot.utils.import_utils as lerobot_imports

    monkeypatch.setattr(ctypes.util, "find_library", lambda name: None)

    def probe():
        raise AssertionError("LeRobot's torchcodec probe ran")

    monkeypatch.setattr(lerobot_imports, "get_safe_default_video_backend", probe)
    with caplog.at_level(logging.DEBUG):
        assert vb.video_backend() == vb.PYAV
    assert not [r for r in caplog.records if r.levelno >= logging.WARNING]


def test_lerobots_probe_decides_where_ffmpeg_is_installed(monkeypatch):
    import lerobot.utils.import_utils as lerobot_imports

    found = []
    monkeypatch.setattr(ctypes.util, "find_library", lambda name: found.append(name) or f"lib{name}.so")
    monkeypatch.setattr(lerobot_imports, "get_safe_default_video_backend", lambda: "torchcodec-from-lerobot")
    assert vb.video_backend() == "torchcodec-from-lerobot"
    assert set(found) == set(vb.FFMPEG_LIBRARIES)


def test_reading_a_dataset_prints_no_traceback(tmp_path):
    """A fresh process opening a LiMo dataset and decoding a frame says nothing about torchcodec, whether
    or not this machine has FFmpeg's shared libraries."""
    from converters.lerobot_writing import LimoLeRobotDataset

    hw = (32, 48)  # SVT-AV1 crashes (SIGFPE) on smaller frames
    ds = LimoLeRobotDataset.create(
        repo_id="test/video",
        fps=10,
        features=schema.limo_features(1, hw, ("front",), with_elevation=False),
        root=tmp_path / "ds",
        use_videos=True,
        streaming_encoding=True,
        video_backend="pyav",
    )
    rng = np.random.default_rng(0)
    for _ in range(4):
        ds.add_frame(
            {
                schema.STATE_KEY: np.zeros(3, np.float32),
                **schema.empty_goal_slots(1),
                schema.image_key("front"): rng.integers(0, 255, (*hw, 3), dtype=np.uint8),
                "task": schema.DEFAULT_TASK,
            }
        )
    ds.save_episode()
    ds.finalize()
    script = (
        "import logging; logging.basicConfig(level=logging.INFO)\n"
        "from lerobot.datasets.lerobot_dataset import LeRobotDataset\n"
        "from lerobot_limo.video_backend import video_backend\n"
        f"ds = LeRobotDataset('test/video', root={str(tmp_path / 'ds')!r}, video_backend=video_backend())\n"
        "print('frame', tuple(ds[3]['observation.images.front'].shape))\n"
    )
    result = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stderr[-2000:]
    assert "frame (3, 32, 48)" in result.stdout
    assert "Traceback" not in result.stderr and "libtorchcodec" not in result.stderr, result.stderr[-2000:]


@pytest.mark.skipif(
    vb.importlib.util.find_spec(vb.TORCHCODEC) is None or vb.ffmpeg_shared_libraries_found(),
    reason="needs torchcodec installed and FFmpeg's shared libraries absent (the case LeRobot's probe fails)",
)
def test_lerobots_probe_under_the_plugin_says_one_line_instead_of_tracebacks():
    """LeRobot's commands import the plugin first; their DatasetConfig defaults then probe quietly."""
    script = (
        "import logging; logging.basicConfig(level=logging.INFO)\n"
        "import lerobot_policy_limo\n"
        "from lerobot.configs.default import DatasetConfig\n"
        "print('backends', DatasetConfig(repo_id='a').video_backend, DatasetConfig(repo_id='b').video_backend)\n"
        "logging.getLogger('lerobot.utils.import_utils').warning('another warning')\n"
    )
    result = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stderr[-2000:]
    assert "backends pyav pyav" in result.stdout
    assert "Traceback" not in result.stderr and "libtorchcodec" not in result.stderr, result.stderr[-2000:]
    assert result.stderr.count("decoding video with PyAV") == 1
    assert "another warning" in result.stderr  # other warnings of that logger pass untouched

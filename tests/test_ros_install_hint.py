"""Without Debian's ROS 1 packages, limo-ros and limo-sim-ros say in one line what to install."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
# ROS hidden: the system's ROS folder is replaced by one that does not exist (the venv has no ROS of its own).
HIDE_ROS = (
    "import sys, lerobot_limo.ros.rospy_env as r; r.DEBIAN_DIST_PACKAGES = '/nonexistent'; "
    "sys.path = [p for p in sys.path if p != '/usr/lib/python3/dist-packages']; "
    "from lerobot_limo.cli import {module} as cli; sys.exit(cli.main({args}))"
)


@pytest.mark.parametrize(
    ("module", "args"),
    [("ros", ["--policy.type=limo_straight_line"]), ("sim_ros", ["--env.difficulty=open"])],
)
def test_missing_ros_is_one_line_naming_the_install_command(module, args):
    code = HIDE_ROS.format(module=module, args=args)
    env = {**os.environ, "PYTHONPATH": str(REPO), "HF_HUB_OFFLINE": "1"}
    result = subprocess.run(
        [sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=300
    )
    assert result.returncode == 1
    lines = [line for line in result.stderr.splitlines() if "error" in line]
    assert len(lines) == 1, result.stderr
    assert lines[0].startswith(f"limo-{module.replace('_', '-')}: error: ROS 1 is not installed")
    assert "apt-get install -y ros-core python3-rospy python3-rosbag" in lines[0]

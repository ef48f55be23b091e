"""Without Debian's ROS 1 packages, limo-ros and limo-sim-ros say in one line what to install."""

from __future__ import annotations

import sys

import pytest

import lerobot_limo.ros.rospy_env as rospy_env
from lerobot_limo.cli import ros, sim_ros

# The message packages import_rospy loads, rospy and what it brings (submodules are hidden by prefix below).
HIDDEN = (*rospy_env.ROS_MODULES, "rosgraph", "roslib")


@pytest.fixture
def no_ros(monkeypatch):
    """ROS hidden in this process: the system's ROS folder does not exist and a `None` in sys.modules makes
    every import of a ROS module fail, as on a machine without the packages (restored after the test)."""
    monkeypatch.setattr(rospy_env, "DEBIAN_DIST_PACKAGES", "/nonexistent")
    monkeypatch.setattr(sys, "path", [p for p in sys.path if p != "/usr/lib/python3/dist-packages"])
    for name in [*HIDDEN, *(m for m in sys.modules if m.split(".")[0] in HIDDEN)]:
        monkeypatch.setitem(sys.modules, name, None)


@pytest.mark.parametrize(
    ("command", "args"),
    [(ros, ["--policy.type=limo_straight_line"]), (sim_ros, ["--env.difficulty=open"])],
)
def test_missing_ros_is_one_line_naming_the_install_command(no_ros, command, args, capsys):
    assert command.main(args) == 1
    lines = [line for line in capsys.readouterr().err.splitlines() if "error" in line]
    assert len(lines) == 1, lines
    name = command.__name__.rsplit(".", 1)[1].replace("_", "-")
    assert lines[0].startswith(f"limo-{name}: error: ROS 1 is not installed")
    assert "apt-get install -y ros-core python3-rospy python3-rosbag" in lines[0]

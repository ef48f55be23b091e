"""limo-ros and limo-sim-ros refuse bad flags with one clear line before touching ROS."""

from __future__ import annotations

import pytest

from lerobot_limo.cli import ros, sim_ros


@pytest.mark.parametrize(
    ("args", "expected"),
    [
        ([], "give the planner: --policy.path=<checkpoint> or --policy.type=limo_straight_line"),
        (["--policy.type=limo_straight_line", "--rate_hz=0"], "--rate_hz must be > 0, got 0"),
        (["--policy.type=limo_straight_line", "--stale_s=-1"], "--stale_s must be > 0"),
        (
            ["--policy.path=/nonexistent/checkpoint"],
            "--policy.path=/nonexistent/checkpoint is not a readable policy",
        ),
        (["--policy.type=limo_straight_line", "--follower.max_vx=0"], "follower max_vx must be > 0"),
    ],
)
def test_limo_ros_bad_flags(args, expected, capsys):
    assert ros.main(args) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("limo-ros: error:") and expected in err[0], err


@pytest.mark.parametrize(
    ("args", "expected"),
    [
        (["--env.cameras=[left]"], "--env.cameras=['left']: expected front"),
        (["--camera_hz=0"], "--camera_hz must be > 0"),
        (["--env.difficulty=lunar"], "--env.difficulty='lunar': expected one of"),
    ],
)
def test_limo_sim_ros_bad_flags(args, expected, capsys):
    assert sim_ros.main(args) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("limo-sim-ros: error:") and expected in err[0], err

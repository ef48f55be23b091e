"""The lookahead path follower: tracking accuracy, limits, integration."""

import math

import numpy as np
import pytest

from lerobot_limo import se2
from lerobot_limo.control import FollowerConfig, PathFollower, integrate

DT = 1.0 / 30.0


def drive(path: np.ndarray, config: FollowerConfig, seconds: float, start=(0.0, 0.0, 0.0)):
    """Follow one path from ``start`` (in the path frame); poses and commands at every control step."""
    follower = PathFollower(config)
    follower.set_path(path)
    pose = np.asarray(start, dtype=float)
    poses, twists = [pose], []
    for _ in range(int(round(seconds / DT))):
        twist = follower.command(pose, DT)
        pose = integrate(pose, twist, DT)
        poses.append(pose)
        twists.append(twist)
    return np.array(poses), np.array(twists)


def distance_to_polyline(points: np.ndarray, polyline: np.ndarray) -> np.ndarray:
    a, b = polyline[:-1], polyline[1:]
    ab = b - a
    t = np.clip(((points[:, None] - a) * ab).sum(-1) / np.maximum((ab**2).sum(-1), 1e-12), 0, 1)
    closest = a + t[..., None] * ab
    return np.linalg.norm(points[:, None] - closest, axis=-1).min(axis=1)


def straight_path(length=5.0, n=50):
    x = np.linspace(length / n, length, n)
    return np.stack([x, np.zeros(n), np.zeros(n)], axis=1)


def arc_path(radius=3.0, speed=0.6, n=50, dt=0.1):
    """A left turn of constant curvature driven at ``speed``, waypoints ``dt`` apart."""
    theta = speed * dt * np.arange(1, n + 1) / radius
    return np.stack([radius * np.sin(theta), radius * (1 - np.cos(theta)), theta], axis=1)


def test_tracks_a_straight_path_within_5_cm_and_stops_at_its_end():
    path = straight_path()
    poses, _ = drive(path, FollowerConfig(), seconds=9.0, start=(0.0, 0.15, 0.1))
    # After converging from the 15 cm offset (first metre), it stays within 5 cm of the line.
    settled = poses[poses[:, 0] > 1.0]
    assert np.abs(settled[:, 1]).max() < 0.05
    assert np.linalg.norm(poses[-1, :2] - path[-1, :2]) < 0.15


def test_tracks_a_curved_path_within_10_cm():
    path = arc_path()
    poses, _ = drive(path, FollowerConfig(), seconds=7.0)
    polyline = np.vstack([[0.0, 0.0], path[:, :2]])
    assert distance_to_polyline(poses[:, :2], polyline).max() < 0.10
    assert np.linalg.norm(poses[-1, :2] - path[-1, :2]) < 0.2
    assert abs(se2.wrap_angle(poses[-1, 2] - path[-1, 2])) < 0.25


def test_respects_velocity_and_acceleration_limits():
    config = FollowerConfig(max_vx=0.5, max_vy=0.1, max_wz=0.4, max_accel=1.0, max_yaw_accel=2.0)
    # A path that asks for far more: 2 m/s, a sharp turn and then behind the robot.
    path = np.array(
        [[0.2 * (k + 1), 0.0, 0.0] for k in range(10)] + [[2.0, -0.3 * k, 0.0] for k in range(1, 11)]
    )
    path = np.vstack([path, [[-1.0, -3.0, 0.0]]])
    _, twists = drive(path, config, seconds=10.0)
    assert twists[:, 0].max() <= 0.5 + 1e-9 and twists[:, 0].min() >= config.min_vx - 1e-9
    assert np.abs(twists[:, 1]).max() <= 0.1 + 1e-9
    assert np.abs(twists[:, 2]).max() <= 0.4 + 1e-9
    accel = np.abs(np.diff(np.vstack([np.zeros(3), twists]), axis=0)) / DT
    assert accel[:, :2].max() <= 1.0 + 1e-6 and accel[:, 2].max() <= 2.0 + 1e-6
    assert twists[:, 0].max() > 0.45 and np.abs(twists[:, 2]).max() > 0.35  # the limits are reached


def test_follows_the_path_timing_and_turns_in_place_for_a_goal_behind():
    slow = straight_path(length=2.5)  # 0.5 m/s timing
    _, twists = drive(slow, FollowerConfig(), seconds=2.0)
    assert 0.4 < twists[15:45, 0].mean() < 0.6
    behind = np.array([[-0.1 * k, 0.0, math.pi] for k in range(1, 31)])
    poses, twists = drive(behind, FollowerConfig(min_vx=0.0), seconds=2.0)
    assert np.abs(twists[:20, 0]).max() < 0.05  # turns first ...
    assert abs(poses[-1, 2]) > 1.0


def test_a_robot_at_or_past_the_path_end_stays_stopped():
    # Once the progress reaches the path's end, later commands still find the last segment (a closed-loop
    # episode keeps calling the follower after the robot arrives).
    follower = PathFollower(FollowerConfig())
    follower.set_path(straight_path(length=5.0))
    past_end = np.array([6.0, 0.0, 0.0])
    for _ in range(3):
        twist = follower.command(past_end, DT)
    assert follower.remaining == 0.0
    np.testing.assert_allclose(twist, 0.0, atol=1e-12)


def test_integrate_is_the_se2_exponential():
    pose = np.array([1.0, 2.0, 0.3])
    # A quarter circle of radius 1 in one call equals many small steps.
    big = integrate(pose, np.array([1.0, 0.0, 1.0]), math.pi / 2)
    small = pose
    for _ in range(1000):
        small = integrate(small, np.array([1.0, 0.0, 1.0]), math.pi / 2000)
    np.testing.assert_allclose(big, small, atol=1e-9)
    np.testing.assert_allclose(
        integrate(pose, np.array([0.0, 1.0, 0.0]), 2.0)[:2], [1 - 2 * math.sin(0.3), 2 + 2 * math.cos(0.3)]
    )


def test_bad_paths_and_configs_are_refused():
    follower = PathFollower()
    with pytest.raises(ValueError, match="waypoints"):
        follower.set_path(np.zeros((50,)))
    with pytest.raises(ValueError, match="non-finite"):
        follower.set_path(np.full((5, 3), np.nan))
    with pytest.raises(ValueError, match="max_vx"):
        FollowerConfig(max_vx=0.0)
    follower.reset()
    np.testing.assert_array_equal(follower.command(np.zeros(3), DT), np.zeros(3))

"""Teleop samples (docs/DESIGN.md section 3): paper and released variants on a known trajectory."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from converters.mission import PoseTrack
from converters.teleop import TeleopConfig, goal_time_offsets, teleop_samples
from lerobot_limo import metrics


def _track(speed=1.0, hz=20.0, duration=30.0, stop=None):
    t = np.arange(0.0, duration, 1.0 / hz)
    x = speed * t
    if stop is not None:  # stand still from stop[0] to stop[1]
        x = np.where(
            t < stop[0], x, np.where(t < stop[1], speed * stop[0], speed * (t - (stop[1] - stop[0])))
        )
    return PoseTrack(t, np.stack([x, 0 * t, 0 * t], -1), "odom")


def test_goal_time_draws_are_per_frame_and_reproducible():
    cfg = TeleopConfig()
    a = goal_time_offsets("m", np.arange(200), cfg)
    b = goal_time_offsets("m", np.arange(100, 200), cfg)
    np.testing.assert_array_equal(a[100:], b)  # independent of which other frames are converted
    assert a.min() >= cfg.min_goal_time_s and 4.0 < np.median(a) < 6.0
    assert not np.array_equal(a, goal_time_offsets("other", np.arange(200), cfg))


def test_paper_variant_caps_the_path_at_5s_and_time_warps_short_goals():
    track = _track(speed=1.0)
    t0 = np.arange(1.0, 20.0, 0.5)
    ids = np.arange(len(t0))
    s = teleop_samples(track, t0, ids, "m", TeleopConfig(variant="paper"))
    dt = goal_time_offsets("m", ids, TeleopConfig())
    assert s.valid.all()
    np.testing.assert_allclose(s.goals[:, 0], dt, atol=1e-5)  # the recorded pose at t_g, robot frame
    np.testing.assert_allclose(s.paths[:, -1, 0], np.minimum(dt, 5.0), atol=1e-5)
    np.testing.assert_allclose(s.paths[:, 0], 0.0, atol=1e-6)
    # Equal time steps: waypoints equally spaced on a constant-speed track.
    steps = np.diff(s.paths[:, :, 0], axis=1)
    np.testing.assert_allclose(
        steps, np.broadcast_to(np.minimum(dt, 5.0)[:, None] / 49, steps.shape), atol=1e-5
    )


def test_released_variant_ends_at_the_goal_with_nearest_samples():
    track = _track(speed=1.0, hz=10.0)
    t0 = np.arange(1.03, 15.0, 0.5)
    s = teleop_samples(track, t0, np.arange(len(t0)), "m", TeleopConfig(variant="released"))
    assert s.valid.all()
    np.testing.assert_allclose(s.paths[:, -1], s.goals, atol=1e-6)
    # Nearest odometry samples: positions are multiples of the 0.1 m sample spacing (relative to t0's sample).
    np.testing.assert_allclose(np.round(s.paths[..., 0] * 10), s.paths[..., 0] * 10, atol=1e-4)


def test_stationary_and_end_of_trajectory_samples_are_empty():
    track = _track(speed=1.0, duration=30.0, stop=(5.0, 20.0))
    t0 = np.array([2.0, 10.0, 29.0])
    cfg = TeleopConfig()
    s = teleop_samples(track, t0, np.array([0, 1, 2]), "m", cfg)
    assert s.reasons[1] == "stationary (goal < 0.25 m away)"
    assert s.reasons[2] == "goal time past the end of the trajectory"
    assert s.valid.tolist() == [True, False, False]
    assert np.all(s.goals[~s.valid] == 0) and np.all(s.paths[~s.valid] == 0)


def test_labels_are_in_the_robot_frame():
    t = np.arange(0.0, 20.0, 0.05)
    world = np.stack([3 + 0 * t, 1 + t, np.full_like(t, np.pi / 2)], -1)  # driving along +y, facing +y
    s = teleop_samples(PoseTrack(t, world, "odom"), np.array([2.0]), np.array([0]), "m", TeleopConfig())
    assert s.goals[0, 0] > 0.5 and abs(s.goals[0, 1]) < 1e-5 and abs(s.goals[0, 2]) < 1e-6  # straight ahead
    length = metrics.path_length(torch.from_numpy(s.paths[:1]))[0]
    np.testing.assert_allclose(length, s.paths[0, -1, 0], atol=1e-5)


def test_config_validation():
    with pytest.raises(ValueError, match="teleop.variant must be one of"):
        TeleopConfig(variant="fancy")

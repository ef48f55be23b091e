import numpy as np
import pytest
import torch

from lerobot_limo import se2
from lerobot_limo.gridmap import GridMap, robot_centric_crop


def test_relative_inverts_compose_numpy_and_torch():
    rng = np.random.default_rng(0)
    a = rng.normal(size=(20, 3))
    b = rng.normal(size=(20, 3))
    np.testing.assert_allclose(
        se2.relative(a, se2.compose(a, b)), np.c_[b[:, :2], se2.wrap_angle(b[:, 2])], atol=1e-12
    )
    out_t = se2.compose(torch.tensor(a), torch.tensor(b)).numpy()
    np.testing.assert_allclose(out_t, se2.compose(a, b), atol=1e-12)
    np.testing.assert_allclose(se2.compose(a, se2.inverse(a)), np.zeros_like(a), atol=1e-12)


def test_relative_frame_convention():
    robot = np.array([1.0, 1.0, np.pi / 2])  # facing world +y
    left_of_robot = np.array([0.0, 1.0, 0.0])  # world -x of the robot is its left
    rel = se2.relative(robot, left_of_robot)
    np.testing.assert_allclose(rel[:2], [0.0, 1.0], atol=1e-12)


def test_interpolate_poses_short_way_round_and_bounds():
    t = np.array([0.0, 1.0])
    poses = np.array([[0.0, 0.0, np.pi - 0.1], [1.0, 2.0, -np.pi + 0.1]])
    mid = se2.interpolate_poses(t, poses, np.array([0.5]))[0]
    np.testing.assert_allclose(mid[:2], [0.5, 1.0])
    assert abs(abs(mid[2]) - np.pi) < 1e-9
    with pytest.raises(ValueError, match="outside the pose track"):
        se2.interpolate_poses(t, poses, np.array([1.5]))


def test_robot_centric_crop_orientation():
    # World map with a wall at world x in [1, 2); the robot at the origin faces world +y,
    # so the wall is on its right: robot y in (-2, -1].
    data = np.zeros((100, 100), np.float32)
    data[60:70, :] = 1.0
    crop = robot_centric_crop(GridMap(data, 0.1, (-5.0, -5.0)), np.array([0.0, 0.0, np.pi / 2]))
    wall_cells = np.argwhere(crop > 0.5)
    y = -4 + (wall_cells[:, 1] + 0.5) * 0.04
    assert y.min() > -2.05 and y.max() < -0.95


def test_sample_keeps_unknown_cells_unknown():
    data = np.ones((10, 10), np.float32)
    data[5, 5] = np.nan
    m = GridMap(data, 1.0, (0.0, 0.0))
    assert np.isnan(m.sample(np.array([5.5, 5.5])))
    assert m.sample(np.array([2.2, 2.7])) == pytest.approx(1.0)
    assert np.isnan(m.sample(np.array([-1.0, 2.0])))

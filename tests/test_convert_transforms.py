"""3-D TF chains, SE(2) projection, and the OpenCV robot-centric crop against the reference crop."""

from __future__ import annotations

import numpy as np
import pytest

from lerobot_limo import se2
from lerobot_limo.gridmap import GridMap, robot_centric_cell_centers, robot_centric_crop
from lerobot_limo.transforms import (
    TfTree,
    invert,
    matrix_from_pose,
    matrix_from_se2,
    se2_from_matrix,
)


def _quat_z(yaw):
    return np.array([0.0, 0.0, np.sin(yaw / 2), np.cos(yaw / 2)])


def test_tf_chain_static_and_dynamic():
    tree = TfTree()
    t_base_lidar = matrix_from_pose(np.array([0.38, 0.0, 0.2]), _quat_z(np.pi / 2))
    tree.add("base", "box_base", 0.0, matrix_from_pose(np.array([0.1, 0.0, 0.1]), _quat_z(0.0)), True)
    tree.add(
        "box_base",
        "hesai_lidar",
        0.0,
        invert(matrix_from_pose(np.array([0.1, 0.0, 0.1]), _quat_z(0.0))) @ t_base_lidar,
        True,
    )
    np.testing.assert_allclose(tree.static_transform("hesai_lidar", "base"), invert(t_base_lidar), atol=1e-12)
    assert tree.static_transform("base", "odom") is None
    for t in np.arange(0, 1.0, 0.1):
        tree.add("/odom", "base", t, matrix_from_se2(np.array([t, 0.0, 0.2 * t])), False)
    times, mats = tree.chain_track("odom", "hesai_lidar")
    assert len(times) == 10
    expected = se2_from_matrix(matrix_from_se2(np.stack([times, 0 * times, 0.2 * times], -1)) @ t_base_lidar)
    np.testing.assert_allclose(se2_from_matrix(mats), expected, atol=1e-9)
    with pytest.raises(KeyError, match="no TF chain from 'odom' to 'camera'"):
        tree.chain_track("odom", "camera")


def test_se2_of_tilted_transform_uses_heading():
    from scipy.spatial.transform import Rotation

    q = Rotation.from_euler("ZYX", [0.7, 0.2, -0.1]).as_quat()  # yaw, pitch, roll
    pose = se2_from_matrix(matrix_from_pose(np.array([1.0, 2.0, 3.0]), q))
    np.testing.assert_allclose(pose, [1.0, 2.0, 0.7], atol=1e-9)


@pytest.mark.parametrize("pose", [[0.3, 0.2, 0.5], [-1.0, 0.7, -2.9], [0.013, -0.021, 1.3]])
def test_crop_equals_point_sampling(pose):
    xs = np.linspace(-5, 5, 250)
    data = (np.sin(xs)[:, None] * np.cos(xs)[None] * 0.5).astype(np.float32)
    data[:10] = np.nan
    data[100:103, 50:60] = np.nan
    world = GridMap(data, 0.04, (-5.3, -4.1))
    centres = se2.transform_points(np.array(pose)[None], robot_centric_cell_centers().reshape(1, -1, 2))
    ref = world.sample(centres.reshape(200, 200, 2))
    fast = robot_centric_crop(world, np.array(pose))
    assert (np.isnan(ref) != np.isnan(fast)).mean() < 1e-3  # only ties between nearest cells can differ
    both = np.isfinite(ref) & np.isfinite(fast)
    assert both.mean() > 0.5
    assert np.abs(ref[both] - fast[both]).max() < 0.005  # OpenCV's 1/32-cell bilinear weights

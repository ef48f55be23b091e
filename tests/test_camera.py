"""Camera models: known points through the pinhole and equidistant fisheye models, against OpenCV and by
hand; base-frame projection with its visibility mask; construction from CameraInfo."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from lerobot_limo.camera import (
    FisheyeCamera,
    PinholeCamera,
    camera_from_camera_info,
    mount_transform,
)

K = (500.0, 480.0, 320.0, 240.0)


def _opencv_pose(camera):
    """rvec, tvec of the base -> optical transform, as cv2.projectPoints wants them."""
    T_camera_base = np.linalg.inv(camera.T_base_camera)
    return cv2.Rodrigues(T_camera_base[:3, :3])[0], T_camera_base[:3, 3].copy()


def test_pinhole_projects_a_known_point_by_hand():
    # Camera 1 m above the base origin, looking along base +x: the base point (4, 1, 0) is 4 m ahead,
    # 1 m left (optical x = -1) and 1 m below (optical y = +1).
    camera = PinholeCamera("cam", 640, 480, K, (), mount_transform((0.0, 0.0, 1.0)))
    pixels, visible = camera.project_base(np.array([4.0, 1.0, 0.0]))
    np.testing.assert_allclose(pixels, [320.0 - 500.0 / 4, 240.0 + 480.0 / 4], atol=1e-9)
    assert visible


def test_pinhole_distortion_matches_opencv():
    D = (-0.2, 0.05, 0.001, -0.002, 0.01)
    camera = PinholeCamera("cam", 640, 480, K, D, mount_transform((0.3, 0.1, 0.5), (2.0, 10.0, -5.0)))
    points = np.array([[4.0, 1.0, 0.0], [2.0, -0.7, -0.5], [6.0, 0.0, 0.3]])
    rvec, tvec = _opencv_pose(camera)
    expected = cv2.projectPoints(points, rvec, tvec, camera.K_matrix, np.array(D))[0].reshape(-1, 2)
    np.testing.assert_allclose(camera.project_base(points)[0], expected, atol=1e-6)


def test_fisheye_projects_a_known_point_by_hand_and_matches_opencv():
    # No distortion: the equidistant model puts a ray at angle theta from the axis at radius f * theta.
    camera = FisheyeCamera("cam", 640, 480, K, (0.0, 0.0, 0.0, 0.0), mount_transform((0.0, 0.0, 1.0)))
    pixels, visible = camera.project_base(np.array([4.0, 1.0, 0.0]))
    theta = math.atan2(math.sqrt(2.0), 4.0)
    scale = theta / math.sqrt(2.0)
    np.testing.assert_allclose(pixels, [320.0 - 500.0 * scale, 240.0 + 480.0 * scale], atol=1e-9)
    assert visible

    D = (-0.061503, 0.0034559, -0.0012335, -1.7708e-7)  # GrandTour front HDR
    camera = FisheyeCamera("cam", 640, 480, K, D, mount_transform((0.43, 0.0, 0.17), (0.0, 15.0, 0.0)))
    points = np.array([[4.0, 1.0, -0.57], [1.0, -1.5, -0.57], [0.8, 1.2, 0.2]])
    rvec, tvec = _opencv_pose(camera)
    expected = cv2.fisheye.projectPoints(points[None], rvec, tvec, camera.K_matrix, np.array(D))[0].reshape(
        -1, 2
    )
    np.testing.assert_allclose(camera.project_base(points)[0], expected, atol=1e-6)


@pytest.mark.parametrize("model", [PinholeCamera, FisheyeCamera])
def test_points_behind_or_outside_are_not_visible(model):
    camera = model("cam", 640, 480, K, (0.0, 0.0, 0.0, 0.0), mount_transform((0.0, 0.0, 1.0)))
    points = np.array([[3.0, 0.0, 0.0], [-3.0, 0.0, 0.0], [3.0, 30.0, 0.0]])  # ahead, behind, far left
    _, visible = camera.project_base(points)
    assert visible.tolist() == [True, False, False]


def test_camera_from_camera_info_picks_the_model_and_round_trips():
    pose = mount_transform((0.43, 0.0, 0.17))
    fisheye = FisheyeCamera(
        "cam", 1920, 1280, (984.4, 983.8, 952.4, 638.6), (-0.06, 0.003, -0.001, 0.0), pose
    )
    again = camera_from_camera_info(fisheye.camera_info(), pose, name="cam")
    assert isinstance(again, FisheyeCamera) and again.K == fisheye.K and again.D == fisheye.D
    pinhole = camera_from_camera_info(
        {
            "width": 640,
            "height": 480,
            "k": [500, 0, 320, 0, 480, 240, 0, 0, 1],
            "d": [0.1, 0, 0, 0, 0],
            "distortion_model": "plumb_bob",
        },
        pose,
    )
    assert isinstance(pinhole, PinholeCamera) and pinhole.K == K and pinhole.D[0] == 0.1
    with pytest.raises(ValueError, match="distortion_model 'rational_polynomial' is not supported"):
        camera_from_camera_info({**pinhole.camera_info(), "distortion_model": "rational_polynomial"})
    with pytest.raises(ValueError, match="K must hold 9 values"):
        camera_from_camera_info({**pinhole.camera_info(), "K": [1, 2, 3]})


def test_resized_camera_projects_to_scaled_pixels():
    camera = PinholeCamera("cam", 640, 480, K, (), mount_transform((0.0, 0.0, 1.0)))
    half = camera.resized(240, 320)
    point = np.array([4.0, 1.0, 0.0])
    np.testing.assert_allclose(half.project_base(point)[0], camera.project_base(point)[0] / 2, atol=1e-9)

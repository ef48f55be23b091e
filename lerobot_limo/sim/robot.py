"""The synthetic ANYmal: its frames, sensor mounts and cameras, and the GrandTour names it records under
(docs/DESIGN.md section 6).

Frames. ``dlio_map`` is the world frame of the generated height map (ground truth lives there). ``odom``
differs from it by a constant planar offset (translation and yaw, no z offset), so heights are equal in
both frames. ``base`` is the robot body (x forward, y left, z up; no roll or pitch: the synthetic robot stays
level, its height follows the ground 0.57 m below the base). ``box_base`` carries the sensors;
``hesai_lidar`` is rotated +90 deg in yaw from the base with a 0.38 m horizontal lever arm; ``hdr_front``
(and ``hdr_left``, ``hdr_right``) are optical frames (z along the viewing direction, x right, y down).
"""

from __future__ import annotations

import math

import numpy as np

from converters.grandtour_topics import (  # noqa: F401  (GrandTour's topics, recorded under these names)
    CAMERA_INFO_TOPIC,
    COMMAND_TOPIC,
    DLIO_TOPIC,
    ELEVATION_TOPIC,
    IMAGE_TOPIC,
    STATE_TOPIC,
    TF_STATIC_TOPIC,
    TF_TOPIC,
)
from lerobot_limo.camera import R_BODY_OPTICAL, FisheyeCamera
from lerobot_limo.transforms import make_transform, yaw_rotation

# GrandTour frames (its topics: converters/grandtour_topics.py).
CAMERA_NAMES = ("hdr_front", "hdr_left", "hdr_right")

MAP_FRAME = "dlio_map"
ODOM_FRAME = "odom"
BASE_FRAME = "base"
BOX_FRAME = "box_base"
LIDAR_FRAME = "hesai_lidar"
FOOTPRINT_FRAME = "footprint"

BASE_HEIGHT_ABOVE_GROUND_M = 0.57
ELEVATION_LAYER = "elevation"
VARIANCE_LAYER = "variance"

# Static sensor frames. The chain base -> box_base -> {hesai_lidar, hdr_*} composes to GrandTour's figures
# (docs/DESIGN.md section 6): camera 0.43 m forward and 0.17 m up; LiDAR yawed +90 deg with a 0.38 m
# horizontal lever arm.
T_BASE_BOX = make_transform((-0.10, 0.0, 0.20))
T_BOX_LIDAR = make_transform((-0.25, 0.15, 0.11), yaw_rotation(math.pi / 2))
T_BASE_LIDAR = T_BASE_BOX @ T_BOX_LIDAR
_CAMERA_MOUNTS = {
    # name: (translation in box_base, yaw of the viewing direction in base)
    "hdr_front": ((0.53, 0.0, -0.03), 0.0),
    "hdr_left": ((0.40, 0.12, -0.03), math.pi / 2),
    "hdr_right": ((0.40, -0.12, -0.03), -math.pi / 2),
}


def grandtour_camera_name(camera: str) -> str:
    """GrandTour's name of a dataset camera (``front`` -> ``hdr_front``; the dataset and the policy say
    ``front``, ``left``, ``right``)."""
    return f"hdr_{camera}"


def image_topic(camera: str) -> str:
    """The compressed-image topic of an HDR camera (``hdr_left`` -> ``/boxi/hdr/left/...``)."""
    return IMAGE_TOPIC.format(side=camera.removeprefix("hdr_"))


def camera_mount(name: str) -> np.ndarray:
    """``T_box_camera`` of a camera's optical frame."""
    translation, yaw = _CAMERA_MOUNTS[name]
    return make_transform(translation, yaw_rotation(yaw) @ R_BODY_OPTICAL)


def grandtour_camera(name: str = "hdr_front", image_hw: tuple[int, int] | None = None) -> FisheyeCamera:
    """A GrandTour HDR camera (the front calibration for all three here) on its synthetic mount."""
    if name not in _CAMERA_MOUNTS:
        raise ValueError(f"unknown camera {name!r}; expected one of {list(_CAMERA_MOUNTS)}")
    return FisheyeCamera.grandtour_intrinsics(name, image_hw, T_BASE_BOX @ camera_mount(name))

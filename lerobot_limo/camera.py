"""Camera models: the equidistant fisheye of GrandTour's HDR cameras and the pinhole (plumb_bob) camera.

Both project points of the optical frame to pixels and points of the robot's base frame into the image
(``project_base``, used to draw predicted paths over the camera image), and build from a
``sensor_msgs/CameraInfo`` (:func:`camera_from_camera_info`: distortion_model "equidistant" or
"plumb_bob"/pinhole). Optical frames follow ROS: z along the viewing direction, x right, y down.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

# Front HDR camera calibration (docs/DESIGN.md section 6), for 1920 x 1280 images.
FRONT_WIDTH, FRONT_HEIGHT = 1920, 1280
FRONT_K = (984.408, 983.810, 952.392, 638.639)  # fx, fy, cx, cy
FRONT_D = (-0.061503, 0.0034559, -0.0012335, -1.7708e-7)

# Optical frame axes in a body frame (x forward, y left, z up): z_opt = x, x_opt = -y, y_opt = -z.
R_BODY_OPTICAL = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])

# Approximate GrandTour front camera mount (docs/DESIGN.md section 6): 0.43 m forward, 0.17 m up, optical
# axis along base +x; the ground is about 0.57 m below the base origin.
FRONT_MOUNT_XYZ = (0.43, 0.0, 0.17)
GROUND_Z_M = -0.57

EQUIDISTANT_MODELS = ("equidistant", "fisheye", "kannala_brandt")
PINHOLE_MODELS = ("plumb_bob", "pinhole", "none", "")


def mount_transform(xyz: Sequence[float], rpy_deg: Sequence[float] = (0.0, 0.0, 0.0)) -> np.ndarray:
    """``T_base_camera`` (4x4) of an optical frame mounted at ``xyz`` in the base frame, looking along the
    base's +x turned by roll, pitch, yaw (degrees; positive pitch looks down, positive yaw to the left)."""
    roll, pitch, yaw = (math.radians(a) for a in rpy_deg)
    cr, sr, cp, sp, cy, sy = (
        math.cos(roll),
        math.sin(roll),
        math.cos(pitch),
        math.sin(pitch),
        math.cos(yaw),
        math.sin(yaw),
    )
    r_x = np.array([[1.0, 0.0, 0.0], [0.0, cr, -sr], [0.0, sr, cr]])
    r_y = np.array([[cp, 0.0, sp], [0.0, 1.0, 0.0], [-sp, 0.0, cp]])
    r_z = np.array([[cy, -sy, 0.0], [sy, cy, 0.0], [0.0, 0.0, 1.0]])
    transform = np.eye(4)
    transform[:3, :3] = r_z @ r_y @ r_x @ R_BODY_OPTICAL
    transform[:3, 3] = np.asarray(xyz, dtype=np.float64)
    return transform


class _ProjectsBasePoints:
    """What both camera models share: base-frame projection and resizing."""

    width: int
    height: int
    K: tuple[float, float, float, float]
    T_base_camera: np.ndarray

    def project(self, points_optical: np.ndarray) -> np.ndarray:  # pragma: no cover - per model
        raise NotImplementedError

    def project_base(
        self, points_base: np.ndarray, min_depth_m: float = 0.05
    ) -> tuple[np.ndarray, np.ndarray]:
        """Pixels ``[..., 2]`` of points ``[..., 3]`` in the base frame, and a mask ``[...]`` of those in
        front of the camera (depth >= ``min_depth_m``) and inside the image."""
        points_base = np.asarray(points_base, dtype=np.float64)
        T_camera_base = np.linalg.inv(np.asarray(self.T_base_camera, dtype=np.float64))
        optical = points_base @ T_camera_base[:3, :3].T + T_camera_base[:3, 3]
        pixels = self.project(optical)
        inside = (
            (pixels[..., 0] >= 0)
            & (pixels[..., 0] < self.width)
            & (pixels[..., 1] >= 0)
            & (pixels[..., 1] < self.height)
        )
        return pixels, (optical[..., 2] >= min_depth_m) & inside & np.isfinite(pixels).all(axis=-1)

    def resized(self, height: int, width: int):
        """The same camera for images resized to ``height`` x ``width`` (intrinsics scaled)."""
        sx, sy = width / self.width, height / self.height
        fx, fy, cx, cy = self.K
        return type(self)(
            **{
                **self.__dict__,
                "width": int(width),
                "height": int(height),
                "K": (fx * sx, fy * sy, cx * sx, cy * sy),
            }
        )


# --------------------------------------------------------------------------------------------------------
# Camera model
# --------------------------------------------------------------------------------------------------------
@dataclass
class FisheyeCamera(_ProjectsBasePoints):
    """An equidistant (Kannala-Brandt, OpenCV ``fisheye``) camera.

    Args:
        name: frame and bag name, e.g. "hdr_front".
        width, height: image size in pixels.
        K: ``(fx, fy, cx, cy)`` in pixels.
        D: ``(k1, k2, k3, k4)``: theta_d = theta (1 + k1 theta^2 + k2 theta^4 + k3 theta^6 + k4 theta^8).
        T_base_camera: 4x4 pose of the optical frame in ``base``.
    """

    name: str
    width: int
    height: int
    K: tuple[float, float, float, float]
    D: tuple[float, float, float, float]
    T_base_camera: np.ndarray

    @classmethod
    def grandtour_intrinsics(
        cls, name: str, image_hw: tuple[int, int] | None, T_base_camera: np.ndarray
    ) -> FisheyeCamera:
        """The GrandTour front HDR calibration, scaled to ``image_hw`` (height, width), at ``T_base_camera``."""
        height, width = image_hw if image_hw is not None else (FRONT_HEIGHT, FRONT_WIDTH)
        if width <= 0 or height <= 0:
            raise ValueError(f"image size must be positive, got height={height}, width={width}")
        sx, sy = width / FRONT_WIDTH, height / FRONT_HEIGHT
        fx, fy, cx, cy = FRONT_K
        K = (fx * sx, fy * sy, cx * sx, cy * sy)
        return cls(name, int(width), int(height), K, FRONT_D, np.asarray(T_base_camera, dtype=np.float64))

    @property
    def K_matrix(self) -> np.ndarray:
        fx, fy, cx, cy = self.K
        return np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])

    def camera_info(self) -> dict:
        """The ``sensor_msgs/CameraInfo`` fields (also the zarr ``camera_info`` attribute)."""
        return _camera_info(self.width, self.height, "equidistant", self.D, self.K_matrix)

    def pixel_rays(self) -> np.ndarray:
        """Unit viewing rays ``(height, width, 3)`` of every pixel centre in the optical frame."""
        fx, fy, cx, cy = self.K
        u, v = np.meshgrid(np.arange(self.width) + 0.0, np.arange(self.height) + 0.0)
        a, b = (u - cx) / fx, (v - cy) / fy
        theta_d = np.hypot(a, b)
        theta = theta_d.copy()
        k1, k2, k3, k4 = self.D
        for _ in range(10):  # Newton on f(theta) = theta (1 + k1 t^2 + ...) - theta_d
            t2 = theta * theta
            f = theta * (1 + t2 * (k1 + t2 * (k2 + t2 * (k3 + t2 * k4)))) - theta_d
            df = 1 + t2 * (3 * k1 + t2 * (5 * k2 + t2 * (7 * k3 + t2 * 9 * k4)))
            theta = theta - f / df
        scale = np.where(theta_d > 1e-12, np.sin(theta) / np.maximum(theta_d, 1e-12), 1.0)
        return np.stack([a * scale, b * scale, np.cos(theta)], axis=-1)

    def project(self, points_optical: np.ndarray) -> np.ndarray:
        """Pixel coordinates ``[..., 2]`` of points ``[..., 3]`` in the optical frame (in front of it)."""
        x, y, z = points_optical[..., 0], points_optical[..., 1], points_optical[..., 2]
        r = np.hypot(x, y)
        theta = np.arctan2(r, z)
        k1, k2, k3, k4 = self.D
        t2 = theta * theta
        theta_d = theta * (1 + t2 * (k1 + t2 * (k2 + t2 * (k3 + t2 * k4))))
        scale = np.where(r > 1e-12, theta_d / np.maximum(r, 1e-12), 0.0)
        fx, fy, cx, cy = self.K
        return np.stack([fx * x * scale + cx, fy * y * scale + cy], axis=-1)


@dataclass
class PinholeCamera(_ProjectsBasePoints):
    """A pinhole camera with ROS's ``plumb_bob`` (OpenCV radial-tangential) distortion.

    Args:
        name: frame or camera name.
        width, height: image size in pixels.
        K: ``(fx, fy, cx, cy)`` in pixels.
        D: ``(k1, k2, p1, p2[, k3])``; empty or zeros for an undistorted (rectified) image.
        T_base_camera: 4x4 pose of the optical frame in ``base``.
    """

    name: str
    width: int
    height: int
    K: tuple[float, float, float, float]
    D: tuple[float, ...]
    T_base_camera: np.ndarray

    @property
    def K_matrix(self) -> np.ndarray:
        fx, fy, cx, cy = self.K
        return np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])

    def camera_info(self) -> dict:
        """The ``sensor_msgs/CameraInfo`` fields."""
        return _camera_info(
            self.width, self.height, "plumb_bob", (tuple(self.D) + (0.0,) * 5)[:5], self.K_matrix
        )

    def project(self, points_optical: np.ndarray) -> np.ndarray:
        """Pixel coordinates ``[..., 2]`` of points ``[..., 3]`` in the optical frame (z > 0)."""
        z = points_optical[..., 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            a, b = points_optical[..., 0] / z, points_optical[..., 1] / z
        k1, k2, p1, p2, k3 = (tuple(self.D) + (0.0,) * 5)[:5]
        r2 = a * a + b * b
        radial = 1 + r2 * (k1 + r2 * (k2 + r2 * k3))
        x = a * radial + 2 * p1 * a * b + p2 * (r2 + 2 * a * a)
        y = b * radial + p1 * (r2 + 2 * b * b) + 2 * p2 * a * b
        fx, fy, cx, cy = self.K
        return np.stack([fx * x + cx, fy * y + cy], axis=-1)


def camera_from_camera_info(
    info: Mapping[str, Any] | Any, T_base_camera: np.ndarray | None = None, name: str = ""
) -> FisheyeCamera | PinholeCamera:
    """A camera model from ``sensor_msgs/CameraInfo`` fields (a message, or a dict with K/k, D/d, width,
    height, distortion_model): "equidistant" gives a :class:`FisheyeCamera`, "plumb_bob" (or an empty
    model, "pinhole", "none") a :class:`PinholeCamera`. ``T_base_camera`` defaults to the GrandTour front
    mount (:data:`FRONT_MOUNT_XYZ`)."""

    def get(*keys):
        for key in keys:
            value = info.get(key) if isinstance(info, Mapping) else getattr(info, key, None)
            if value is not None:
                return value
        return None

    model = str(get("distortion_model") or "").lower()
    K = np.asarray(get("K", "k"), dtype=np.float64).reshape(-1)
    if K.size != 9:
        raise ValueError(f"camera_info K must hold 9 values (a 3x3 matrix), got {K.size}")
    D = tuple(
        float(d)
        for d in np.asarray(get("D", "d") if get("D", "d") is not None else [], dtype=np.float64).reshape(-1)
    )
    width, height = int(get("width") or 0), int(get("height") or 0)
    if width <= 0 or height <= 0:
        raise ValueError(f"camera_info has no image size (width={width}, height={height})")
    intrinsics = (float(K[0]), float(K[4]), float(K[2]), float(K[5]))
    if intrinsics[0] <= 0 or intrinsics[1] <= 0:
        raise ValueError(
            f"camera_info K has non-positive focal lengths fx={intrinsics[0]}, fy={intrinsics[1]}"
        )
    pose = (
        mount_transform(FRONT_MOUNT_XYZ)
        if T_base_camera is None
        else np.asarray(T_base_camera, dtype=np.float64)
    )
    if model in EQUIDISTANT_MODELS:
        coefficients = (D + (0.0,) * 4)[:4]
        return FisheyeCamera(name, width, height, intrinsics, coefficients, pose)
    if model in PINHOLE_MODELS:
        return PinholeCamera(name, width, height, intrinsics, D[:5], pose)
    raise ValueError(
        f"camera_info distortion_model {model!r} is not supported; expected one of "
        f"{EQUIDISTANT_MODELS + PINHOLE_MODELS[:2]}"
    )


def _camera_info(width: int, height: int, distortion_model: str, D, K: np.ndarray) -> dict:
    """``sensor_msgs/CameraInfo`` fields of an unrectified camera (identity R, P = [K | 0])."""
    P = np.zeros((3, 4))
    P[:3, :3] = K
    return {
        "width": width,
        "height": height,
        "distortion_model": distortion_model,
        "D": [float(d) for d in D],
        "K": [float(v) for v in K.reshape(-1)],
        "R": [float(v) for v in np.eye(3).reshape(-1)],
        "P": [float(v) for v in P.reshape(-1)],
    }

"""Camera models: the equidistant fisheye of GrandTour's HDR cameras (projection, pixel rays, CameraInfo).

Optical frames follow ROS: z along the viewing direction, x right, y down.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

# Front HDR camera calibration (SPEC section 6), for 1920 x 1280 images.
FRONT_WIDTH, FRONT_HEIGHT = 1920, 1280
FRONT_K = (984.408, 983.810, 952.392, 638.639)  # fx, fy, cx, cy
FRONT_D = (-0.061503, 0.0034559, -0.0012335, -1.7708e-7)

# Optical frame axes in a body frame (x forward, y left, z up): z_opt = x, x_opt = -y, y_opt = -z.
R_BODY_OPTICAL = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])


# --------------------------------------------------------------------------------------------------------
# Camera model
# --------------------------------------------------------------------------------------------------------
@dataclass
class FisheyeCamera:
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
        K = self.K_matrix
        P = np.zeros((3, 4))
        P[:3, :3] = K
        return {
            "width": self.width,
            "height": self.height,
            "distortion_model": "equidistant",
            "D": [float(d) for d in self.D],
            "K": [float(v) for v in K.reshape(-1)],
            "R": [float(v) for v in np.eye(3).reshape(-1)],
            "P": [float(v) for v in P.reshape(-1)],
        }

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

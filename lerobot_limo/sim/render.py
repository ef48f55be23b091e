"""Camera images of a :class:`~lerobot_limo.sim.world.SyntheticWorld`: a heightfield renderer.

A cylindrical panorama (one column per azimuth, ray-marched once over the height map with the classic
running-maximum occlusion test) is remapped through the camera's fisheye model
(:class:`lerobot_limo.camera.FisheyeCamera`), so per frame the cost is a few hundred thousand height
look-ups plus one ``cv2.remap`` at the output size. The panorama's angular resolution is at most 1/640 of
the output width's field of view, i.e. large images are rendered at about a third of the native angular
resolution and upsampled by the remap (invisible at the model's 308 x 476 input).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import cv2
import numpy as np

from lerobot_limo.camera import FisheyeCamera
from lerobot_limo.sim.world import SyntheticWorld
from lerobot_limo.transforms import yaw_rotation


class HeightfieldRenderer:
    """Fisheye images of a :class:`SyntheticWorld` from a level camera (see the module docstring).

    The world must carry its colours (``top_rgb``, ``side_rgb``), as :func:`~.world.make_world` gives.

    Args:
        world: the height map and its colours.
        camera: the camera model; the renderer only supports cameras with a horizontal optical axis.
        max_range_m: ray-march distance.
        range_samples: march steps (geometrically spaced from ``min_range_m``).
    """

    SKY_TOP = np.array([235, 200, 150], np.float32)  # BGR: light blue
    SKY_HORIZON = np.array([245, 235, 225], np.float32)

    def __init__(
        self,
        world: SyntheticWorld,
        camera: FisheyeCamera,
        max_range_m: float = 30.0,
        min_range_m: float = 0.25,
        range_samples: int = 256,
    ):
        if world.top_rgb is None or world.side_rgb is None:
            raise ValueError(
                "the renderer needs a world with colours (top_rgb, side_rgb), e.g. from make_world"
            )
        self.world = world
        self.camera = camera
        rays = camera.pixel_rays()  # optical frame
        R_cam = camera.T_base_camera[:3, :3]
        # Rays in a level body frame whose x is the camera's viewing direction.
        view_yaw = math.atan2(R_cam[1, 2], R_cam[0, 2])
        if abs(R_cam[2, 2]) > 1e-6:
            raise ValueError(f"camera {camera.name}: the renderer needs a horizontal optical axis")
        self.view_yaw = view_yaw
        body = rays @ (yaw_rotation(-view_yaw) @ R_cam).T
        azimuth = np.arctan2(body[..., 1], body[..., 0])  # positive = left
        elevation = np.arctan2(body[..., 2], np.hypot(body[..., 0], body[..., 1]))
        factor = max(1.5, camera.width / 640.0)
        self.step_rad = factor / camera.K[0]
        self.az_max = float(azimuth.max()) + 2 * self.step_rad
        self.el_max = float(elevation.max()) + 2 * self.step_rad
        n_cols = int(np.ceil((self.az_max - float(azimuth.min())) / self.step_rad)) + 3
        n_rows = int(np.ceil((self.el_max - float(elevation.min())) / self.step_rad)) + 3
        self.col_azimuth = self.az_max - np.arange(n_cols) * self.step_rad  # column 0 = leftmost
        row_elevation = self.el_max - np.arange(n_rows) * self.step_rad  # row 0 = top
        self.row_tan = np.tan(row_elevation)
        map_x = ((self.az_max - azimuth) / self.step_rad).astype(np.float32)
        map_y = ((self.el_max - elevation) / self.step_rad).astype(np.float32)
        self.map1, self.map2 = cv2.convertMaps(map_x, map_y, cv2.CV_16SC2)
        self.distances = min_range_m * (max_range_m / min_range_m) ** (
            np.arange(range_samples) / (range_samples - 1)
        )
        t = (row_elevation - row_elevation.min()) / max(1e-9, np.ptp(row_elevation))
        self.sky_rows = (self.SKY_HORIZON[None] * (1 - t[:, None]) + self.SKY_TOP[None] * t[:, None]).astype(
            np.float32
        )
        self._fog = (1.0 - np.exp(-self.distances / 35.0)).astype(np.float32)
        h = world.height.ravel()
        self._height = np.concatenate([h, [0.0]]).astype(np.float32)  # index nx*ny = outside
        # Top colours, then side colours, as BGR for OpenCV; the extra entry of each is "outside".
        top = np.concatenate([world.top_rgb.reshape(-1, 3)[:, ::-1], [[0, 0, 0]]])
        side = np.concatenate([world.side_rgb.reshape(-1, 3)[:, ::-1], [[0, 0, 0]]])
        self._colours = np.concatenate([top, side]).astype(np.float32)
        # Per-column ray offsets (cells) in a frame turned by the camera's view yaw; rotated by the base
        # yaw per frame.
        col_yaw = self.view_yaw + self.col_azimuth
        d = self.distances / world.resolution
        self._ray_dx = (np.cos(col_yaw)[:, None] * d[None]).astype(np.float32)
        self._ray_dy = (np.sin(col_yaw)[:, None] * d[None]).astype(np.float32)
        self._inv_d = (1.0 / self.distances).astype(np.float32)[None]
        self.distances32 = self.distances.astype(np.float32)
        self._row_tan32 = self.row_tan.astype(np.float32)[None]
        n_cols, n_steps = len(self.col_azimuth), len(self.distances)
        # Horizon values stay within +-(height range / min range), far below the 1e4 column spacing.
        self._col_offsets = (np.arange(n_cols, dtype=np.float64) * 1e4)[:, None]  # float64: exact enough
        self._row_queries = (self._row_tan32 + self._col_offsets).ravel()
        self._col_starts = (np.arange(n_cols) * n_steps)[:, None]

    def render(self, base_pose: Sequence[float], base_z: float) -> np.ndarray:
        """A BGR ``uint8`` image ``(height, width, 3)`` seen from the base pose ``[x, y, yaw]`` in the world."""
        cam_in_base = self.camera.T_base_camera[:3, 3]
        x, y, yaw = (float(v) for v in base_pose)
        c, s = math.cos(yaw), math.sin(yaw)
        world = self.world
        res = world.resolution
        # Camera position in cell units; ray samples by rotating the precomputed (C, S) offsets by the yaw.
        cx = (x + c * cam_in_base[0] - s * cam_in_base[1] - world.origin_xy[0]) / res
        cy = (y + s * cam_in_base[0] + c * cam_in_base[1] - world.origin_xy[1]) / res
        cz = np.float32(base_z + cam_in_base[2])
        fc, fs = np.float32(c), np.float32(s)
        ix = (np.float32(cx) + fc * self._ray_dx - fs * self._ray_dy).astype(np.int32)
        iy = (np.float32(cy) + fs * self._ray_dx + fc * self._ray_dy).astype(np.int32)
        nx, ny = world.height.shape
        # Truncation equals floor inside the map (a sample within one cell outside lands on the border cell,
        # which is perimeter wall anyway); the rest reads the "outside" entry (index nx * ny).
        outside = (ix < 0) | (ix >= nx) | (iy < 0) | (iy >= ny)
        flat = ix * ny + iy
        flat[outside] = nx * ny
        h = self._height[flat]  # (C, S)
        tan_e = (h - cz) * self._inv_d
        horizon = np.maximum.accumulate(tan_e, axis=1)  # running maximum: occlusion
        n_cols, n_steps = horizon.shape
        # First march step whose horizon reaches each row's elevation: one searchsorted over all columns.
        hit = np.searchsorted((horizon + self._col_offsets).ravel(), self._row_queries)
        hit = hit.reshape(n_cols, -1) - self._col_starts  # (C, R)
        sky = hit >= n_steps
        np.minimum(hit, n_steps - 1, out=hit)
        cells = np.take_along_axis(flat, hit, axis=1)
        z_hit = cz + self.distances32[hit] * self._row_tan32
        side = z_hit < self._height[cells] - 0.03
        fog = self._fog[hit]
        # Vertical faces take the side colour, with horizontal bands every 0.25 m that show their height.
        gain = (1.0 - fog) * np.where(side & (np.floor(z_hit * 4.0) % 2 == 1), 0.85, 1.0).astype(np.float32)
        fog[sky] = 1.0
        gain[sky] = 0.0
        colour = self._colours[cells + side * (nx * ny + 1)]
        colour *= gain[..., None]
        colour += self.sky_rows[None, :, :] * fog[..., None]
        pano = colour.astype(np.uint8).transpose(1, 0, 2)  # (R, C, 3)
        return cv2.remap(
            np.ascontiguousarray(pano),
            self.map1,
            self.map2,
            cv2.INTER_LINEAR,
            borderMode=cv2.BORDER_REPLICATE,
        )


def encode_jpeg(image_bgr: np.ndarray, quality: int = 90) -> bytes:
    ok, buf = cv2.imencode(".jpg", image_bgr, [cv2.IMWRITE_JPEG_QUALITY, quality])
    if not ok:
        raise RuntimeError("OpenCV failed to encode a JPEG")
    return buf.tobytes()

"""Projecting robot-frame paths into a stored camera image, for the evaluation gallery.

A dataset's ``meta/limo.json`` records each mission's CameraInfo (K, D, distortion model, size of the
source image); stored images are that image resized, so the intrinsics scale with the size. The camera's
pose in the base frame comes from the CameraInfo record when it holds a ``T_base_camera`` entry, else from
the approximate GrandTour front mount (0.43 m forward, 0.17 m up, optical axis along the base's +x;
docs/DESIGN.md section 6). Waypoints are drawn on the ground: ``base_height_m`` (0.57 m for ANYmal) below
the base, plus the ground-truth elevation relative to the ground under the robot where it is known.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from lerobot_limo.camera import R_BODY_OPTICAL, FisheyeCamera

GRANDTOUR_FRONT_T_BASE_CAMERA = np.eye(4)
GRANDTOUR_FRONT_T_BASE_CAMERA[:3, :3] = R_BODY_OPTICAL
GRANDTOUR_FRONT_T_BASE_CAMERA[:3, 3] = (0.43, 0.0, 0.17)
BASE_HEIGHT_M = 0.57


@dataclass
class CameraProjection:
    """A camera (intrinsics at the stored image size) and its pose in the base frame.

    Args:
        K: ``(3, 3)``; D: distortion coefficients; distortion_model: "equidistant" (fisheye) or a pinhole
            model OpenCV's ``projectPoints`` handles ("plumb_bob", "rational_polynomial", "" for none).
        width / height: stored image size in pixels.
        T_base_camera: ``(4, 4)`` optical frame (z forward, x right, y down) in the base frame.
        base_height_m: height of the base above the ground under it.
    """

    K: np.ndarray
    D: np.ndarray
    distortion_model: str
    width: int
    height: int
    T_base_camera: np.ndarray
    base_height_m: float = BASE_HEIGHT_M

    @classmethod
    def from_camera_info(
        cls, info: dict, image_hw: tuple[int, int], T_base_camera: np.ndarray | None = None
    ) -> CameraProjection:
        """From a limo.json CameraInfo record (``width``, ``height``, ``K``, ``D``, ``distortion_model``)
        for images stored at ``image_hw``."""
        h, w = image_hw
        src_w, src_h = float(info.get("width") or w), float(info.get("height") or h)
        K = np.asarray(info["K"], dtype=np.float64).reshape(3, 3).copy()
        K[0] *= w / src_w
        K[1] *= h / src_h
        pose = info.get("T_base_camera", T_base_camera)
        pose = GRANDTOUR_FRONT_T_BASE_CAMERA if pose is None else np.asarray(pose, dtype=np.float64)
        return cls(
            K=K,
            D=np.asarray(info.get("D", []), dtype=np.float64).reshape(-1),
            distortion_model=str(info.get("distortion_model", "")),
            width=int(w),
            height=int(h),
            T_base_camera=pose.reshape(4, 4),
        )

    def project(self, points_base: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Pixels ``(N, 2)`` of base-frame points ``(N, 3)`` and whether each lies in front of the camera
        and inside the image."""
        pts = np.asarray(points_base, dtype=np.float64).reshape(-1, 3)
        T_cam_base = np.linalg.inv(self.T_base_camera)
        optical = pts @ T_cam_base[:3, :3].T + T_cam_base[:3, 3]
        in_front = optical[:, 2] > 0.05
        if self.distortion_model == "equidistant":
            d = tuple(self.D[:4]) + (0.0,) * max(0, 4 - len(self.D))
            fx, fy, cx, cy = self.K[0, 0], self.K[1, 1], self.K[0, 2], self.K[1, 2]
            cam = FisheyeCamera("eval", self.width, self.height, (fx, fy, cx, cy), d, self.T_base_camera)
            uv = cam.project(optical)
        else:
            safe = optical.copy()
            safe[~in_front, 2] = 1.0
            uv, _ = cv2.projectPoints(safe.reshape(-1, 1, 3), np.zeros(3), np.zeros(3), self.K, self.D)
            uv = uv.reshape(-1, 2)
        inside = (uv[:, 0] >= 0) & (uv[:, 0] < self.width) & (uv[:, 1] >= 0) & (uv[:, 1] < self.height)
        return uv, in_front & inside & np.isfinite(uv).all(axis=1)

    def ground_points(
        self, path_xy: np.ndarray, elevation: np.ndarray | None = None, resolution_m: float = 0.04
    ) -> np.ndarray:
        """Base-frame 3-D points ``(N, 3)`` of robot-frame ground points ``(N, 2)`` (module docstring)."""
        xy = np.asarray(path_xy, dtype=np.float64).reshape(-1, 2)
        z = np.full(len(xy), -self.base_height_m)
        if elevation is not None:
            n = elevation.shape[0]
            ij = np.floor((xy + n * resolution_m / 2) / resolution_m).astype(int)
            on_map = ((ij >= 0) & (ij < n)).all(axis=1)
            c = n // 2
            under = elevation[c - 12 : c + 13, c - 12 : c + 13]
            if np.isfinite(under).any():
                ground = float(np.nanmedian(under))
                rel = np.full(len(xy), np.nan)
                rel[on_map] = elevation[ij[on_map, 0], ij[on_map, 1]] - ground
                z = z + np.nan_to_num(rel, nan=0.0)
        return np.concatenate([xy, z[:, None]], axis=1)


def cameras_from_limo_metadata(meta: dict | None, camera: str = "front") -> dict[int, CameraProjection]:
    """Per episode, the projection of ``camera`` from a dataset's meta/limo.json (episodes whose mission
    recorded no CameraInfo for it are left out: the gallery then shows their image without paths)."""
    if not meta:
        return {}
    missions = {m: info for m, info in (meta.get("missions") or {}).items() if isinstance(info, dict)}
    image_hw = tuple(meta.get("image_hw") or ())
    out = {}
    for episode in meta.get("episodes", []):
        info = (missions.get(episode.get("mission")) or {}).get("camera_info") or {}
        if info.get(camera) and len(image_hw) == 2:
            out[int(episode["episode_index"])] = CameraProjection.from_camera_info(info[camera], image_hw)
    return out

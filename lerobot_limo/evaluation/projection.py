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

import numpy as np

from lerobot_limo.camera import GROUND_Z_M, FisheyeCamera, PinholeCamera, camera_from_camera_info


@dataclass
class CameraProjection:
    """A camera model at the stored image size (`lerobot_limo.camera`) and the base's height above ground.

    Args:
        camera: `FisheyeCamera` or `PinholeCamera` with its ``T_base_camera``.
        base_height_m: height of the base above the ground under it.
    """

    camera: FisheyeCamera | PinholeCamera
    base_height_m: float = -GROUND_Z_M

    @classmethod
    def from_camera_info(
        cls, info: dict, image_hw: tuple[int, int], T_base_camera: np.ndarray | None = None
    ) -> CameraProjection:
        """From a limo.json CameraInfo record (``width``, ``height``, ``K``, ``D``, ``distortion_model``,
        optionally ``T_base_camera``) for images stored at ``image_hw``; the pose defaults to
        ``T_base_camera``, then to the GrandTour front mount."""
        pose = info.get("T_base_camera", T_base_camera)
        camera = camera_from_camera_info(info, None if pose is None else np.asarray(pose, dtype=np.float64))
        return cls(camera.resized(*image_hw))

    @property
    def height(self) -> int:
        return self.camera.height

    @property
    def width(self) -> int:
        return self.camera.width

    def resized(self, height: int, width: int) -> CameraProjection:
        return CameraProjection(self.camera.resized(height, width), self.base_height_m)

    def project(self, points_base: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Pixels ``(N, 2)`` of base-frame points ``(N, 3)`` and whether each is visible in the image."""
        return self.camera.project_base(np.asarray(points_base, dtype=np.float64).reshape(-1, 3))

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

"""Robot-centric grid maps: an array, a resolution and the position of cell (0, 0).

Convention (docs/DESIGN.md section 4): maps are indexed ``[x_idx, y_idx]``; cell ``(i, j)`` covers
``[origin_x + i res, origin_x + (i + 1) res) x [origin_y + j res, origin_y + (j + 1) res)``, so the index
grows with +x (forward) and +y (left). The LiMo map is 200 x 200 cells of 0.04 m with its corner at
(-4 m, -4 m), i.e. centred on the robot. NaN marks unknown cells.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

MAP_SIZE_CELLS = 200
MAP_RESOLUTION_M = 0.04
MAP_HALF_EXTENT_M = MAP_SIZE_CELLS * MAP_RESOLUTION_M / 2  # 4 m


@dataclass
class GridMap:
    """A 2-D layer with its geometry. ``data`` is ``(nx, ny)``; ``origin_xy`` is the corner of cell (0, 0)."""

    data: np.ndarray
    resolution: float
    origin_xy: tuple[float, float]

    @classmethod
    def robot_centric(cls, data: np.ndarray) -> GridMap:
        """Wrap a ``(200, 200)`` array in the LiMo robot-centric geometry, checking its shape."""
        if data.shape != (MAP_SIZE_CELLS, MAP_SIZE_CELLS):
            raise ValueError(
                f"robot-centric map must be {MAP_SIZE_CELLS}x{MAP_SIZE_CELLS} cells, got shape {data.shape}"
            )
        return cls(data, MAP_RESOLUTION_M, (-MAP_HALF_EXTENT_M, -MAP_HALF_EXTENT_M))

    @property
    def shape(self) -> tuple[int, int]:
        return self.data.shape[-2], self.data.shape[-1]

    def cell_of(self, xy: np.ndarray) -> np.ndarray:
        """Integer cell indices ``[..., 2]`` of points ``[..., 2]`` (may fall outside the map)."""
        xy = np.asarray(xy, dtype=np.float64)
        return np.floor((xy - np.asarray(self.origin_xy)) / self.resolution).astype(np.int64)

    def center_of(self, ij: np.ndarray) -> np.ndarray:
        """Metric centres ``[..., 2]`` of cells ``[..., 2]``."""
        return np.asarray(self.origin_xy) + (np.asarray(ij, dtype=np.float64) + 0.5) * self.resolution

    def contains(self, ij: np.ndarray) -> np.ndarray:
        ij = np.asarray(ij)
        nx, ny = self.shape
        return (ij[..., 0] >= 0) & (ij[..., 0] < nx) & (ij[..., 1] >= 0) & (ij[..., 1] < ny)

    def sample(self, xy: np.ndarray, interpolate: bool = True) -> np.ndarray:
        """Values at metric points ``[..., 2]``; NaN outside the map.

        With ``interpolate`` the value is bilinear where all four neighbouring cells are known and falls
        back to the nearest cell otherwise, so unknown cells never bleed into known ones.
        """
        xy = np.asarray(xy, dtype=np.float64)
        nearest = self.cell_of(xy)
        inside = self.contains(nearest)
        nx, ny = self.shape
        out = np.full(xy.shape[:-1], np.nan, dtype=np.float32)
        ci = np.clip(nearest[..., 0], 0, nx - 1)
        cj = np.clip(nearest[..., 1], 0, ny - 1)
        out[inside] = self.data[ci[inside], cj[inside]]
        if not interpolate:
            return out
        # Continuous index where integer values are cell centres.
        f = (xy - np.asarray(self.origin_xy)) / self.resolution - 0.5
        i0 = np.floor(f[..., 0]).astype(np.int64)
        j0 = np.floor(f[..., 1]).astype(np.int64)
        ok = inside & (i0 >= 0) & (i0 + 1 < nx) & (j0 >= 0) & (j0 + 1 < ny)
        if not ok.any():
            return out
        i0k, j0k = i0[ok], j0[ok]
        ti = (f[..., 0][ok] - i0k).astype(np.float32)
        tj = (f[..., 1][ok] - j0k).astype(np.float32)
        v00 = self.data[i0k, j0k]
        v10 = self.data[i0k + 1, j0k]
        v01 = self.data[i0k, j0k + 1]
        v11 = self.data[i0k + 1, j0k + 1]
        bil = (1 - ti) * (1 - tj) * v00 + ti * (1 - tj) * v10 + (1 - ti) * tj * v01 + ti * tj * v11
        keep = np.isfinite(bil)
        vals = out[ok]
        vals[keep] = bil[keep]
        out[ok] = vals
        return out


def robot_centric_cell_centers(
    size: int = MAP_SIZE_CELLS, resolution: float = MAP_RESOLUTION_M
) -> np.ndarray:
    """Metric centres ``(size, size, 2)`` of the robot-centric grid, in the robot frame."""
    c = -size * resolution / 2 + (np.arange(size) + 0.5) * resolution
    gx, gy = np.meshgrid(c, c, indexing="ij")
    return np.stack([gx, gy], axis=-1)


def robot_centric_crop(
    world_map: GridMap,
    robot_pose: np.ndarray,
    size: int = MAP_SIZE_CELLS,
    resolution: float = MAP_RESOLUTION_M,
) -> np.ndarray:
    """Resample a map given in some frame W into the robot-centric, yaw-aligned grid.

    ``robot_pose`` is the robot's ``[x, y, yaw]`` in W. The result is ``(size, size)`` float32, indexed
    ``[x_idx, y_idx]`` in the robot frame (x forward, y left), NaN where W's map has no data. It equals
    ``world_map.sample(cell centres)``: bilinear where the four neighbouring cells are known, else the
    nearest cell. The crop is an affine resampling, so one OpenCV warp does it (about 5x faster than
    sampling point by point); OpenCV quantises bilinear weights to 1/32 of a cell (1.25 mm at 4 cm).
    """
    x, y, yaw = (float(v) for v in np.asarray(robot_pose, dtype=np.float64))
    c, s = np.cos(yaw), np.sin(yaw)
    scale = resolution / world_map.resolution
    first = -size * resolution / 2 + 0.5 * resolution  # robot-frame centre of cell 0
    ox, oy = world_map.origin_xy
    # Continuous source index (integer = cell centre) of destination cell (i, j) is A [i, j] + b.
    fx0 = (x + c * first - s * first - ox) / world_map.resolution - 0.5
    fy0 = (y + s * first + c * first - oy) / world_map.resolution - 0.5
    # OpenCV's (col, row) convention: rows are x_idx and columns y_idx, in source and destination alike.
    affine = np.array([[c * scale, s * scale, fy0], [-s * scale, c * scale, fx0]], dtype=np.float64)
    data = np.ascontiguousarray(world_map.data, dtype=np.float32)
    options = {"borderMode": cv2.BORDER_CONSTANT, "borderValue": float("nan")}
    out = cv2.warpAffine(data, affine, (size, size), flags=cv2.WARP_INVERSE_MAP | cv2.INTER_LINEAR, **options)
    holes = np.isnan(out)  # NaN propagates through the bilinear weights: fall back to the nearest cell
    if holes.any():
        nearest = cv2.warpAffine(
            data, affine, (size, size), flags=cv2.WARP_INVERSE_MAP | cv2.INTER_NEAREST, **options
        )
        out[holes] = nearest[holes]
    return out

"""Simulated elevation mapping: the heights of the world the robot's LiDAR has seen so far.

An elevation map remembers what it saw: the whole ``odom``-aligned grid covering the world is sampled once
from the world's height map, and a ``seen`` layer grows as the robot moves (LiDAR line of sight, a polar
running maximum of elevation angles). :func:`simulate_elevation` replays a trajectory and yields, in time
order, the two products GrandTour missions carry (docs/DESIGN.md section 6): odom-aligned GridMap windows
(the ``anymal_elevation`` bag) and robot-centric, yaw-aligned 200 x 200 crops (the zarr ``elevation_map``).
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np

from lerobot_limo import se2
from lerobot_limo.gridmap import MAP_SIZE_CELLS, robot_centric_cell_centers, robot_centric_crop
from lerobot_limo.sim.expert import ExpertTrajectory
from lerobot_limo.sim.robot import T_BASE_LIDAR
from lerobot_limo.sim.world import SyntheticWorld

# The LiDAR's visibility is integrated at 5 Hz, whatever rate the maps are published at.
OBSERVE_PERIOD_S = 0.2


class ElevationMapper:
    """Heights of the world on the ``odom``-aligned grid, revealed by LiDAR line of sight as the robot moves.

    The whole odom grid covering the world is sampled once (bilinear, from the world map); a boolean ``seen``
    layer grows with every update (an elevation map remembers what it saw). Occlusion is a polar running
    maximum of elevation angles from the LiDAR.
    """

    def __init__(
        self,
        world: SyntheticWorld,
        T_map_odom: np.ndarray,
        resolution: float,
        max_range_m: float = 6.0,
    ):
        self.world = world
        self.res = resolution
        self.odom_in_map = np.array(
            [T_map_odom[0, 3], T_map_odom[1, 3], math.atan2(T_map_odom[1, 0], T_map_odom[0, 0])]
        )
        x0, x1, y0, y1 = world.extent
        corners_map = np.array([[x0, y0, 0.0], [x1, y0, 0.0], [x0, y1, 0.0], [x1, y1, 0.0]])
        corners = se2.relative(self.odom_in_map[None], corners_map)[:, :2]
        # Global integer cell index g covers [g res, (g+1) res) in odom.
        self.g0 = np.floor(corners.min(0) / resolution).astype(int) - 2
        g1 = np.ceil(corners.max(0) / resolution).astype(int) + 2
        self.shape = tuple(int(v) for v in (g1 - self.g0))
        centres = self.cell_centres(self.g0, self.shape)
        centres_map = se2.transform_points(self.odom_in_map[None], centres.reshape(1, -1, 2))
        self.height = world.gridmap().sample(centres_map.reshape(*self.shape, 2), interpolate=True)
        self.seen = np.zeros(self.shape, bool)
        self.max_range_m = max_range_m
        n_az = 1080
        self.az = np.linspace(-np.pi, np.pi, n_az, endpoint=False)
        self.ranges = np.arange(0.05, max_range_m, resolution * 0.9)

    def cell_centres(self, g_start: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
        cx = (g_start[0] + np.arange(shape[0]) + 0.5) * self.res
        cy = (g_start[1] + np.arange(shape[1]) + 0.5) * self.res
        gx, gy = np.meshgrid(cx, cy, indexing="ij")
        return np.stack([gx, gy], axis=-1)

    def observe(self, sensor_odom_xy: np.ndarray, sensor_z: float) -> None:
        """Mark what the LiDAR at ``sensor_odom_xy`` (height ``sensor_z``) sees."""
        ca, sa = np.cos(self.az)[:, None], np.sin(self.az)[:, None]
        px = sensor_odom_xy[0] + ca * self.ranges[None]
        py = sensor_odom_xy[1] + sa * self.ranges[None]
        gx = np.floor(px / self.res).astype(int) - self.g0[0]
        gy = np.floor(py / self.res).astype(int) - self.g0[1]
        inside = (gx >= 0) & (gx < self.shape[0]) & (gy >= 0) & (gy < self.shape[1])
        gx, gy = np.clip(gx, 0, self.shape[0] - 1), np.clip(gy, 0, self.shape[1] - 1)
        h = np.where(inside, self.height[gx, gy], np.nan)
        tan_e = (np.nan_to_num(h, nan=-1e3) - sensor_z) / self.ranges[None]
        previous_max = np.maximum.accumulate(np.concatenate([np.full((len(self.az), 1), -1e9), tan_e], 1), 1)
        # Near the robot everything counts as seen (the map carries the footholds it stands on).
        visible = (tan_e >= previous_max[:, :-1] - 1e-3) | (self.ranges[None] < 1.0)
        visible &= inside & np.isfinite(h)
        self.seen[gx[visible], gy[visible]] = True

    def window(self, centre_odom_xy: np.ndarray, n_cells: int) -> tuple[np.ndarray, np.ndarray, tuple]:
        """Heights ``(n, n)`` (NaN where unseen), seen mask and the global start index of an odom-aligned
        window snapped to the grid around ``centre_odom_xy`` (grid_map moves its map cell by cell)."""
        g_centre = np.round(np.asarray(centre_odom_xy) / self.res).astype(int)
        g_start = g_centre - n_cells // 2
        out = np.full((n_cells, n_cells), np.nan, np.float32)
        seen = np.zeros((n_cells, n_cells), bool)
        a0 = g_start - self.g0
        lo = np.maximum(a0, 0)
        hi = np.minimum(a0 + n_cells, self.shape)
        if np.all(hi > lo):
            src = (slice(lo[0], hi[0]), slice(lo[1], hi[1]))
            dst = (slice(lo[0] - a0[0], hi[0] - a0[0]), slice(lo[1] - a0[1], hi[1] - a0[1]))
            seen[dst] = self.seen[src]
            out[dst] = np.where(self.seen[src], self.height[src], np.nan)
        return out, seen, tuple(int(v) for v in g_start)

    def seen_at_map_points(self, points_map: np.ndarray) -> np.ndarray:
        odom = se2.relative(
            self.odom_in_map[None],
            np.concatenate([points_map.reshape(-1, 2), np.zeros((points_map[..., 0].size, 1))], 1),
        )[:, :2]
        g = np.floor(odom / self.res).astype(int) - self.g0
        inside = (g[:, 0] >= 0) & (g[:, 0] < self.shape[0]) & (g[:, 1] >= 0) & (g[:, 1] < self.shape[1])
        g = np.clip(g, 0, np.array(self.shape) - 1)
        return (self.seen[g[:, 0], g[:, 1]] & inside).reshape(points_map.shape[:-1])


@dataclass
class ElevationWindow:
    """One odom-aligned GridMap window (NaN where unseen), ``index`` into the GridMap times."""

    index: int
    t: float
    heights: np.ndarray
    seen: np.ndarray
    start_cell: tuple[int, int]


@dataclass
class RobotCentricElevation:
    """One robot-centric crop ``(200, 200)`` (NaN where unseen), ``index`` into the crop times."""

    index: int
    t: float
    elevation: np.ndarray


def simulate_elevation(
    world: SyntheticWorld,
    trajectory: ExpertTrajectory,
    odom_in_map: np.ndarray,
    T_map_odom: np.ndarray,
    window_times: np.ndarray,
    crop_times: np.ndarray,
    window_size_m: float,
    resolution_m: float,
    windows: bool = True,
    crops: bool = True,
) -> Iterator[ElevationWindow | RobotCentricElevation]:
    """Replay ``trajectory`` (times relative to its start) and yield, in time order, a GridMap window at
    every ``window_times`` entry and a robot-centric crop at every ``crop_times`` entry.

    ``odom_in_map`` is the pose ``[x, y, yaw]`` of ``odom`` in the world, ``T_map_odom`` its matrix.
    ``windows``/``crops`` switch either product off; the LiDAR is observed at the same instants either way
    (the events of both time lists), so a map does not depend on which products were asked for.
    """
    mapper = ElevationMapper(world, T_map_odom, resolution_m)
    n_cells = int(round(window_size_m / resolution_m))
    lidar_z_offset = T_BASE_LIDAR[2, 3]
    events = sorted(
        [(t, 0, k) for k, t in enumerate(window_times)] + [(t, 1, k) for k, t in enumerate(crop_times)]
    )
    last_observed = -1e9
    for t, kind, k in events:
        pose, z = trajectory.at(np.array([t]))
        if t - last_observed >= OBSERVE_PERIOD_S - 1e-9:
            lidar_map = se2.transform_points(pose, T_BASE_LIDAR[None, None, :2, 3]).reshape(2)
            lidar_odom = se2.relative(odom_in_map[None], np.r_[lidar_map, 0.0][None])[0, :2]
            mapper.observe(lidar_odom, float(z[0] + lidar_z_offset))
            last_observed = t
        if kind == 1 and crops:
            crop = robot_centric_crop(world, pose[0])
            centres = se2.transform_points(pose, robot_centric_cell_centers().reshape(1, -1, 2))
            seen = mapper.seen_at_map_points(centres.reshape(MAP_SIZE_CELLS, MAP_SIZE_CELLS, 2))
            yield RobotCentricElevation(k, float(t), np.where(seen, crop, np.nan))
        elif kind == 0 and windows:
            base_odom = se2.relative(odom_in_map[None], pose)[0]
            heights, seen, g_start = mapper.window(base_odom[:2], n_cells)
            yield ElevationWindow(k, float(t), heights, seen, g_start)

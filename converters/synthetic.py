"""Synthetic GrandTour-format missions: a procedural world, a teleoperator-like expert, rendered fisheye
images, real ROS1 bags and the Hugging Face zarr layout, with the ground truth saved beside them.

Everything the converters read is written the way GrandTour writes it (SPEC section 6), so the converters,
tests and the zero-download demo run on data whose truth is known to the millimetre.

Output layout of :func:`generate_mission` (``<mission>`` is a GrandTour-style timestamp name such as
``2025-01-07-10-42-17``)::

    <output_dir>/bags/<mission>/<mission>_{hdr_front,[hdr_left,hdr_right,]dlio,anymal_state,
                                           anymal_elevation,anymal_command,tf_minimal,tf_model}.bag
    <output_dir>/zarr/<mission>/data/<topic>/            zarr v2 groups (and/or <topic>.tar)
    <output_dir>/zarr/<mission>/images/<camera>/NNNNNN.jpeg  (and/or <camera>.tar)
    <output_dir>/zarr/<mission>/metadata/{mission,tf_static}.yaml
    <output_dir>/ground_truth/<mission>.npz, <mission>.json

Frames. ``dlio_map`` is the world frame of the generated heightmap (ground truth lives there). ``odom`` differs
from it by a constant planar offset (translation and yaw, no z offset), so heights are equal in both frames.
``base`` is the robot body (x forward, y left, z up; no roll or pitch: the synthetic robot stays level, its
height follows the ground 0.57 m below the base). ``box_base`` carries the sensors; ``hesai_lidar`` is
rotated +90 deg in yaw from the base with a 0.38 m horizontal lever arm; ``hdr_front`` (and ``hdr_left``,
``hdr_right``) are optical frames (z along the viewing direction, x right, y down).

Images come from a heightfield renderer: a cylindrical panorama (one column per azimuth, ray-marched once
over the height map with the classic running-maximum occlusion test) is remapped through the equidistant
fisheye model, so per frame the cost is a few hundred thousand height look-ups plus one ``cv2.remap`` at the
output size. The panorama's angular resolution is at most 1/640 of the output width's field of view,
i.e. large images are rendered at about a third of the native angular resolution and upsampled by the
remap (documented, and invisible at the model's 308 x 476 input).
"""

from __future__ import annotations

import json
import math
import os
import shutil
import tarfile
import tempfile
from collections.abc import Sequence
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path

import cv2
import numpy as np
import yaml
from rosbags.rosbag1 import Writer as Bag1Writer
from scipy import ndimage
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import dijkstra
from scipy.spatial.transform import Rotation
from tqdm import tqdm

from converters.ros_types import encode_gridmap, make_header, ros1_typestore
from lerobot_limo import se2
from lerobot_limo.camera import FRONT_HEIGHT, FRONT_WIDTH, R_BODY_OPTICAL, FisheyeCamera
from lerobot_limo.gridmap import GridMap, robot_centric_cell_centers, robot_centric_crop

# --------------------------------------------------------------------------------------------------------
# GrandTour names (SPEC section 6)
# --------------------------------------------------------------------------------------------------------
CAMERA_NAMES = ("hdr_front", "hdr_left", "hdr_right")
IMAGE_TOPIC = "/boxi/hdr/{side}/image_raw/compressed"
CAMERA_INFO_TOPIC = "/boxi/hdr/{side}/camera_info"
DLIO_TOPIC = "/boxi/dlio/lidar_map_odometry"
STATE_TOPIC = "/anymal/state_estimator/odometry"
ELEVATION_TOPIC = "/anymal/elevation_mapping/elevation_map_raw"
COMMAND_TOPIC = "/anymal/twist_command"
TF_TOPIC = "/tf"
TF_STATIC_TOPIC = "/tf_static"

MAP_FRAME = "dlio_map"
ODOM_FRAME = "odom"
BASE_FRAME = "base"
BOX_FRAME = "box_base"
LIDAR_FRAME = "hesai_lidar"
FOOTPRINT_FRAME = "footprint"

BASE_HEIGHT_ABOVE_GROUND_M = 0.57
ELEVATION_LAYER = "elevation"
VARIANCE_LAYER = "variance"


# --------------------------------------------------------------------------------------------------------
# Rigid transforms
# --------------------------------------------------------------------------------------------------------
def make_transform(translation: Sequence[float], rotation: np.ndarray | None = None) -> np.ndarray:
    """A 4x4 homogeneous transform from a translation and an optional 3x3 rotation."""
    T = np.eye(4)
    if rotation is not None:
        T[:3, :3] = rotation
    T[:3, 3] = translation
    return T


def yaw_rotation(yaw: float) -> np.ndarray:
    c, s = math.cos(yaw), math.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def transform_to_xyz_quat(T: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Translation (3,) and quaternion (4,) ``x y z w`` of a 4x4 transform."""
    return T[:3, 3].copy(), Rotation.from_matrix(T[:3, :3]).as_quat()


def se2_to_transform(pose: Sequence[float], z: float = 0.0) -> np.ndarray:
    return make_transform((pose[0], pose[1], z), yaw_rotation(pose[2]))


# Static sensor frames. The chain base -> box_base -> {hesai_lidar, hdr_*} composes to the SPEC's figures:
# camera 0.43 m forward and 0.17 m up; LiDAR yawed +90 deg with a 0.38 m horizontal lever arm.
T_BASE_BOX = make_transform((-0.10, 0.0, 0.20))
T_BOX_LIDAR = make_transform((-0.25, 0.15, 0.11), yaw_rotation(math.pi / 2))
_CAMERA_MOUNTS = {
    # name: (translation in box_base, yaw of the viewing direction in base)
    "hdr_front": ((0.53, 0.0, -0.03), 0.0),
    "hdr_left": ((0.40, 0.12, -0.03), math.pi / 2),
    "hdr_right": ((0.40, -0.12, -0.03), -math.pi / 2),
}


def camera_mount(name: str) -> np.ndarray:
    """``T_box_camera`` of a camera's optical frame."""
    translation, yaw = _CAMERA_MOUNTS[name]
    return make_transform(translation, yaw_rotation(yaw) @ R_BODY_OPTICAL)


T_BASE_LIDAR = T_BASE_BOX @ T_BOX_LIDAR


def grandtour_camera(name: str = "hdr_front", image_hw: tuple[int, int] | None = None) -> FisheyeCamera:
    """A GrandTour HDR camera (the front calibration for all three here) on its synthetic mount."""
    if name not in _CAMERA_MOUNTS:
        raise ValueError(f"unknown camera {name!r}; expected one of {list(_CAMERA_MOUNTS)}")
    return FisheyeCamera.grandtour_intrinsics(name, image_hw, T_BASE_BOX @ camera_mount(name))


# --------------------------------------------------------------------------------------------------------
# World
# --------------------------------------------------------------------------------------------------------
@dataclass
class SyntheticWorld:
    """A height map in the ``dlio_map`` (world) frame with what the expert and the renderer need.

    ``height`` is ``(nx, ny)`` float32 indexed ``[x_idx, y_idx]``; ``origin_xy`` the corner of cell (0, 0);
    ``obstacle`` marks cells a legged robot must not enter (walls, boxes, drops higher than ~0.2 m);
    ``top_rgb``/``side_rgb`` are the colours of horizontal and vertical surfaces.
    """

    height: np.ndarray
    resolution: float
    origin_xy: tuple[float, float]
    obstacle: np.ndarray
    top_rgb: np.ndarray
    side_rgb: np.ndarray

    def gridmap(self) -> GridMap:
        return GridMap(self.height, self.resolution, self.origin_xy)

    @property
    def extent(self) -> tuple[float, float, float, float]:
        nx, ny = self.height.shape
        x0, y0 = self.origin_xy
        return x0, x0 + nx * self.resolution, y0, y0 + ny * self.resolution

    def clearance(self) -> np.ndarray:
        """Distance (m) from every cell centre to the nearest obstacle cell."""
        return ndimage.distance_transform_edt(~self.obstacle) * self.resolution


def _smooth_noise(rng: np.random.Generator, shape: tuple[int, int], cell: int) -> np.ndarray:
    """Value noise in [0, 1): a coarse random grid upsampled with cubic interpolation."""
    coarse = rng.random((shape[0] // cell + 3, shape[1] // cell + 3))
    fine = ndimage.zoom(coarse, cell, order=3)
    return np.clip(fine[: shape[0], : shape[1]], 0.0, 1.0)


def make_world(seed: int, size_m: float = 40.0, resolution: float = 0.04) -> SyntheticWorld:
    """A seeded procedural world: undulating ground, a perimeter wall, interior walls with doorways,
    boxes, steps and ramps. The world frame's origin is the map centre."""
    if size_m < 12.0:
        raise ValueError(f"world size must be at least 12 m, got {size_m}")
    rng = np.random.default_rng(seed)
    n = round(size_m / resolution)
    origin = (-n * resolution / 2.0, -n * resolution / 2.0)
    c = origin[0] + (np.arange(n) + 0.5) * resolution
    X, Y = np.meshgrid(c, c, indexing="ij")

    ground = np.zeros((n, n))
    for _ in range(4):  # gentle undulation, wavelengths 6-20 m
        k = 2 * np.pi / rng.uniform(6.0, 20.0)
        direction = rng.uniform(0, 2 * np.pi)
        ground += rng.uniform(0.02, 0.06) * np.sin(
            k * (np.cos(direction) * X + np.sin(direction) * Y) + rng.uniform(0, 2 * np.pi)
        )
    height = ground.copy()
    obstacle = np.zeros((n, n), bool)
    # Material ids: 0 ground, 1 wall, 2 box, 3 step, 4 ramp.
    material = np.zeros((n, n), np.uint8)
    tint = np.zeros((n, n), np.float32)  # per-object colour variation

    def rect(cx, cy, hx, hy, yaw=0.0):
        cs, sn = math.cos(yaw), math.sin(yaw)
        u = cs * (X - cx) + sn * (Y - cy)
        v = -sn * (X - cx) + cs * (Y - cy)
        return (np.abs(u) <= hx) & (np.abs(v) <= hy), u, v

    half = n * resolution / 2.0
    border = (np.abs(X) > half - 0.5) | (np.abs(Y) > half - 0.5)
    height[border] = ground[border] + 1.6
    obstacle |= border
    material[border] = 1

    # Keep the centre (the robot's start) clear.
    def near_start(cx, cy, r):
        return math.hypot(cx, cy) < r + 2.5

    # Interior walls with a doorway each (axis-aligned, 0.3 m thick, 1.2-2.0 m high).
    for k in range(int(rng.integers(3, 5))):
        horizontal = k % 2 == 0
        length = rng.uniform(8.0, min(16.0, size_m * 0.5))
        along = rng.uniform(-half + 2 + length / 2, half - 2 - length / 2)
        across = rng.uniform(-half + 3, half - 3)
        if abs(across) < 3.0:
            across = math.copysign(3.0 + abs(across), across if across != 0 else 1.0)
        cx, cy = (along, across) if horizontal else (across, along)
        hx, hy = (length / 2, 0.15) if horizontal else (0.15, length / 2)
        mask, u, v = rect(cx, cy, hx, hy)
        door_w = rng.uniform(2.0, 2.6)
        door_at = rng.uniform(-length / 2 + door_w, length / 2 - door_w)
        door = np.abs((u if horizontal else v) - door_at) < door_w / 2
        mask &= ~door
        h = rng.uniform(1.2, 2.0)
        height[mask] = ground[mask] + h
        obstacle |= mask
        material[mask] = 1
        tint[mask] = rng.uniform(-1, 1)

    # Boxes (rotated, 0.3-1.2 m high).
    area_scale = (size_m / 40.0) ** 2
    for _ in range(max(3, int(rng.integers(18, 28) * area_scale))):
        cx, cy = rng.uniform(-half + 2, half - 2, size=2)
        hx, hy = rng.uniform(0.25, 0.8, size=2)
        if near_start(cx, cy, max(hx, hy)):
            continue
        mask, _, _ = rect(cx, cy, hx, hy, rng.uniform(0, np.pi))
        height[mask] = ground[mask] + rng.uniform(0.3, 1.2)
        obstacle |= mask
        material[mask] = 2
        tint[mask] = rng.uniform(-1, 1)

    # Steps: platforms of one or two 0.12-0.15 m levels (climbable).
    for _ in range(int(rng.integers(2, 4))):
        cx, cy = rng.uniform(-half + 4, half - 4, size=2)
        if near_start(cx, cy, 2.5):
            continue
        yaw = rng.uniform(0, np.pi)
        step = rng.uniform(0.12, 0.15)
        for level, size in enumerate((rng.uniform(1.6, 2.5), rng.uniform(0.8, 1.2))):
            mask, _, _ = rect(cx, cy, size, size * 0.8, yaw)
            mask &= ~obstacle
            height[mask] = ground[mask] + step * (level + 1)
            material[mask] = 3
            tint[mask] = level

    # Ramps: a rise of 0.3-0.45 m over 3 m, a plateau and a descent (a traversable hill with steep sides).
    for _ in range(int(rng.integers(1, 3))):
        cx, cy = rng.uniform(-half + 5, half - 5, size=2)
        if near_start(cx, cy, 4.0):
            continue
        yaw = rng.uniform(0, np.pi)
        rise, run, top, width = rng.uniform(0.3, 0.45), 3.0, rng.uniform(1.0, 2.0), rng.uniform(1.6, 2.4)
        mask, u, _ = rect(cx, cy, run + top / 2, width / 2, yaw)
        mask &= ~obstacle
        profile = rise * np.clip((run + top / 2 - np.abs(u)) / run, 0.0, 1.0)
        height[mask] = ground[mask] + profile[mask]
        material[mask] = 4

    # Drops a legged robot should not take: local height range above 0.2 m.
    local_range = ndimage.maximum_filter(height, size=3) - ndimage.minimum_filter(height, size=3)
    obstacle |= local_range > 0.2
    height = (np.round(height * 1e4) / 1e4).astype(np.float32)  # 0.1 mm grid: exact float32 round trips

    top_rgb, side_rgb = _colour_world(rng, height, ground.astype(np.float32), material, tint, resolution)
    return SyntheticWorld(height, resolution, origin, obstacle, top_rgb, side_rgb)


def _colour_world(rng, height, ground, material, tint, resolution) -> tuple[np.ndarray, np.ndarray]:
    """Albedo by material and height, textured so that motion and distance are visible, and lit."""
    n = height.shape
    palette = np.array(
        [
            [95, 125, 60],  # ground: grass
            [150, 145, 140],  # wall: concrete
            [200, 110, 40],  # box: orange
            [175, 170, 160],  # step: light stone
            [185, 160, 95],  # ramp: sand
        ],
        np.float32,
    )
    base = palette[material]
    texture = (
        0.45 * _smooth_noise(rng, n, max(1, round(1.0 / resolution)))
        + 0.35 * _smooth_noise(rng, n, max(1, round(0.2 / resolution)))
        + 0.20 * rng.random(n)  # grain: gives nearby ground visible texture
    )
    # Dirt patches on the ground, hue shifts per object.
    dirt = _smooth_noise(rng, n, max(1, round(3.0 / resolution))) > 0.6
    ground_mask = material == 0
    base[ground_mask & dirt] = base[ground_mask & dirt] * 0.5 + np.array([120, 95, 65], np.float32) * 0.5
    box_mask = material == 2
    hue = np.stack([1 + 0.25 * tint, 1 - 0.2 * np.abs(tint), 1 - 0.25 * tint], axis=-1)
    base[box_mask] *= hue[box_mask]
    base *= (0.75 + 0.5 * texture)[..., None]
    # Colour also encodes height a little (higher is lighter).
    base *= (1.0 + 0.15 * np.clip(height - ground, 0.0, 2.0))[..., None]
    # Lambertian shading from the height-map normals.
    gx, gy = np.gradient(height.astype(np.float64), resolution)
    normal = np.stack([-gx, -gy, np.ones_like(gx)], axis=-1)
    normal /= np.linalg.norm(normal, axis=-1, keepdims=True)
    sun = np.array([0.4, 0.3, 0.87])
    sun /= np.linalg.norm(sun)
    light = 0.45 + 0.55 * np.clip(normal @ sun, 0.0, 1.0)
    top = np.clip(base * light[..., None], 0, 255).astype(np.uint8)
    side = np.clip(base * 0.62, 0, 255).astype(np.uint8)
    return top, side


# --------------------------------------------------------------------------------------------------------
# Expert (teleoperator-like driving)
# --------------------------------------------------------------------------------------------------------
@dataclass
class ExpertConfig:
    """How the synthetic operator drives.

    Args:
        rate_hz: integration rate of the ground-truth trajectory.
        speed_range_mps: forward speed per leg, drawn uniformly.
        max_turn_rate: turn-rate limit (rad/s).
        max_accel: forward acceleration limit (m/s^2).
        max_turn_accel: turn-rate change limit (rad/s^2).
        clearance_m: minimum distance of the planned path from any obstacle cell (the robot's footprint
            half-diagonal is 0.61 m).
        lookahead_m: pure-pursuit lookahead.
        stop_probability: chance of a stationary pause after reaching each goal.
        stop_duration_s: range of pause lengths.
        leg_length_m: straight-line distance range to the next goal.
        start_pause_s: the robot stands still this long at the start.
    """

    rate_hz: float = 200.0
    speed_range_mps: tuple[float, float] = (0.5, 1.0)
    max_turn_rate: float = 0.9
    max_accel: float = 0.7
    max_turn_accel: float = 2.5
    clearance_m: float = 0.8
    lookahead_m: float = 1.0
    stop_probability: float = 0.4
    stop_duration_s: tuple[float, float] = (1.5, 3.0)
    leg_length_m: tuple[float, float] = (6.0, 18.0)
    start_pause_s: float = 1.0


@dataclass
class ExpertTrajectory:
    """Ground-truth base motion in ``dlio_map``: times relative to the mission start, ``pose`` ``[x, y, yaw]``,
    base height ``z``, and the operator's commanded forward speed and turn rate."""

    t: np.ndarray
    pose: np.ndarray
    z: np.ndarray
    cmd_v: np.ndarray
    cmd_w: np.ndarray


class _CoarsePlanner:
    """Shortest paths with clearance on a coarse grid (Dijkstra in scipy), shortcut by line of sight."""

    def __init__(self, world: SyntheticWorld, clearance_m: float, cell_m: float = 0.2):
        self.world = world
        self.clearance = world.clearance()
        self.clearance_m = clearance_m
        step = max(1, round(cell_m / world.resolution))
        self.step = step
        self.cell_m = step * world.resolution
        # Coarse cell (a, b) samples the fine cell at its centre.
        fine_idx = np.arange(step // 2, world.height.shape[0], step)
        self.fine_idx = fine_idx
        clear = self.clearance[np.ix_(fine_idx, fine_idx)]
        self.free = clear >= clearance_m
        self.shape = self.free.shape
        n = self.free.size
        rows, cols, weights = [], [], []
        idx = np.arange(n).reshape(self.shape)
        for da, db in [(0, 1), (1, 0), (1, 1), (1, -1)]:
            a0, a1 = max(0, -da), self.shape[0] - max(0, da)
            b0, b1 = max(0, -db), self.shape[1] - max(0, db)
            src = idx[a0:a1, b0:b1]
            dst = idx[a0 + da : a1 + da, b0 + db : b1 + db]
            ok = self.free[a0:a1, b0:b1] & self.free[a0 + da : a1 + da, b0 + db : b1 + db]
            # Prefer the middle of free space: penalise low clearance.
            c_mid = 0.5 * (clear[a0:a1, b0:b1] + clear[a0 + da : a1 + da, b0 + db : b1 + db])
            w = math.hypot(da, db) * self.cell_m * (1.0 + 1.5 * np.clip(1.8 - c_mid, 0.0, None))
            rows.append(src[ok])
            cols.append(dst[ok])
            weights.append(w[ok])
        r, c, w = np.concatenate(rows), np.concatenate(cols), np.concatenate(weights)
        self.graph = csr_matrix((np.r_[w, w], (np.r_[r, c], np.r_[c, r])), shape=(n, n))
        labels, _ = ndimage.label(self.free)
        self.labels = labels

    def xy_of(self, ab: np.ndarray) -> np.ndarray:
        res, (x0, y0) = self.world.resolution, self.world.origin_xy
        fine = self.fine_idx[np.asarray(ab)]
        return np.stack([x0 + (fine[..., 0] + 0.5) * res, y0 + (fine[..., 1] + 0.5) * res], axis=-1)

    def cell_of(self, xy: np.ndarray) -> tuple[int, int]:
        res, (x0, y0) = self.world.resolution, self.world.origin_xy
        fine = np.floor((np.asarray(xy) - (x0, y0)) / res).astype(int)
        a, b = np.clip(np.round((fine - self.step // 2) / self.step).astype(int), 0, self.shape[0] - 1)
        return int(a), int(b)

    def clearance_at(self, xy: np.ndarray) -> np.ndarray:
        res, (x0, y0) = self.world.resolution, self.world.origin_xy
        ij = np.floor((np.asarray(xy) - (x0, y0)) / res).astype(int)
        ij = np.clip(ij, 0, np.array(self.clearance.shape) - 1)
        return self.clearance[ij[..., 0], ij[..., 1]]

    def segment_clear(self, p: np.ndarray, q: np.ndarray) -> bool:
        n = max(2, int(np.linalg.norm(q - p) / (self.world.resolution * 2)) + 1)
        pts = p + np.linspace(0, 1, n)[:, None] * (q - p)
        return bool(np.all(self.clearance_at(pts) >= self.clearance_m))

    def plan(self, start_xy: np.ndarray, goal_ab: tuple[int, int]) -> np.ndarray | None:
        sa = self.cell_of(start_xy)
        if not self.free[sa]:
            # Nudge to the nearest free coarse cell of the start's component.
            free_ab = np.argwhere(self.free)
            sa = tuple(free_ab[np.argmin(((free_ab - sa) ** 2).sum(1))])
        start = np.ravel_multi_index(sa, self.shape)
        goal = np.ravel_multi_index(goal_ab, self.shape)
        dist, pred = dijkstra(self.graph, indices=start, return_predecessors=True)
        if not np.isfinite(dist[goal]):
            return None
        chain = [goal]
        while chain[-1] != start:
            chain.append(pred[chain[-1]])
        cells = np.array(np.unravel_index(np.array(chain[::-1]), self.shape)).T
        points = np.vstack([start_xy[None], self.xy_of(cells)[1:]])
        # Greedy line-of-sight shortcuts, then dense resampling every 0.1 m.
        keep = [0]
        while keep[-1] < len(points) - 1:
            j = len(points) - 1
            while j > keep[-1] + 1 and not self.segment_clear(points[keep[-1]], points[j]):
                j -= 1
            keep.append(j)
        waypoints = points[keep]
        dense = [waypoints[0]]
        for p, q in zip(waypoints[:-1], waypoints[1:], strict=True):
            m = max(1, int(np.ceil(np.linalg.norm(q - p) / 0.1)))
            dense.extend(p + (q - p) * (k / m) for k in range(1, m + 1))
        return np.array(dense)


def drive_expert(
    world: SyntheticWorld, duration_s: float, seed: int, config: ExpertConfig | None = None
) -> ExpertTrajectory:
    """Simulate a teleoperator driving the world for ``duration_s`` seconds (unicycle, smooth, collision-free).

    The operator picks goals 6-18 m away in reachable free space, follows the clearance-aware shortest path
    with pure pursuit (slowing for turns, turning in place for sharp ones) and sometimes pauses.
    """
    cfg = config or ExpertConfig()
    rng = np.random.default_rng(seed + 7919)
    planner = _CoarsePlanner(world, cfg.clearance_m)
    dt = 1.0 / cfg.rate_hz
    n_steps = int(round(duration_s * cfg.rate_hz)) + 1

    # Start near the centre in the largest free component.
    sizes = np.bincount(planner.labels.ravel())
    sizes[0] = 0
    component = int(np.argmax(sizes))
    candidates = np.argwhere(planner.labels == component)
    centre_d = np.linalg.norm(planner.xy_of(candidates), axis=1)
    start_ab = candidates[np.argmin(centre_d + rng.uniform(0, 1.0, len(centre_d)))]
    x, y = planner.xy_of(start_ab)
    yaw = rng.uniform(-np.pi, np.pi)

    poses = np.zeros((n_steps, 3))
    cmd = np.zeros((n_steps, 2))
    v = w = 0.0
    path: np.ndarray | None = None
    path_i = 0
    pause_left = cfg.start_pause_s
    speed = rng.uniform(*cfg.speed_range_mps)

    def new_path(px, py):
        for _ in range(50):
            goal = candidates[rng.integers(len(candidates))]
            d = np.linalg.norm(planner.xy_of(goal) - (px, py))
            if cfg.leg_length_m[0] <= d <= cfg.leg_length_m[1]:
                p = planner.plan(np.array([px, py]), tuple(goal))
                if p is not None and len(p) > 2:
                    return p
        return None

    for k in range(n_steps):
        poses[k] = (x, y, yaw)
        if pause_left > 0:
            pause_left -= dt
            v_cmd = w_cmd = 0.0
        else:
            if path is None:
                path, path_i = new_path(x, y), 0
                speed = rng.uniform(*cfg.speed_range_mps)
                if path is None:  # nowhere to go: stand still
                    pause_left = 1.0
            if path is not None:
                # Advance along the path to the closest point, then look ahead.
                window = path[path_i : path_i + 40]
                path_i += int(np.argmin(np.hypot(window[:, 0] - x, window[:, 1] - y)))
                remaining = np.hypot(path[-1, 0] - x, path[-1, 1] - y)
                ahead = path_i + int(round(cfg.lookahead_m / 0.1))
                tx, ty = path[min(ahead, len(path) - 1)]
                heading_err = se2.wrap_angle(math.atan2(ty - y, tx - x) - yaw)
                if abs(heading_err) > 0.9:  # sharp turn: turn in place, as operators do
                    v_cmd = 0.0
                else:
                    v_cmd = speed * max(0.3, 1.0 - abs(heading_err) / 1.5)
                    v_cmd = min(v_cmd, max(0.25, remaining))  # ease into the goal
                w_cmd = float(np.clip(2.0 * heading_err, -cfg.max_turn_rate, cfg.max_turn_rate))
                if remaining < 0.25 or path_i >= len(path) - 1:
                    path = None
                    v_cmd = w_cmd = 0.0
                    if rng.random() < cfg.stop_probability:
                        pause_left = rng.uniform(*cfg.stop_duration_s)
            else:
                v_cmd = w_cmd = 0.0
        cmd[k] = (v_cmd, w_cmd)
        # Rate-limited response of the robot to the command (smooth SE(2) motion).
        v += float(np.clip(v_cmd - v, -cfg.max_accel * dt, cfg.max_accel * dt))
        w += float(np.clip(w_cmd - w, -cfg.max_turn_accel * dt, cfg.max_turn_accel * dt))
        x += v * math.cos(yaw) * dt
        y += v * math.sin(yaw) * dt
        yaw = se2.wrap_angle(yaw + w * dt)

    t = np.arange(n_steps) * dt
    ground = world.gridmap().sample(poses[:, :2], interpolate=True).astype(np.float64)
    # The base rides 0.57 m above the ground, low-passed over ~0.4 s (legs absorb steps).
    window = max(1, int(0.4 * cfg.rate_hz))
    z = ndimage.uniform_filter1d(ground, size=window, mode="nearest") + BASE_HEIGHT_ABOVE_GROUND_M
    return ExpertTrajectory(t, poses, z, cmd[:, 0], cmd[:, 1])


# --------------------------------------------------------------------------------------------------------
# Renderer
# --------------------------------------------------------------------------------------------------------
class HeightfieldRenderer:
    """Fisheye images of a :class:`SyntheticWorld` from a level camera (see the module docstring).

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


# --------------------------------------------------------------------------------------------------------
# Elevation mapping (what the robot has seen)
# --------------------------------------------------------------------------------------------------------
class _ElevationMapper:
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


# --------------------------------------------------------------------------------------------------------
# Mission generation
# --------------------------------------------------------------------------------------------------------
@dataclass
class SyntheticMissionConfig:
    """What :func:`generate_mission` writes.

    Args:
        duration_s: mission length.
        image_hw: camera image size (height, width); K is scaled from the 1920 x 1280 calibration.
        cameras: which HDR cameras to render ("hdr_front", "hdr_left", "hdr_right").
        camera_rate_hz, dlio_rate_hz, state_rate_hz, elevation_rate_hz, command_rate_hz: topic rates.
        world_size_m, world_resolution_m: the procedural world.
        elevation_size_m, elevation_resolution_m: the odom-aligned GridMap window around the robot.
        write_bags, write_zarr: which formats to write.
        zarr_packing: "folders" (extracted zarr groups and image folders), "tars" (only <topic>.tar, as on
            the hub) or "both".
        jpeg_quality: JPEG quality of the camera images.
        overwrite: replace an existing mission of the same name (otherwise refuse).
        show_progress: tqdm bars while rendering.
    """

    duration_s: float = 60.0
    image_hw: tuple[int, int] = (FRONT_HEIGHT, FRONT_WIDTH)
    cameras: tuple[str, ...] = ("hdr_front",)
    camera_rate_hz: float = 10.0
    dlio_rate_hz: float = 10.0
    state_rate_hz: float = 20.0
    elevation_rate_hz: float = 15.0
    command_rate_hz: float = 20.0
    world_size_m: float = 40.0
    world_resolution_m: float = 0.04
    elevation_size_m: float = 10.0
    elevation_resolution_m: float = 0.04
    write_bags: bool = True
    write_zarr: bool = True
    zarr_packing: str = "folders"
    jpeg_quality: int = 90
    overwrite: bool = False
    show_progress: bool = True
    expert: ExpertConfig = field(default_factory=ExpertConfig)

    def __post_init__(self):
        if self.duration_s < 5.0:
            raise ValueError(f"duration_s must be at least 5 s, got {self.duration_s}")
        unknown = [c for c in self.cameras if c not in CAMERA_NAMES]
        if unknown or not self.cameras or "hdr_front" not in self.cameras:
            raise ValueError(
                f"cameras must include 'hdr_front' and be among {CAMERA_NAMES}, got {self.cameras}"
            )
        if self.zarr_packing not in ("folders", "tars", "both"):
            raise ValueError(f"zarr_packing must be 'folders', 'tars' or 'both', got {self.zarr_packing!r}")
        for name in (
            "camera_rate_hz",
            "dlio_rate_hz",
            "state_rate_hz",
            "elevation_rate_hz",
            "command_rate_hz",
        ):
            if getattr(self, name) <= 0:
                raise ValueError(f"{name} must be positive, got {getattr(self, name)}")


@dataclass
class SyntheticMission:
    """Where a generated mission lies and what its truth is.

    ``bag_dir``/``zarr_dir`` are None when that format was not written. Times in ``trajectory_t`` and
    ``image_times`` are Unix seconds.
    """

    name: str
    bag_dir: Path | None
    zarr_dir: Path | None
    ground_truth_npz: Path
    ground_truth_json: Path
    world: SyntheticWorld
    trajectory_t: np.ndarray
    trajectory_pose: np.ndarray
    trajectory_z: np.ndarray
    image_times: dict[str, np.ndarray]
    cameras: dict[str, FisheyeCamera]
    T_map_odom: np.ndarray
    T_base_lidar: np.ndarray

    def base_pose_at(self, t: np.ndarray) -> np.ndarray:
        """Ground-truth base pose ``[x, y, yaw]`` in ``dlio_map`` at Unix times ``t`` (interpolated)."""
        return se2.interpolate_poses(self.trajectory_t, self.trajectory_pose, np.asarray(t, dtype=np.float64))


def mission_name_for(seed: int) -> str:
    """A GrandTour-style mission name (``YYYY-MM-DD-HH-MM-SS``), deterministic in the seed."""
    rng = np.random.default_rng(seed + 104729)
    start = datetime(2025, 1, 1, tzinfo=UTC).timestamp()
    stamp = start + int(rng.integers(0, 300 * 86400))
    return datetime.fromtimestamp(stamp, tz=UTC).strftime("%Y-%m-%d-%H-%M-%S")


def mission_start_time(name: str) -> float:
    """Unix seconds of a mission name ``YYYY-MM-DD-HH-MM-SS`` (read as UTC)."""
    try:
        return datetime.strptime(name, "%Y-%m-%d-%H-%M-%S").replace(tzinfo=UTC).timestamp()
    except ValueError:
        raise ValueError(f"mission name {name!r} is not of the GrandTour form YYYY-MM-DD-HH-MM-SS") from None


def _sample_times(t0: float, t1: float, rate_hz: float, phase_s: float) -> np.ndarray:
    n = int(np.floor((t1 - t0 - phase_s) * rate_hz)) + 1
    return t0 + phase_s + np.arange(max(n, 0)) / rate_hz


def _ns(t: float) -> int:
    return int(round(t * 1e9))


class _Bag:
    """A rosbag1 writer whose file order is receive-time order.

    Small bags buffer their messages and sort them on :meth:`write`; ``stream=True`` bags (images, elevation
    maps: the bulk of the data) are written as messages arrive, which must then be in time order, so memory
    stays bounded whatever the mission length.
    """

    def __init__(self, path: Path, typestore, compress: bool = False, stream: bool = False):
        self.path = path
        self.typestore = typestore
        self.compress = compress
        self.stream = stream
        self.messages: list[tuple[int, int, str, bytes]] = []  # (bag_ns, order, topic, raw)
        self.types: dict[str, tuple[str, int | None]] = {}
        self._writer: Bag1Writer | None = None
        self._connections: dict = {}
        self._last_ns = -1

    def _open(self) -> Bag1Writer:
        writer = Bag1Writer(self.path)
        if self.compress:
            writer.set_compression(Bag1Writer.CompressionFormat.LZ4)
        writer.open()
        return writer

    def _connection(self, writer: Bag1Writer, topic: str):
        if topic not in self._connections:
            msgtype, latch = self.types[topic]
            self._connections[topic] = writer.add_connection(
                topic, msgtype, typestore=self.typestore, latching=latch
            )
        return self._connections[topic]

    def add(self, topic: str, msgtype: str, msg, bag_ns: int, latching: bool = False):
        self.types.setdefault(topic, (msgtype, 1 if latching else None))
        raw = bytes(self.typestore.serialize_ros1(msg, msgtype))
        if not self.stream:
            self.messages.append((bag_ns, len(self.messages), topic, raw))
            return
        if bag_ns < self._last_ns:
            raise RuntimeError(f"{self.path.name}: streamed message on {topic} goes back in time")
        if self._writer is None:
            self._writer = self._open()
        self._writer.write(self._connection(self._writer, topic), bag_ns, raw)
        self._last_ns = bag_ns

    def write(self):
        """Finish the bag (sort and write buffered messages, or close the stream)."""
        if self.stream:
            if self._writer is None:
                self._writer = self._open()
            self._writer.close()
            self._writer = None
            return
        writer = self._open()
        try:
            for bag_ns, _, topic, raw in sorted(self.messages):
                writer.write(self._connection(writer, topic), bag_ns, raw)
        finally:
            writer.close()
        self.messages.clear()

    def abort(self):
        if self._writer is not None:
            self._writer.abort()
            self._writer = None


def _ros_pose(types, T: np.ndarray):
    xyz, q = transform_to_xyz_quat(T)
    return types["geometry_msgs/msg/Pose"](
        position=types["geometry_msgs/msg/Point"](x=float(xyz[0]), y=float(xyz[1]), z=float(xyz[2])),
        orientation=types["geometry_msgs/msg/Quaternion"](
            x=float(q[0]), y=float(q[1]), z=float(q[2]), w=float(q[3])
        ),
    )


def _ros_vector(types, v):
    return types["geometry_msgs/msg/Vector3"](x=float(v[0]), y=float(v[1]), z=float(v[2]))


def _transform_stamped(types, store, T: np.ndarray, parent: str, child: str, stamp_ns: int):
    xyz, q = transform_to_xyz_quat(T)
    return types["geometry_msgs/msg/TransformStamped"](
        header=make_header(store, stamp_ns, parent),
        child_frame_id=child,
        transform=types["geometry_msgs/msg/Transform"](
            translation=_ros_vector(types, xyz),
            rotation=types["geometry_msgs/msg/Quaternion"](
                x=float(q[0]), y=float(q[1]), z=float(q[2]), w=float(q[3])
            ),
        ),
    )


def _odometry(types, store, stamp_ns, seq, frame, child, T, lin, ang):
    cov = np.zeros(36)
    cov[[0, 7, 14, 21, 28, 35]] = [1e-4, 1e-4, 1e-4, 1e-5, 1e-5, 1e-5]
    return types["nav_msgs/msg/Odometry"](
        header=make_header(store, stamp_ns, frame, seq),
        child_frame_id=child,
        pose=types["geometry_msgs/msg/PoseWithCovariance"](pose=_ros_pose(types, T), covariance=cov),
        twist=types["geometry_msgs/msg/TwistWithCovariance"](
            twist=types["geometry_msgs/msg/Twist"](
                linear=_ros_vector(types, lin), angular=_ros_vector(types, ang)
            ),
            covariance=cov.copy(),
        ),
    )


def _pose_matrices(poses: np.ndarray, z: np.ndarray) -> np.ndarray:
    n = len(poses)
    T = np.tile(np.eye(4), (n, 1, 1))
    c, s = np.cos(poses[:, 2]), np.sin(poses[:, 2])
    T[:, 0, 0], T[:, 0, 1], T[:, 1, 0], T[:, 1, 1] = c, -s, s, c
    T[:, 0, 3], T[:, 1, 3], T[:, 2, 3] = poses[:, 0], poses[:, 1], z
    return T


def _body_velocity(traj: ExpertTrajectory, t_rel: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Base-frame linear and angular velocity at times ``t_rel`` from finite differences of the track."""
    dt = traj.t[1] - traj.t[0]
    dx = np.gradient(traj.pose[:, 0], dt)
    dy = np.gradient(traj.pose[:, 1], dt)
    dyaw = np.gradient(np.unwrap(traj.pose[:, 2]), dt)
    c, s = np.cos(traj.pose[:, 2]), np.sin(traj.pose[:, 2])
    vx, vy = c * dx + s * dy, -s * dx + c * dy
    lin = np.stack([np.interp(t_rel, traj.t, vx), np.interp(t_rel, traj.t, vy), np.zeros_like(t_rel)], -1)
    ang = np.stack([np.zeros_like(t_rel), np.zeros_like(t_rel), np.interp(t_rel, traj.t, dyaw)], -1)
    return lin, ang


def _interp_track(traj: ExpertTrajectory, t_rel: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    return se2.interpolate_poses(traj.t, traj.pose, t_rel), np.interp(t_rel, traj.t, traj.z)


def _write_zarr_group(path: Path, arrays: dict[str, np.ndarray], attrs: dict) -> None:
    import zarr

    group = zarr.open_group(str(path), mode="w", zarr_format=2)
    for name, data in arrays.items():
        chunks = (min(len(data), 64), *data.shape[1:]) if data.ndim > 1 else (min(len(data), 4096),)
        group.create_array(name, data=data, chunks=tuple(max(1, c) for c in chunks))
    group.attrs.update(attrs)


def _tar_folder(folder: Path, tar_path: Path) -> None:
    """Pack ``folder`` as ``<folder name>/...`` (what the hub's tars contain), deterministically."""
    with tarfile.open(tar_path, "w") as tar:
        for p in sorted(folder.rglob("*")):
            info = tar.gettarinfo(str(p), arcname=str(p.relative_to(folder.parent)))
            info.mtime, info.uid, info.gid, info.uname, info.gname = 0, 0, 0, "", ""
            if p.is_file():
                with p.open("rb") as f:
                    tar.addfile(info, f)
            else:
                tar.addfile(info)
        # An empty group folder still needs its own entry.
        if not any(folder.iterdir()):
            info = tar.gettarinfo(str(folder), arcname=folder.name)
            info.mtime = 0
            tar.addfile(info)


def generate_mission(
    output_dir: str | Path,
    seed: int = 0,
    name: str | None = None,
    config: SyntheticMissionConfig | None = None,
    world: SyntheticWorld | None = None,
    trajectory: ExpertTrajectory | None = None,
    **overrides,
) -> SyntheticMission:
    """Generate one synthetic GrandTour mission (bags, zarr and ground truth) under ``output_dir``.

    ``overrides`` set :class:`SyntheticMissionConfig` fields directly, e.g.
    ``generate_mission(out, seed=3, duration_s=20, image_hw=(320, 480))``. The mission is built in a
    temporary folder and moved into place at the end, so an interrupted run never leaves half a mission.
    ``world`` and ``trajectory`` replace the procedural world and the expert (tests build scenes whose
    answer is known by construction); a given trajectory sets the mission length.
    """
    cfg = config or SyntheticMissionConfig()
    if overrides:
        cfg = SyntheticMissionConfig(**{**cfg.__dict__, **overrides})
    output_dir = Path(output_dir)
    name = name or mission_name_for(seed)
    t0 = mission_start_time(name)
    targets = {
        "bags": output_dir / "bags" / name if cfg.write_bags else None,
        "zarr": output_dir / "zarr" / name if cfg.write_zarr else None,
        "gt_npz": output_dir / "ground_truth" / f"{name}.npz",
        "gt_json": output_dir / "ground_truth" / f"{name}.json",
    }
    existing = [str(p) for p in targets.values() if p is not None and p.exists()]
    if existing and not cfg.overwrite:
        raise FileExistsError(
            f"mission {name} already exists at {existing}; pass overwrite=True to replace it"
        )

    rng = np.random.default_rng(seed)
    world = world if world is not None else make_world(seed, cfg.world_size_m, cfg.world_resolution_m)
    traj = trajectory if trajectory is not None else drive_expert(world, cfg.duration_s, seed, cfg.expert)
    if len(traj.t) < 2 or traj.t[0] != 0.0 or np.any(np.diff(traj.t) <= 0):
        raise ValueError("trajectory times must start at 0 and increase strictly")
    t_end = float(traj.t[-1])
    # odom = dlio_map shifted and turned by a constant (a drift-free state estimator started elsewhere).
    odom_offset = np.array([rng.uniform(-15, 15), rng.uniform(-15, 15), rng.uniform(-np.pi, np.pi)])
    T_map_odom = se2_to_transform(odom_offset)
    T_odom_map = np.linalg.inv(T_map_odom)
    cameras = {c: grandtour_camera(c, cfg.image_hw) for c in cfg.cameras}

    # Topic times, relative to the mission start. Sensors start a little after the track and stop before
    # its end so every sensor time can be interpolated from the ground truth (and from DLIO).
    margin = 0.3
    t_dlio = _sample_times(0.0, t_end, cfg.dlio_rate_hz, 0.0)
    t_state = _sample_times(0.0, t_end, cfg.state_rate_hz, 0.0)
    t_cam = _sample_times(margin, t_end - margin, cfg.camera_rate_hz, 0.013)
    t_elev = _sample_times(0.0, t_end, cfg.elevation_rate_hz, 0.021)
    t_cmd = _sample_times(0.0, t_end, cfg.command_rate_hz, 0.004)

    store = ros1_typestore()
    types = store.types
    bags: dict[str, _Bag] = {}
    # Stage inside output_dir so the final moves are renames on one file system.
    output_dir.mkdir(parents=True, exist_ok=True)
    staging = Path(tempfile.mkdtemp(prefix=f".synth-{name}-", dir=output_dir))
    try:
        bag_dir = staging / "bags"
        zarr_dir = staging / "zarr"
        if cfg.write_bags:
            bag_dir.mkdir(parents=True)
            for b in ("dlio", "anymal_state", "anymal_command", "tf_minimal", "tf_model"):
                bags[b] = _Bag(bag_dir / f"{name}_{b}.bag", store)
            for c in cfg.cameras:
                bags[c] = _Bag(bag_dir / f"{name}_{c}.bag", store, stream=True)
            bags["anymal_elevation"] = _Bag(
                bag_dir / f"{name}_anymal_elevation.bag", store, compress=True, stream=True
            )

        # ---- poses -------------------------------------------------------------------------------------
        pose_dlio, z_dlio = _interp_track(traj, t_dlio)
        T_map_lidar = _pose_matrices(pose_dlio, z_dlio) @ T_BASE_LIDAR
        lin_b, ang_b = _body_velocity(traj, t_dlio)
        R_bl = T_BASE_LIDAR[:3, :3]
        lever = T_BASE_LIDAR[:3, 3]
        lin_lidar = (lin_b + np.cross(ang_b, lever)) @ R_bl  # R_bl^T v per row
        ang_lidar = ang_b @ R_bl
        pose_state, z_state = _interp_track(traj, t_state)
        T_odom_base = T_odom_map @ _pose_matrices(pose_state, z_state)
        lin_s, ang_s = _body_velocity(traj, t_state)

        if cfg.write_bags:
            for k, t in enumerate(t_dlio):
                stamp = _ns(t0 + t)
                msg = _odometry(
                    types, store, stamp, k, MAP_FRAME, LIDAR_FRAME, T_map_lidar[k], lin_lidar[k], ang_lidar[k]
                )
                bags["dlio"].add(DLIO_TOPIC, "nav_msgs/msg/Odometry", msg, stamp + 30_000_000)
                tf = types["tf2_msgs/msg/TFMessage"](
                    transforms=[_transform_stamped(types, store, T_map_odom, MAP_FRAME, ODOM_FRAME, stamp)]
                )
                bags["tf_minimal"].add(TF_TOPIC, "tf2_msgs/msg/TFMessage", tf, stamp + 1_000_000)
            for k, t in enumerate(t_state):
                stamp = _ns(t0 + t)
                msg = _odometry(
                    types, store, stamp, k, ODOM_FRAME, BASE_FRAME, T_odom_base[k], lin_s[k], ang_s[k]
                )
                bags["anymal_state"].add(STATE_TOPIC, "nav_msgs/msg/Odometry", msg, stamp + 2_000_000)
                tf = types["tf2_msgs/msg/TFMessage"](
                    transforms=[
                        _transform_stamped(types, store, T_odom_base[k], ODOM_FRAME, BASE_FRAME, stamp)
                    ]
                )
                bags["tf_minimal"].add(TF_TOPIC, "tf2_msgs/msg/TFMessage", tf, stamp + 1_000_000)
            v_cmd = np.interp(t_cmd, traj.t, traj.cmd_v)
            w_cmd = np.interp(t_cmd, traj.t, traj.cmd_w)
            for k, t in enumerate(t_cmd):
                stamp = _ns(t0 + t)
                msg = types["geometry_msgs/msg/TwistStamped"](
                    header=make_header(store, stamp, BASE_FRAME, k),
                    twist=types["geometry_msgs/msg/Twist"](
                        linear=_ros_vector(types, (v_cmd[k], 0, 0)),
                        angular=_ros_vector(types, (0, 0, w_cmd[k])),
                    ),
                )
                bags["anymal_command"].add(
                    COMMAND_TOPIC, "geometry_msgs/msg/TwistStamped", msg, stamp + 1_000_000
                )
            # Static transforms: sensor frames in tf_minimal, plus the model frames in tf_model.
            stamp0 = _ns(t0)
            static = [
                _transform_stamped(types, store, T_BASE_BOX, BASE_FRAME, BOX_FRAME, stamp0),
                _transform_stamped(types, store, T_BOX_LIDAR, BOX_FRAME, LIDAR_FRAME, stamp0),
                *[
                    _transform_stamped(types, store, camera_mount(c), BOX_FRAME, c, stamp0)
                    for c in CAMERA_NAMES
                ],
            ]
            bags["tf_minimal"].add(
                TF_STATIC_TOPIC,
                "tf2_msgs/msg/TFMessage",
                types["tf2_msgs/msg/TFMessage"](transforms=static),
                stamp0,
                latching=True,
            )
            model = [
                *static,
                _transform_stamped(
                    types,
                    store,
                    make_transform((0, 0, -BASE_HEIGHT_ABOVE_GROUND_M)),
                    BASE_FRAME,
                    FOOTPRINT_FRAME,
                    stamp0,
                ),
            ]
            bags["tf_model"].add(
                TF_STATIC_TOPIC,
                "tf2_msgs/msg/TFMessage",
                types["tf2_msgs/msg/TFMessage"](transforms=model),
                stamp0,
                latching=True,
            )

        # ---- elevation maps (bags: odom-aligned GridMaps; zarr: robot-centric crops) ---------------------
        mapper = _ElevationMapper(world, T_map_odom, cfg.elevation_resolution_m)
        n_cells = int(round(cfg.elevation_size_m / cfg.elevation_resolution_m))
        buffer_phase = rng.integers(0, n_cells, size=2)
        lidar_z_offset = T_BASE_LIDAR[2, 3]
        zarr_elevation = np.full((len(t_cam), 200, 200), np.nan, np.float32)
        world_map = world.gridmap()
        events = sorted([(t, 0, k) for k, t in enumerate(t_elev)] + [(t, 1, k) for k, t in enumerate(t_cam)])
        last_observed = -1e9
        for t, kind, k in events:
            pose, z = _interp_track(traj, np.array([t]))
            if t - last_observed >= 0.2 - 1e-9:  # LiDAR visibility integrated at 5 Hz
                lidar_map = se2.transform_points(pose, T_BASE_LIDAR[None, None, :2, 3]).reshape(2)
                lidar_odom = se2.relative(odom_offset[None], np.r_[lidar_map, 0.0][None])[0, :2]
                mapper.observe(lidar_odom, float(z[0] + lidar_z_offset))
                last_observed = t
            if kind == 1:
                crop = robot_centric_crop(world_map, pose[0])
                centres = se2.transform_points(pose, robot_centric_cell_centers().reshape(1, -1, 2))
                seen = mapper.seen_at_map_points(centres.reshape(200, 200, 2))
                zarr_elevation[k] = np.where(seen, crop, np.nan)
            elif cfg.write_bags:
                base_odom = se2.relative(odom_offset[None], pose)[0]
                heights, seen, g_start = mapper.window(base_odom[:2], n_cells)
                g_max = np.array(g_start) + n_cells - 1
                start = tuple(int(v) for v in (buffer_phase - g_max) % n_cells)
                variance = np.where(seen, np.float32(4e-4), np.nan).astype(np.float32)
                stamp = _ns(t0 + t)
                msg = encode_gridmap(
                    store,
                    {ELEVATION_LAYER: heights, VARIANCE_LAYER: variance},
                    cfg.elevation_resolution_m,
                    (g_start[0] * cfg.elevation_resolution_m, g_start[1] * cfg.elevation_resolution_m),
                    ODOM_FRAME,
                    stamp,
                    start_index=start,
                    seq=k,
                )
                bags["anymal_elevation"].add(
                    ELEVATION_TOPIC, "grid_map_msgs/msg/GridMap", msg, stamp + 50_000_000
                )

        # ---- images ------------------------------------------------------------------------------------
        image_dirs = {}
        if cfg.write_zarr:
            for c in cfg.cameras:
                image_dirs[c] = zarr_dir / name / "images" / c
                image_dirs[c].mkdir(parents=True)
        pose_cam, z_cam = _interp_track(traj, t_cam)
        for c, camera in cameras.items():
            renderer = HeightfieldRenderer(world, camera)
            side = c.removeprefix("hdr_")
            info = camera.camera_info()
            frames = tqdm(range(len(t_cam)), desc=f"{name} {c}", unit="frame", disable=not cfg.show_progress)
            for k in frames:
                jpeg = encode_jpeg(renderer.render(pose_cam[k], float(z_cam[k])), cfg.jpeg_quality)
                if cfg.write_zarr:
                    (image_dirs[c] / f"{k:06d}.jpeg").write_bytes(jpeg)
                if cfg.write_bags:
                    stamp = _ns(t0 + t_cam[k])
                    header = make_header(store, stamp, c, k)
                    img = types["sensor_msgs/msg/CompressedImage"](
                        header=header, format="bgr8; jpeg compressed bgr8", data=np.frombuffer(jpeg, np.uint8)
                    )
                    bags[c].add(
                        IMAGE_TOPIC.format(side=side),
                        "sensor_msgs/msg/CompressedImage",
                        img,
                        stamp + 20_000_000,
                    )
                    cinfo = types["sensor_msgs/msg/CameraInfo"](
                        header=make_header(store, stamp, c, k),
                        height=info["height"],
                        width=info["width"],
                        distortion_model=info["distortion_model"],
                        D=np.array(info["D"]),
                        K=np.array(info["K"]),
                        R=np.array(info["R"]),
                        P=np.array(info["P"]),
                        binning_x=0,
                        binning_y=0,
                        roi=types["sensor_msgs/msg/RegionOfInterest"](
                            x_offset=0, y_offset=0, height=0, width=0, do_rectify=False
                        ),
                    )
                    bags[c].add(
                        CAMERA_INFO_TOPIC.format(side=side),
                        "sensor_msgs/msg/CameraInfo",
                        cinfo,
                        stamp + 20_000_000,
                    )
            if cfg.write_bags:
                bags[c].write()  # images are the bulk of the data: flush per camera
        for b, bag in bags.items():
            if b not in cameras:
                bag.write()

        # ---- zarr --------------------------------------------------------------------------------------
        if cfg.write_zarr:
            _write_zarr_mission(
                zarr_dir / name,
                cfg,
                cameras,
                t0,
                t_cam,
                t_dlio,
                T_map_lidar,
                lin_lidar,
                ang_lidar,
                t_state,
                T_odom_base,
                lin_s,
                ang_s,
                zarr_elevation,
                name,
            )

        # ---- ground truth ------------------------------------------------------------------------------
        gt_dir = staging / "ground_truth"
        gt_dir.mkdir()
        image_times = {c: t0 + t_cam for c in cfg.cameras}
        np.savez_compressed(
            gt_dir / f"{name}.npz",
            world_height=world.height,
            world_obstacle=world.obstacle,
            world_resolution=np.float64(world.resolution),
            world_origin_xy=np.array(world.origin_xy),
            trajectory_t=t0 + traj.t,
            trajectory_pose=traj.pose,
            trajectory_z=traj.z,
            command_v=traj.cmd_v,
            command_w=traj.cmd_w,
            T_map_odom=T_map_odom,
            T_base_lidar=T_BASE_LIDAR,
            **{f"image_times_{c}": image_times[c] for c in cfg.cameras},
            **{f"T_base_{c}": cameras[c].T_base_camera for c in cfg.cameras},
        )
        summary = {
            "mission": name,
            "seed": seed,
            "start_time": t0,
            "duration_s": t_end,
            "frames": {
                "world": MAP_FRAME,
                "odom": ODOM_FRAME,
                "base": BASE_FRAME,
                "lidar": LIDAR_FRAME,
                "note": "dlio_map is the world frame; odom = dlio_map shifted by T_map_odom (no z offset)",
            },
            "T_map_odom": T_map_odom.tolist(),
            "odom_offset_xy_yaw": odom_offset.tolist(),
            "T_base_lidar": T_BASE_LIDAR.tolist(),
            "cameras": {
                c: {**cameras[c].camera_info(), "T_base_camera": cameras[c].T_base_camera.tolist()}
                for c in cameras
            },
            "topics": {
                "dlio": {
                    "topic": DLIO_TOPIC,
                    "rate_hz": cfg.dlio_rate_hz,
                    "frame_id": MAP_FRAME,
                    "child_frame_id": LIDAR_FRAME,
                },
                "anymal_state": {
                    "topic": STATE_TOPIC,
                    "rate_hz": cfg.state_rate_hz,
                    "frame_id": ODOM_FRAME,
                    "child_frame_id": BASE_FRAME,
                },
                "anymal_elevation": {
                    "topic": ELEVATION_TOPIC,
                    "rate_hz": cfg.elevation_rate_hz,
                    "frame_id": ODOM_FRAME,
                    "layers": [ELEVATION_LAYER, VARIANCE_LAYER],
                    "size_m": cfg.elevation_size_m,
                    "resolution_m": cfg.elevation_resolution_m,
                },
                "anymal_command": {
                    "topic": COMMAND_TOPIC,
                    "rate_hz": cfg.command_rate_hz,
                    "frame_id": BASE_FRAME,
                },
                **{
                    c: {
                        "topic": IMAGE_TOPIC.format(side=c.removeprefix("hdr_")),
                        "rate_hz": cfg.camera_rate_hz,
                        "frame_id": c,
                    }
                    for c in cfg.cameras
                },
            },
            "files": {
                "bags": str(targets["bags"]) if targets["bags"] else None,
                "zarr": str(targets["zarr"]) if targets["zarr"] else None,
            },
            "ground_truth_keys": {
                "world_height": "(nx, ny) float32 heights in dlio_map, [x_idx, y_idx], cell (0,0) corner at world_origin_xy",
                "world_obstacle": "(nx, ny) bool, cells the expert must not enter",
                "trajectory_t": "(N,) Unix seconds, expert rate",
                "trajectory_pose": "(N, 3) base [x, y, yaw] in dlio_map",
                "trajectory_z": "(N,) base height in dlio_map",
                "image_times_<camera>": "(M,) Unix seconds of each image (header.stamp; zarr timestamp)",
                "T_map_odom": "4x4 pose of odom in dlio_map",
                "T_base_lidar": "4x4 pose of hesai_lidar in base",
                "T_base_<camera>": "4x4 pose of the camera optical frame in base",
            },
            "config": {k: v for k, v in cfg.__dict__.items() if k != "expert"}
            | {"expert": cfg.expert.__dict__},
        }
        (gt_dir / f"{name}.json").write_text(json.dumps(summary, indent=2, default=_json_default))

        # ---- move into place ---------------------------------------------------------------------------
        for key, src in (("bags", bag_dir), ("zarr", zarr_dir / name)):
            if targets[key] is not None:
                _replace(src, targets[key])
        for key, src in (("gt_npz", gt_dir / f"{name}.npz"), ("gt_json", gt_dir / f"{name}.json")):
            _replace(src, targets[key])
    finally:
        for bag in bags.values():
            bag.abort()  # no-op unless an error left a streamed bag open
        shutil.rmtree(staging, ignore_errors=True)

    return SyntheticMission(
        name=name,
        bag_dir=targets["bags"],
        zarr_dir=targets["zarr"],
        ground_truth_npz=targets["gt_npz"],
        ground_truth_json=targets["gt_json"],
        world=world,
        trajectory_t=t0 + traj.t,
        trajectory_pose=traj.pose,
        trajectory_z=traj.z,
        image_times={c: t0 + t_cam for c in cfg.cameras},
        cameras=cameras,
        T_map_odom=T_map_odom,
        T_base_lidar=T_BASE_LIDAR,
    )


def _json_default(o):
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, Path):
        return str(o)
    raise TypeError(f"not JSON serialisable: {type(o)}")


def _replace(src: Path, dst: Path) -> None:
    dst.parent.mkdir(parents=True, exist_ok=True)
    if dst.exists():
        shutil.rmtree(dst) if dst.is_dir() else dst.unlink()
    os.replace(src, dst)


def _write_zarr_mission(
    mission_dir: Path,
    cfg,
    cameras,
    t0,
    t_cam,
    t_dlio,
    T_map_lidar,
    lin_lidar,
    ang_lidar,
    t_state,
    T_odom_base,
    lin_s,
    ang_s,
    elevation,
    name,
) -> None:
    data = mission_dir / "data"
    data.mkdir(parents=True, exist_ok=True)
    seq = np.arange(len(t_cam), dtype=np.int64)
    for c, camera in cameras.items():
        _write_zarr_group(
            data / c,
            {"timestamp": t0 + t_cam, "sequence_id": seq},
            {
                "topic": IMAGE_TOPIC.format(side=c.removeprefix("hdr_")),
                "frame_id": c,
                "camera_info": camera.camera_info(),
                "transform": _transform_attr(camera.T_base_camera, BASE_FRAME, c),
            },
        )

    def odometry_arrays(t, T, lin, ang):
        pos, quat = T[:, :3, 3], Rotation.from_matrix(T[:, :3, :3]).as_quat()
        return {
            "timestamp": t0 + t,
            "sequence_id": np.arange(len(t), dtype=np.int64),
            "pose_pos": pos,
            "pose_orien": quat,
            "twist_linear": lin,
            "twist_angular": ang,
        }

    _write_zarr_group(
        data / "dlio_map_odometry",
        odometry_arrays(t_dlio, T_map_lidar, lin_lidar, ang_lidar),
        {
            "topic": DLIO_TOPIC,
            "frame_id": MAP_FRAME,
            "child_frame_id": LIDAR_FRAME,
            "transform": _transform_attr(T_BASE_LIDAR, BASE_FRAME, LIDAR_FRAME),
        },
    )
    _write_zarr_group(
        data / "anymal_state_odometry",
        odometry_arrays(t_state, T_odom_base, lin_s, ang_s),
        {"topic": STATE_TOPIC, "frame_id": ODOM_FRAME, "child_frame_id": BASE_FRAME},
    )
    _write_zarr_group(
        data / "elevation_map",
        {"timestamp": t0 + t_cam, "sequence_id": seq, "elevation": elevation},
        {
            "frame_id": BASE_FRAME,
            "description": "robot-centric, yaw-aligned elevation in the dlio_map height datum, one per "
            "hdr_front frame; [x_idx, y_idx], 200 x 200 cells of 0.04 m, cell (0, 0) at (-4 m, -4 m); NaN unknown",
            "resolution": 0.04,
            "image_topic": "hdr_front",
        },
    )
    meta = mission_dir / "metadata"
    meta.mkdir(exist_ok=True)
    (meta / "mission.yaml").write_text(
        yaml.safe_dump(
            {
                "mission": name,
                "synthetic": True,
                "start_time": float(t0),
                "end_time": float(t0 + max(t_dlio[-1], t_state[-1])),
                "topics": sorted(p.name for p in data.iterdir()),
            },
            sort_keys=False,
        )
    )
    static = {
        f"{BASE_FRAME}->{BOX_FRAME}": _transform_attr(T_BASE_BOX, BASE_FRAME, BOX_FRAME),
        f"{BOX_FRAME}->{LIDAR_FRAME}": _transform_attr(T_BOX_LIDAR, BOX_FRAME, LIDAR_FRAME),
        **{f"{BOX_FRAME}->{c}": _transform_attr(camera_mount(c), BOX_FRAME, c) for c in CAMERA_NAMES},
    }
    (meta / "tf_static.yaml").write_text(yaml.safe_dump(static, sort_keys=False))

    if cfg.zarr_packing in ("tars", "both"):
        for parent in (data, mission_dir / "images"):
            for folder in sorted(p for p in parent.iterdir() if p.is_dir()):
                _tar_folder(folder, parent / f"{folder.name}.tar")
                if cfg.zarr_packing == "tars":
                    shutil.rmtree(folder)


def _transform_attr(T: np.ndarray, parent: str, child: str) -> dict:
    xyz, q = transform_to_xyz_quat(T)
    return {"parent": parent, "child": child, "translation": xyz.tolist(), "rotation_xyzw": q.tolist()}


def generate_missions(
    output_dir: str | Path,
    missions: int = 2,
    seed: int = 0,
    config: SyntheticMissionConfig | None = None,
    **overrides,
) -> list[SyntheticMission]:
    """Generate ``missions`` missions with seeds ``seed, seed + 1, ...`` (distinct worlds and names)."""
    if missions < 1:
        raise ValueError(f"missions must be at least 1, got {missions}")
    return [generate_mission(output_dir, seed=seed + i, config=config, **overrides) for i in range(missions)]


@dataclass
class GroundTruth:
    """The contents of ``ground_truth/<mission>.npz`` (see the JSON's ``ground_truth_keys``)."""

    world: GridMap
    world_obstacle: np.ndarray
    trajectory_t: np.ndarray
    trajectory_pose: np.ndarray
    trajectory_z: np.ndarray
    image_times: dict[str, np.ndarray]
    T_map_odom: np.ndarray
    T_base_lidar: np.ndarray
    T_base_camera: dict[str, np.ndarray]

    def base_pose_at(self, t: np.ndarray) -> np.ndarray:
        return se2.interpolate_poses(self.trajectory_t, self.trajectory_pose, np.asarray(t, dtype=np.float64))


def load_ground_truth(path: str | Path) -> GroundTruth:
    """Read ``ground_truth/<mission>.npz`` written by :func:`generate_mission`."""
    with np.load(path) as f:
        d = {k: f[k] for k in f.files}
    return GroundTruth(
        world=GridMap(d["world_height"], float(d["world_resolution"]), tuple(d["world_origin_xy"].tolist())),
        world_obstacle=d["world_obstacle"],
        trajectory_t=d["trajectory_t"],
        trajectory_pose=d["trajectory_pose"],
        trajectory_z=d["trajectory_z"],
        image_times={k.removeprefix("image_times_"): v for k, v in d.items() if k.startswith("image_times_")},
        T_map_odom=d["T_map_odom"],
        T_base_lidar=d["T_base_lidar"],
        T_base_camera={k.removeprefix("T_base_"): v for k, v in d.items() if k.startswith("T_base_hdr")},
    )

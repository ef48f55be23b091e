"""Procedural worlds: a height map with obstacles and colours, seeded and reproducible to the bit.

A world is undulating ground inside a perimeter wall, with interior walls (each with a doorway), boxes,
climbable steps and ramps. :class:`WorldConfig` holds the knobs (size, resolution, how many of each
object); the same seed and config always give the same world. Heights are in the world (``dlio_map``)
frame, indexed ``[x_idx, y_idx]`` as every :class:`~lerobot_limo.gridmap.GridMap`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from lerobot_limo.gridmap import GridMap

# Difficulty presets (docs/DESIGN.md 5). "mixed" is calibrated on the paper's straight-line baseline: on the
# labeller's D_GEO goals along the teleop expert's drive, kept where the oracle planner reaches them (the
# open-loop evaluation), a straight line collides on 15-30 % of goals (paper table II: 23.1 % on D_AUG goals);
# benchmarks/world_calibration.py measures it, benchmarks/RESULTS.md ("World calibration") has the numbers.
DIFFICULTIES = ("open", "mixed", "cluttered")
_PRESETS: dict[str, dict] = {
    "open": {  # flat ground inside the perimeter wall, nothing else
        "ground_undulation_m": (0.0, 0.0),
        "interior_walls": (0, 0),
        "doorway_width_m": (2.0, 2.6),
        "boxes_per_1600m2": (0, 0),
        "steps": (0, 0),
        "ramps": (0, 0),
    },
    "mixed": {
        "ground_undulation_m": (0.02, 0.06),
        "interior_walls": (3, 5),
        "doorway_width_m": (2.0, 2.6),
        "boxes_per_1600m2": (100, 140),
        "steps": (2, 4),
        "ramps": (1, 3),
    },
    "cluttered": {
        "ground_undulation_m": (0.02, 0.06),
        "interior_walls": (5, 8),
        "doorway_width_m": (1.5, 2.1),
        "boxes_per_1600m2": (150, 200),
        "steps": (3, 5),
        "ramps": (2, 4),
    },
}


@dataclass
class WorldConfig:
    """What :func:`make_world` builds.

    ``difficulty`` picks a preset for every knob left unset (None); a knob given explicitly wins over it.

    Args:
        size_m: side length of the square world (at least 12 m); the world frame's origin is its centre.
        resolution_m: cell size of the height map.
        difficulty: "open" (flat ground, no obstacle inside the perimeter wall), "mixed" (3-4 walls with
            doorways, about 120 boxes per 40 m x 40 m, steps and ramps: a straight line meets an obstacle on
            about a quarter of the evaluation's goals, as in the paper) or "cluttered" (5-7 walls with narrower
            doorways, about 1.5x the boxes, more steps and ramps).
        ground_undulation_m: range of the amplitude of each of the 4 ground undulations (wavelengths
            6-20 m); (0, 0) is flat.
        interior_walls: range [low, high) of the number of interior walls (0.3 m thick, 1.2-2.0 m high,
            one doorway each); (n, n) means exactly n.
        doorway_width_m: range of the doorway widths (the robot is 0.52 m wide, 1.1 m long).
        boxes_per_1600m2: range [low, high) of boxes (0.3-1.2 m high) per 40 m x 40 m, scaled by area (at
            least 3 unless the range is (0, 0)).
        steps: range [low, high) of step platforms (one or two 0.12-0.15 m levels: climbable).
        ramps: range [low, high) of ramps (a 0.3-0.45 m rise over 3 m, a plateau, a descent).
    """

    size_m: float = 40.0
    resolution_m: float = 0.04
    difficulty: str = "mixed"
    ground_undulation_m: tuple[float, float] | None = None
    interior_walls: tuple[int, int] | None = None
    doorway_width_m: tuple[float, float] | None = None
    boxes_per_1600m2: tuple[int, int] | None = None
    steps: tuple[int, int] | None = None
    ramps: tuple[int, int] | None = None

    def __post_init__(self):
        if self.size_m < 12.0:
            raise ValueError(f"world size must be at least 12 m, got {self.size_m}")
        if self.resolution_m <= 0:
            raise ValueError(f"world resolution must be positive, got {self.resolution_m}")
        if self.difficulty not in _PRESETS:
            raise ValueError(f"world difficulty={self.difficulty!r}; expected one of {DIFFICULTIES}")
        for name, value in _PRESETS[self.difficulty].items():
            if getattr(self, name) is None:
                setattr(self, name, value)
        for name in (
            "ground_undulation_m",
            "interior_walls",
            "doorway_width_m",
            "boxes_per_1600m2",
            "steps",
            "ramps",
        ):
            low, high = getattr(self, name)
            if not 0 <= low <= high:
                raise ValueError(
                    f"{name} must be a range [low, high) with 0 <= low <= high, got {(low, high)}"
                )
        if self.doorway_width_m[0] <= 0:
            raise ValueError(f"doorway_width_m must be positive, got {self.doorway_width_m}")


def _count(rng: np.random.Generator, bounds: tuple[int, int]) -> int:
    """A draw from [low, high), or exactly ``low`` when the range is empty (low == high)."""
    low, high = bounds
    return int(rng.integers(low, high)) if high > low else int(low)


@dataclass
class SyntheticWorld(GridMap):
    """A height map (``data``, ``(nx, ny)`` float32 in the ``dlio_map`` frame) with what the expert and the
    renderer need: ``obstacle`` marks cells a legged robot must not enter (walls, boxes, drops higher than
    ~0.2 m); ``top_rgb``/``side_rgb`` are the colours of horizontal and vertical surfaces (None for a world
    loaded from ground truth, which stores no colours: such a world cannot be rendered).
    """

    obstacle: np.ndarray
    top_rgb: np.ndarray | None = None
    side_rgb: np.ndarray | None = None

    @property
    def height(self) -> np.ndarray:
        """The height map (the same array as ``data``)."""
        return self.data

    def gridmap(self) -> GridMap:
        """The height map as a plain :class:`GridMap`."""
        return GridMap(self.data, self.resolution, self.origin_xy)

    @property
    def extent(self) -> tuple[float, float, float, float]:
        nx, ny = self.data.shape
        x0, y0 = self.origin_xy
        return x0, x0 + nx * self.resolution, y0, y0 + ny * self.resolution

    def map_rgb(self) -> np.ndarray:
        """The top colours ``(nx, ny, 3)`` uint8 with obstacle cells darkened: the map of bird's-eye views."""
        rgb = self.top_rgb.copy()
        rgb[self.obstacle] = (rgb[self.obstacle] * 0.45).astype(np.uint8)
        return rgb

    def clearance(self) -> np.ndarray:
        """Distance (m) from every cell centre to the nearest obstacle cell."""
        from scipy import ndimage  # here: scipy is slow to import, and limo-synth --help needs none

        return ndimage.distance_transform_edt(~self.obstacle) * self.resolution


def _smooth_noise(rng: np.random.Generator, shape: tuple[int, int], cell: int) -> np.ndarray:
    """Value noise in [0, 1): a coarse random grid upsampled with cubic interpolation."""
    coarse = rng.random((shape[0] // cell + 3, shape[1] // cell + 3))
    from scipy import ndimage

    fine = ndimage.zoom(coarse, cell, order=3)
    return np.clip(fine[: shape[0], : shape[1]], 0.0, 1.0)


def make_world(seed: int, config: WorldConfig | None = None) -> SyntheticWorld:
    """A seeded procedural world: undulating ground, a perimeter wall, interior walls with doorways,
    boxes, steps and ramps, as many as ``config`` (its difficulty preset) asks. The world frame's origin is
    the map centre."""
    cfg = config or WorldConfig()
    size_m, resolution = cfg.size_m, cfg.resolution_m
    rng = np.random.default_rng(seed)
    n = round(size_m / resolution)
    origin = (-n * resolution / 2.0, -n * resolution / 2.0)
    c = origin[0] + (np.arange(n) + 0.5) * resolution
    X, Y = np.meshgrid(c, c, indexing="ij")

    ground = np.zeros((n, n))
    for _ in range(4):  # gentle undulation, wavelengths 6-20 m
        k = 2 * np.pi / rng.uniform(6.0, 20.0)
        direction = rng.uniform(0, 2 * np.pi)
        ground += rng.uniform(*cfg.ground_undulation_m) * np.sin(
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
    for k in range(_count(rng, cfg.interior_walls)):
        horizontal = k % 2 == 0
        length = rng.uniform(8.0, min(16.0, size_m * 0.5))
        along = rng.uniform(-half + 2 + length / 2, half - 2 - length / 2)
        across = rng.uniform(-half + 3, half - 3)
        if abs(across) < 3.0:
            across = math.copysign(3.0 + abs(across), across if across != 0 else 1.0)
        cx, cy = (along, across) if horizontal else (across, along)
        hx, hy = (length / 2, 0.15) if horizontal else (0.15, length / 2)
        mask, u, v = rect(cx, cy, hx, hy)
        door_w = rng.uniform(*cfg.doorway_width_m)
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
    n_boxes = int(_count(rng, cfg.boxes_per_1600m2) * area_scale)
    for _ in range(max(3, n_boxes) if cfg.boxes_per_1600m2[1] > 0 else 0):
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
    for _ in range(_count(rng, cfg.steps)):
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
    for _ in range(_count(rng, cfg.ramps)):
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
    from scipy import ndimage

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

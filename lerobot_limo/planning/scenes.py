"""Procedural robot-centric elevation maps for tests and benchmarks (no data needed).

Maps are ``(200, 200)`` float32, indexed ``[x_idx, y_idx]`` with the corner at (-4 m, -4 m), 4 cm cells,
NaN unknown. Shapes are placed in metres in the robot frame. `random_scene` mixes walls with doorways,
boxes, steps, ramps, gentle noise and unknown patches (kept away from the robot, so the released frame
rule keeps the frame), and always leaves the robot's own footprint free.
"""

from __future__ import annotations

import numpy as np

from lerobot_limo.gridmap import MAP_HALF_EXTENT_M, MAP_RESOLUTION_M, MAP_SIZE_CELLS


def _cells(lo_m: float, hi_m: float) -> slice:
    a = int(np.clip(np.floor((lo_m + MAP_HALF_EXTENT_M) / MAP_RESOLUTION_M), 0, MAP_SIZE_CELLS))
    b = int(np.clip(np.ceil((hi_m + MAP_HALF_EXTENT_M) / MAP_RESOLUTION_M), 0, MAP_SIZE_CELLS))
    return slice(a, b)


def flat_map(height: float = 0.0) -> np.ndarray:
    return np.full((MAP_SIZE_CELLS, MAP_SIZE_CELLS), height, dtype=np.float32)


def add_box(z: np.ndarray, x: tuple[float, float], y: tuple[float, float], height: float) -> np.ndarray:
    """Raise the rectangle x0..x1, y0..y1 (m) to ``height`` above its current level."""
    z[_cells(*x), _cells(*y)] += height
    return z


def add_wall(
    z: np.ndarray,
    x: float,
    thickness: float = 0.2,
    height: float = 1.0,
    doors: list[tuple[float, float]] = (),
) -> np.ndarray:
    """A wall across the map at x (m), with door openings ``[(y0, y1), ...]``."""
    block = np.zeros_like(z)
    block[_cells(x, x + thickness), :] = height
    for y0, y1 in doors:
        block[_cells(x, x + thickness), _cells(y0, y1)] = 0.0
    z += block
    return z


def add_ramp(z: np.ndarray, x: tuple[float, float], y: tuple[float, float], slope_rad: float) -> np.ndarray:
    """A ramp rising along +x over x0..x1 and staying at its top height beyond, within y0..y1."""
    xs = (np.arange(MAP_SIZE_CELLS) + 0.5) * MAP_RESOLUTION_M - MAP_HALF_EXTENT_M
    rise = np.clip(xs - x[0], 0.0, x[1] - x[0]) * np.tan(slope_rad)
    z[:, _cells(*y)] += rise[:, None].astype(np.float32)
    return z


def add_unknown(z: np.ndarray, x: tuple[float, float], y: tuple[float, float]) -> np.ndarray:
    z[_cells(*x), _cells(*y)] = np.nan
    return z


def random_scene(rng: np.random.Generator) -> np.ndarray:
    """One procedural scene: a few of walls with doorways, boxes, steps, ramps and unknown patches."""
    z = flat_map()
    z += rng.normal(0.0, 0.004, z.shape).astype(np.float32)  # sensor noise, well below roughness limits
    if rng.random() < 0.6:
        wx = rng.uniform(1.0, 3.0)
        n_doors = int(rng.integers(0, 3))
        centres, widths = rng.uniform(-3, 3, n_doors), rng.uniform(0.8, 1.5, n_doors)
        doors = [(c - w / 2, c + w / 2) for c, w in zip(centres, widths, strict=True)]
        add_wall(z, wx, thickness=rng.uniform(0.1, 0.3), height=rng.uniform(0.5, 1.5), doors=doors)
    for _ in range(int(rng.integers(1, 6))):
        cx, cy = rng.uniform(-3.5, 3.8), rng.uniform(-3.8, 3.8)
        sx, sy = rng.uniform(0.2, 1.2, 2)
        if abs(cx) < 0.7 + sx / 2 and abs(cy) < 0.4 + sy / 2:
            continue  # keep the robot free
        add_box(z, (cx - sx / 2, cx + sx / 2), (cy - sy / 2, cy + sy / 2), rng.uniform(0.25, 1.0))
    if rng.random() < 0.4:
        x0 = rng.uniform(0.8, 3.0)
        y0 = rng.uniform(-3.5, 1.0)
        add_box(z, (x0, 4.0), (y0, y0 + rng.uniform(1.0, 3.0)), rng.uniform(0.05, 0.3))  # a step up
    if rng.random() < 0.3:
        x0 = rng.uniform(0.8, 2.5)
        y0 = rng.uniform(-3.0, 1.5)
        add_ramp(z, (x0, x0 + 1.0), (y0, y0 + 1.5), rng.uniform(0.1, 0.9))
    for _ in range(int(rng.integers(0, 3))):
        cx, cy = rng.uniform(-4, 4), rng.uniform(-4, 4)
        if np.hypot(cx, cy) < 1.2:
            continue
        r = rng.uniform(0.2, 1.0)
        add_unknown(z, (cx - r, cx + r), (cy - r, cy + r))
    return z


def benchmark_scenes(seed: int, num_maps: int) -> np.ndarray:
    """``(num_maps, 200, 200)`` procedural scenes, fixed by ``seed``."""
    rng = np.random.default_rng(seed)
    return np.stack([random_scene(rng) for _ in range(num_maps)])

"""Navigation metrics of docs/DESIGN.md section 5, batched over problems (torch tensors, any device).

- success: the final waypoint lies within 1 m geodesic distance of the goal and the path has no collision;
- collision: some waypoint's centre lies on an obstacle cell of the traversability-derived grid;
- SPL = mean_i S_i l_i / max(p_i, l_i), l_i the geodesic start-to-goal distance, p_i the path length (sum
  of distances between consecutive waypoints).

Grids are robot-centric ``(B, H, W)`` maps indexed ``[x_idx, y_idx]`` with the corner at (-H res / 2, ...).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch


def cell_indices(xy: torch.Tensor, resolution: float, size: int) -> tuple[torch.Tensor, torch.Tensor]:
    """Cells ``(..., 2)`` of robot-centric points ``(..., 2)`` and whether they lie on the map."""
    ij = torch.floor((xy + size * resolution / 2) / resolution).long()
    inside = ((ij >= 0) & (ij < size)).all(dim=-1)
    return ij.clamp(0, size - 1), inside


def lookup(grid: torch.Tensor, xy: torch.Tensor, resolution: float) -> torch.Tensor:
    """Values of ``grid (B, H, W)`` at points ``(B, ..., 2)`` (nearest cell, clamped onto the map)."""
    b, h, w = grid.shape
    if h != w:
        raise ValueError(f"robot-centric grids are square, got {(h, w)}")
    ij, _ = cell_indices(xy, resolution, h)
    flat = (ij[..., 0] * w + ij[..., 1]).reshape(b, -1)
    return torch.gather(grid.reshape(b, -1), 1, flat).view(ij.shape[:-1])


def geodesic_distance_to_goal(
    distance_field: torch.Tensor, xy: torch.Tensor, goal_xy: torch.Tensor, resolution: float
) -> torch.Tensor:
    """max(Euclidean, geodesic) distance ``(B, ...)`` from points ``(B, ..., 2)`` to goals ``(B, 2)``.

    ``distance_field (B, H, W)`` holds the geodesic distance to each goal (e.g.
    `lerobot_limo.planning.goal_distance_field(...).field`).
    """
    goal = goal_xy.view(goal_xy.shape[0], *([1] * (xy.dim() - 2)), 2)
    euclid = torch.linalg.vector_norm(xy - goal, dim=-1)
    return torch.maximum(euclid, lookup(distance_field, xy, resolution))


def path_length(paths: torch.Tensor, start: torch.Tensor | None = None) -> torch.Tensor:
    """Sum of distances between consecutive waypoints ``(B, N, >=2) -> (B,)``; with ``start (B, >=2)``
    the segment from the start to the first waypoint is included."""
    xy = paths[..., :2]
    if start is not None:
        xy = torch.cat([start[:, None, :2], xy], dim=1)
    return torch.linalg.vector_norm(xy[:, 1:] - xy[:, :-1], dim=-1).sum(dim=-1)


def lateral_offsets(paths: torch.Tensor, goals: torch.Tensor) -> torch.Tensor:
    """Signed offset of every waypoint of ``paths (..., N, >=2)`` from the straight line robot (the origin)
    -> ``goals (..., >=2)``, left positive: ``(..., N)`` metres (how far and to which side a path detours)."""
    toward = goals[..., None, :2] / goals[..., None, :2].norm(dim=-1, keepdim=True).clamp(min=1e-6)
    return toward[..., 0] * paths[..., 1] - toward[..., 1] * paths[..., 0]  # 2-D cross product


def collision_mask(paths: torch.Tensor, obstacle: torch.Tensor, resolution: float) -> torch.Tensor:
    """``(B,)`` True where a waypoint centre of ``paths (B, N, >=2)`` is on an obstacle of ``(B, H, W)``.

    Waypoints off the map are not collisions (nothing is known there).
    """
    _, inside = cell_indices(paths[..., :2], resolution, obstacle.shape[-1])
    on_obstacle = lookup(obstacle.to(torch.uint8), paths[..., :2], resolution).bool()
    return (on_obstacle & inside).any(dim=-1)


def success_mask(final_distance: torch.Tensor, collided: torch.Tensor, radius_m: float) -> torch.Tensor:
    """``(B,)`` final waypoint within ``radius_m`` of the goal (geodesic) and no collision."""
    return (final_distance <= radius_m) & ~collided


def spl_terms(success: torch.Tensor, shortest: torch.Tensor, length: torch.Tensor) -> torch.Tensor:
    """Per-problem SPL terms S_i l_i / max(p_i, l_i) ``(B,)``; their mean is the SPL."""
    denom = torch.maximum(length, shortest).clamp_min(1e-9)
    return success.float() * shortest / denom


def summarize(
    success: torch.Tensor, collided: torch.Tensor, shortest: torch.Tensor, length: torch.Tensor
) -> dict:
    """Success, collision and SPL in percent over B problems."""
    n = max(int(success.numel()), 1)
    return {
        "num_problems": int(success.numel()),
        "success_pct": 100.0 * float(success.float().sum()) / n,
        "collision_pct": 100.0 * float(collided.float().sum()) / n,
        "spl_pct": 100.0 * float(spl_terms(success, shortest, length).sum()) / n,
    }


def footprint_points(footprint_x, footprint_y, resolution: float, device=None) -> torch.Tensor:
    """Sample points ``(E, 2)`` of the robot rectangle ``[x0, x1] x [y0, y1]`` (m, robot frame): the
    multiples of ``resolution`` inside it, so every cell the footprint covers holds a point (27 x 13
    points for LiMo's 1.1 m x 0.52 m rectangle at 4 cm; the planner's footprint cost uses the same set)."""
    eps = 1e-9
    ix = torch.arange(
        math.ceil(footprint_x[0] / resolution - eps), math.floor(footprint_x[1] / resolution + eps) + 1
    )
    iy = torch.arange(
        math.ceil(footprint_y[0] / resolution - eps), math.floor(footprint_y[1] / resolution + eps) + 1
    )
    gx, gy = torch.meshgrid(ix, iy, indexing="ij")
    return (torch.stack([gx.reshape(-1), gy.reshape(-1)], dim=-1).double() * resolution).float().to(device)


def footprint_collision_mask(
    paths: torch.Tensor, obstacle: torch.Tensor, resolution: float, footprint: torch.Tensor
) -> torch.Tensor:
    """``(B,)`` True where a waypoint's footprint, rotated by its yaw, covers an obstacle cell.

    ``paths (B, N, 3)`` [x, y, yaw]; ``obstacle (B, H, W)`` bool; ``footprint (E, 2)`` from
    `footprint_points`. Footprint points off the map are not collisions. Non-finite waypoints (NaN) are
    ignored.
    """
    b, n = paths.shape[:2]
    if b == 0:
        return torch.zeros(0, dtype=torch.bool, device=paths.device)
    yaw = paths[..., 2]
    c, s = torch.cos(yaw)[..., None], torch.sin(yaw)[..., None]
    fx, fy = footprint[:, 0].to(paths.device), footprint[:, 1].to(paths.device)
    px = paths[..., 0:1] + c * fx - s * fy  # (B, N, E)
    py = paths[..., 1:2] + s * fx + c * fy
    points = torch.stack([px, py], dim=-1).reshape(b, -1, 2)
    finite = torch.isfinite(points).all(dim=-1)
    points = torch.nan_to_num(points, nan=0.0, posinf=0.0, neginf=0.0)
    _, inside = cell_indices(points, resolution, obstacle.shape[-1])
    on_obstacle = lookup(obstacle.to(torch.uint8), points, resolution).bool()
    return (on_obstacle & inside & finite).any(dim=-1)


@dataclass
class PathScores:
    """Per-problem metrics ``(B,)`` of `score_paths` (distances in metres).

    Attributes:
        length: path length p_i from the start through every waypoint.
        shortest: geodesic start-to-goal distance l_i.
        final_distance: distance of the final waypoint to the goal.
        closest_distance: distance of the closest waypoint to the goal (open-loop success).
        collided: some footprint covers an obstacle.
        success: final waypoint within the radius and no collision.
        success_closest: closest waypoint within the radius and no collision.
        spl: the SPL terms S_i l_i / max(p_i, l_i).
    """

    length: torch.Tensor
    shortest: torch.Tensor
    final_distance: torch.Tensor
    closest_distance: torch.Tensor
    collided: torch.Tensor
    success: torch.Tensor
    success_closest: torch.Tensor
    spl: torch.Tensor


def score_paths(
    paths: torch.Tensor,
    goal_xy: torch.Tensor,
    distance_field: torch.Tensor,
    obstacle: torch.Tensor,
    resolution: float,
    footprint: torch.Tensor,
    radius_m: float,
    start_xy: torch.Tensor | None = None,
) -> PathScores:
    """Score ``paths (B, N, 3)`` to ``goal_xy (B, 2)`` on per-problem ``distance_field`` / ``obstacle``
    ``(B, H, W)`` grids; the start defaults to the robot (the origin)."""
    b = paths.shape[0]
    start = torch.zeros(b, 2, device=paths.device) if start_xy is None else start_xy[:, :2]
    xy = paths[..., :2]
    to_goal = geodesic_distance_to_goal(distance_field, xy, goal_xy, resolution)  # (B, N)
    shortest = geodesic_distance_to_goal(distance_field, start[:, None], goal_xy, resolution)[:, 0]
    collided = footprint_collision_mask(paths, obstacle, resolution, footprint)
    final = to_goal[:, -1]
    closest = to_goal.min(dim=1).values
    success = success_mask(final, collided, radius_m)
    success_closest = success_mask(closest, collided, radius_m)
    length = path_length(paths, start=start)
    return PathScores(
        length=length,
        shortest=shortest,
        final_distance=final,
        closest_distance=closest,
        collided=collided,
        success=success,
        success_closest=success_closest,
        spl=spl_terms(success, shortest, length),
    )

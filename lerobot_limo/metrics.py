"""Navigation metrics of SPEC section 5, batched over problems (torch tensors, any device).

- success: the final waypoint lies within 1 m geodesic distance of the goal and the path has no collision;
- collision: some waypoint's centre lies on an obstacle cell of the traversability-derived grid;
- SPL = mean_i S_i l_i / max(p_i, l_i), l_i the geodesic start-to-goal distance, p_i the path length (sum
  of distances between consecutive waypoints).

Grids are robot-centric ``(B, H, W)`` maps indexed ``[x_idx, y_idx]`` with the corner at (-H res / 2, ...).
"""

from __future__ import annotations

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


def collision_mask(paths: torch.Tensor, obstacle: torch.Tensor, resolution: float) -> torch.Tensor:
    """``(B,)`` True where a waypoint centre of ``paths (B, N, >=2)`` is on an obstacle of ``(B, H, W)``.

    Waypoints off the map are not collisions (nothing is known there).
    """
    _, inside = cell_indices(paths[..., :2], resolution, obstacle.shape[-1])
    on_obstacle = lookup(obstacle.to(torch.uint8), paths[..., :2], resolution).bool()
    return (on_obstacle & inside).any(dim=-1)


def success_mask(final_distance: torch.Tensor, collided: torch.Tensor, radius_m: float = 1.0) -> torch.Tensor:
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

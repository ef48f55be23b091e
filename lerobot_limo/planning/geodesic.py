"""Geodesic distance field (GDF) to the goal over an obstacle grid, batched, pure PyTorch.

The field is the 8-connected shortest-path distance (steps of 1 and sqrt(2) cells, metres after scaling)
from the goal cell through free cells. It is computed by raster sweeps (the scheme FastGeodis uses):
each sweep relaxes rows top-down and bottom-up from the three neighbours of the previous row, then columns
left-right and right-left; all B fields advance together, a whole row of cells per tensor operation.
Sweeps repeat until one changes nothing, so the result is the exact 8-connected distance (the reference
runs a fixed 2 sweeps, which is exact only for simple maps).

`goal_distance_field` adds the planner's rules (docs/DESIGN.md section 4): a goal outside the map is first clipped
onto the border along the ray from the map centre; if the robot cell is unreachable the field falls back
to the Euclidean distance (the reference's lambda = 0); unreachable cells take the mean of the finite
values.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch

from lerobot_limo.planning.config import PlannerConfig

_SQRT2 = math.sqrt(2.0)


def _relax_rows(dist: torch.Tensor, blocked: torch.Tensor, reverse: bool) -> None:
    """One pass along dim 1, in place: each row takes the best of its three predecessors + step.

    ``blocked`` is 0 on free cells and +inf on obstacles, added so obstacles stay unreachable.
    """
    h = dist.shape[1]
    rows = range(h - 2, -1, -1) if reverse else range(1, h)
    step = 1 if reverse else -1
    for r in rows:
        prev = dist[:, r + step]
        best = prev + 1.0
        diag = torch.minimum(prev[:, :-1], prev[:, 1:]).add_(_SQRT2)
        torch.minimum(best[:, 1:], diag, out=best[:, 1:])
        torch.minimum(best[:, :-1], diag, out=best[:, :-1])
        best.add_(blocked[:, r])
        torch.minimum(dist[:, r], best, out=dist[:, r])


def geodesic_distance_cells(
    free: torch.Tensor, goal_ij: torch.Tensor, max_sweeps: int = 16
) -> tuple[torch.Tensor, int]:
    """8-connected shortest-path distance in cells from ``goal_ij (B, 2)`` over ``free (B, H, W)``.

    The goal cell is a source even if it is not free. Unreachable cells are +inf. Returns the field and
    the number of sweeps run (``max_sweeps`` reached means the field may still be an over-estimate).
    """
    b, h, w = free.shape
    free = free.clone()
    batch = torch.arange(b, device=free.device)
    free[batch, goal_ij[:, 0], goal_ij[:, 1]] = True
    blocked = torch.zeros(b, h, w, device=free.device).masked_fill_(~free, float("inf"))
    dist = torch.full((b, h, w), float("inf"), device=free.device)
    dist[batch, goal_ij[:, 0], goal_ij[:, 1]] = 0.0
    blocked_t = blocked.transpose(1, 2).contiguous()
    sweeps = 0
    for sweeps in range(1, max_sweeps + 1):  # noqa: B007 (the count is returned)
        before = dist.clone()
        _relax_rows(dist, blocked, reverse=False)
        _relax_rows(dist, blocked, reverse=True)
        dist_t = dist.transpose(1, 2).contiguous()
        _relax_rows(dist_t, blocked_t, reverse=False)
        _relax_rows(dist_t, blocked_t, reverse=True)
        dist = dist_t.transpose(1, 2).contiguous()
        if torch.equal(dist, before):
            break
    return dist, sweeps


def clip_goal_cells(goal_xy: torch.Tensor, config: PlannerConfig) -> torch.Tensor:
    """Cell ``(B, 2)`` of each goal; goals off the map are moved onto its border along the ray from the
    map centre (in continuous cell coordinates, then rounded)."""
    n = config.map_size_cells
    res = config.map_resolution_m
    half = n * res / 2
    ij = torch.floor((goal_xy + half) / res)
    centre = (n - 1) / 2.0
    d = ij - centre
    # Largest t in (0, 1] keeping centre + t d inside [0, n - 1] on both axes.
    limit = torch.where(d > 0, (n - 1 - centre) / d.clamp_min(1e-9), (0 - centre) / d.clamp_max(-1e-9))
    limit = torch.where(d == 0, torch.full_like(d, float("inf")), limit)
    t = limit.min(dim=-1, keepdim=True).values.clamp(max=1.0)
    outside = ((ij < 0) | (ij > n - 1)).any(dim=-1, keepdim=True)
    clipped = torch.where(outside, torch.round(centre + d * t), ij)
    return clipped.clamp(0, n - 1).long()


def cell_centers(config: PlannerConfig, device=None) -> torch.Tensor:
    """Metric centres ``(H, W, 2)`` of the robot-centric grid."""
    n, res = config.map_size_cells, config.map_resolution_m
    c = -n * res / 2 + (torch.arange(n, device=device, dtype=torch.float32) + 0.5) * res
    gx, gy = torch.meshgrid(c, c, indexing="ij")
    return torch.stack([gx, gy], dim=-1)


@dataclass
class GoalDistanceField:
    """What the planner needs to know about the distance to a goal, for B problems.

    Attributes:
        field: ``(B, H, W)`` metres, finite everywhere: the geodesic distance, unreachable cells filled with
            the mean of the finite values, or the Euclidean distance where the robot cell is unreachable.
        geodesic: ``(B, H, W)`` the raw geodesic distance (metres, +inf unreachable).
        goal_cell: ``(B, 2)`` the (clipped) goal cell.
        robot_reachable: ``(B,)`` False where the fallback to the Euclidean distance was taken.
        sweeps: raster sweeps used.
    """

    field: torch.Tensor
    geodesic: torch.Tensor
    goal_cell: torch.Tensor
    robot_reachable: torch.Tensor
    sweeps: int


@torch.no_grad()
def goal_distance_field(
    gdf_obstacle: torch.Tensor, goal_xy: torch.Tensor, start_xy: torch.Tensor, config: PlannerConfig
) -> GoalDistanceField:
    """Per-problem distance fields: ``gdf_obstacle (B, H, W)`` bool, ``goal_xy``/``start_xy`` ``(B, 2)``."""
    n, res = config.map_size_cells, config.map_resolution_m
    goal_cell = clip_goal_cells(goal_xy, config)
    cells, sweeps = geodesic_distance_cells(~gdf_obstacle, goal_cell, config.geodesic_max_sweeps)
    geodesic = cells * res
    b = geodesic.shape[0]
    batch = torch.arange(b, device=geodesic.device)
    start_cell = torch.floor((start_xy + n * res / 2) / res).long().clamp(0, n - 1)
    robot_reachable = torch.isfinite(geodesic[batch, start_cell[:, 0], start_cell[:, 1]])
    finite = torch.isfinite(geodesic)
    mean_finite = torch.where(finite, geodesic, torch.zeros_like(geodesic)).sum(dim=(1, 2)) / finite.sum(
        dim=(1, 2)
    ).clamp_min(1)
    field = torch.where(finite, geodesic, mean_finite.view(b, 1, 1))
    goal_centre = (goal_cell.float() + 0.5) * res - n * res / 2
    euclid = torch.linalg.vector_norm(
        cell_centers(config, geodesic.device)[None] - goal_centre[:, None, None], dim=-1
    )
    field = torch.where(robot_reachable.view(b, 1, 1), field, euclid)
    return GoalDistanceField(field, geodesic, goal_cell, robot_reachable, sweeps)

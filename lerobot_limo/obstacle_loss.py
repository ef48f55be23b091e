"""Training terms on the obstacles of the frame's elevation map: a penalty that pushes predicted waypoints
off them (`ClearancePenalty`) and the targets of an auxiliary head that predicts where they are
(`ObstacleMapTarget`).

Not in the paper: LiMo is trained with an L2 to the labelled paths only (paper III-D). With little data the
L2 is dominated by path shape and says little about obstacles: a planner label that bends around a box is
one sample among many straight ones. This term reads the obstacles the geometric planner sees in the frame's
own elevation map (``observation.elevation``, robot-centric, part of every LiMo dataset) and penalises every
predicted waypoint closer than ``margin_m`` to one, with a gradient that points away from it.

Per frame: the planner's obstacle grid (`lerobot_limo.planning.prepare_maps`, cells of fatal cost), its
signed distance field in metres (negative inside obstacles) and the penalty ``relu(1 - sdf / margin)^2``,
sampled bilinearly at each waypoint. The grids depend on the frame only, so they are computed once per
dataset index and kept (a bounded cache, float16).

The obstacle-map targets (``LimoConfig.obstacle_map_loss_weight``): the same obstacle cells over the front
half of the map (what the camera can see), max-pooled to a coarse grid: a cell is 1 when any of its map
cells is an obstacle. Cached per dataset index the same way.

The blocked straight lines (``LimoConfig.detour_criterion="blocked_line"``): the goal slots whose straight
path robot -> goal (the straight-line baseline of paper IV-C) puts the robot's footprint on one of those
obstacle cells, the slots where a policy must leave the straight line. The obstacle cells are cached per
dataset index.
"""

from __future__ import annotations

from collections import OrderedDict

import numpy as np
import torch
import torch.nn.functional as F
from scipy.ndimage import distance_transform_edt

from lerobot_limo.planning.config import PlannerConfig


class _FrameCache:
    """Per-frame grids kept by dataset index, at most ``max_frames`` (least recently used dropped first)."""

    def __init__(self, compute, max_frames: int, dtype: torch.dtype):
        self.compute, self.max_frames, self.dtype = compute, max_frames, dtype
        self._grids: OrderedDict[int, torch.Tensor] = OrderedDict()

    def __iter__(self):  # the cached dataset indices, least recently used first
        return iter(self._grids)

    def __call__(self, elevation: torch.Tensor, keys: torch.Tensor | None) -> torch.Tensor:
        if keys is None:
            return self.compute(elevation).float()
        keys = [int(k) for k in keys.reshape(-1).tolist()]
        missing = [i for i, k in enumerate(keys) if k not in self._grids]
        if missing:
            for i, grid in zip(missing, self.compute(elevation[missing]), strict=True):
                self._grids[keys[i]] = grid.to(self.dtype)
        for k in keys:
            self._grids.move_to_end(k)
        grids = torch.stack([self._grids[k] for k in keys]).float()
        while len(self._grids) > self.max_frames:
            self._grids.popitem(last=False)
        return grids


class _ObstacleCells:
    """The planner's obstacle cells ``(B, H, W)`` bool of elevation maps (NaN = unknown, never an obstacle)."""

    def __init__(self, config: PlannerConfig):
        self.config = config
        self._traversability = None

    def __call__(self, elevation: torch.Tensor) -> torch.Tensor:
        from lerobot_limo.planning.costs import prepare_maps
        from lerobot_limo.planning.traversability import make_traversability

        if self._traversability is None:
            self._traversability = make_traversability(self.config)
        return prepare_maps(elevation.detach().float().cpu(), self.config, self._traversability).obstacle


def obstacle_pos_weight(target: torch.Tensor) -> torch.Tensor:
    """The weight of an obstacle cell against a free one for ``target`` (0/1 cells): their ratio, so both
    classes count alike, within 1 to 100."""
    positives = target.sum()
    return ((target.numel() - positives) / positives.clamp(min=1)).clamp(1.0, 100.0)


def balanced_obstacle_bce(logits: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """Per-frame cross-entropy ``(B,)`` of obstacle-map logits ``(B, rows, cols)`` against 0/1 targets, the
    obstacle cells weighted as the free ones of the batch (`obstacle_pos_weight`). Obstacles fill a few
    percent of the cells: unweighted, the head learns "free everywhere" and teaches the backbone nothing."""
    target = target.to(logits.device)
    return F.binary_cross_entropy_with_logits(
        logits.float(), target, pos_weight=obstacle_pos_weight(target), reduction="none"
    ).mean(dim=(1, 2))


class ObstacleMapTarget:
    """``(elevation (B, H, W), keys (B,) | None) -> (B, rows, cols)`` float 0/1 obstacle-map targets.

    ``block``: map cells per target cell; the grid covers the map's front half (rows H/2..H, x 0 to 4 m)
    and all of its width, in the map's own ``[x_idx, y_idx]`` order.
    """

    def __init__(self, block: int, max_cached_frames: int = 8192, config: PlannerConfig | None = None):
        self.block = block
        self._obstacles = _ObstacleCells(config or PlannerConfig())
        self._cache = _FrameCache(self.targets, max_cached_frames, torch.bool)

    def targets(self, elevation: torch.Tensor) -> torch.Tensor:
        """Targets of elevation maps ``(B, H, W)``, not cached."""
        obstacle = self._obstacles(elevation)
        front = obstacle[:, obstacle.shape[1] // 2 :].float()[:, None]
        return F.max_pool2d(front, self.block)[:, 0] > 0

    def __call__(self, elevation: torch.Tensor, keys: torch.Tensor | None = None) -> torch.Tensor:
        if elevation.dim() != 3:
            raise ValueError(f"elevation must be (B, H, W), got {tuple(elevation.shape)}")
        return self._cache(elevation, keys)


class PathCollisions:
    """``(paths (B, ..., T, 3), elevation (B, H, W), keys (B,) | None) -> (B, ...)`` bool: True where a path
    puts the robot's footprint on an obstacle cell of its frame's map, with the evaluation's footprint test
    (`metrics.footprint_collision_mask`); the per-frame obstacle cells are cached by ``keys``."""

    def __init__(self, max_cached_frames: int = 8192, config: PlannerConfig | None = None):
        from lerobot_limo.metrics import footprint_points

        self.config = config or PlannerConfig()
        self._footprint = footprint_points(
            self.config.footprint_x, self.config.footprint_y, self.config.map_resolution_m
        )
        self._cache = _FrameCache(_ObstacleCells(self.config), max_cached_frames, torch.bool)

    def __call__(self, paths: torch.Tensor, elevation: torch.Tensor, keys: torch.Tensor | None = None):
        from lerobot_limo.metrics import footprint_collision_mask

        batch, per_frame = paths.shape[0], paths.shape[1:-2]
        if elevation.shape[0] != batch or elevation.dim() != 3:
            raise ValueError(f"elevation must be (B={batch}, H, W), got {tuple(elevation.shape)}")
        obstacle = self._cache(elevation, keys).bool()
        flat = paths.detach().float().cpu().reshape(batch, -1, *paths.shape[-2:])  # (B, P, T, 3)
        count = flat.shape[1]
        per_path = obstacle[:, None].expand(-1, count, -1, -1).reshape(batch * count, *obstacle.shape[1:])
        collided = footprint_collision_mask(
            flat.flatten(0, 1), per_path, self.config.map_resolution_m, self._footprint
        )
        return collided.reshape(batch, *per_frame).to(paths.device)


class BlockedStraightLine:
    """``(goals (B, S, 3), elevation (B, H, W), keys (B,) | None) -> (B, S)`` bool: True where the straight
    path to the goal (`se2.straight_line_path`, at most ``max_length_m``) collides on the frame's map
    (`PathCollisions`)."""

    def __init__(
        self,
        num_waypoints: int,
        max_length_m: float = 5.0,
        max_cached_frames: int = 8192,
        config: PlannerConfig | None = None,
    ):
        self.num_waypoints, self.max_length_m = num_waypoints, max_length_m
        self._collisions = PathCollisions(max_cached_frames, config)

    def __call__(self, goals: torch.Tensor, elevation: torch.Tensor, keys: torch.Tensor | None = None):
        from lerobot_limo.se2 import straight_line_path

        lines = straight_line_path(goals.detach().float().cpu(), self.num_waypoints, self.max_length_m)
        return self._collisions(lines, elevation, keys).to(goals.device)


class ClearancePenalty:
    """``(paths (B, G, T, 3), elevation (B, H, W), keys (B,) | None) -> (B, G)`` mean waypoint penalty.

    ``keys`` (the frames' dataset indices) let the penalty grids be reused across steps; at most
    ``max_cached_frames`` are kept (least recently used dropped first).
    """

    def __init__(self, margin_m: float, max_cached_frames: int = 8192, config: PlannerConfig | None = None):
        if not margin_m > 0:
            raise ValueError(f"margin_m must be > 0 m, got {margin_m}")
        self.margin_m = margin_m
        self.config = config or PlannerConfig()
        self._obstacles = _ObstacleCells(self.config)
        self._cache = _FrameCache(self.penalty_grids, max_cached_frames, torch.float16)

    def penalty_grids(self, elevation: torch.Tensor) -> torch.Tensor:
        """Penalty grids ``(B, H, W)`` float32 of elevation maps ``(B, H, W)`` (NaN = unknown, never an
        obstacle here)."""
        res = self.config.map_resolution_m
        grids = []
        for occupied in self._obstacles(elevation).numpy():
            if not occupied.any():
                grids.append(np.zeros(occupied.shape, np.float32))
                continue
            sdf = distance_transform_edt(~occupied) - distance_transform_edt(occupied)
            grids.append((np.clip(1.0 - sdf * res / self.margin_m, 0.0, None) ** 2).astype(np.float32))
        return torch.from_numpy(np.stack(grids))

    def __call__(self, paths: torch.Tensor, elevation: torch.Tensor, keys: torch.Tensor | None = None):
        batch, slots, steps = paths.shape[:3]
        if elevation.shape[0] != batch or elevation.dim() != 3:
            raise ValueError(f"elevation must be (B={batch}, H, W), got {tuple(elevation.shape)}")
        grids = self._cache(elevation, keys).to(paths.device)[:, None]  # (B, 1, H=x cells, W=y cells)
        half = self.config.map_size_cells * self.config.map_resolution_m / 2
        # grid_sample: the last grid coordinate indexes H (x), the first W (y), both in [-1, 1] over the map.
        xy = paths[..., :2].float().reshape(batch, slots * steps, 1, 2) / half
        penalty = F.grid_sample(
            grids, xy.flip(-1), mode="bilinear", padding_mode="border", align_corners=False
        )
        return penalty.reshape(batch, slots, steps).mean(dim=-1)

"""Batched MPPI over B independent (map, start, goal) problems (docs/DESIGN.md section 4).

All B problems advance together: sampling, rollout, cost and the weighted update are tensor operations
over ``(B, P, 3, H)`` (action components first, time last, so each component is one contiguous block
and integrals over time are single cumsums). Randomness is drawn per problem from its own
``torch.Generator``, so a problem's result does not depend on which other problems share its batch:
``plan_paths`` on B problems equals B calls on one problem each with the matching seeds.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import torch

from lerobot_limo import metrics
from lerobot_limo.planning.config import PlannerConfig
from lerobot_limo.planning.costs import (
    PlanningMaps,
    footprint_cost_exact,
    footprint_cost_maps,
    prepare_maps,
)
from lerobot_limo.planning.geodesic import GoalDistanceField, goal_distance_field

# Truncated normal noise is drawn by inverting the normal CDF on [-2, 2] (x = sqrt(2) erfinv(v) with v
# uniform in [-erf(sqrt 2), erf(sqrt 2)]): the same distribution as resampling every draw beyond 2 sigma,
# without a data-dependent loop.
_ERF_2_SIGMA = math.erf(2.0 / math.sqrt(2.0))


def _integrate(
    vx: torch.Tensor, vy: torch.Tensor, wz: torch.Tensor, start: torch.Tensor, dt: float, post_step_yaw: bool
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """x, y, yaw ``(..., H)`` after each action; ``start (..., 3)`` broadcasts against ``(..., H)[..., 0]``."""
    x0, y0, yaw0 = start[..., 0:1], start[..., 1:2], start[..., 2:3]
    turn = wz * dt
    yaw_after = yaw0 + torch.cumsum(turn, dim=-1)
    yaw = yaw_after if post_step_yaw else yaw_after - turn
    c, s = torch.cos(yaw), torch.sin(yaw)
    x = x0 + torch.cumsum((c * vx - s * vy) * dt, dim=-1)
    y = y0 + torch.cumsum((s * vx + c * vy) * dt, dim=-1)
    return x, y, yaw_after


def rollout(
    actions: torch.Tensor, start: torch.Tensor, dt: float, post_step_yaw: bool = False
) -> torch.Tensor:
    """Integrate body velocities ``(..., H, 3)`` [vx, vy, wz] from ``start (..., 3)`` -> states ``(..., H, 3)``.

    yaw_{i+1} = yaw_i + wz_i dt and [x, y]_{i+1} = [x, y]_i + R(yaw_i) [vx_i, vy_i] dt (pre-step yaw, docs/DESIGN.md section 4);
    ``post_step_yaw`` rotates with yaw_{i+1} instead, as the released code does. State i is the pose after
    action i: the start itself is not part of the output.
    """
    x, y, yaw = _integrate(actions[..., 0], actions[..., 1], actions[..., 2], start, dt, post_step_yaw)
    return torch.stack([x, y, yaw], dim=-1)


def zero_small_actions(actions: torch.Tensor, min_linear: float, min_angular: float) -> torch.Tensor:
    """Commands the robot cannot execute are zeroed: planar speed < min_linear, |wz| < min_angular.

    ``actions (..., 3)`` [vx, vy, wz].
    """
    vx, vy, wz = _zero_small(actions[..., 0], actions[..., 1], actions[..., 2], min_linear, min_angular)
    return torch.stack([vx, vy, wz], dim=-1)


def _zero_small(vx, vy, wz, min_linear: float, min_angular: float):
    moving = (vx * vx + vy * vy) >= min_linear**2
    turning = wz.abs() >= min_angular
    zero = torch.zeros((), dtype=vx.dtype, device=vx.device)
    return torch.where(moving, vx, zero), torch.where(moving, vy, zero), torch.where(turning, wz, zero)


def angle_difference(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """|a - b| wrapped to [0, pi]."""
    return (torch.remainder(a - b + math.pi, 2 * math.pi) - math.pi).abs()


def problem_seeds(seed: int | Sequence[int] | torch.Tensor, num_problems: int) -> list[int]:
    """One seed per problem: an int ``s`` gives ``s, s + 1, ...``; a sequence is used as is."""
    if isinstance(seed, int):
        return [seed + i for i in range(num_problems)]
    seeds = [int(s) for s in (seed.tolist() if isinstance(seed, torch.Tensor) else seed)]
    if len(seeds) != num_problems:
        raise ValueError(f"got {len(seeds)} seeds for {num_problems} problems")
    return seeds


@dataclass
class PlanResult:
    """Plans for B problems (all tensors on the inputs' device).

    Attributes:
        paths: ``(B, H, 3)`` waypoints [x, y, yaw] after each action, in the frame of the start/goal.
        actions: ``(B, H, 3)`` the executed (small-command-zeroed) body velocities.
        cost: ``(B,)`` mean cost over the horizon of the returned plan (minus its MPPI value).
        final_distance: ``(B,)`` max(Euclidean, geodesic) distance of the last waypoint to the goal (m).
        start_distance: ``(B,)`` the same for the start: the geodesic start-to-goal distance, used by SPL.
        path_length: ``(B,)`` sum of distances between consecutive waypoints (m).
        reached_mask: ``(B,)`` final_distance <= config.success_radius_m and no collision.
        collided_mask: ``(B,)`` some waypoint's centre lies on an obstacle cell.
        robot_reachable: ``(B,)`` the goal is reachable from the robot cell in the obstacle grid (else the
            planner fell back to Euclidean distances).
    """

    paths: torch.Tensor
    actions: torch.Tensor
    cost: torch.Tensor
    final_distance: torch.Tensor
    start_distance: torch.Tensor
    path_length: torch.Tensor
    reached_mask: torch.Tensor
    collided_mask: torch.Tensor
    robot_reachable: torch.Tensor

    @classmethod
    def concatenate(cls, parts: Sequence[PlanResult]) -> PlanResult:
        return cls(*(torch.cat([getattr(p, f) for p in parts]) for f in cls.__dataclass_fields__))


class _Objective:
    """Cost of sampled action sequences for a chunk of B problems (tensors ``(B, P, H)``)."""

    def __init__(
        self,
        config: PlannerConfig,
        maps: PlanningMaps,
        map_index: torch.Tensor,
        start: torch.Tensor,
        goal: torch.Tensor,
        distance: GoalDistanceField,
    ):
        self.cfg = config
        self.maps = maps
        self.map_index = map_index
        self.start = start
        self.goal = goal
        self.field = distance.field.reshape(goal.shape[0], -1)
        b = goal.shape[0]
        self.goal_x, self.goal_y, self.goal_yaw = (goal[:, k].view(b, 1, 1) for k in range(3))
        self.half_extent = config.map_size_cells * config.map_resolution_m / 2
        if config.mode == "fast":
            fp = maps.footprint if maps.footprint is not None else footprint_cost_maps(maps.cost, config)
            self.fp_values = fp.values.view(-1, 2)
            self.fp_pad = fp.pad
            self.fp_size = fp.values.shape[2]
            self.fp_map_offset = (map_index * config.num_headings).view(b, 1, 1)

    def _cells(self, x: torch.Tensor, y: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Integer cells (int32, possibly off the map) of robot-centric points."""
        inv = 1.0 / self.cfg.map_resolution_m
        i = torch.floor((x + self.half_extent) * inv).to(torch.int32)
        j = torch.floor((y + self.half_extent) * inv).to(torch.int32)
        return i, j

    def _field_at(self, i: torch.Tensor, j: torch.Tensor) -> torch.Tensor:
        """Distance-field values at cells ``(B, ...)`` (clamped onto the map)."""
        n = self.cfg.map_size_cells
        b = i.shape[0]
        offset = (torch.arange(b, device=i.device, dtype=torch.int32) * (n * n)).view(
            (b,) + (1,) * (i.dim() - 1)
        )
        flat = offset + i.clamp(0, n - 1) * n + j.clamp(0, n - 1)
        return self.field.view(-1).index_select(0, flat.view(-1)).view(i.shape)

    def goal_distance(self, x: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
        """max(Euclidean, field) distance ``(B, ...)`` of points ``(B, ...)`` to each problem's goal."""
        b = x.shape[0]
        view = (b,) + (1,) * (x.dim() - 1)
        euclid = torch.hypot(x - self.goal_x.view(view), y - self.goal_y.view(view))
        return torch.maximum(euclid, self._field_at(*self._cells(x, y)))

    def footprint_cost(self, x, y, yaw, cells=None) -> tuple[torch.Tensor, torch.Tensor]:
        """(mean footprint cost, unknown fraction) ``(B, P, H)``."""
        c = self.cfg
        if c.mode == "exact":
            states = torch.stack([x, y, yaw], dim=-1)
            return footprint_cost_exact(self.maps.cost, self.map_index, states, c)
        s, pad = self.fp_size, self.fp_pad
        i, j = cells if cells is not None else self._cells(x, y)
        i, j = i + pad, j + pad
        ic, jc = i.clamp(0, s - 1), j.clamp(0, s - 1)
        inside = ((ic == i) & (jc == j)).unsqueeze(-1)
        heading = torch.round(yaw * (1.0 / c.heading_bin_width)).to(torch.int32).remainder_(c.num_headings)
        flat = ((self.fp_map_offset + heading) * s + ic) * s + jc
        vals = self.fp_values.index_select(0, flat.view(-1)).view(*flat.shape, 2) * inside
        return vals[..., 0], vals[..., 1]

    def values(self, population: torch.Tensor) -> torch.Tensor:
        """MPPI value ``(B, P)`` of action sequences ``(B, P, 3, H)``: minus the mean waypoint cost."""
        c = self.cfg
        vx, vy, wz = _zero_small(
            population[:, :, 0],
            population[:, :, 1],
            population[:, :, 2],
            c.min_linear_speed,
            c.min_angular_speed,
        )
        x, y, yaw = _integrate(vx, vy, wz, self.start[:, None], c.dt, c.rotate_with_post_step_yaw)
        cells = self._cells(x, y)
        mean_cost, unknown = self.footprint_cost(x, y, yaw, cells)
        effort = c.effort_vx * vx.abs() + c.effort_vy * vy.abs() + c.effort_wz * wz.abs()
        dist = torch.maximum(torch.hypot(x - self.goal_x, y - self.goal_y), self._field_at(*cells))
        position = c.position_cost * torch.log1p(c.distance_pre_log_factor * dist)
        excess = (position.mean(dim=(1, 2), keepdim=True) - c.position_cost_mean_limit).clamp_min(0.0)
        heading_error = angle_difference(yaw, self.goal_yaw)
        heading_weight = (c.max_distance_for_heading_cost - dist).clamp_min(0.0)
        if c.heading_weight_over_population:
            heading_weight = heading_weight.amax(dim=1, keepdim=True)
        cost = position - excess + effort + c.heading_cost * heading_error * heading_weight
        at_goal = (heading_error < c.at_goal_heading_tolerance) & (dist < c.at_goal_position_tolerance)
        cost = torch.where(at_goal, torch.full((), -c.at_goal_reward, device=x.device), cost)
        cost += c.traversability_cost * mean_cost + c.unknown_cost * unknown
        return torch.nan_to_num(-cost.mean(dim=-1), nan=-1e10)


def _truncated_normal(generators: list[torch.Generator], shape: tuple[int, ...], device) -> torch.Tensor:
    """Standard normal truncated to [-2, 2], one independent stream per problem: ``(B, *shape)``."""
    u = torch.stack([torch.rand(shape, generator=g, device=device) for g in generators])
    v = u.mul_(2.0 * _ERF_2_SIGMA).sub_(_ERF_2_SIGMA)
    return v.erfinv_().mul_(math.sqrt(2.0)).clamp_(-2.0, 2.0)


def _smooth(drive: torch.Tensor, past_action: torch.Tensor, beta: float) -> torch.Tensor:
    """a_t = drive_t + (1 - beta) a_{t-1} along the last axis, with a_{-1} = past_action ``(..., 1)``.

    Solved in closed form, a_t = alpha^t sum_{s<=t} alpha^-s drive_s (alpha = 1 - beta), as one cumsum;
    the scaling keeps float32 round-off at about eps / (1 - alpha). Falls back to the plain recursion when
    alpha^-H would overflow.
    """
    alpha = 1.0 - beta
    h = drive.shape[-1]
    drive = drive.clone()
    drive[..., 0:1] += alpha * past_action
    if alpha == 0.0:
        return drive
    if alpha ** -(h - 1) < 1e30:
        t = torch.arange(h, device=drive.device, dtype=drive.dtype)
        grow = alpha**-t
        return torch.cumsum(drive * grow, dim=-1) / grow
    for k in range(1, h):
        drive[..., k] += alpha * drive[..., k - 1]
    return drive


def _optimize(
    objective: _Objective, generators: list[torch.Generator], config: PlannerConfig
) -> tuple[torch.Tensor, torch.Tensor]:
    """MPPI iterations; returns the best sampled action sequence ``(B, 3, H)`` and its value ``(B,)``."""
    c = config
    b = len(generators)
    device = objective.start.device
    h = c.horizon
    lower = torch.tensor(c.lower_bound, device=device).view(3, 1)
    upper = torch.tensor(c.upper_bound, device=device).view(3, 1)
    mean = torch.zeros(b, 3, h, device=device)
    past_action = torch.zeros(b, 1, 3, 1, device=device)  # the plan starts from rest
    var = torch.full_like(mean, c.sigma**2)
    n_random = c.population_size - (1 if c.provide_zero_action else 0)
    population = torch.zeros(b, c.population_size, 3, h, device=device)  # the last one stays zero
    best_value = torch.full((b,), -math.inf, device=device)
    best_actions = torch.zeros(b, 3, h, device=device)
    batch = torch.arange(b, device=device)
    for _ in range(c.num_iterations):
        noise = _truncated_normal(generators, (n_random, 3, h), device)
        # Variance capped so that 2 sigma stays within the bounds around the mean.
        capped = torch.minimum(torch.minimum(((mean - lower) / 2) ** 2, ((upper - mean) / 2) ** 2), var)
        # Temporal smoothing: a_t = noise_t + beta mean_t + (1 - beta) a_{t-1}.
        drive = noise * capped.sqrt()[:, None] + c.beta * mean[:, None]
        smoothed = _smooth(drive, past_action, c.beta)
        population[:, :n_random] = torch.maximum(torch.minimum(smoothed, upper), lower)
        values = objective.values(population)
        top_value, top_index = values.max(dim=1)
        better = top_value > best_value
        best_value = torch.where(better, top_value, best_value)
        best_actions = torch.where(better.view(b, 1, 1), population[batch, top_index], best_actions)
        weights = torch.exp(c.gamma * (values - top_value[:, None]))
        weighted = torch.bmm(weights[:, None], population.view(b, c.population_size, 3 * h)).view(b, 3, h)
        mean = weighted / (weights.sum(dim=1) + 1e-10).view(b, 1, 1)
    return best_actions, best_value


def _as_problem_tensor(x: torch.Tensor | None, b: int, name: str, device) -> torch.Tensor:
    if x is None:
        return torch.zeros(b, 3, device=device)
    x = torch.as_tensor(x, dtype=torch.float32, device=device)
    if x.dim() == 1:
        x = x.expand(b, 3)
    if tuple(x.shape) != (b, 3):
        raise ValueError(f"{name} must be (B, 3) = ({b}, 3) [x, y, yaw], got {tuple(x.shape)}")
    return x


@torch.no_grad()
def plan_paths(
    elevation: torch.Tensor | PlanningMaps,
    goals: torch.Tensor,
    config: PlannerConfig | None = None,
    seed: int | Sequence[int] | torch.Tensor = 0,
    start: torch.Tensor | None = None,
    map_index: torch.Tensor | None = None,
) -> PlanResult:
    """Plan B paths with batched MPPI.

    Args:
        elevation: robot-centric elevation maps ``(M, 200, 200)`` ([x_idx, y_idx], NaN unknown), or the
            `PlanningMaps` of `prepare_maps` when the maps are reused (e.g. K goals of one frame).
        goals: ``(B, 3)`` goals [x, y, yaw] in the robot frame. The device of ``goals`` is where planning
            runs (CPU or CUDA).
        config: `PlannerConfig` (defaults: the released LiMo values, fast mode, geometric traversability).
        seed: an int (problem i uses seed + i) or one seed per problem.
        start: ``(B, 3)`` or ``(3,)`` start poses; default the robot origin.
        map_index: ``(B,)`` which map each problem uses; default problem i uses map i (M == B) or all use
            the only map (M == 1).

    Returns:
        `PlanResult`. Results depend only on each problem's inputs and seed, not on batching.
    """
    config = config or PlannerConfig()
    device = goals.device
    goals = goals.float()
    if goals.dim() != 2 or goals.shape[1] != 3:
        raise ValueError(f"goals must be (B, 3) [x, y, yaw], got {tuple(goals.shape)}")
    b = goals.shape[0]
    maps = elevation if isinstance(elevation, PlanningMaps) else prepare_maps(elevation.to(device), config)
    m = maps.num_maps
    if map_index is None:
        if m not in (1, b):
            raise ValueError(f"{m} maps for {b} goals: pass map_index (B,) to say which map each goal uses")
        map_index = torch.zeros(b, dtype=torch.long) if m == 1 else torch.arange(b)
    map_index = torch.as_tensor(map_index, dtype=torch.long, device=device)
    if map_index.shape != (b,) or (b and (map_index.min() < 0 or map_index.max() >= m)):
        raise ValueError(f"map_index must be (B,) = ({b},) with values in [0, {m}), got {map_index.tolist()}")
    start = _as_problem_tensor(start, b, "start", device)
    seeds = problem_seeds(seed, b)

    parts, order = [], []
    for idx in _chunks(map_index, config.batch_size):
        used, local_index = torch.unique(map_index[idx], return_inverse=True)
        chunk_maps = maps.select(used) if maps.footprint is None else maps
        chunk_index = local_index if maps.footprint is None else map_index[idx]
        chunk_start, chunk_goals = start[idx], goals[idx]
        distance = goal_distance_field(
            chunk_maps.gdf_obstacle[chunk_index], chunk_goals[:, :2], chunk_start[:, :2], config
        )
        objective = _Objective(config, chunk_maps, chunk_index, chunk_start, chunk_goals, distance)
        generators = [torch.Generator(device=device).manual_seed(seeds[i]) for i in idx.tolist()]
        best_actions, best_value = _optimize(objective, generators, config)
        actions = zero_small_actions(
            best_actions.transpose(1, 2), config.min_linear_speed, config.min_angular_speed
        )
        paths = rollout(actions, chunk_start, config.dt, config.rotate_with_post_step_yaw)
        final_distance = objective.goal_distance(paths[:, -1, 0], paths[:, -1, 1])
        start_distance = objective.goal_distance(chunk_start[:, 0], chunk_start[:, 1])
        collided = metrics.collision_mask(paths, chunk_maps.obstacle[chunk_index], config.map_resolution_m)
        parts.append(
            PlanResult(
                paths=paths,
                actions=actions,
                cost=-best_value,
                final_distance=final_distance,
                start_distance=start_distance,
                path_length=metrics.path_length(paths),
                reached_mask=metrics.success_mask(final_distance, collided, config.success_radius_m),
                collided_mask=collided,
                robot_reachable=distance.robot_reachable,
            )
        )
        order.append(idx)
    if not parts:
        raise ValueError("plan_paths needs at least one goal")
    merged = PlanResult.concatenate(parts)
    inverse = torch.empty(b, dtype=torch.long, device=device)
    inverse[torch.cat(order)] = torch.arange(b, device=device)
    return PlanResult(*(getattr(merged, f)[inverse] for f in PlanResult.__dataclass_fields__))


def _chunks(map_index: torch.Tensor, batch_size: int) -> list[torch.Tensor]:
    """Problem indices in chunks of at most ``batch_size``, keeping the goals of one map together where
    they fit, so each map's footprint tables are built once. Results never depend on the chunking."""
    order = torch.argsort(map_index, stable=True)
    counts = torch.bincount(map_index).tolist()
    chunks, current, size = [], [], 0
    pos = 0
    for count in counts:
        group = order[pos : pos + count]
        pos += count
        if count == 0:
            continue
        if size + count > batch_size and current:
            chunks.append(torch.cat(current))
            current, size = [], 0
        while count > batch_size:
            chunks.append(group[:batch_size])
            group, count = group[batch_size:], count - batch_size
        current.append(group)
        size += count
    if current:
        chunks.append(torch.cat(current))
    return chunks

"""Risk -> cost maps, the obstacle grid, and the robot-footprint cost of waypoints (docs/DESIGN.md section 4).

Cost maps are ``(M, H, W)`` float tensors indexed ``[x_idx, y_idx]`` with NaN for unknown cells. The
footprint cost of a waypoint is the mean cost of the in-map footprint points plus, separately, the fraction
of them that are unknown; points off the map do not count (the reference planner's rule).

Two evaluations of the footprint:
- `footprint_cost_exact` rotates every footprint point of every waypoint and looks its cell up;
- `footprint_cost_maps` precomputes, per map and per heading bin, the same two averages for a robot
  standing at each cell centre (one FFT correlation per heading), and `footprint_cost_lookup` reads them
  with one gather per waypoint. At a cell centre and a bin heading both give the same numbers.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
import torch.nn.functional as F  # noqa: N812

from lerobot_limo.planning.config import PlannerConfig
from lerobot_limo.planning.traversability import make_traversability, risk_map, square_window


def risk_to_cost(risk: torch.Tensor, config: PlannerConfig) -> torch.Tensor:
    """Map risk to cost with the thresholds of docs/DESIGN.md section 4; NaN stays NaN.

    r < safe -> 0; safe <= r <= risky -> linear ramp 0..risky_cost; risky < r < fatal -> risky_cost;
    r >= fatal -> fatal_cost (an obstacle).
    """
    c = config
    slope = c.risky_cost / (c.risky_risk - c.safe_risk) if c.risky_risk > c.safe_risk else 0.0
    ramp = (risk - c.safe_risk) * slope
    cost = torch.where(risk < c.safe_risk, torch.zeros_like(risk), ramp)
    cost = torch.where(risk > c.risky_risk, torch.full_like(risk, c.risky_cost), cost)
    cost = torch.where(risk >= c.fatal_risk, torch.full_like(risk, c.fatal_cost), cost)
    return torch.where(torch.isnan(risk), risk, cost)


def risk_to_cost_released(risk: torch.Tensor, config: PlannerConfig) -> torch.Tensor:
    """The released code's mapping: each threshold is tested on the output of the previous step."""
    c = config
    slope = c.risky_cost / (c.risky_risk - c.safe_risk) if c.risky_risk > c.safe_risk else 0.0
    t = torch.where(risk < c.safe_risk, torch.zeros_like(risk), risk)
    t = torch.where((t >= c.safe_risk) & (t <= c.risky_risk), (t - c.safe_risk) * slope, t)
    t = torch.where((t > c.risky_risk) & (t < c.fatal_risk), torch.full_like(t, c.risky_cost), t)
    return torch.where(t > c.fatal_risk, torch.full_like(t, c.fatal_cost), t)


def max_pool_known(grid: torch.Tensor, radius: int) -> torch.Tensor:
    """Square max-pool of radius ``radius`` that ignores and keeps NaN cells (released code's buffer)."""
    if radius < 1:
        return grid
    unknown = torch.isnan(grid)
    pooled = square_window(torch.nan_to_num(grid, nan=0.0), radius, torch.maximum)
    return pooled.masked_fill(unknown, float("nan"))


def cost_map_from_risk(risk: torch.Tensor, config: PlannerConfig) -> torch.Tensor:
    """Risk ``(M, H, W)`` -> cost map: buffer of fatal cells, unknown border, the thresholds of docs/DESIGN.md section 4."""
    risk = max_pool_known(risk, config.fatal_cells_buffer)
    b = config.unknown_border_cells
    if b > 0:
        risk = risk.clone()
        risk[:, :b, :] = float("nan")
        risk[:, -b:, :] = float("nan")
        risk[:, :, :b] = float("nan")
        risk[:, :, -b:] = float("nan")
    return (risk_to_cost_released if config.released_cost_mapping else risk_to_cost)(risk, config)


def obstacle_grid(
    cost: torch.Tensor, config: PlannerConfig, dilation_cells: int | None = None
) -> torch.Tensor:
    """Boolean obstacles ``(M, H, W)``: cost >= fatal_cost, dilated; unknown cells are free."""
    obstacle = torch.nan_to_num(cost, nan=0.0) >= config.fatal_cost
    n = config.gdf_obstacle_buffer if dilation_cells is None else dilation_cells
    if n > 0:
        obstacle = square_window(obstacle, n, torch.logical_or)
    return obstacle


def _gdf_obstacle(cost: torch.Tensor, config: PlannerConfig) -> torch.Tensor:
    """Walls of the geodesic field (the released code thresholds the cost map at fatal_risk)."""
    if not config.released_cost_mapping:
        return obstacle_grid(cost, config)
    wall = torch.nan_to_num(cost, nan=0.0) >= config.fatal_risk
    n = config.gdf_obstacle_buffer
    if n > 0:
        wall = square_window(wall, n, torch.logical_or)
    return wall


def footprint_offsets(config: PlannerConfig, device=None) -> torch.Tensor:
    """Footprint sample points ``(E, 2)`` in the robot frame (m): the grid-spaced points inside the
    rectangle, symmetric about the robot centre (27 x 13 for the default 1.1 m x 0.52 m footprint)."""
    res = config.map_resolution_m
    eps = 1e-9
    ix = torch.arange(
        math.ceil(config.footprint_x[0] / res - eps), math.floor(config.footprint_x[1] / res + eps) + 1
    )
    iy = torch.arange(
        math.ceil(config.footprint_y[0] / res - eps), math.floor(config.footprint_y[1] / res + eps) + 1
    )
    gx, gy = torch.meshgrid(ix, iy, indexing="ij")
    return (torch.stack([gx.reshape(-1), gy.reshape(-1)], dim=-1).double() * res).float().to(device)


def heading_bin_centers(config: PlannerConfig, device=None) -> torch.Tensor:
    return torch.arange(config.num_headings, device=device, dtype=torch.float32) * config.heading_bin_width


def heading_bins(yaw: torch.Tensor, config: PlannerConfig) -> torch.Tensor:
    """Nearest heading bin over [0, pi) (the footprint is symmetric under a half turn)."""
    return torch.round(torch.remainder(yaw, math.pi) / config.heading_bin_width).long() % config.num_headings


def _footprint_cell_offsets(config: PlannerConfig, yaw: torch.Tensor) -> torch.Tensor:
    """Integer cell offsets ``(..., E, 2)`` of the footprint points of a robot at a cell centre."""
    fp = footprint_offsets(config, yaw.device)
    c, s = torch.cos(yaw)[..., None], torch.sin(yaw)[..., None]
    px = c * fp[:, 0] - s * fp[:, 1]
    py = s * fp[:, 0] + c * fp[:, 1]
    res = config.map_resolution_m
    # Same arithmetic as the exact lookup floor((centre + p + 4) / res) for a centre at (i + 0.5) res - 4.
    return torch.stack([torch.floor(px / res + 0.5), torch.floor(py / res + 0.5)], dim=-1).long()


def footprint_kernels(config: PlannerConfig, device=None) -> torch.Tensor:
    """Per heading bin, how many footprint points fall in each cell offset: ``(Hd, 2R+1, 2R+1)``."""
    yaw = heading_bin_centers(config, device)
    offsets = _footprint_cell_offsets(config, yaw)  # (Hd, E, 2)
    radius = int(offsets.abs().max())
    k = 2 * radius + 1
    flat = (offsets[..., 0] + radius) * k + (offsets[..., 1] + radius)
    kernels = torch.zeros(config.num_headings, k * k, device=device)
    kernels.scatter_add_(1, flat, torch.ones_like(flat, dtype=torch.float32))
    return kernels.view(config.num_headings, k, k)


def _correlate(maps: torch.Tensor, kernels: torch.Tensor, group: int = 4) -> torch.Tensor:
    """Cross-correlation of maps ``(N, H, W)`` with kernels ``(Hd, k, k)`` over zero padding, for every
    robot position whose footprint can touch the map: output ``(N, Hd, H + 2R, W + 2R)``, index o = c + R.

    Computed with FFTs (several times faster than a direct 29 x 29 convolution per heading on a CPU); the
    callers round integer counts and keep large values (obstacles) in their own channel, so the FFT's
    global round-off never moves a cost by more than ~1e-5.
    """
    n, h, w = maps.shape
    r = kernels.shape[-1] // 2
    size = (h + 4 * r, w + 4 * r)
    fk = torch.fft.rfft2(torch.flip(kernels, dims=(-2, -1)), s=size)
    out = []
    for lo in range(0, n, group):  # bounds the (group, Hd, ...) complex intermediate
        fm = torch.fft.rfft2(F.pad(maps[lo : lo + group], (2 * r, 0, 2 * r, 0)), s=size)
        full = torch.fft.irfft2(fm[:, None] * fk[None], s=size)
        out.append(full[..., 2 * r : 4 * r + h, 2 * r : 4 * r + w])
    return torch.cat(out)


_INSIDE_CACHE: dict[tuple, torch.Tensor] = {}


def _footprint_points_inside(config: PlannerConfig, h: int, w: int, device) -> torch.Tensor:
    """``(1, Hd, H + 2R, W + 2R)``: footprint points inside an ``H x W`` map per robot cell and heading
    (at least 1). The same for every map of a shape, so computed once per footprint, shape and device
    (a quarter of the correlations of a one-map call, as a replanning robot makes)."""
    key = (
        tuple(config.footprint_x),
        tuple(config.footprint_y),
        config.num_headings,
        config.map_resolution_m,
        h,
        w,
        str(device),
    )
    inside = _INSIDE_CACHE.get(key)
    if inside is None:
        ones = torch.ones(1, h, w, device=device)
        inside = _correlate(ones, footprint_kernels(config, device)).round().clamp_min(1.0)
        _INSIDE_CACHE.clear()  # one footprint and map shape at a time in practice: keep the cache small
        _INSIDE_CACHE[key] = inside
    return inside


@dataclass
class FootprintCostMaps:
    """Footprint averages for a robot at every cell centre and heading bin.

    Attributes:
        values: ``(M, Hd, S, S, 2)`` with [mean cost, unknown fraction]; S = map size + 2 ``pad``.
        pad: cells added on every side, so a robot centred up to ``pad`` cells off the map is covered.
    """

    values: torch.Tensor
    pad: int


def footprint_cost_maps(cost: torch.Tensor, config: PlannerConfig) -> FootprintCostMaps:
    """Precompute `FootprintCostMaps` for cost maps ``(M, H, W)`` (fast mode)."""
    kernels = footprint_kernels(config, cost.device)
    r = kernels.shape[-1] // 2
    m = cost.shape[0]
    known = torch.nan_to_num(cost, nan=0.0)
    fatal = known >= config.fatal_cost
    bounded = torch.where(fatal, torch.zeros_like(known), known)
    channels = [fatal.float(), torch.isnan(cost).float(), bounded]
    corr = _correlate(torch.cat(channels), kernels)
    n_fatal, n_unknown = corr[:m].round(), corr[m : 2 * m].round()
    bounded_sum = corr[2 * m : 3 * m].clamp_min(0.0)
    n_inside = _footprint_points_inside(config, *cost.shape[1:], cost.device)
    mean_cost = (n_fatal * config.fatal_cost + bounded_sum) / n_inside
    frac_unknown = n_unknown / n_inside
    return FootprintCostMaps(values=torch.stack([mean_cost, frac_unknown], dim=-1).contiguous(), pad=r)


def world_to_cell(xy: torch.Tensor, config: PlannerConfig) -> torch.Tensor:
    """Integer cell indices ``(..., 2)`` of robot-centric points (may lie off the map)."""
    half = config.map_size_cells * config.map_resolution_m / 2
    return torch.floor((xy + half) / config.map_resolution_m).long()


def footprint_cost_lookup(
    maps: FootprintCostMaps, map_index: torch.Tensor, states: torch.Tensor, config: PlannerConfig
) -> tuple[torch.Tensor, torch.Tensor]:
    """Fast mode: (mean cost, unknown fraction) ``(B, ...)`` of states ``(B, ..., 3)``.

    ``map_index (B,)`` says which of ``maps``' M maps each problem uses.
    """
    m, hd, s, _, _ = maps.values.shape
    ij = world_to_cell(states[..., :2], config) + maps.pad
    inside = ((ij >= 0) & (ij < s)).all(dim=-1)
    ij = ij.clamp(0, s - 1)
    hb = heading_bins(states[..., 2], config)
    mi = map_index.view(-1, *([1] * (states.dim() - 2)))
    flat = ((mi * hd + hb) * s + ij[..., 0]) * s + ij[..., 1]
    vals = maps.values.view(-1, 2).index_select(0, flat.reshape(-1)).view(*flat.shape, 2)
    vals = vals * inside.unsqueeze(-1)
    return vals[..., 0], vals[..., 1]


def footprint_cost_exact(
    cost: torch.Tensor,
    map_index: torch.Tensor,
    states: torch.Tensor,
    config: PlannerConfig,
    chunk: int = 2048,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Exact mode: every footprint point of every state ``(B, ..., 3)`` looked up cell by cell."""
    fp = footprint_offsets(config, states.device)
    fx, fy = fp[:, 0], fp[:, 1]
    m, h, w = cost.shape
    res = config.map_resolution_m
    half = config.map_size_cells * res / 2
    # One table of [cost (unknown as 0), unknown flag, 1 (in-map point)] per cell, plus a zero row that
    # every off-map point reads, so one gather gives all three sums.
    table = torch.stack(
        [torch.nan_to_num(cost, nan=0.0), torch.isnan(cost).float(), torch.ones_like(cost)], dim=-1
    ).view(-1, 3)
    table = torch.cat([table, torch.zeros(1, 3, device=cost.device)])
    off_map = m * h * w
    b = states.shape[0]
    flat_states = states.reshape(b, -1, 3)
    n = flat_states.shape[1]
    sums = torch.empty(b, n, 3, device=states.device)
    base = (map_index * (h * w)).view(b, 1, 1)
    for lo in range(0, n, chunk):
        st = flat_states[:, lo : lo + chunk]
        c, s = torch.cos(st[..., 2:3]), torch.sin(st[..., 2:3])
        i = torch.floor((st[..., 0:1] + half + (c * fx - s * fy)) / res).long()
        j = torch.floor((st[..., 1:2] + half + (s * fx + c * fy)) / res).long()
        inside = (i >= 0) & (i < h) & (j >= 0) & (j < w)
        flat = torch.where(inside, base + i * w + j, off_map)
        sums[:, lo : lo + chunk] = table.index_select(0, flat.view(-1)).view(*flat.shape, 3).sum(dim=-2)
    count = sums[..., 2].clamp_min(1.0)
    shape = states.shape[:-1]
    return (sums[..., 0] / count).view(shape), (sums[..., 1] / count).view(shape)


@dataclass
class PlanningMaps:
    """Everything the planner derives from elevation maps ``(M, H, W)`` before seeing a goal.

    Attributes:
        elevation: the input maps (NaN = unknown).
        risk: 1 - traversability (NaN = unknown).
        cost: per-cell cost (thresholds of docs/DESIGN.md section 4, unknown border), NaN = unknown.
        obstacle: cells with cost >= fatal_cost (undilated): what counts as a collision.
        gdf_obstacle: the obstacle grid dilated by gdf_obstacle_buffer, walls of the geodesic field.
        footprint: fast-mode footprint maps, or None in exact mode (computed lazily per chunk otherwise).
    """

    elevation: torch.Tensor
    risk: torch.Tensor
    cost: torch.Tensor
    obstacle: torch.Tensor
    gdf_obstacle: torch.Tensor
    footprint: FootprintCostMaps | None = None

    @property
    def num_maps(self) -> int:
        return self.cost.shape[0]

    def select(self, index: torch.Tensor) -> PlanningMaps:
        """The maps at ``index`` (footprint maps are not carried over)."""
        return PlanningMaps(
            self.elevation[index],
            self.risk[index],
            self.cost[index],
            self.obstacle[index],
            self.gdf_obstacle[index],
        )


@torch.no_grad()
def prepare_maps(
    elevation: torch.Tensor,
    config: PlannerConfig | None = None,
    traversability=None,
    with_footprint: bool = False,
) -> PlanningMaps:
    """Risk, cost and obstacle grids of elevation maps ``(M, H, W)`` (or one ``(H, W)`` map).

    ``traversability`` is an already built filter (`make_traversability(config)`) to avoid re-reading CNN
    weights on every call. ``with_footprint`` also precomputes the fast-mode footprint maps for all maps.
    """
    config = config or PlannerConfig()
    if elevation.dim() == 2:
        elevation = elevation.unsqueeze(0)
    expected = (config.map_size_cells, config.map_size_cells)
    if elevation.dim() != 3 or tuple(elevation.shape[-2:]) != expected:
        raise ValueError(
            f"elevation maps must be (M, {expected[0]}, {expected[1]}), got {tuple(elevation.shape)}"
        )
    elevation = elevation.float()
    module = traversability if traversability is not None else make_traversability(config)
    risk = risk_map(elevation, config, module)
    cost = cost_map_from_risk(risk, config)
    maps = PlanningMaps(
        elevation=elevation,
        risk=risk,
        cost=cost,
        obstacle=obstacle_grid(cost, config, dilation_cells=0),
        gdf_obstacle=_gdf_obstacle(cost, config),
    )
    if with_footprint:
        maps.footprint = footprint_cost_maps(cost, config)
    return maps

"""A picture of one frame's planning problem: elevation, risk, geodesic field, goals and planned paths.

Robot frame on screen: x (forward) to the right, y (left) up, metres; the robot footprint at the origin.
Uses matplotlib's Agg backend (no display needed).
"""

from __future__ import annotations

import io
from pathlib import Path

import numpy as np
import torch

from lerobot_limo.planning.config import PlannerConfig
from lerobot_limo.planning.costs import PlanningMaps, prepare_maps
from lerobot_limo.planning.geodesic import goal_distance_field


def render_plan(
    elevation: torch.Tensor | np.ndarray,
    goals: torch.Tensor | np.ndarray,
    paths: torch.Tensor | np.ndarray | None = None,
    config: PlannerConfig | None = None,
    maps: PlanningMaps | None = None,
    reached: torch.Tensor | np.ndarray | None = None,
    field_goal: int = 0,
    title: str | None = None,
    out_path: str | Path | None = None,
) -> bytes:
    """Render a PNG and return its bytes (also written to ``out_path`` if given).

    Args:
        elevation: ``(200, 200)`` robot-centric map ([x_idx, y_idx], NaN unknown).
        goals: ``(K, 3)`` goals [x, y, yaw] in the robot frame.
        paths: ``(K, N, 3)`` planned paths (e.g. `PlanResult.paths` of this frame's goals), or None.
        config: planner config used for the risk and geodesic field (default `PlannerConfig()`).
        maps: this frame's `PlanningMaps` (one map) if already computed.
        reached: ``(K,)`` booleans; reached paths are drawn solid, others dashed.
        field_goal: which goal's geodesic field is shown.
        title: figure title.
    """
    # A Figure outside pyplot: no process-wide backend is picked (a caller's notebook or GUI keeps its own).
    from matplotlib import colormaps
    from matplotlib.figure import Figure
    from matplotlib.patches import Rectangle

    config = config or PlannerConfig()
    z = torch.as_tensor(np.asarray(elevation, dtype=np.float32))
    if z.shape != (config.map_size_cells, config.map_size_cells):
        raise ValueError(
            f"render_plan takes one ({config.map_size_cells}, {config.map_size_cells}) map, got {tuple(z.shape)}"
        )
    goals_t = torch.as_tensor(np.asarray(goals, dtype=np.float32)).view(-1, 3)
    if maps is None:
        maps = prepare_maps(z, config)
    k = goals_t.shape[0]
    field = None
    if k:
        if not 0 <= field_goal < k:
            raise ValueError(f"field_goal {field_goal} out of range for {k} goals")
        gdf = goal_distance_field(
            maps.gdf_obstacle[:1], goals_t[field_goal : field_goal + 1, :2], torch.zeros(1, 2), config
        )
        field = torch.where(torch.isfinite(gdf.geodesic[0]), gdf.geodesic[0], torch.nan).numpy()
    half = config.map_size_cells * config.map_resolution_m / 2
    extent = [-half, half, -half, half]

    fig = Figure(figsize=(15, 5.2), layout="constrained")
    axes = fig.subplots(1, 3)
    panels = [
        ("elevation (m)", maps.elevation[0].numpy(), "terrain"),
        ("risk (1 - traversability)", maps.risk[0].numpy(), "magma"),
        (f"geodesic distance to goal {field_goal} (m)", field, "viridis"),
    ]
    colors = colormaps["tab10"](np.arange(max(k, 1)) % 10)
    for ax, (name, data, cmap) in zip(axes, panels, strict=True):
        ax.set_facecolor("0.8")  # unknown cells
        if data is not None:
            im = ax.imshow(data.T, origin="lower", extent=extent, cmap=cmap, interpolation="nearest")
            fig.colorbar(im, ax=ax, shrink=0.8)
        obstacle = maps.obstacle[0].numpy().T
        ax.contour(
            np.linspace(-half, half, obstacle.shape[1]),
            np.linspace(-half, half, obstacle.shape[0]),
            obstacle.astype(float),
            levels=[0.5],
            colors="red",
            linewidths=0.6,
        )
        fx, fy = config.footprint_x, config.footprint_y
        ax.add_patch(
            Rectangle((fx[0], fy[0]), fx[1] - fx[0], fy[1] - fy[0], fill=False, color="white", lw=1.2)
        )
        for g in range(k):
            gx, gy, gyaw = goals_t[g].tolist()
            ax.plot(gx, gy, marker="*", ms=11, color=colors[g], mec="black", mew=0.6, clip_on=True)
            ax.arrow(
                gx, gy, 0.4 * np.cos(gyaw), 0.4 * np.sin(gyaw), width=0.02, color=colors[g], clip_on=True
            )
            if paths is not None:
                p = np.asarray(paths[g])
                ok = True if reached is None else bool(np.asarray(reached)[g])
                ax.plot(p[:, 0], p[:, 1], "-" if ok else "--", color=colors[g], lw=1.6)
        ax.set_xlim(-half, half)
        ax.set_ylim(-half, half)
        ax.set_aspect("equal")
        ax.set_xlabel("x forward (m)")
        ax.set_ylabel("y left (m)")
        ax.set_title(name)
    if title:
        fig.suptitle(title)
    buffer = io.BytesIO()
    fig.savefig(buffer, format="png", dpi=90)
    png = buffer.getvalue()
    if out_path is not None:
        Path(out_path).parent.mkdir(parents=True, exist_ok=True)
        Path(out_path).write_bytes(png)
    return png

"""Configuration of the geometric planner (docs/DESIGN.md section 4): traversability, costs, geodesic field,
MPPI (`PlannerConfig`), and of the D_GEO labeller built on it (`GeometricLabelConfig`).

Cheap to import (no torch): the commands' configs nest these, and ``--help`` should not wait for torch.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

from lerobot_limo.gridmap import MAP_RESOLUTION_M, MAP_SIZE_CELLS
from lerobot_limo.planning.goals import GoalSamplingConfig

if TYPE_CHECKING:
    import torch

    from lerobot_limo.planning.labeller import GeometricLabeller


@dataclass
class PlannerConfig:
    """Every knob of the batched MPPI labeller, with the released LiMo values as defaults.

    Args:
        mode: "fast" looks the footprint cost up in maps precomputed per discretised heading (one conv per
            heading, shared by all goals and samples of a map); "exact" evaluates every footprint point of
            every waypoint cell by cell, as the reference planner does. Fast is the labelling default;
            exact exists to check it.
        num_headings: heading bins of the fast mode over [0, pi) (the footprint is symmetric under a
            half turn, so 32 bins give a 5.6 degree resolution).
        traversability_method: "geometric" (slope, step and roughness, no weights; the offline default)
            or "cnn" (the elevation_mapping_cupy network; needs `traversability_weights`).
        traversability_weights: path or URL of the CNN weights: a LiMo-layout .npz (conv1_weight,
            conv2_weight, conv3_weight, conv_final_weight) or elevation_mapping_cupy's weights.dat.
        slope_critical_rad / step_critical_m / roughness_critical_m: values at which the geometric method
            declares a cell untraversable (docs/DESIGN.md section 4: slope 0.6-1.0 rad, step 0.12-0.3 m, roughness
            0.05-0.1 m).
        slope_weight / step_weight / roughness_weight: how the three normalised scores add up to the risk
            below their critical values (traversability_estimation style; they should sum to 1).
        slope_window_cells / step_window_cells / roughness_window_cells: half-widths of the square
            windows of the geometric filters, in cells.
        safe_risk / risky_risk / fatal_risk: risk thresholds; below `safe_risk` a cell costs 0, up to
            `risky_risk` the cost ramps linearly to `risky_cost`, then stays there until `fatal_risk`,
            from which on the cell is an obstacle of cost `fatal_cost`.
        released_cost_mapping: False maps risk to cost with the thresholds of docs/DESIGN.md section 4. True reproduces the
            released code, which applies the thresholds one after another to the already-mapped values:
            every risk whose ramp value exceeds risky_risk (r > 0.5 by default) ends up an obstacle, and
            its geodesic field treats any cost >= fatal_risk as a wall.
        fatal_cells_buffer: max-pool radius (cells) applied to the risk before mapping it to costs
            (released config: 0, i.e. off).
        unknown_border_cells: the outermost cells of the map marked unknown (released code: 3).
        gdf_obstacle_buffer: dilation (cells) of the obstacle grid used by the geodesic field.
        geodesic_max_sweeps: upper bound on the raster sweeps of the geodesic field; sweeping stops earlier
            as soon as a sweep changes nothing, so the field is the exact 8-connected distance unless
            this bound is hit.
        dt / horizon: integration step (s) and number of waypoints.
        rotate_with_post_step_yaw: False integrates positions with the pre-step yaw as docs/DESIGN.md section 4
            states; True reproduces the released code, which rotates each step with the updated yaw.
        population_size / num_iterations / gamma / sigma / beta: MPPI sampling and selection; one of the
            `population_size` sequences is the all-zero one when `provide_zero_action`.
        lower_bound / upper_bound: action bounds [vx, vy, wz] (m/s, m/s, rad/s).
        min_linear_speed / min_angular_speed: commands whose planar speed or turn rate lies below these
            are zeroed before the rollout (the robot cannot execute them).
        footprint_x / footprint_y: robot rectangle in its own frame (m).
        traversability_cost / unknown_cost: weights of the mean footprint cost and unknown fraction.
        position_cost / distance_pre_log_factor / position_cost_mean_limit: C_goal = position_cost *
            log(1 + factor * d), reduced by max(mean - limit, 0).
        heading_cost / max_distance_for_heading_cost: heading term weight and the distance under which it
            acts (weighted by max(limit - d, 0)).
        heading_weight_over_population: False weights each waypoint's heading error by its own distance
            (docs/DESIGN.md section 4); True takes, per time step, the largest weight over the population (released code).
        at_goal_position_tolerance / at_goal_heading_tolerance / at_goal_reward: a waypoint this close to
            the goal scores -at_goal_reward instead of the goal and effort terms.
        effort_vx / effort_vy / effort_wz: weights of |vx|, |vy|, |wz|.
        success_radius_m: geodesic radius around the goal that counts as reached in `PlanResult`.
        batch_size: problems optimised together (memory bound; results do not depend on it).
    """

    mode: str = "fast"
    num_headings: int = 32

    traversability_method: str = "geometric"
    traversability_weights: str | None = None
    slope_critical_rad: float = 0.8
    step_critical_m: float = 0.2
    roughness_critical_m: float = 0.08
    slope_weight: float = 0.2
    step_weight: float = 0.5
    roughness_weight: float = 0.3
    slope_window_cells: int = 2
    step_window_cells: int = 2
    roughness_window_cells: int = 3

    safe_risk: float = 0.3
    risky_risk: float = 0.8
    fatal_risk: float = 0.9
    risky_cost: float = 2.0
    fatal_cost: float = 1.0e5
    released_cost_mapping: bool = False
    fatal_cells_buffer: int = 0
    unknown_border_cells: int = 3
    gdf_obstacle_buffer: int = 1
    geodesic_max_sweeps: int = 16

    dt: float = 0.1
    horizon: int = 50
    rotate_with_post_step_yaw: bool = False

    population_size: int = 512
    num_iterations: int = 15
    gamma: float = 1.0
    sigma: float = 0.95
    beta: float = 0.3
    provide_zero_action: bool = True
    lower_bound: list[float] = field(default_factory=lambda: [-0.2, -0.2, -0.8])
    upper_bound: list[float] = field(default_factory=lambda: [1.0, 0.2, 0.8])
    min_linear_speed: float = 0.2
    min_angular_speed: float = 0.2

    footprint_x: list[float] = field(default_factory=lambda: [-0.55, 0.55])
    footprint_y: list[float] = field(default_factory=lambda: [-0.26, 0.26])
    traversability_cost: float = 8.0
    unknown_cost: float = 60.0
    position_cost: float = 200.0
    distance_pre_log_factor: float = 2.0
    position_cost_mean_limit: float = 1000.0
    heading_cost: float = 25.0
    max_distance_for_heading_cost: float = 2.0
    heading_weight_over_population: bool = False
    at_goal_position_tolerance: float = 0.1
    at_goal_heading_tolerance: float = 0.5
    at_goal_reward: float = 50.0
    effort_vx: float = 1.0
    effort_vy: float = 10.0
    effort_wz: float = 1.0

    success_radius_m: float = 1.0
    batch_size: int = 64

    map_size_cells: int = MAP_SIZE_CELLS
    map_resolution_m: float = MAP_RESOLUTION_M

    def __post_init__(self):
        if self.mode not in ("fast", "exact"):
            raise ValueError(f"PlannerConfig.mode must be 'fast' or 'exact', got {self.mode!r}")
        if self.traversability_method not in ("geometric", "cnn"):
            raise ValueError(
                "PlannerConfig.traversability_method must be 'geometric' or 'cnn', "
                f"got {self.traversability_method!r}"
            )
        if self.traversability_method == "cnn" and not self.traversability_weights:
            raise ValueError(
                "PlannerConfig.traversability_method='cnn' needs traversability_weights (a path or URL to "
                "a LiMo .npz or elevation_mapping_cupy weights.dat)"
            )
        if not 0 <= self.safe_risk <= self.risky_risk <= self.fatal_risk <= 1:
            raise ValueError(
                "risk thresholds must satisfy 0 <= safe_risk <= risky_risk <= fatal_risk <= 1, got "
                f"{self.safe_risk}, {self.risky_risk}, {self.fatal_risk}"
            )
        for name in ("lower_bound", "upper_bound"):
            if len(getattr(self, name)) != 3:
                raise ValueError(
                    f"PlannerConfig.{name} needs 3 values [vx, vy, wz], got {getattr(self, name)}"
                )
        if any(lo > hi for lo, hi in zip(self.lower_bound, self.upper_bound, strict=True)):
            raise ValueError(f"lower_bound {self.lower_bound} exceeds upper_bound {self.upper_bound}")
        if self.population_size < 2 or self.num_iterations < 1 or self.horizon < 1:
            raise ValueError(
                "population_size >= 2, num_iterations >= 1 and horizon >= 1 are required, got "
                f"{self.population_size}, {self.num_iterations}, {self.horizon}"
            )
        if self.num_headings < 1 or self.batch_size < 1:
            raise ValueError(
                f"num_headings and batch_size must be >= 1, got {self.num_headings}, {self.batch_size}"
            )

    @property
    def heading_bin_width(self) -> float:
        return math.pi / self.num_headings


@dataclass
class GeometricLabelConfig:
    """Geometric goals per frame (docs/DESIGN.md section 4).

    Args:
        goals_per_frame: K, geometric slots per frame after the teleop slot (paper: 10).
        seed: seed of the per-frame random streams (goals and planner noise); results do not depend on
            batch size or device chunking.
        drop_collided: leave a slot empty when its plan touches an obstacle. Default: keep every plan of a
            valid frame, best-effort paths to unreachable goals included (what the reference builder does).
        sampling: the goal Gaussian and the frame-validity rules (`GoalSamplingConfig`):
            ``--geometric.sampling.mean`` / ``.std`` (goal [x (m), y (m), yaw (rad)] in the robot frame),
            ``.fold_forward`` (no goals behind the robot), ``.max_unknown_fraction`` (paper: 0.75),
            ``.min_unknown_distance_cells`` (released code: 10 cells; 0 turns the rule off).
    """

    goals_per_frame: int = 10
    seed: int = 0
    drop_collided: bool = False
    sampling: GoalSamplingConfig = field(default_factory=GoalSamplingConfig)

    def make_labeller(
        self, planner_config: PlannerConfig | None = None, device: str | torch.device | None = None
    ) -> GeometricLabeller:
        """The labeller these options describe (also the `LimoDatasetWriter` hook)."""
        from lerobot_limo.planning.labeller import make_label_frame  # torch: only when labelling

        return make_label_frame(
            self.goals_per_frame,
            self.seed,
            planner_config=planner_config,
            goal_config=self.sampling,
            device=device,
            drop_collided=self.drop_collided,
        )

"""Geometric planning for LiMo's D_GEO labels: traversability, costs, geodesic field, batched MPPI.

Public API (all tensors batched first, maps indexed ``[x_idx, y_idx]``, 200 x 200 cells of 4 cm with the
corner at (-4 m, -4 m), NaN = unknown; planning runs on the device of the goal tensor):

Planning
    PlannerConfig                     every parameter (released LiMo defaults), mode "fast" | "exact",
                                      traversability_method "geometric" | "cnn" (+ traversability_weights)
    plan_paths(elevation | maps, goals (B,3), config, seed, start=None, map_index=None) -> PlanResult
                                      paths (B,50,3), actions, cost, final_distance, start_distance,
                                      path_length, reached_mask, collided_mask, robot_reachable
    prepare_maps(elevation (M,200,200), config, traversability=None, with_footprint=False) -> PlanningMaps
                                      reuse the maps of a frame for its K goals:
                                      ``plan_paths(maps, goals, cfg, map_index=frame_of_goal)``

Goals and frames (D_GEO)
    GoalDistribution (the goal Gaussian), GoalSamplingConfig (it + frame validity), GeometricLabelConfig
    sample_goals(rng, K, num_frames=None, config) -> (K,3) | (F,K,3)
    check_frame(elevation (H,W)) -> None | reason;  check_frames((B,H,W)) -> list
    SKIP_TOO_UNKNOWN, SKIP_UNKNOWN_NEAR_ROBOT

Lower-level pieces
    traversability: CnnTraversability, GeometricTraversability, load_cnn_weights, make_traversability,
                    risk_map
    costs:          risk_to_cost, cost_map_from_risk, obstacle_grid, footprint_offsets,
                    footprint_cost_maps / footprint_cost_lookup (fast), footprint_cost_exact
    geodesic:       geodesic_distance_cells, clip_goal_cells, goal_distance_field -> GoalDistanceField
    mppi:           rollout, zero_small_actions, problem_seeds
    visualize:      render_plan (PNG of elevation, risk, geodesic field, goals and paths; matplotlib)
    scenes:         procedural robot-centric elevation maps for tests and benchmarks (random_scene,
                    benchmark_scenes, flat_map, add_wall, add_box, add_ramp, add_unknown)

Example::

    maps = prepare_maps(elevation_frames, cfg)                 # (F, 200, 200)
    goals = sample_goals(torch.Generator().manual_seed(0), 10, num_frames=F).view(-1, 3)
    result = plan_paths(maps, goals, cfg, seed=0, map_index=torch.arange(F).repeat_interleave(10))
"""

from lerobot_limo.lazy_exports import lazy_exports

__getattr__, __dir__, __all__ = lazy_exports(
    __name__,
    {
        "config": ("GeometricLabelConfig", "PlannerConfig"),
        "costs": (
            "FootprintCostMaps",
            "PlanningMaps",
            "cost_map_from_risk",
            "footprint_cost_exact",
            "footprint_cost_lookup",
            "footprint_cost_maps",
            "footprint_kernels",
            "footprint_offsets",
            "obstacle_grid",
            "prepare_maps",
            "risk_to_cost",
        ),
        "geodesic": (
            "GoalDistanceField",
            "clip_goal_cells",
            "geodesic_distance_cells",
            "goal_distance_field",
        ),
        "goals": (
            "SKIP_REASONS",
            "SKIP_TOO_UNKNOWN",
            "SKIP_UNKNOWN_NEAR_ROBOT",
            "GoalDistribution",
            "GoalSamplingConfig",
            "check_frame",
            "check_frames",
            "sample_goals",
        ),
        "mppi": ("PlanResult", "plan_paths", "problem_seeds", "rollout", "zero_small_actions"),
        "traversability": (
            "CnnTraversability",
            "GeometricTraversability",
            "load_cnn_weights",
            "make_traversability",
            "risk_map",
        ),
        "visualize": ("render_plan",),
    },
)

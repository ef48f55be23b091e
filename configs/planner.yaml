# Geometric MPPI planner preset (lerobot_limo.planning.PlannerConfig): the released LiMo values
# (dataset_builder/configs/build.yaml, docs/DESIGN.md section 4). Load with
#   PlannerConfig(**yaml.safe_load(open("configs/planner.yaml")))
# or pass single fields as flags where a CLI exposes the config (e.g. --geometric.planner.mode=exact).

mode: fast                    # fast: footprint tables per heading; exact: every footprint cell (slow, checks fast)
num_headings: 32              # heading bins over [0, pi) of the fast mode

traversability_method: geometric   # geometric (no weights) | cnn (elevation_mapping_cupy network)
traversability_weights: null       # cnn: path or URL (http(s)://, hf://owner/repo/file) of .npz or weights.dat
slope_critical_rad: 0.8
step_critical_m: 0.2
roughness_critical_m: 0.08
slope_weight: 0.2
step_weight: 0.5
roughness_weight: 0.3

# risk -> cost
safe_risk: 0.3
risky_risk: 0.8
fatal_risk: 0.9
risky_cost: 2.0
fatal_cost: 100000.0
released_cost_mapping: false   # true: the released code's sequential thresholds (risk > 0.5 -> obstacle)
fatal_cells_buffer: 0
unknown_border_cells: 3
gdf_obstacle_buffer: 1

# dynamics and MPPI
dt: 0.1
horizon: 50
rotate_with_post_step_yaw: false  # true: the released code's post-step rotation
population_size: 512
num_iterations: 15
gamma: 1.0
sigma: 0.95
beta: 0.3
provide_zero_action: true
lower_bound: [-0.2, -0.2, -0.8]
upper_bound: [1.0, 0.2, 0.8]
min_linear_speed: 0.2
min_angular_speed: 0.2

# costs
footprint_x: [-0.55, 0.55]
footprint_y: [-0.26, 0.26]
traversability_cost: 8.0
unknown_cost: 60.0
position_cost: 200.0
distance_pre_log_factor: 2.0
position_cost_mean_limit: 1000.0
heading_cost: 25.0
max_distance_for_heading_cost: 2.0
heading_weight_over_population: false  # true: the released code's per-time-step max over samples
at_goal_position_tolerance: 0.1
at_goal_heading_tolerance: 0.5
at_goal_reward: 50.0
effort_vx: 1.0
effort_vy: 10.0
effort_wz: 1.0

success_radius_m: 1.0
batch_size: 64

"""`LimoNavEnv`: closed-loop goal navigation on the synthetic worlds (docs/DESIGN.md 5; paper IV-C, IV-D).

One step = one replanning period (``1 / fps`` s): the policy's path (50 SE(2) waypoints in the robot frame
at the observation) goes to the lookahead follower (`lerobot_limo.control`), which runs at ``control_hz``
and whose body twists are integrated on SE(2); after every control tick the robot's footprint is checked
against the world's true obstacle map and its distance to the goal against the success radius.

Geodesic distances (SPL's l, the success distance) come from a shortest-path field over the world's true
obstacles inflated by the robot's half width, on a grid of twice the world's cell size, from the goal.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import cv2
import gymnasium as gym
import numpy as np
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import dijkstra

from lerobot_limo import se2
from lerobot_limo.control import PathFollower, integrate
from lerobot_limo.dataset_schema import NUM_WAYPOINTS
from lerobot_limo.envs import worlds
from lerobot_limo.envs.configuration import LimoNavConfig
from lerobot_limo.gridmap import robot_centric_crop

FOOTPRINT_X = (-0.55, 0.55)  # robot rectangle in its own frame (m), as the planner's (docs/DESIGN.md 4)
FOOTPRINT_Y = (-0.26, 0.26)
BASE_HEIGHT_ABOVE_GROUND_M = 0.57
GEODESIC_INFLATION_M = 0.3  # the robot's half width plus a little: where its centre may pass


def footprint_points(resolution: float) -> np.ndarray:
    """Points ``(P, 2)`` covering the footprint rectangle no further apart than ``resolution``."""
    nx = math.ceil((FOOTPRINT_X[1] - FOOTPRINT_X[0]) / resolution) + 1
    ny = math.ceil((FOOTPRINT_Y[1] - FOOTPRINT_Y[0]) / resolution) + 1
    gx, gy = np.meshgrid(np.linspace(*FOOTPRINT_X, nx), np.linspace(*FOOTPRINT_Y, ny), indexing="ij")
    return np.stack([gx.ravel(), gy.ravel()], axis=1)


class GeodesicField:
    """Shortest-path distance (m) from the goal to every point, through the inflated free space."""

    def __init__(self, world, goal_xy: np.ndarray, clearance: np.ndarray, step: int = 2):
        self.origin = np.asarray(world.origin_xy, dtype=np.float64)
        self.cell = step * world.resolution
        free = clearance[step // 2 :: step, step // 2 :: step] >= GEODESIC_INFLATION_M
        self.shape = free.shape
        self.free = free
        idx = np.arange(free.size).reshape(free.shape)
        rows, cols, weights = [], [], []
        for da, db in ((0, 1), (1, 0), (1, 1), (1, -1)):
            a0, a1 = max(0, -da), free.shape[0] - max(0, da)
            b0, b1 = max(0, -db), free.shape[1] - max(0, db)
            ok = free[a0:a1, b0:b1] & free[a0 + da : a1 + da, b0 + db : b1 + db]
            rows.append(idx[a0:a1, b0:b1][ok])
            cols.append(idx[a0 + da : a1 + da, b0 + db : b1 + db][ok])
            weights.append(np.full(int(ok.sum()), math.hypot(da, db) * self.cell))
        r, c, w = np.concatenate(rows), np.concatenate(cols), np.concatenate(weights)
        graph = csr_matrix((np.r_[w, w], (np.r_[r, c], np.r_[c, r])), shape=(free.size, free.size))
        goal_cell = self._cell(goal_xy)
        self.goal_free = bool(free[goal_cell])
        self.field = dijkstra(graph, indices=int(np.ravel_multi_index(goal_cell, free.shape))).reshape(
            free.shape
        )
        self.field[goal_cell] = 0.0

    def _cell(self, xy: np.ndarray) -> tuple[int, int]:
        ij = np.floor((np.asarray(xy, dtype=np.float64) - self.origin) / self.cell).astype(int)
        ij = np.clip(ij, 0, np.array(self.shape) - 1)
        return int(ij[0]), int(ij[1])

    def distance(self, xy: np.ndarray, goal_xy: np.ndarray) -> float:
        """max(Euclidean, geodesic) from ``xy`` to the goal; Euclidean where the field has no value (the
        robot's centre inside the inflation band)."""
        euclid = float(np.linalg.norm(np.asarray(xy) - goal_xy))
        geo = float(self.field[self._cell(xy)])
        return max(euclid, geo) if np.isfinite(geo) else euclid


@dataclass
class Episode:
    """The state of the running episode."""

    seed: int
    world_seed: int
    start: np.ndarray
    goal: np.ndarray
    geodesic_m: float
    pose: np.ndarray
    z: float
    steps: int = 0
    driven_m: float = 0.0
    outcome: str | None = None  # "success" | "collision" | "timeout"
    final_distance_m: float = float("nan")
    last_path: np.ndarray | None = None
    last_plan_pose: np.ndarray | None = None
    invalid_actions: int = 0
    trail: list[np.ndarray] = field(default_factory=list)  # xy driven so far, one point per step


class LimoNavEnv(gym.Env):
    """A gymnasium env of one robot in one synthetic world (see the module and `LimoNavConfig` docs)."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": 6}

    def __init__(self, config: LimoNavConfig | None = None, render_mode: str | None = "rgb_array"):
        self.config = config or LimoNavConfig()
        cfg = self.config
        self.metadata = {**self.metadata, "render_fps": cfg.fps}
        self.render_mode = render_mode
        self._max_episode_steps = cfg.episode_length  # read by lerobot-eval's rollout
        h, w = cfg.image_height, cfg.image_width
        spaces = {
            "pixels": gym.spaces.Dict(
                {camera: gym.spaces.Box(0, 255, (h, w, 3), np.uint8) for camera in cfg.cameras}
            ),
            "agent_pos": gym.spaces.Box(-np.inf, np.inf, (3,), np.float32),
            "goal": gym.spaces.Box(-np.inf, np.inf, (3,), np.float32),
        }
        if cfg.with_elevation:
            spaces["elevation"] = gym.spaces.Box(-np.inf, np.inf, (200, 200), np.float32)
        self.observation_space = gym.spaces.Dict(spaces)
        self.action_space = gym.spaces.Box(-np.inf, np.inf, (NUM_WAYPOINTS * 3,), np.float32)
        self.follower = PathFollower(cfg.follower)
        self.task = self.task_description = "navigate to the goal"
        self._world_key = None
        self.world = None
        self.episode: Episode | None = None
        self.episode_record: dict | None = None  # the last finished episode (read by the recorder)

    # ---------------------------------------------------------------------------------------------------
    def _load_world(self, world_seed: int) -> None:
        key = (world_seed, self.config.difficulty, self.config.world_size_m)
        if key == self._world_key:
            return
        cfg = self.config
        self.world = worlds.make_world(world_seed, cfg.world_size_m, cfg.difficulty)
        hw = (cfg.image_height, cfg.image_width)
        self.renderers = {camera: worlds.make_renderer(self.world, hw, camera) for camera in cfg.cameras}
        self.renderer = self.renderers["front"]
        self.gridmap = self.world.gridmap()
        self.clearance = self.world.clearance()
        self._footprint = footprint_points(self.world.resolution)
        self._world_key = key

    def _clearance_at(self, xy: np.ndarray) -> float:
        ij = self.gridmap.cell_of(xy)
        if not self.gridmap.contains(ij):
            return 0.0
        return float(self.clearance[ij[0], ij[1]])

    def collides(self, pose: np.ndarray) -> bool:
        """True when the footprint at world ``pose`` covers an obstacle cell (or leaves the world)."""
        pts = se2.transform_points(np.asarray(pose, dtype=np.float64), self._footprint)
        ij = self.gridmap.cell_of(pts)
        if not self.gridmap.contains(ij).all():
            return True
        return bool(self.world.obstacle[ij[:, 0], ij[:, 1]].any())

    def _sample_problem(self, rng: np.random.Generator):
        """Start pose, goal and its geodesic field: a collision-free start, a D_GEO-like goal reachable on
        the true map (a route for the robot's width exists), not already within success distance."""
        cfg = self.config
        x0, x1, y0, y1 = worlds.extent(self.world)
        margin = 2.0
        for _ in range(50):
            start_xy = rng.uniform([x0 + margin, y0 + margin], [x1 - margin, y1 - margin])
            start = np.array([*start_xy, rng.uniform(-math.pi, math.pi)])
            if self._clearance_at(start_xy) < cfg.start_clearance_m or self.collides(start):
                continue
            for _ in range(40):
                local = np.asarray(cfg.goal.mean) + rng.standard_normal(3) * np.asarray(cfg.goal.std)
                local[2] = se2.wrap_angle(local[2])
                goal = se2.compose(start, local)
                inside = x0 + 1.0 < goal[0] < x1 - 1.0 and y0 + 1.0 < goal[1] < y1 - 1.0
                if not inside or np.hypot(*local[:2]) < cfg.min_goal_distance_m:
                    continue
                if self._clearance_at(goal[:2]) < cfg.goal_clearance_m:
                    continue
                field = GeodesicField(self.world, goal[:2], self.clearance)
                geodesic = field.distance(start[:2], goal[:2])
                if not field.goal_free or not np.isfinite(field.field[field._cell(start[:2])]):
                    continue  # unreachable for the robot's width
                if geodesic <= cfg.success_radius_m:
                    continue
                return start, goal, field, geodesic
        raise RuntimeError(
            f"limo_nav: no reachable start/goal pair found in world {self._world_key} after 2000 draws; "
            "try another seed or a lower difficulty"
        )

    # ---------------------------------------------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        episode_seed = int(seed) if seed is not None else int(self.np_random.integers(2**31))
        rng = np.random.default_rng([episode_seed, 7])
        cfg = self.config
        world_seed = cfg.world_seed if cfg.world_seed is not None else episode_seed
        self._load_world(world_seed)
        start, goal, self.field, geodesic = self._sample_problem(rng)
        z = float(self.gridmap.sample(start[None, :2])[0]) + BASE_HEIGHT_ABOVE_GROUND_M
        self.episode = Episode(episode_seed, world_seed, start, goal, geodesic, start.copy(), z)
        self.follower.reset()
        self.episode_record = None
        return self._observation(), self._info()

    def camera_images(self) -> dict[str, np.ndarray]:
        """RGB images ``(H, W, 3)`` of every configured camera at the robot's current pose."""
        ep = self.episode
        return {  # the renderer draws BGR
            camera: np.ascontiguousarray(renderer.render(ep.pose, ep.z)[..., ::-1])
            for camera, renderer in self.renderers.items()
        }

    def _observation(self) -> dict:
        ep = self.episode
        obs = {
            "pixels": self.camera_images(),
            "agent_pos": ep.pose.astype(np.float32),
            "goal": se2.relative(ep.pose, ep.goal).astype(np.float32),
        }
        if self.config.with_elevation:
            obs["elevation"] = robot_centric_crop(self.gridmap, ep.pose)
        return obs

    def _info(self) -> dict:
        ep = self.episode
        return {
            "is_success": ep.outcome == "success",
            "is_collision": ep.outcome == "collision",
            "distance_driven_m": ep.driven_m,
            "geodesic_m": ep.geodesic_m,
        }

    def _parse_action(self, action) -> np.ndarray:
        path = np.asarray(action, dtype=np.float64).reshape(-1)
        if path.size != NUM_WAYPOINTS * 3:
            raise ValueError(f"limo_nav action must hold {NUM_WAYPOINTS} x 3 numbers, got {path.size}")
        path = path.reshape(NUM_WAYPOINTS, 3)
        if not np.isfinite(path).all():  # a broken prediction: stand still rather than crash the run
            self.episode.invalid_actions += 1
            path = np.zeros((NUM_WAYPOINTS, 3))
        return path

    def step(self, action):
        ep = self.episode
        if ep is None:
            raise RuntimeError("limo_nav: call reset() before step()")
        if ep.outcome is not None:
            raise RuntimeError("limo_nav: the episode has ended; call reset()")
        cfg = self.config
        path = self._parse_action(action)
        ep.last_path, ep.last_plan_pose = path, ep.pose.copy()
        self.follower.set_path(path)
        plan_pose = ep.pose.copy()
        ticks = max(1, round(cfg.control_hz / cfg.fps))
        dt = 1.0 / (cfg.fps * ticks)
        for _ in range(ticks):
            if self.drive(self.follower.command(se2.relative(plan_pose, ep.pose), dt), dt) is not None:
                break
        self.follow_ground()
        ep.trail.append(ep.pose[:2].copy())
        ep.steps += 1
        truncated = ep.outcome is None and ep.steps >= cfg.episode_length
        if truncated:
            ep.outcome = "timeout"
        terminated = ep.outcome in ("success", "collision")
        reward = 0.0
        if ep.outcome is not None:
            reward = self.finish(ep.outcome)["spl"]
        return self._observation(), reward, terminated, truncated, self._info()

    def drive(self, twist: np.ndarray, dt: float) -> str | None:
        """Move the robot by the body twist ``[vx, vy, wz]`` for ``dt`` seconds (one control tick); the
        episode's outcome when this tick ends it ("collision", "success"), else None. Also the motion model
        of limo-sim-ros, which integrates the Twist commands it receives with it."""
        ep = self.episode
        new_pose = integrate(ep.pose, twist, dt)
        ep.driven_m += float(np.linalg.norm(new_pose[:2] - ep.pose[:2]))
        ep.pose = new_pose
        if self.collides(ep.pose):
            ep.outcome = "collision"
        elif self.field.distance(ep.pose[:2], ep.goal[:2]) <= self.config.success_radius_m:
            ep.outcome = "success"
        return ep.outcome

    def follow_ground(self) -> None:
        """The base height follows the ground smoothly (the legs absorb steps); once per replanning period."""
        ep = self.episode
        ground = float(self.gridmap.sample(ep.pose[None, :2])[0])
        if np.isfinite(ground):
            ep.z += 0.5 * (ground + BASE_HEIGHT_ABOVE_GROUND_M - ep.z)

    def finish(self, outcome: str) -> dict:
        """End the episode with ``outcome`` and return its record (also kept as ``episode_record``)."""
        ep = self.episode
        ep.outcome = outcome
        ep.final_distance_m = self.field.distance(ep.pose[:2], ep.goal[:2])
        self.episode_record = self._record()
        return self.episode_record

    def _record(self) -> dict:
        ep = self.episode
        success = ep.outcome == "success"
        spl = ep.geodesic_m / max(ep.driven_m, ep.geodesic_m) if success else 0.0
        return {
            "seed": ep.seed,
            "world_seed": ep.world_seed,
            "difficulty": self.config.difficulty,
            "outcome": ep.outcome,
            "success": success,
            "collision": ep.outcome == "collision",
            "spl": float(spl),
            "geodesic_m": float(ep.geodesic_m),
            "euclidean_m": float(np.linalg.norm(ep.goal[:2] - ep.start[:2])),
            "distance_driven_m": float(ep.driven_m),
            "final_distance_m": float(ep.final_distance_m),
            "steps": ep.steps,
            "time_s": ep.steps / self.config.fps,
            "invalid_actions": ep.invalid_actions,
            "start": [float(v) for v in ep.start],
            "goal": [float(v) for v in ep.goal],
            # Where the robot was after each step (world xy, mm), from the start on: pictures and replays.
            "trail_xy": [[round(float(x), 3), round(float(y), 3)] for x, y in [ep.start[:2], *ep.trail]],
        }

    # ---------------------------------------------------------------------------------------------------
    def render(self) -> np.ndarray:
        """The camera view at the robot's pose (RGB), with a bird's-eye panel when ``bird_view``."""
        ep = self.episode
        if ep is None:
            raise RuntimeError("limo_nav: call reset() before render()")
        camera = np.ascontiguousarray(self.renderer.render(ep.pose, ep.z)[..., ::-1])
        if not self.config.bird_view:
            return camera
        return np.concatenate([camera, self.bird_view(camera.shape[0])], axis=1)

    def bird_view(self, size_px: int, window_m: float = 12.0) -> np.ndarray:
        """A north-up map window around the robot: terrain, obstacles (dark), goal (red), the last path
        (blue), the way driven since the start (white) and the footprint (yellow; red after a collision)."""
        ep, world = self.episode, self.world
        res = world.resolution
        scale = size_px / window_m  # px per metre
        # Affine map world metres -> panel pixels (x right = world x, y up = world y).
        cx, cy = ep.pose[:2]

        def to_px(xy):
            xy = np.atleast_2d(xy)
            return np.stack([(xy[:, 0] - cx) * scale + size_px / 2, (cy - xy[:, 1]) * scale + size_px / 2], 1)

        terrain = world.map_rgb()
        ox, oy = world.origin_xy
        # Panel pixel (u, v) <- world cell (i = x index, j = y index): an inverse affine warp of the
        # (x_idx, y_idx) image, whose OpenCV (col, row) is (j, i).
        k = 1.0 / (scale * res)
        affine = np.array(
            [
                [0.0, -k, (cy + size_px / (2 * scale) - oy) / res - 0.5],
                [k, 0.0, (cx - size_px / (2 * scale) - ox) / res - 0.5],
            ]
        )
        panel = cv2.warpAffine(
            terrain,
            affine,
            (size_px, size_px),
            flags=cv2.WARP_INVERSE_MAP | cv2.INTER_NEAREST,
            borderValue=(40, 40, 40),
        )
        panel = np.ascontiguousarray(panel)
        if ep.trail:
            driven = to_px(np.concatenate([ep.start[None, :2], np.stack(ep.trail)])).astype(np.int32)
            cv2.polylines(panel, [driven], False, (255, 255, 255), 1, cv2.LINE_AA)
        if ep.last_path is not None:
            pts = se2.transform_points(ep.last_plan_pose, ep.last_path[:, :2])
            cv2.polylines(panel, [to_px(pts).astype(np.int32)], False, (40, 90, 255), 2, cv2.LINE_AA)
        goal_px = tuple(int(v) for v in to_px(ep.goal[:2])[0])
        cv2.circle(panel, goal_px, max(2, int(self.config.success_radius_m * scale)), (230, 40, 40), 2)
        corners = np.array([[FOOTPRINT_X[i], FOOTPRINT_Y[j]] for i, j in ((0, 0), (1, 0), (1, 1), (0, 1))])
        box = to_px(se2.transform_points(ep.pose, corners)).astype(np.int32)
        colour = (230, 40, 40) if ep.outcome == "collision" else (250, 220, 40)
        cv2.polylines(panel, [box], True, colour, 2, cv2.LINE_AA)
        return panel

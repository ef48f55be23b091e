"""The teleop expert: a synthetic operator who drives a :class:`~lerobot_limo.sim.world.SyntheticWorld`.

Goals 6-18 m away in reachable free space, a clearance-aware shortest path to each (Dijkstra on a coarse
grid, shortcut by line of sight), pure pursuit along it with the speed and turn-rate limits of a legged
robot, and sometimes a pause: the kind of driving the teleop samples of a GrandTour mission record
(docs/DESIGN.md section 3).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from lerobot_limo import se2
from lerobot_limo.sim.robot import BASE_HEIGHT_ABOVE_GROUND_M
from lerobot_limo.sim.world import SyntheticWorld


@dataclass
class ExpertConfig:
    """How the synthetic operator drives.

    Args:
        rate_hz: integration rate of the ground-truth trajectory.
        speed_range_mps: forward speed per leg, drawn uniformly.
        max_turn_rate: turn-rate limit (rad/s).
        max_accel: forward acceleration limit (m/s^2).
        max_turn_accel: turn-rate change limit (rad/s^2).
        clearance_m: minimum distance of the planned path from any obstacle cell (the robot's footprint
            half-diagonal is 0.61 m).
        lookahead_m: pure-pursuit lookahead.
        stop_probability: chance of a stationary pause after reaching each goal.
        stop_duration_s: range of pause lengths.
        leg_length_m: straight-line distance range to the next goal.
        start_pause_s: the robot stands still this long at the start.
        careful_clearance_m: a careful operator slows down where the nearest obstacle is closer than this
            (doorways, clutter); 0 turns it off.
        careful_speed_mps: the speed cap right at ``clearance_m`` from an obstacle, rising linearly to the
            leg's speed at ``careful_clearance_m``.
    """

    rate_hz: float = 200.0
    speed_range_mps: tuple[float, float] = (0.5, 1.0)
    max_turn_rate: float = 0.9
    max_accel: float = 0.7
    max_turn_accel: float = 2.5
    clearance_m: float = 0.8
    lookahead_m: float = 1.0
    stop_probability: float = 0.4
    stop_duration_s: tuple[float, float] = (1.5, 3.0)
    leg_length_m: tuple[float, float] = (6.0, 18.0)
    start_pause_s: float = 1.0
    careful_clearance_m: float = 1.4
    careful_speed_mps: float = 0.4


@dataclass
class ExpertTrajectory:
    """Ground-truth base motion in ``dlio_map``: times relative to the mission start, ``pose`` ``[x, y, yaw]``,
    base height ``z``, and the operator's commanded forward speed and turn rate."""

    t: np.ndarray
    pose: np.ndarray
    z: np.ndarray
    cmd_v: np.ndarray
    cmd_w: np.ndarray

    def at(self, t_rel: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Interpolated poses ``(N, 3)`` and base heights ``(N,)`` at times ``t_rel`` (s from the start)."""
        return se2.interpolate_poses(self.t, self.pose, t_rel), np.interp(t_rel, self.t, self.z)

    def body_velocity(self, t_rel: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Base-frame linear and angular velocity ``(N, 3)`` at times ``t_rel`` (finite differences)."""
        dt = self.t[1] - self.t[0]
        dx = np.gradient(self.pose[:, 0], dt)
        dy = np.gradient(self.pose[:, 1], dt)
        dyaw = np.gradient(np.unwrap(self.pose[:, 2]), dt)
        c, s = np.cos(self.pose[:, 2]), np.sin(self.pose[:, 2])
        vx, vy = c * dx + s * dy, -s * dx + c * dy
        zero = np.zeros_like(t_rel)
        lin = np.stack([np.interp(t_rel, self.t, vx), np.interp(t_rel, self.t, vy), zero], -1)
        ang = np.stack([zero, zero, np.interp(t_rel, self.t, dyaw)], -1)
        return lin, ang


class CoarsePlanner:
    """Shortest paths with clearance on a coarse grid (Dijkstra in scipy), shortcut by line of sight."""

    def __init__(self, world: SyntheticWorld, clearance_m: float, cell_m: float = 0.2):
        self.world = world
        self.clearance = world.clearance()
        self.clearance_m = clearance_m
        step = max(1, round(cell_m / world.resolution))
        self.step = step
        self.cell_m = step * world.resolution
        # Coarse cell (a, b) samples the fine cell at its centre.
        fine_idx = np.arange(step // 2, world.height.shape[0], step)
        self.fine_idx = fine_idx
        clear = self.clearance[np.ix_(fine_idx, fine_idx)]
        self.free = clear >= clearance_m
        self.shape = self.free.shape
        n = self.free.size
        rows, cols, weights = [], [], []
        idx = np.arange(n).reshape(self.shape)
        for da, db in [(0, 1), (1, 0), (1, 1), (1, -1)]:
            a0, a1 = max(0, -da), self.shape[0] - max(0, da)
            b0, b1 = max(0, -db), self.shape[1] - max(0, db)
            src = idx[a0:a1, b0:b1]
            dst = idx[a0 + da : a1 + da, b0 + db : b1 + db]
            ok = self.free[a0:a1, b0:b1] & self.free[a0 + da : a1 + da, b0 + db : b1 + db]
            # Prefer the middle of free space: penalise low clearance.
            c_mid = 0.5 * (clear[a0:a1, b0:b1] + clear[a0 + da : a1 + da, b0 + db : b1 + db])
            w = math.hypot(da, db) * self.cell_m * (1.0 + 1.5 * np.clip(1.8 - c_mid, 0.0, None))
            rows.append(src[ok])
            cols.append(dst[ok])
            weights.append(w[ok])
        r, c, w = np.concatenate(rows), np.concatenate(cols), np.concatenate(weights)
        from scipy import ndimage  # here: scipy is slow to import, and limo-synth --help needs none
        from scipy.sparse import csr_matrix

        self.graph = csr_matrix((np.r_[w, w], (np.r_[r, c], np.r_[c, r])), shape=(n, n))
        labels, _ = ndimage.label(self.free)
        self.labels = labels

    def xy_of(self, ab: np.ndarray) -> np.ndarray:
        res, (x0, y0) = self.world.resolution, self.world.origin_xy
        fine = self.fine_idx[np.asarray(ab)]
        return np.stack([x0 + (fine[..., 0] + 0.5) * res, y0 + (fine[..., 1] + 0.5) * res], axis=-1)

    def cell_of(self, xy: np.ndarray) -> tuple[int, int]:
        res, (x0, y0) = self.world.resolution, self.world.origin_xy
        fine = np.floor((np.asarray(xy) - (x0, y0)) / res).astype(int)
        a, b = np.clip(np.round((fine - self.step // 2) / self.step).astype(int), 0, self.shape[0] - 1)
        return int(a), int(b)

    def clearance_at(self, xy: np.ndarray) -> np.ndarray:
        res, (x0, y0) = self.world.resolution, self.world.origin_xy
        ij = np.floor((np.asarray(xy) - (x0, y0)) / res).astype(int)
        ij = np.clip(ij, 0, np.array(self.clearance.shape) - 1)
        return self.clearance[ij[..., 0], ij[..., 1]]

    def segment_clear(self, p: np.ndarray, q: np.ndarray) -> bool:
        n = max(2, int(np.linalg.norm(q - p) / (self.world.resolution * 2)) + 1)
        pts = p + np.linspace(0, 1, n)[:, None] * (q - p)
        return bool(np.all(self.clearance_at(pts) >= self.clearance_m))

    def plan(self, start_xy: np.ndarray, goal_ab: tuple[int, int]) -> np.ndarray | None:
        sa = self.cell_of(start_xy)
        if not self.free[sa]:
            # Nudge to the nearest free coarse cell of the start's component.
            free_ab = np.argwhere(self.free)
            sa = tuple(free_ab[np.argmin(((free_ab - sa) ** 2).sum(1))])
        start = np.ravel_multi_index(sa, self.shape)
        goal = np.ravel_multi_index(goal_ab, self.shape)
        from scipy.sparse.csgraph import dijkstra

        dist, pred = dijkstra(self.graph, indices=start, return_predecessors=True)
        if not np.isfinite(dist[goal]):
            return None
        chain = [goal]
        while chain[-1] != start:
            chain.append(pred[chain[-1]])
        cells = np.array(np.unravel_index(np.array(chain[::-1]), self.shape)).T
        points = np.vstack([start_xy[None], self.xy_of(cells)[1:]])
        # Greedy line-of-sight shortcuts, then dense resampling every 0.1 m.
        keep = [0]
        while keep[-1] < len(points) - 1:
            j = len(points) - 1
            while j > keep[-1] + 1 and not self.segment_clear(points[keep[-1]], points[j]):
                j -= 1
            keep.append(j)
        waypoints = points[keep]
        dense = [waypoints[0]]
        for p, q in zip(waypoints[:-1], waypoints[1:], strict=True):
            m = max(1, int(np.ceil(np.linalg.norm(q - p) / 0.1)))
            dense.extend(p + (q - p) * (k / m) for k in range(1, m + 1))
        return np.array(dense)


def drive_expert(
    world: SyntheticWorld, duration_s: float, seed: int, config: ExpertConfig | None = None
) -> ExpertTrajectory:
    """Simulate a teleoperator driving the world for ``duration_s`` seconds (unicycle, smooth, collision-free).

    The operator picks goals 6-18 m away in reachable free space, follows the clearance-aware shortest path
    with pure pursuit (slowing for turns, turning in place for sharp ones) and sometimes pauses.
    """
    cfg = config or ExpertConfig()
    rng = np.random.default_rng(seed + 7919)
    planner = CoarsePlanner(world, cfg.clearance_m)
    dt = 1.0 / cfg.rate_hz
    n_steps = int(round(duration_s * cfg.rate_hz)) + 1

    # Start near the centre in the largest free component.
    sizes = np.bincount(planner.labels.ravel())
    sizes[0] = 0
    component = int(np.argmax(sizes))
    candidates = np.argwhere(planner.labels == component)
    centre_d = np.linalg.norm(planner.xy_of(candidates), axis=1)
    start_ab = candidates[np.argmin(centre_d + rng.uniform(0, 1.0, len(centre_d)))]
    x, y = planner.xy_of(start_ab)
    yaw = rng.uniform(-np.pi, np.pi)

    poses = np.zeros((n_steps, 3))
    cmd = np.zeros((n_steps, 2))
    v = w = 0.0
    path: np.ndarray | None = None
    path_i = 0
    pause_left = cfg.start_pause_s
    speed = rng.uniform(*cfg.speed_range_mps)

    def new_path(px, py):
        for _ in range(50):
            goal = candidates[rng.integers(len(candidates))]
            d = np.linalg.norm(planner.xy_of(goal) - (px, py))
            if cfg.leg_length_m[0] <= d <= cfg.leg_length_m[1]:
                p = planner.plan(np.array([px, py]), tuple(goal))
                if p is not None and len(p) > 2:
                    return p
        return None

    for k in range(n_steps):
        poses[k] = (x, y, yaw)
        if pause_left > 0:
            pause_left -= dt
            v_cmd = w_cmd = 0.0
        else:
            if path is None:
                path, path_i = new_path(x, y), 0
                speed = rng.uniform(*cfg.speed_range_mps)
                if path is None:  # nowhere to go: stand still
                    pause_left = 1.0
            if path is not None:
                # Advance along the path to the closest point, then look ahead.
                window = path[path_i : path_i + 40]
                path_i += int(np.argmin(np.hypot(window[:, 0] - x, window[:, 1] - y)))
                remaining = np.hypot(path[-1, 0] - x, path[-1, 1] - y)
                ahead = path_i + int(round(cfg.lookahead_m / 0.1))
                tx, ty = path[min(ahead, len(path) - 1)]
                heading_err = se2.wrap_angle(math.atan2(ty - y, tx - x) - yaw)
                if abs(heading_err) > 0.9:  # sharp turn: turn in place, as operators do
                    v_cmd = 0.0
                else:
                    v_cmd = speed * max(0.3, 1.0 - abs(heading_err) / 1.5)
                    v_cmd = min(v_cmd, max(0.25, remaining))  # ease into the goal
                    if cfg.careful_clearance_m > cfg.clearance_m:  # slow near obstacles
                        near = float(planner.clearance_at(np.array([x, y])))
                        t = (near - cfg.clearance_m) / (cfg.careful_clearance_m - cfg.clearance_m)
                        cap = cfg.careful_speed_mps + float(np.clip(t, 0.0, 1.0)) * max(
                            speed - cfg.careful_speed_mps, 0.0
                        )
                        v_cmd = min(v_cmd, cap)
                w_cmd = float(np.clip(2.0 * heading_err, -cfg.max_turn_rate, cfg.max_turn_rate))
                if remaining < 0.25 or path_i >= len(path) - 1:
                    path = None
                    v_cmd = w_cmd = 0.0
                    if rng.random() < cfg.stop_probability:
                        pause_left = rng.uniform(*cfg.stop_duration_s)
            else:
                v_cmd = w_cmd = 0.0
        cmd[k] = (v_cmd, w_cmd)
        # Rate-limited response of the robot to the command (smooth SE(2) motion).
        v += float(np.clip(v_cmd - v, -cfg.max_accel * dt, cfg.max_accel * dt))
        w += float(np.clip(w_cmd - w, -cfg.max_turn_accel * dt, cfg.max_turn_accel * dt))
        x += v * math.cos(yaw) * dt
        y += v * math.sin(yaw) * dt
        yaw = se2.wrap_angle(yaw + w * dt)

    t = np.arange(n_steps) * dt
    ground = world.gridmap().sample(poses[:, :2], interpolate=True).astype(np.float64)
    # The base rides 0.57 m above the ground, low-passed over ~0.4 s (legs absorb steps).
    window = max(1, int(0.4 * cfg.rate_hz))
    from scipy import ndimage

    z = ndimage.uniform_filter1d(ground, size=window, mode="nearest") + BASE_HEIGHT_ABOVE_GROUND_M
    return ExpertTrajectory(t, poses, z, cmd[:, 0], cmd[:, 1])

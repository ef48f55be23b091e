"""A lookahead path follower: SE(2) waypoints -> body velocities (vx, vy, wz) within limits.

The paper runs LiMo closed loop at 6 Hz with "a lookahead path follower tracking the predicted waypoints"
(paper IV-D, docs/DESIGN.md section 2). This module is that follower, written for reuse by a robot runtime:
it only needs the path (robot frame at planning time), the robot's pose in that frame (from odometry) and
the control period. No simulator, map or camera is imported here.

Control law (per call, every ``dt`` seconds):

1. progress: the robot's closest point on the path polyline (the robot's own start at the origin is its
   first vertex), searched forward from the previous progress so a path crossing itself is not skipped;
2. reference speed: the path's own speed around that point (its waypoints are ``waypoint_dt_s`` apart, so
   their spacing is a speed), capped by ``max_vx`` and by what still allows stopping at the path's end with
   ``max_accel``;
3. lookahead point ``max(lookahead_m, lookahead_time_s * speed)`` further along the path; its bearing
   ``alpha`` in the body frame gives the turn rate ``wz = heading_gain * alpha`` and the forward speed
   ``speed * cos(alpha)`` (zero beyond ``turn_in_place_rad``: a sharp turn is taken in place);
4. lateral speed ``vy`` corrects the cross-track error of the closest point (legged robots walk sideways);
5. limits: every component is clipped to its bounds and its change per call to the acceleration limits.

`integrate` advances an SE(2) pose by a constant body twist (exact for constant twist).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from lerobot_limo import se2


@dataclass
class FollowerConfig:
    """Limits and gains of the lookahead follower (defaults: the planner's action bounds, docs/DESIGN.md 4).

    Args:
        max_vx / min_vx: forward speed bounds (m/s); a negative ``min_vx`` allows backing up.
        max_vy: lateral speed bound (m/s), symmetric.
        max_wz: turn-rate bound (rad/s), symmetric.
        max_accel: change of vx and vy per second (m/s^2).
        max_yaw_accel: change of wz per second (rad/s^2).
        lookahead_m: shortest lookahead distance along the path (m).
        lookahead_time_s: the lookahead grows with speed: ``lookahead_time_s * speed`` when longer.
        heading_gain: wz per radian of bearing to the lookahead point (1/s).
        lateral_gain: vy per metre of cross-track error (1/s).
        turn_in_place_rad: above this bearing error the robot stops moving forward and turns.
        waypoint_dt_s: time between consecutive waypoints of the path (LiMo: 0.1 s); their spacing sets
            the reference speed. 0 ignores the timing and drives at ``max_vx``.
        min_speed: the reference speed never drops below this (m/s) while path remains, so a path that
            starts with a few stationary waypoints is still driven.
        goal_tolerance_m: the follower stops when the end of the path is this close.
    """

    max_vx: float = 1.0
    min_vx: float = -0.2
    max_vy: float = 0.2
    max_wz: float = 0.8
    max_accel: float = 2.0
    max_yaw_accel: float = 4.0
    lookahead_m: float = 0.6
    lookahead_time_s: float = 0.8
    heading_gain: float = 1.5
    lateral_gain: float = 1.0
    turn_in_place_rad: float = 0.9
    waypoint_dt_s: float = 0.1
    min_speed: float = 0.2
    goal_tolerance_m: float = 0.05

    def __post_init__(self):
        positive = ("max_vx", "max_vy", "max_wz", "max_accel", "max_yaw_accel", "lookahead_m")
        for name in positive:
            if getattr(self, name) <= 0:
                raise ValueError(f"follower {name} must be > 0, got {getattr(self, name)}")
        if self.min_vx > 0 or self.min_vx >= self.max_vx:
            raise ValueError(f"follower min_vx must be <= 0 and below max_vx, got {self.min_vx}")
        for name in ("lookahead_time_s", "heading_gain", "lateral_gain", "waypoint_dt_s", "min_speed"):
            if getattr(self, name) < 0:
                raise ValueError(f"follower {name} must be >= 0, got {getattr(self, name)}")
        if not 0 < self.turn_in_place_rad <= math.pi:
            raise ValueError(f"follower turn_in_place_rad must be in (0, pi], got {self.turn_in_place_rad}")


def integrate(pose: np.ndarray, twist: np.ndarray, dt: float) -> np.ndarray:
    """Pose ``[x, y, yaw]`` after moving with the constant body twist ``[vx, vy, wz]`` for ``dt`` seconds."""
    x, y, yaw = (float(v) for v in pose)
    vx, vy, wz = (float(v) for v in twist)
    dyaw = wz * dt
    if abs(dyaw) < 1e-9:  # straight: the exponential map's limit
        fx, fy = vx * dt, vy * dt
    else:  # exact SE(2) exponential of a constant twist
        s, c = math.sin(dyaw), math.cos(dyaw)
        fx = (s * vx - (1.0 - c) * vy) / wz
        fy = ((1.0 - c) * vx + s * vy) / wz
    cy, sy = math.cos(yaw), math.sin(yaw)
    return np.array([x + cy * fx - sy * fy, y + sy * fx + cy * fy, se2.wrap_angle(yaw + dyaw)])


class PathFollower:
    """Tracks one path at a time; keeps its progress along the path and its last command.

    Usage (a robot runtime at the planner's rate, the follower at the control rate)::

        follower = PathFollower(FollowerConfig())
        follower.set_path(path)                         # (N, 3) in the robot frame at planning time
        twist = follower.command(pose_in_path_frame, dt)  # odometry pose relative to the planning pose
    """

    def __init__(self, config: FollowerConfig | None = None):
        self.config = config or FollowerConfig()
        self.velocity = np.zeros(3)
        self._points = np.zeros((1, 2))
        self._arc = np.zeros(1)
        self._speed = np.zeros(1)
        self._progress = 0.0

    def reset(self) -> None:
        """Stand still, no path."""
        self.velocity = np.zeros(3)
        self.set_path(np.zeros((0, 3)))

    def set_path(self, path: np.ndarray) -> None:
        """A new path ``(N, >=2)`` given in the robot frame at planning time (its origin is the start)."""
        path = np.asarray(path, dtype=np.float64)
        if path.ndim != 2 or path.shape[-1] < 2:
            raise ValueError(f"a path is (N, 2) or (N, 3) waypoints, got shape {path.shape}")
        if not np.isfinite(path[:, :2]).all():
            raise ValueError("the path holds non-finite waypoints")
        points = np.vstack([np.zeros((1, 2)), path[:, :2]])
        seg = np.linalg.norm(np.diff(points, axis=0), axis=1)
        self._points = points
        self._arc = np.concatenate([[0.0], np.cumsum(seg)])
        dt = self.config.waypoint_dt_s
        # Speed of each segment from the waypoint timing (segment k spans dt seconds).
        self._speed = seg / dt if dt > 0 else np.full(len(seg), self.config.max_vx)
        self._progress = 0.0

    @property
    def length(self) -> float:
        return float(self._arc[-1])

    @property
    def remaining(self) -> float:
        """Path length left beyond the robot's progress (m)."""
        return max(0.0, self.length - self._progress)

    def _point_at(self, s: float) -> np.ndarray:
        s = min(max(s, 0.0), self.length)
        x = np.interp(s, self._arc, self._points[:, 0])
        y = np.interp(s, self._arc, self._points[:, 1])
        return np.array([x, y])

    def _update_progress(self, xy: np.ndarray) -> float:
        """Closest arc length to ``xy`` on the polyline from the current progress onwards."""
        p, arc = self._points, self._arc
        if len(p) < 2 or self.length <= 0:
            return 0.0
        # The segment holding the progress; at the path's end (progress == length) that is the last one.
        first = min(max(0, int(np.searchsorted(arc, self._progress, side="right")) - 1), len(p) - 2)
        a, b = p[first:-1], p[first + 1 :]
        ab = b - a
        denom = np.maximum((ab**2).sum(axis=1), 1e-12)
        t = np.clip(((xy - a) * ab).sum(axis=1) / denom, 0.0, 1.0)
        closest = a + t[:, None] * ab
        d = np.linalg.norm(closest - xy, axis=1)
        k = int(np.argmin(d))
        s = arc[first + k] + t[k] * (arc[first + k + 1] - arc[first + k])
        self._progress = max(self._progress, float(s))
        return float(d[k])

    def _reference_speed(self) -> float:
        cfg = self.config
        if len(self._speed) == 0 or self.remaining <= cfg.goal_tolerance_m:
            return 0.0
        # Mean path speed over the next lookahead window (smooths single jittery waypoints).
        s0, s1 = self._progress, self._progress + max(cfg.lookahead_m, 1e-3)
        k0 = max(0, int(np.searchsorted(self._arc, s0, side="right")) - 1)
        k1 = max(k0 + 1, int(np.searchsorted(self._arc, s1, side="right")))
        speed = float(np.mean(self._speed[k0 : min(k1, len(self._speed))]))
        speed = max(speed, cfg.min_speed)
        stopping = math.sqrt(2.0 * cfg.max_accel * max(self.remaining - cfg.goal_tolerance_m, 0.0))
        return min(speed, cfg.max_vx, stopping)

    def target(self, pose: np.ndarray) -> tuple[np.ndarray, float]:
        """The lookahead point in the body frame and the reference speed, after updating the progress."""
        pose = np.asarray(pose, dtype=np.float64)
        self._update_progress(pose[:2])
        speed = self._reference_speed()
        lookahead = max(self.config.lookahead_m, self.config.lookahead_time_s * speed)
        point = self._point_at(self._progress + lookahead)
        return se2.relative(pose, np.array([*point, 0.0]))[:2], speed

    def command(self, pose: np.ndarray, dt: float) -> np.ndarray:
        """The twist ``[vx, vy, wz]`` to hold for the next ``dt`` seconds, the robot at ``pose`` in the path
        frame. Respects the bounds and acceleration limits of the config."""
        cfg = self.config
        pose = np.asarray(pose, dtype=np.float64)
        (tx, ty), speed = self.target(pose)
        desired = np.zeros(3)
        if speed > 0.0 and math.hypot(tx, ty) > 1e-6:
            alpha = math.atan2(ty, tx)
            forward = speed * math.cos(alpha) if abs(alpha) < cfg.turn_in_place_rad else 0.0
            desired[0] = forward
            desired[2] = cfg.heading_gain * alpha
            # Cross-track error: the closest path point's lateral offset in the body frame.
            closest = se2.relative(pose, np.array([*self._point_at(self._progress), 0.0]))
            desired[1] = cfg.lateral_gain * closest[1]
        low = np.array([cfg.min_vx, -cfg.max_vy, -cfg.max_wz])
        high = np.array([cfg.max_vx, cfg.max_vy, cfg.max_wz])
        desired = np.clip(desired, low, high)
        step = np.array([cfg.max_accel, cfg.max_accel, cfg.max_yaw_accel]) * dt
        self.velocity = np.clip(self.velocity + np.clip(desired - self.velocity, -step, step), low, high)
        return self.velocity.copy()

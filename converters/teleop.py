"""Teleoperation samples (D_TEL, docs/DESIGN.md section 3): a goal from the recorded future and the path that led there.

For a frame at ``t0`` a goal time ``t_g = t0 + |Normal(5 s, 2.5 s)|`` (at least 0.5 s) is drawn; the goal is
the recorded pose at ``t_g`` in the robot frame at ``t0``. The path has 50 waypoints at equally spaced
times:

- paper (default): over ``[t0, t0 + min(T, t_g - t0)]`` with T = 5 s, poses interpolated; beyond T the path
  covers the next 5 s and does not reach the goal. Samples whose goal lies < 0.25 m away are stationary and
  discarded.
- released: always over ``[t0, t_g]`` (the goal is the last waypoint), poses of the nearest odometry
  sample, discarded below 0.1 m.

Draws are reproducible per frame: the random goal time of a frame depends only on the seed, the mission name
and the frame's source image index, so re-converting (or converting a sub-range) gives the same labels.
"""

from __future__ import annotations

import zlib
from dataclasses import dataclass

import numpy as np

from converters.mission import PoseTrack
from lerobot_limo import se2
from lerobot_limo.dataset_schema import NUM_WAYPOINTS

VARIANTS = ("paper", "released")


@dataclass
class TeleopConfig:
    """How teleop goals and paths are drawn from the recorded trajectory.

    Args:
        variant: "paper" (paper appendix A-1, default) or "released" (the public LiMo code's behaviour).
        horizon_s: path horizon T in seconds (50 waypoints over at most T).
        goal_time_mean_s: mean of the Normal the goal time offset is drawn from (absolute value taken).
        goal_time_std_s: its standard deviation.
        min_goal_time_s: smallest goal time offset.
        min_displacement_m: samples whose goal is closer than this are stationary and left out; None picks
            the variant's value (0.25 m paper, 0.1 m released).
        seed: base seed of the per-frame draws.
    """

    variant: str = "paper"
    horizon_s: float = 5.0
    goal_time_mean_s: float = 5.0
    goal_time_std_s: float = 2.5
    min_goal_time_s: float = 0.5
    min_displacement_m: float | None = None
    seed: int = 0

    def __post_init__(self):
        if self.variant not in VARIANTS:
            raise ValueError(f"teleop.variant must be one of {VARIANTS}, got {self.variant!r}")
        if self.horizon_s <= 0 or self.min_goal_time_s <= 0 or self.goal_time_std_s < 0:
            raise ValueError(
                f"teleop horizon_s ({self.horizon_s}) and min_goal_time_s ({self.min_goal_time_s}) must be "
                f"positive and goal_time_std_s ({self.goal_time_std_s}) non-negative"
            )

    @property
    def displacement_threshold_m(self) -> float:
        if self.min_displacement_m is not None:
            return self.min_displacement_m
        return 0.25 if self.variant == "paper" else 0.1


@dataclass
class TeleopSamples:
    """Per frame: goal ``(F, 3)``, path ``(F, 50, 3)`` (robot frame at the frame time), validity, reason."""

    goals: np.ndarray
    paths: np.ndarray
    valid: np.ndarray
    reasons: list[str | None]


def goal_time_offsets(mission: str, frame_ids: np.ndarray, config: TeleopConfig) -> np.ndarray:
    """``t_g - t0`` per frame, seconds; a pure function of (seed, mission, frame id)."""
    mission_key = zlib.crc32(mission.encode())
    out = np.empty(len(frame_ids))
    for k, fid in enumerate(np.asarray(frame_ids, dtype=np.int64)):
        rng = np.random.default_rng([config.seed, mission_key, int(fid)])
        out[k] = abs(rng.normal(config.goal_time_mean_s, config.goal_time_std_s))
    return np.maximum(out, config.min_goal_time_s)


def teleop_samples(
    track: PoseTrack,
    frame_times: np.ndarray,
    frame_ids: np.ndarray,
    mission: str,
    config: TeleopConfig,
    max_gap_s: float = 0.5,
) -> TeleopSamples:
    """Teleop goal and path for each frame (batched over frames)."""
    t0 = np.asarray(frame_times, dtype=np.float64)
    n = len(t0)
    dt_goal = goal_time_offsets(mission, frame_ids, config)
    t_goal = t0 + dt_goal
    span = np.minimum(config.horizon_s, dt_goal) if config.variant == "paper" else dt_goal
    fractions = np.linspace(0.0, 1.0, NUM_WAYPOINTS)
    path_times = t0[:, None] + span[:, None] * fractions[None]  # (F, 50)
    query = np.concatenate([t0[:, None], path_times, t_goal[:, None]], axis=1)  # (F, 52)
    if config.variant == "paper":
        poses, ok = track.at(query.reshape(-1), max_gap_s=max_gap_s)
        poses, ok = poses.reshape(n, -1, 3), ok.reshape(n, -1).all(axis=1)
    else:
        poses = track.nearest(query.reshape(-1)).reshape(n, -1, 3)
        ok = np.ones(n, dtype=bool)
    in_track = t_goal <= track.times[-1]
    origin = poses[:, :1]
    rel = se2.relative(np.broadcast_to(origin, poses.shape), poses)
    paths, goals = rel[:, 1:-1], rel[:, -1]
    displacement = np.linalg.norm(goals[:, :2], axis=-1)
    stationary = displacement < config.displacement_threshold_m
    valid = in_track & ok & ~stationary
    reasons: list[str | None] = []
    for k in range(n):
        if not in_track[k]:
            reasons.append("goal time past the end of the trajectory")
        elif not ok[k]:
            reasons.append("pose gap in the goal window")
        elif stationary[k]:
            reasons.append(f"stationary (goal < {config.displacement_threshold_m} m away)")
        else:
            reasons.append(None)
    goals = np.where(valid[:, None], goals, 0.0).astype(np.float32)
    paths = np.where(valid[:, None, None], paths, 0.0).astype(np.float32)
    return TeleopSamples(goals, paths, valid, reasons)

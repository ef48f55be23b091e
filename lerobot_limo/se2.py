"""The one home of SE(2) math: poses are arrays ``[..., 3]`` of ``[x, y, yaw]`` (metres, radians).

All functions broadcast over leading axes and accept numpy arrays or torch tensors (the operations used
exist in both), so planners, converters and metrics share one definition of "the pose of B in A".
Importing this module does not import torch: a tensor argument means torch is already loaded.
"""

from __future__ import annotations

import math
import sys
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    import torch

    Array = np.ndarray | torch.Tensor


def _torch_of(a: Array):
    """The torch module when ``a`` is a tensor, else None (without importing torch)."""
    torch = sys.modules.get("torch")
    return torch if torch is not None and isinstance(a, torch.Tensor) else None


def _lib(a: Array):
    return _torch_of(a) or np


def _stack(parts: list, like: Array) -> Array:
    torch = _torch_of(like)
    return torch.stack(parts, dim=-1) if torch is not None else np.stack(parts, axis=-1)


def wrap_angle(angle: Array | float) -> Array | float:
    """Wrap angles to [-pi, pi)."""
    if isinstance(angle, float | int):
        return (angle + math.pi) % (2 * math.pi) - math.pi
    return (angle + math.pi) % (2 * math.pi) - math.pi


def compose(a: Array, b: Array) -> Array:
    """``a (+) b``: pose ``b`` given in frame ``a``, expressed in ``a``'s parent frame."""
    lib = _lib(a)
    c, s = lib.cos(a[..., 2]), lib.sin(a[..., 2])
    x = a[..., 0] + c * b[..., 0] - s * b[..., 1]
    y = a[..., 1] + s * b[..., 0] + c * b[..., 1]
    return _stack([x, y, wrap_angle(a[..., 2] + b[..., 2])], a)


def inverse(a: Array) -> Array:
    """The pose of the parent frame as seen from ``a``."""
    lib = _lib(a)
    c, s = lib.cos(a[..., 2]), lib.sin(a[..., 2])
    x = -c * a[..., 0] - s * a[..., 1]
    y = s * a[..., 0] - c * a[..., 1]
    return _stack([x, y, wrap_angle(-a[..., 2])], a)


def relative(reference: Array, pose: Array) -> Array:
    """``pose`` (given in the common parent frame) expressed in the frame of ``reference``."""
    lib = _lib(reference)
    c, s = lib.cos(reference[..., 2]), lib.sin(reference[..., 2])
    dx = pose[..., 0] - reference[..., 0]
    dy = pose[..., 1] - reference[..., 1]
    return _stack(
        [c * dx + s * dy, -s * dx + c * dy, wrap_angle(pose[..., 2] - reference[..., 2])], reference
    )


def transform_points(pose: Array, points_xy: Array) -> Array:
    """Points ``[..., 2]`` given in frame ``pose`` -> the parent frame."""
    lib = _lib(pose)
    c, s = lib.cos(pose[..., 2])[..., None], lib.sin(pose[..., 2])[..., None]
    x = pose[..., 0:1] + c * points_xy[..., 0] - s * points_xy[..., 1]
    y = pose[..., 1:2] + s * points_xy[..., 0] + c * points_xy[..., 1]
    return _stack([x, y], pose)


def interpolate_poses(times: np.ndarray, poses: np.ndarray, query_times: np.ndarray) -> np.ndarray:
    """Linear interpolation of a pose track ``(N, 3)`` sampled at increasing ``times`` (N,).

    Yaw is unwrapped first so the interpolation takes the short way round. Queries outside
    ``[times[0], times[-1]]`` raise: extrapolating a trajectory silently invents motion.
    """
    times = np.asarray(times, dtype=np.float64)
    query_times = np.asarray(query_times, dtype=np.float64)
    if times.ndim != 1 or len(times) < 2 or np.any(np.diff(times) <= 0):
        raise ValueError("interpolate_poses needs at least two strictly increasing timestamps")
    if query_times.size and (query_times.min() < times[0] or query_times.max() > times[-1]):
        raise ValueError(
            f"query times [{query_times.min():.3f}, {query_times.max():.3f}] s fall outside the pose track "
            f"[{times[0]:.3f}, {times[-1]:.3f}] s"
        )
    yaw = np.unwrap(poses[:, 2])
    out = np.stack(
        [
            np.interp(query_times, times, poses[:, 0]),
            np.interp(query_times, times, poses[:, 1]),
            wrap_angle(np.interp(query_times, times, yaw)),
        ],
        axis=-1,
    )
    return out


def straight_line_path(goals: Array, num_waypoints: int, max_length_m: float) -> Array:
    """Straight paths ``(..., N, 3)`` from the robot (the origin) towards ``goals (..., 3)``: ``N`` evenly
    spaced waypoints ending at the goal, or ``max_length_m`` along the way to a farther one, every waypoint
    facing the goal (the straight-line baseline of paper IV-C)."""
    torch = _torch_of(goals)
    xy = goals[..., :2]
    if torch is not None:
        dist = torch.linalg.vector_norm(xy, dim=-1, keepdim=True)
        end = xy * (dist.clamp(max=max_length_m) / dist.clamp_min(1e-9))
        t = torch.arange(1, num_waypoints + 1, dtype=goals.dtype, device=goals.device) / num_waypoints
    else:
        dist = np.linalg.norm(xy, axis=-1, keepdims=True)
        end = xy * (np.minimum(dist, max_length_m) / np.maximum(dist, 1e-9))
        t = np.arange(1, num_waypoints + 1, dtype=goals.dtype) / num_waypoints
    points = t[:, None] * end[..., None, :]
    yaw = _lib(goals).arctan2(xy[..., 1], xy[..., 0])[..., None, None] + 0 * points[..., :1]
    return torch.cat([points, yaw], dim=-1) if torch is not None else np.concatenate([points, yaw], axis=-1)

"""3-D rigid transforms: homogeneous matrices from poses and quaternions, SE(2) <-> 3-D, TF chain lookup.

The 3-D companion of :mod:`lerobot_limo.se2` (core layer): converters read TF chains with it and the
simulator (:mod:`lerobot_limo.sim`) builds its sensor mounts with it.

Poses from odometry are 3-D (a LiDAR mounted on a tilted payload, a base on a slope). The exact base pose
is ``T_map_base = T_map_sensor @ T_sensor_base`` in 3-D; only then is it projected to SE(2) (x, y and the
heading of the base's x axis), which is what LiMo's robot-centric frame uses.
"""

from __future__ import annotations

import math
from collections import defaultdict, deque
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
from scipy.spatial.transform import Rotation, Slerp


def make_transform(translation: Sequence[float], rotation: np.ndarray | None = None) -> np.ndarray:
    """A 4x4 homogeneous transform from a translation ``(3,)`` and an optional 3x3 rotation."""
    out = np.eye(4)
    if rotation is not None:
        out[:3, :3] = rotation
    out[:3, 3] = translation
    return out


def yaw_rotation(yaw: float) -> np.ndarray:
    """The 3x3 rotation by ``yaw`` radians about z."""
    c, s = math.cos(yaw), math.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def pose_from_matrix(transform: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Translations ``(..., 3)`` and quaternions ``(..., 4)`` ``x y z w`` of transforms ``(..., 4, 4)``
    (the inverse of :func:`matrix_from_pose`)."""
    transform = np.asarray(transform, dtype=np.float64)
    rot = transform[..., :3, :3]
    quat = Rotation.from_matrix(rot.reshape(-1, 3, 3)).as_quat().reshape(rot.shape[:-2] + (4,))
    return transform[..., :3, 3].copy(), quat


def matrix_from_pose(translation: np.ndarray, quaternion_xyzw: np.ndarray) -> np.ndarray:
    """Homogeneous transforms ``(..., 4, 4)`` from translations ``(..., 3)`` and quaternions ``(..., 4)``."""
    translation = np.asarray(translation, dtype=np.float64)
    q = np.asarray(quaternion_xyzw, dtype=np.float64)
    norm = np.linalg.norm(q, axis=-1, keepdims=True)
    if np.any(norm < 1e-9):
        raise ValueError("quaternion with zero norm in a pose/transform message")
    rot = Rotation.from_quat((q / norm).reshape(-1, 4)).as_matrix().reshape(q.shape[:-1] + (3, 3))
    out = np.zeros(q.shape[:-1] + (4, 4))
    out[..., :3, :3] = rot
    out[..., :3, 3] = translation
    out[..., 3, 3] = 1.0
    return out


def pose_sample_problems(translation: np.ndarray, quaternion_xyzw: np.ndarray) -> dict[str, np.ndarray]:
    """Masks ``(N,)`` of unusable pose samples by reason (each sample under its first reason only).

    A NaN or infinite position or quaternion, or a quaternion of (near) zero norm, has no meaning as a pose:
    such samples are dropped and counted, never interpolated or normalised into an arbitrary rotation.
    """
    translation = np.asarray(translation, dtype=np.float64).reshape(-1, 3)
    q = np.asarray(quaternion_xyzw, dtype=np.float64).reshape(-1, 4)
    bad_position = ~np.isfinite(translation).all(axis=1)
    bad_quaternion = ~np.isfinite(q).all(axis=1) & ~bad_position
    with np.errstate(invalid="ignore", over="ignore"):
        zero = (np.linalg.norm(np.nan_to_num(q), axis=1) < 1e-9) & ~bad_position & ~bad_quaternion
    return {
        "NaN or infinite position": bad_position,
        "NaN or infinite quaternion": bad_quaternion,
        "zero-norm quaternion": zero,
    }


def invert(transform: np.ndarray) -> np.ndarray:
    """Inverse of rigid transforms ``(..., 4, 4)``."""
    rot_t = np.swapaxes(transform[..., :3, :3], -1, -2)
    out = np.zeros_like(transform)
    out[..., :3, :3] = rot_t
    out[..., :3, 3] = -(rot_t @ transform[..., :3, 3:4])[..., 0]
    out[..., 3, 3] = 1.0
    return out


def se2_from_matrix(transform: np.ndarray) -> np.ndarray:
    """``[x, y, yaw]`` of transforms ``(..., 4, 4)``: the yaw is the heading of the child's x axis."""
    yaw = np.arctan2(transform[..., 1, 0], transform[..., 0, 0])
    return np.stack([transform[..., 0, 3], transform[..., 1, 3], yaw], axis=-1)


def matrix_from_se2(pose: np.ndarray, z: np.ndarray | float = 0.0) -> np.ndarray:
    """Planar poses ``(..., 3)`` as homogeneous 3-D transforms ``(..., 4, 4)``, at height ``z``."""
    pose = np.asarray(pose, dtype=np.float64)
    c, s = np.cos(pose[..., 2]), np.sin(pose[..., 2])
    out = np.zeros(pose.shape[:-1] + (4, 4))
    out[..., 0, 0], out[..., 0, 1], out[..., 1, 0], out[..., 1, 1] = c, -s, s, c
    out[..., 2, 2] = out[..., 3, 3] = 1.0
    out[..., 0, 3], out[..., 1, 3], out[..., 2, 3] = pose[..., 0], pose[..., 1], z
    return out


def interpolate_transforms(times: np.ndarray, transforms: np.ndarray, query: np.ndarray) -> np.ndarray:
    """Translation lerp and rotation slerp of a transform track at ``query`` times (clamped to the track)."""
    query = np.clip(np.asarray(query, dtype=np.float64), times[0], times[-1])
    if len(times) == 1:
        return np.repeat(transforms[:1], len(query), axis=0)
    out = np.zeros((len(query), 4, 4))
    out[:, 3, 3] = 1.0
    out[:, :3, :3] = Slerp(times, Rotation.from_matrix(transforms[:, :3, :3]))(query).as_matrix()
    for k in range(3):
        out[:, k, 3] = np.interp(query, times, transforms[:, k, 3])
    return out


@dataclass
class TfTree:
    """Static and time-varying edges of a TF tree, collected from /tf_static and /tf messages."""

    static: dict[tuple[str, str], np.ndarray] = field(default_factory=dict)
    dynamic: dict[tuple[str, str], list[tuple[float, np.ndarray]]] = field(
        default_factory=lambda: defaultdict(list)
    )

    def add(self, parent: str, child: str, stamp: float, transform: np.ndarray, is_static: bool) -> None:
        parent, child = parent.lstrip("/"), child.lstrip("/")
        if is_static:
            self.static[(parent, child)] = transform
        else:
            self.dynamic[(parent, child)].append((stamp, transform))

    def edges(self) -> list[str]:
        """``"parent -> child"`` of every edge (static ones marked), for error messages."""
        out = [f"{a} -> {b} (static)" for a, b in self.static]
        out += [f"{a} -> {b}" for a, b in self.dynamic if (a, b) not in self.static]
        return sorted(out)

    def frames(self) -> set[str]:
        names = set()
        for a, b in list(self.static) + list(self.dynamic):
            names.update((a, b))
        return names

    def _chain(
        self, source: str, target: str, static_only: bool
    ) -> list[tuple[tuple[str, str], bool]] | None:
        """Edges ``[(edge, forward)]`` from ``source`` to ``target`` (breadth-first over the undirected tree)."""
        edges = list(self.static) + ([] if static_only else list(self.dynamic))
        neighbours: dict[str, list[tuple[str, tuple[str, str], bool]]] = defaultdict(list)
        for parent, child in edges:
            neighbours[parent].append((child, (parent, child), True))
            neighbours[child].append((parent, (parent, child), False))
        previous: dict[str, tuple[str, tuple[str, str], bool] | None] = {source: None}
        queue = deque([source])
        while queue:
            node = queue.popleft()
            if node == target:
                break
            for nxt, edge, forward in neighbours[node]:
                if nxt not in previous:
                    previous[nxt] = (node, edge, forward)
                    queue.append(nxt)
        if target not in previous:
            return None
        chain = []
        node = target
        while previous[node] is not None:
            prev, edge, forward = previous[node]
            chain.append((edge, forward))
            node = prev
        return chain[::-1]

    def static_transform(self, parent: str, child: str) -> np.ndarray | None:
        """``T_parent_child`` from static edges only, or None if they do not connect the frames."""
        parent, child = parent.lstrip("/"), child.lstrip("/")
        if parent == child:
            return np.eye(4)
        chain = self._chain(parent, child, static_only=True)
        if chain is None:
            return None
        out = np.eye(4)
        for edge, forward in chain:
            out = out @ (self.static[edge] if forward else invert(self.static[edge]))
        return out

    def chain_track(self, parent: str, child: str) -> tuple[np.ndarray, np.ndarray]:
        """``(times, T_parent_child (N, 4, 4))`` sampled at the stamps of the chain's densest dynamic edge."""
        parent, child = parent.lstrip("/"), child.lstrip("/")
        chain = self._chain(parent, child, static_only=False)
        if chain is None:
            raise KeyError(
                f"no TF chain from {parent!r} to {child!r}; frames in /tf and /tf_static: {sorted(self.frames())}"
            )
        tracks = {}
        for edge, _ in chain:
            if edge in self.dynamic and edge not in self.static:
                samples = sorted(self.dynamic[edge], key=lambda s: s[0])
                t = np.array([s[0] for s in samples])
                keep = np.ones(len(t), dtype=bool)
                keep[1:] = np.diff(t) > 0
                tracks[edge] = (t[keep], np.stack([s[1] for s in samples])[keep])
        if not tracks:
            raise KeyError(f"TF chain {parent!r} -> {child!r} is static only; it carries no motion")
        times = max(tracks.values(), key=lambda tr: len(tr[0]))[0]
        # Only where every dynamic edge has data: no extrapolation of any link.
        lo = max(tr[0][0] for tr in tracks.values())
        hi = min(tr[0][-1] for tr in tracks.values())
        times = times[(times >= lo) & (times <= hi)]
        out = np.repeat(np.eye(4)[None], len(times), axis=0)
        for edge, forward in chain:
            if edge in tracks:
                link = interpolate_transforms(*tracks[edge], times)
            else:
                link = np.repeat(self.static[edge][None], len(times), axis=0)
            out = out @ (link if forward else invert(link))
        return times, out

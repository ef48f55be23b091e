"""Offline evaluation of LiMo policies on held-out episodes of a LiMo dataset (paper section IV-C, SPEC 5).

`evaluate_policy_on_dataset` scores any number of policies, the straight-line baseline, the dataset's own
labels (recorded paths for teleop slots, planner paths for geometric slots) and the geometric planner run
as an oracle on the evaluation maps, on two goal sets:

- ``D_TEL goals``: the teleop slot of every evaluated frame;
- ``D_AUG goals``: the teleop and the geometric slots.

Collisions and geodesic distances come from the evaluation maps: by default the frames' stored
``observation.elevation``; pass ``elevation_fn`` to use ground-truth maps instead (the demo crops the
synthetic world's true heightfield at each frame's pose). As in the paper, goals the oracle planner does
not reach are left out, so every method is scored on the same reachable goals.

`format_table` prints the result like the paper's table II (collision %, success %, SPL %).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
import torch

from lerobot_limo import dataset_schema as schema
from lerobot_limo import metrics
from lerobot_limo.planning import PlannerConfig, goal_distance_field, plan_paths, prepare_maps

GOAL_SETS = {
    "D_TEL goals": (schema.SOURCE_TELEOP,),
    "D_AUG goals": (schema.SOURCE_TELEOP, schema.SOURCE_GEOMETRIC),
}
STRAIGHT_LINE = "straight line (<= 5 m)"
LABELS = "dataset labels (recorded / planner)"
ORACLE = "geometric planner (oracle map)"
METRIC_KEYS = ("collision_pct", "success_pct", "spl_pct")


@dataclass
class PolicyUnderTest:
    """A policy with its processors (`make_pre_post_processors`), scored under ``name``."""

    name: str
    policy: torch.nn.Module
    preprocessor: Callable
    postprocessor: Callable


@dataclass
class EvaluationFrames:
    """The frames of an evaluation, batched: ``F`` frames with ``G`` goal slots.

    Attributes:
        indices: ``(F,)`` global dataset indices.
        images: camera key -> ``(F, 3, H, W)`` float in [0, 1].
        goals: ``(F, G, 3)``; sources: ``(F, G)``; labels: ``(F, G, 50, 3)``.
        elevation: ``(F, 200, 200)`` evaluation maps.
    """

    indices: np.ndarray
    images: dict[str, torch.Tensor]
    goals: torch.Tensor
    sources: torch.Tensor
    labels: torch.Tensor
    elevation: torch.Tensor
    states: torch.Tensor


def load_frames(
    dataset,
    episodes: Sequence[int],
    frame_stride: int = 1,
    elevation_fn: Callable[[int, np.ndarray, np.ndarray], np.ndarray] | None = None,
) -> EvaluationFrames:
    """Every ``frame_stride``-th frame of ``episodes`` of a `LeRobotDataset` in the LiMo schema.

    ``elevation_fn(episode_index, states (n, 3), stored_elevation (n, 200, 200) or None) -> (n, 200, 200)``
    supplies the evaluation maps; default: the stored ``observation.elevation``.
    """
    if frame_stride < 1:
        raise ValueError(f"frame_stride must be >= 1, got {frame_stride}")
    ep_col = np.asarray(dataset.hf_dataset["episode_index"])
    idx_col = np.asarray(dataset.hf_dataset["index"])
    has_elevation = schema.ELEVATION_KEY in dataset.features
    if not has_elevation and elevation_fn is None:
        raise ValueError(
            f"{dataset.root}: the dataset stores no {schema.ELEVATION_KEY!r}; convert with "
            "--with_elevation=true or pass elevation_fn"
        )
    keys = [k for k in dataset.meta.camera_keys]
    picked, images, goals, sources, labels, maps, states = [], {k: [] for k in keys}, [], [], [], [], []
    for episode in episodes:
        rows = idx_col[ep_col == episode][::frame_stride]
        if len(rows) == 0:
            raise ValueError(f"{dataset.root}: episode {episode} has no frames")
        items = [dataset[int(i)] for i in rows]
        ep_states = np.stack([item[schema.STATE_KEY].numpy() for item in items])
        stored = np.stack([item[schema.ELEVATION_KEY].numpy() for item in items]) if has_elevation else None
        ep_maps = elevation_fn(int(episode), ep_states, stored) if elevation_fn else stored
        picked.extend(rows.tolist())
        for k in keys:
            images[k].extend(item[k] for item in items)
        goals.extend(item[schema.GOAL_KEY] for item in items)
        sources.extend(item[schema.GOAL_SOURCE_KEY] for item in items)
        labels.extend(item[schema.ACTION_KEY] for item in items)
        maps.append(np.asarray(ep_maps, dtype=np.float32))
        states.append(ep_states)
    return EvaluationFrames(
        indices=np.asarray(picked),
        images={k: torch.stack(v).float() for k, v in images.items()},
        goals=torch.stack(goals).float(),
        sources=torch.stack(sources).long(),
        labels=torch.stack(labels).float(),
        elevation=torch.from_numpy(np.concatenate(maps)),
        states=torch.from_numpy(np.concatenate(states)).float(),
    )


def straight_line_paths(
    goals: torch.Tensor, num_waypoints: int = schema.NUM_WAYPOINTS, max_length_m: float = 5.0
):
    """Straight paths from the robot towards ``goals (B, 3)``, evenly spaced, capped at ``max_length_m``."""
    xy = goals[:, :2]
    dist = torch.linalg.vector_norm(xy, dim=-1, keepdim=True)
    end = xy * (dist.clamp(max=max_length_m) / dist.clamp_min(1e-9))
    t = torch.arange(1, num_waypoints + 1, dtype=goals.dtype, device=goals.device) / num_waypoints
    pts = t[None, :, None] * end[:, None, :]
    yaw = torch.atan2(xy[:, 1], xy[:, 0])[:, None, None].expand(-1, num_waypoints, 1)
    return torch.cat([pts, yaw], dim=-1)


@torch.no_grad()
def predict_paths(candidate: PolicyUnderTest, frames: EvaluationFrames, batch_size: int = 16) -> torch.Tensor:
    """``(F, G, 50, 3)`` predicted paths for every goal slot of every frame (empty slots get goal 0)."""
    candidate.policy.eval()
    goals = torch.nan_to_num(frames.goals, nan=0.0)
    out = []
    for lo in range(0, len(goals), batch_size):
        obs = {k: v[lo : lo + batch_size] for k, v in frames.images.items()}
        obs[schema.GOAL_KEY] = goals[lo : lo + batch_size]
        batch = candidate.preprocessor(obs)
        out.append(candidate.postprocessor(candidate.policy.select_action(batch)).float().cpu())
    return torch.cat(out)


def score_paths(paths, goals, map_index, maps, config: PlannerConfig) -> dict:
    """Collision, success and SPL (percent) of ``paths (B, 50, 3)`` to ``goals (B, 3)`` on ``maps``."""
    res = config.map_resolution_m
    b = goals.shape[0]
    origin = torch.zeros(b, 2)
    field = goal_distance_field(maps.gdf_obstacle[map_index], goals[:, :2], origin, config).field
    final = metrics.geodesic_distance_to_goal(field, paths[:, -1:, :2], goals[:, :2], res)[:, 0]
    shortest = metrics.geodesic_distance_to_goal(field, origin[:, None], goals[:, :2], res)[:, 0]
    collided = metrics.collision_mask(paths, maps.obstacle[map_index], res)
    success = metrics.success_mask(final, collided, config.success_radius_m)
    length = metrics.path_length(paths, start=origin)
    out = metrics.summarize(success, collided, shortest, length)
    out["mean_final_distance_m"] = float(final.mean()) if b else float("nan")
    return out


def evaluate_policy_on_dataset(
    candidates: Sequence[PolicyUnderTest],
    dataset,
    episodes: Sequence[int],
    frame_stride: int = 1,
    elevation_fn: Callable | None = None,
    planner_config: PlannerConfig | None = None,
    seed: int = 0,
    frames: EvaluationFrames | None = None,
) -> dict:
    """Score policies and references on the goal sets of `GOAL_SETS` (see the module docstring).

    Returns ``{"goal_sets": {set: {"num_goals", "num_goals_before_filter", "methods": {method: metrics}}},
    "num_frames": F, "predictions": {name: (F, G, 50, 3)}, "oracle_paths": (F, G, 50, 3), "frames": ...}``;
    metrics are percentages (`lerobot_limo.metrics.summarize`).
    """
    config = planner_config or PlannerConfig()
    if frames is None:
        frames = load_frames(dataset, episodes, frame_stride, elevation_fn)
    f, g = frames.sources.shape
    maps = prepare_maps(frames.elevation, config)
    used = frames.sources >= 0
    flat_goals = frames.goals[used]
    flat_map = torch.arange(f)[:, None].expand(f, g)[used]
    oracle = plan_paths(maps, flat_goals, config, seed=seed, map_index=flat_map)
    oracle_paths = torch.full((f, g, schema.NUM_WAYPOINTS, 3), float("nan"))
    oracle_paths[used] = oracle.paths.float()
    reached = torch.zeros(f, g, dtype=torch.bool)
    reached[used] = oracle.reached_mask.cpu()

    predictions = {c.name: predict_paths(c, frames) for c in candidates}
    methods = {c.name: predictions[c.name] for c in candidates}
    methods[STRAIGHT_LINE] = None
    methods[LABELS] = frames.labels
    methods[ORACLE] = oracle_paths

    result = {"num_frames": f, "goal_sets": {}}
    for set_name, source_ids in GOAL_SETS.items():
        in_set = torch.isin(frames.sources, torch.tensor(source_ids))
        keep = in_set & reached
        goals = frames.goals[keep]
        map_index = torch.arange(f)[:, None].expand(f, g)[keep]
        entry = {
            "num_goals_before_filter": int(in_set.sum()),
            "num_goals": int(keep.sum()),
            "methods": {},
        }
        if keep.any():
            for method, paths in methods.items():
                chosen = straight_line_paths(goals) if paths is None else paths[keep]
                entry["methods"][method] = score_paths(chosen, goals, map_index, maps, config)
        result["goal_sets"][set_name] = entry
    result["predictions"] = predictions
    result["oracle_paths"] = oracle_paths
    result["frames"] = frames
    result["maps"] = maps
    return result


def _fmt(value: float) -> str:
    return "n/a" if value is None or (isinstance(value, float) and math.isnan(value)) else f"{value:5.1f}"


def format_table(goal_sets: dict) -> str:
    """Markdown table (methods x goal sets) of collision / success / SPL in percent, like paper table II."""
    names = list(goal_sets)
    methods: list[str] = []
    for entry in goal_sets.values():
        methods.extend(m for m in entry["methods"] if m not in methods)
    header = "| method | " + " | ".join(f"{n}: Col % / Succ % / SPL %" for n in names) + " |"
    lines = [header, "|---|" + "---|" * len(names)]
    for method in methods:
        cells = []
        for n in names:
            m = goal_sets[n]["methods"].get(method)
            cells.append("-" if m is None else " / ".join(_fmt(m[k]) for k in METRIC_KEYS))
        lines.append(f"| {method} | " + " | ".join(cells) + " |")
    counts = ", ".join(
        f"{n}: {e['num_goals']} of {e['num_goals_before_filter']} goals reached by the oracle"
        for n, e in goal_sets.items()
    )
    return "\n".join(lines) + f"\n\nEvaluated goals ({counts})."

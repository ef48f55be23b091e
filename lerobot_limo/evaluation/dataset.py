"""The evaluation set: frames of chosen episodes (or a split) of a LiMo dataset, streamed in batches.

A frame carries its camera images, its G goal slots (docs/DESIGN.md section 3: slot 0 teleop, slots 1..K
geometric), the dataset's path for every slot (the recorded teleop path, the planner label), the robot
pose and the ground-truth elevation map the metrics are measured on. By default that map is the frame's
stored ``observation.elevation``; ``elevation_fn`` replaces it (the demo crops the synthetic world's true
heightfield at the frame's pose). Frames are read one at a time by a torch ``DataLoader``, so an
evaluation holds one batch of frames in memory, never the whole set.
"""

from __future__ import annotations

import json
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from torch.utils.data import DataLoader, Dataset

from lerobot_limo import dataset_schema as schema
from lerobot_limo.io_utils import LIMO_META_FILE

ElevationFn = Callable[[int, np.ndarray, np.ndarray | None], np.ndarray]
"""``elevation_fn(episode_index, state [x, y, yaw], stored map (200, 200) or None) -> map (200, 200)``."""


class EvaluationSetError(ValueError):
    """The dataset, episodes or split cannot be evaluated; the message says what is wrong."""


def limo_metadata(dataset) -> dict | None:
    """The dataset's ``meta/limo.json`` (missions, splits, camera info), or None if it has none."""
    path = Path(dataset.root) / LIMO_META_FILE
    if not path.is_file():
        return None
    try:
        meta = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, ValueError) as err:
        raise EvaluationSetError(f"{path} is not readable JSON ({err})") from None
    if not isinstance(meta, dict):
        raise EvaluationSetError(f"{path} is not a LiMo metadata object (a JSON object)")
    return meta


def resolve_episodes(dataset, episodes: Sequence[int] | None = None, split: str | None = None) -> list[int]:
    """The episode indices to evaluate: ``episodes``, or those of ``split`` (meta/limo.json), or all.

    Raises `EvaluationSetError` for episodes the dataset lacks, an unknown split, or both given.
    """
    total = int(dataset.meta.total_episodes)
    if episodes is not None and split is not None:
        raise EvaluationSetError("give --episodes or --split, not both")
    if split is not None:
        meta = limo_metadata(dataset)
        if meta is None:
            raise EvaluationSetError(
                f"{dataset.root}: no {LIMO_META_FILE}, so no splits; pass --episodes instead of --split"
            )
        chosen = [int(e["episode_index"]) for e in meta.get("episodes", []) if e.get("split") == split]
        if not chosen:
            known = sorted({e.get("split") for e in meta.get("episodes", [])} - {None})
            raise EvaluationSetError(
                f"{dataset.root}: split {split!r} has no episodes (splits in {LIMO_META_FILE}: {known})"
            )
        return chosen
    if episodes is None:
        return list(range(total))
    chosen = [int(e) for e in episodes]
    missing = [e for e in chosen if not 0 <= e < total]
    if missing or not chosen:
        raise EvaluationSetError(
            f"{dataset.root}: episodes {missing or '[]'} do not exist (the dataset has episodes 0..{total - 1})"
        )
    return chosen


def check_evaluable(dataset, elevation_fn: ElevationFn | None = None) -> None:
    """Refuse datasets the evaluation cannot use: no ground-truth maps or no LiMo goal slots."""
    features = dataset.features
    for key in (schema.GOAL_KEY, schema.GOAL_SOURCE_KEY, schema.ACTION_KEY, schema.STATE_KEY):
        if key not in features:
            raise EvaluationSetError(f"{dataset.root}: no {key!r}: not a LiMo dataset (docs/DESIGN.md 3)")
    if schema.ELEVATION_KEY not in features and elevation_fn is None:
        raise EvaluationSetError(
            f"{dataset.root}: the dataset stores no elevation maps ({schema.ELEVATION_KEY!r}), which the "
            "metrics need; convert with --writer.with_elevation=true (the default)"
        )
    if not dataset.meta.camera_keys:
        raise EvaluationSetError(f"{dataset.root}: the dataset has no camera images")


def frame_rows(dataset, episodes: Sequence[int], frame_stride: int = 1) -> np.ndarray:
    """Global dataset indices of every ``frame_stride``-th frame of ``episodes``, in episode order."""
    if frame_stride < 1:
        raise EvaluationSetError(f"frame_stride must be >= 1, got {frame_stride}")
    columns = _plain_columns(dataset, ["episode_index", "index"])
    ep_col, idx_col = np.asarray(columns["episode_index"]), np.asarray(columns["index"])
    rows = []
    for episode in episodes:
        picked = idx_col[ep_col == episode][::frame_stride]
        if len(picked) == 0:
            raise EvaluationSetError(f"{dataset.root}: episode {episode} has no frames")
        rows.append(picked)
    return np.concatenate(rows).astype(np.int64)


class EvaluationFrames(Dataset):
    """A torch ``Dataset`` over chosen frames of a LiMo ``LeRobotDataset`` (one item = one frame).

    Items are dicts of tensors: camera keys ``(3, H, W)``, ``observation.goal (G, 3)``,
    ``observation.goal_source (G,)``, ``action (G, 50, 3)``, ``observation.state (3,)``,
    ``observation.elevation (200, 200)`` (ground truth, see the module docstring), ``index``, ``episode_index``.
    """

    def __init__(self, dataset, rows: Sequence[int], elevation_fn: ElevationFn | None = None):
        self.dataset = dataset
        self.rows = np.asarray(rows, dtype=np.int64)
        self.elevation_fn = elevation_fn
        self.camera_keys = list(dataset.meta.camera_keys)
        self.has_elevation = schema.ELEVATION_KEY in dataset.features

    def __len__(self) -> int:
        return len(self.rows)

    def __getitem__(self, i: int) -> dict[str, torch.Tensor]:
        item = self.dataset[int(self.rows[i])]
        state = item[schema.STATE_KEY].float()
        stored = item[schema.ELEVATION_KEY].float() if self.has_elevation else None
        episode = int(item["episode_index"])
        if self.elevation_fn is not None:
            elevation = torch.as_tensor(
                np.asarray(
                    self.elevation_fn(episode, state.numpy(), None if stored is None else stored.numpy()),
                    dtype=np.float32,
                )
            )
        else:
            elevation = stored
        out = {k: item[k].float() for k in self.camera_keys}
        out[schema.GOAL_KEY] = item[schema.GOAL_KEY].float().reshape(-1, 3)
        out[schema.GOAL_SOURCE_KEY] = item[schema.GOAL_SOURCE_KEY].long().reshape(-1)
        g = out[schema.GOAL_KEY].shape[0]
        out[schema.ACTION_KEY] = item[schema.ACTION_KEY].float().reshape(g, -1, 3)
        out[schema.STATE_KEY] = state
        out[schema.ELEVATION_KEY] = elevation
        out["index"] = torch.tensor(int(item["index"]))
        out["episode_index"] = torch.tensor(episode)
        return out


def _plain_columns(dataset, names: list[str], rows: np.ndarray | None = None):
    """Columns of the dataset's table as numpy, without LeRobot's per-row torch transform (which would
    build every frame's elevation map just to read an index)."""
    hf = dataset.hf_dataset
    if hasattr(hf, "select_columns") and hasattr(hf, "with_format"):
        hf = hf.select_columns(names)
        if rows is not None:
            hf = hf.select(rows.tolist())
        hf = hf.with_format("numpy")
        return {n: hf[n] for n in names}
    chosen = hf if rows is None else hf.select(rows.tolist())
    return {n: chosen[n] for n in names}


def goal_sources_of(dataset, rows: np.ndarray) -> np.ndarray:
    """``(F, G)`` goal sources of ``rows`` read from the parquet columns (no video decoding)."""
    column = _plain_columns(dataset, [schema.GOAL_SOURCE_KEY], rows)[schema.GOAL_SOURCE_KEY]
    return np.stack([np.asarray(c, dtype=np.int64).reshape(-1) for c in column])


def make_loader(frames: EvaluationFrames, batch_size: int, num_workers: int = 0) -> DataLoader:
    """Frames in dataset order, ``batch_size`` at a time (the order, hence the results, never shuffles)."""
    if batch_size < 1:
        raise EvaluationSetError(f"batch_size must be >= 1, got {batch_size}")
    return DataLoader(frames, batch_size=batch_size, shuffle=False, num_workers=num_workers)


@dataclass
class FrameBatch:
    """One batch of ``F`` evaluation frames with ``G`` goal slots: what a method sees.

    Attributes:
        images: camera key -> ``(F, 3, H, W)`` float in [0, 1].
        goals: ``(F, G, 3)`` [x, y, yaw] robot frame; empty slots hold anything (see ``sources``).
        sources: ``(F, G)`` 0 teleop, 1 geometric, -1 empty.
        labels: ``(F, G, 50, 3)`` the dataset's path per slot (teleop: recorded; geometric: planner label).
        states: ``(F, 3)`` robot poses in the mission's odometry frame.
        elevation: ``(F, 200, 200)`` ground-truth elevation maps.
        maps: `lerobot_limo.planning.PlanningMaps` of ``elevation`` (risk, cost, obstacles).
        oracle_paths: ``(F, G, 50, 3)`` the geometric planner's paths on the ground-truth maps (NaN on
            empty slots).
        indices / episodes: ``(F,)`` global dataset index and episode of each frame.
    """

    images: dict[str, torch.Tensor]
    goals: torch.Tensor
    sources: torch.Tensor
    labels: torch.Tensor
    states: torch.Tensor
    elevation: torch.Tensor
    maps: object
    oracle_paths: torch.Tensor
    indices: torch.Tensor
    episodes: torch.Tensor

    @property
    def num_frames(self) -> int:
        return int(self.goals.shape[0])

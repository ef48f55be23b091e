"""An in-memory stand-in for a LiMo LeRobotDataset (no video), for the evaluation library's tests.

It offers exactly what `lerobot_limo.evaluation` reads from a ``LeRobotDataset``: ``root``, ``repo_id``,
``features``, ``meta.total_episodes`` / ``meta.camera_keys``, the ``hf_dataset`` columns ``episode_index``,
``index`` and ``observation.goal_source`` (``select``), and ``__getitem__`` returning tensors.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from lerobot_limo import dataset_schema as schema

IMAGE_KEY = "observation.images.front"


@dataclass
class _Meta:
    total_episodes: int
    camera_keys: list[str]


class _Columns:
    def __init__(self, rows: list[dict]):
        self.rows = rows

    def __getitem__(self, key):
        return [r[key] for r in self.rows]

    def select(self, indices):
        return _Columns([self.rows[i] for i in indices])


class FakeLimoDataset:
    """Frames given as dicts with goals (G, 3), sources (G,), labels (G, 50, 3), elevation (200, 200),
    state (3,), episode; images are constant grey."""

    def __init__(self, frames: list[dict], root: str | Path = "fake", with_elevation: bool = True):
        self.root = Path(root)
        self.repo_id = "test/fake"
        self.frames = frames
        self.features = {
            k: {} for k in (IMAGE_KEY, schema.GOAL_KEY, schema.GOAL_SOURCE_KEY, schema.ACTION_KEY)
        }
        self.features[schema.STATE_KEY] = {}
        if with_elevation:
            self.features[schema.ELEVATION_KEY] = {}
        episodes = sorted({f["episode"] for f in frames})
        self.meta = _Meta(total_episodes=len(episodes), camera_keys=[IMAGE_KEY])
        self.hf_dataset = _Columns(
            [
                {"episode_index": f["episode"], "index": i, schema.GOAL_SOURCE_KEY: list(f["sources"])}
                for i, f in enumerate(frames)
            ]
        )

    def __len__(self) -> int:
        return len(self.frames)

    def __getitem__(self, i: int) -> dict:
        f = self.frames[i]
        item = {
            IMAGE_KEY: torch.full((3, 28, 42), 0.5),
            schema.GOAL_KEY: torch.as_tensor(np.asarray(f["goals"], np.float32)),
            schema.GOAL_SOURCE_KEY: torch.as_tensor(np.asarray(f["sources"], np.int64)),
            schema.ACTION_KEY: torch.as_tensor(np.asarray(f["labels"], np.float32)),
            schema.STATE_KEY: torch.as_tensor(np.asarray(f.get("state", [0, 0, 0]), np.float32)),
            "episode_index": torch.tensor(f["episode"]),
            "index": torch.tensor(i),
        }
        if schema.ELEVATION_KEY in self.features:
            item[schema.ELEVATION_KEY] = torch.as_tensor(np.asarray(f["elevation"], np.float32))
        return item

"""A converted LiMo dataset on the hub: its ``meta/limo.json``, its dataset card, and the upload."""

from __future__ import annotations

import json
from pathlib import Path

from lerobot_limo.io_utils import LIMO_META_FILE
from lerobot_limo.video_backend import video_backend


def load_limo_metadata(root: str | Path) -> dict:
    """``meta/limo.json`` of a converted dataset."""
    path = Path(root) / LIMO_META_FILE
    if not path.is_file():
        raise FileNotFoundError(f"{path} not found: {root} is not a LiMo dataset written by limo-convert")
    return json.loads(path.read_text())


def dataset_card_text(meta: dict) -> str:
    """Markdown for the hub dataset card: schema, frames, units, missions and splits."""
    slots = meta["num_goal_slots"]
    h, w = meta["image_hw"]
    split_lines = "\n".join(
        f"- **{s}**: {len(ms)} mission(s): {', '.join(sorted(ms))}" for s, ms in meta["splits"].items()
    )
    cams = ", ".join(f"`observation.images.{c}`" for c in meta["cameras"])
    n_frames = sum(e["num_frames"] for e in meta["episodes"])
    return f"""A [LiMo](https://arxiv.org/abs/2601.17815) goal-conditioned navigation dataset (LiMo schema version \
{meta["schema_version"]}), converted with `limo-convert` from lerobot-limo.

{len(meta["episodes"])} episodes, {n_frames} frames at {meta["fps"]} Hz. One frame is one camera frame carrying \
{slots} goal slot(s): slot 0 the teleoperation sample (the recorded future), slots 1..{slots - 1} geometric \
(planner) goals.

| feature | dtype, shape | meaning |
|---|---|---|
| {cams} | video ({h}, {w}, 3) | RGB camera images |
| `observation.state` | float32 (3,) | {meta["frames"]["state"]} |
| `observation.goal` | float32 ({slots}, 3) | goals [x, y, yaw], {meta["frames"]["goal"]} |
| `observation.goal_source` | int64 ({slots},) | 0 teleop, 1 geometric, -1 empty slot |
| `action` | float32 ({slots}, 50, 3) | path per goal: {meta["frames"]["action"]}, robot frame |
{"| `observation.elevation` | float32 (200, 200) | " + meta["frames"]["elevation"] + " |" if meta["with_elevation"] else ""}

Units: metres, radians, seconds. Teleop sampling: variant `{meta["teleop"]["variant"]}`.
`meta/limo.json` records the mission, split and time range of every episode and the source topics;
`meta/limo_frames.parquet` the source time of every frame.

Splits:
{split_lines}
"""


def push_limo_dataset(root: str | Path, repo_id: str | None = None, private: bool | None = None) -> None:
    """Upload a converted dataset with a dataset card documenting schema, frames and units."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    meta = load_limo_metadata(root)
    dataset = LeRobotDataset(repo_id or meta["repo_id"], root=root, video_backend=video_backend())
    dataset.push_to_hub(
        tags=["LiMo", "navigation", "GrandTour", "lerobot-limo"],
        private=private,
        dataset_description=dataset_card_text(meta),
        paper="https://arxiv.org/abs/2601.17815",
        url="https://github.com/leggedrobotics/less-is-more",
    )

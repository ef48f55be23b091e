"""The copy of a LiMo dataset that lerobot-train reads: everything but the elevation maps.

A LiMo dataset keeps each frame's 200 x 200 elevation map (``observation.elevation``) for the labeller and
the evaluation; the policy never reads it. lerobot-train's loader still turns every column of a sample into
a tensor, and the map is 40,000 of a sample's ~42,000 numbers: on the paper-effect datasets a sample costs
15.8 ms with it and 4.1 ms without (benchmarks/RESULTS.md, "Training throughput"). This is LeRobot's own
feature removal (``lerobot-edit-dataset --operation.type=remove_feature``), a copy of a few MB.
"""

from __future__ import annotations

import shutil
from pathlib import Path

from lerobot_limo.dataset_schema import ELEVATION_KEY

MAP_FEATURES = (ELEVATION_KEY,)


def training_view(
    root: str | Path, repo_id: str, new_root: str | Path, video_backend: str | None = None
) -> Path:
    """``root`` without its map features, written to ``new_root`` (replaced if there); ``root`` itself when it
    has none. The source is only read."""
    from lerobot.datasets.dataset_tools import remove_feature
    from lerobot.datasets.lerobot_dataset import LeRobotDataset, LeRobotDatasetMetadata

    root, new_root = Path(root), Path(new_root)
    if new_root.resolve() == root.resolve():
        raise ValueError(f"the training copy must go elsewhere than its source {root}")
    present = [key for key in MAP_FEATURES if key in LeRobotDatasetMetadata(repo_id, root=root).features]
    if not present:
        return root
    if new_root.exists():  # a copy left by an interrupted run: it is derived data, made again
        shutil.rmtree(new_root)
    kwargs = {"video_backend": video_backend} if video_backend else {}
    dataset = LeRobotDataset(repo_id, root=root, **kwargs)
    remove_feature(dataset, present, output_dir=new_root, repo_id=repo_id)
    return new_root

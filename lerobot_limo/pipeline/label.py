"""limo-label's dataset edit: a copy of a LiMo dataset whose geometric goal slots hold new planner paths.

`label_dataset` adds (or replaces) geometric slots in an existing LiMo dataset that stores
``observation.elevation``, writing a new dataset through `converters.feature_rewrite.replace_feature_values`:
videos are linked or copied as they are, the goal, source and path columns get ``G' = 1 + K`` slots, and
their shapes and stats are updated so that `LeRobotDataset` and ``lerobot-train`` read it. The paths come
from `lerobot_limo.planning.labeller.GeometricLabeller` (frame ids are the dataset's ``index``, so labels
equal those of a conversion with the same seed).
"""

from __future__ import annotations

import json
import logging
import shutil
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path

import numpy as np

from lerobot_limo import dataset_schema as schema
from lerobot_limo.io_utils import LIMO_META_FILE, check_overwritable, replace_folder, write_json
from lerobot_limo.planning.labeller import GeometricLabeller, LabellerSummary

logger = logging.getLogger(__name__)

_SLOT_KEYS = (schema.GOAL_KEY, schema.GOAL_SOURCE_KEY, schema.ACTION_KEY)


class DatasetSchemaError(ValueError):
    """The input folder is not a LiMo dataset limo-label can label (the message says what is wrong)."""


class NothingLabelledError(ValueError):
    """Every frame was skipped: no geometric label to write (the message gives the skip reasons)."""


@dataclass
class LimoDatasetInfo:
    """What `check_labelable_dataset` learned about an input dataset."""

    root: Path
    info: dict
    limo: dict
    num_goal_slots: int
    data_files: list[Path]
    episode_files: list[Path]


def check_labelable_dataset(root: str | Path) -> LimoDatasetInfo:
    """Validate that ``root`` is a LiMo LeRobotDataset (v3) with elevation maps; raise a clear error if not."""
    root = Path(root)
    if not root.is_dir():
        raise FileNotFoundError(f"input dataset {root} does not exist (or is not a folder)")
    info_path = root / "meta" / "info.json"
    if not info_path.is_file():
        raise DatasetSchemaError(f"{root} is not a LeRobot dataset: {info_path} is missing")
    info = json.loads(info_path.read_text())
    version = str(info.get("codebase_version", ""))
    if not version.startswith("v3"):
        raise DatasetSchemaError(
            f"{info_path}: codebase_version {version!r}; limo-label reads LeRobot v3 datasets (v3.x)"
        )
    features = info.get("features", {})
    missing = [k for k in (*_SLOT_KEYS, schema.STATE_KEY) if k not in features]
    if missing:
        raise DatasetSchemaError(
            f"{root} is not a LiMo dataset: {info_path} has no feature(s) {missing} (LiMo schema: "
            f"{schema.GOAL_KEY} (G, 3), {schema.GOAL_SOURCE_KEY} (G,), {schema.ACTION_KEY} (G, 50, 3))"
        )
    if schema.ELEVATION_KEY not in features:
        raise DatasetSchemaError(
            f"{root} has no {schema.ELEVATION_KEY} feature, which limo-label plans on; convert the missions "
            "again with limo-convert --writer.with_elevation=true (the default)"
        )
    goal_shape = tuple(features[schema.GOAL_KEY]["shape"])
    g = goal_shape[0] if len(goal_shape) == 2 else -1
    expected = {
        schema.GOAL_KEY: (g, 3),
        schema.GOAL_SOURCE_KEY: (g,),
        schema.ACTION_KEY: (g, schema.NUM_WAYPOINTS, 3),
        schema.ELEVATION_KEY: schema.ELEVATION_SHAPE,
    }
    for key, shape in expected.items():
        got = tuple(features[key]["shape"])
        if got != shape or g < 1:
            raise DatasetSchemaError(
                f"{info_path}: feature {key} has shape {list(got)}, expected {list(shape)} "
                f"(LiMo schema with G = {g} goal slots)"
            )
    limo_path = root / LIMO_META_FILE
    if not limo_path.is_file():
        raise DatasetSchemaError(
            f"{root} is not a LiMo dataset: {limo_path} (written by limo-convert) is missing"
        )
    limo = json.loads(limo_path.read_text())
    data_files = sorted((root / "data").glob("*/*.parquet"))
    if not data_files:
        raise DatasetSchemaError(f"{root}/data holds no parquet files")
    episode_files = sorted((root / "meta" / "episodes").glob("*/*.parquet"))
    if not episode_files:
        raise DatasetSchemaError(f"{root}/meta/episodes holds no parquet files")
    return LimoDatasetInfo(root, info, limo, g, data_files, episode_files)


@dataclass
class LabelDatasetReport:
    """What `label_dataset` wrote."""

    root: Path
    repo_id: str
    num_goal_slots: int
    total_frames: int
    summary: LabellerSummary

    def format(self) -> str:
        return (
            f"{self.summary.format()}\n"
            f"dataset with {self.num_goal_slots} goal slots ({self.total_frames} frames) written to {self.root}"
        )


def label_dataset(
    input_root: str | Path,
    output_root: str | Path,
    labeller: GeometricLabeller,
    output_repo_id: str | None = None,
    overwrite: bool = False,
    batch_size: int = 16,
    link_videos: bool = True,
    show_progress: bool = True,
) -> LabelDatasetReport:
    """Write a copy of the LiMo dataset at ``input_root`` whose goal slots 1..K hold ``labeller``'s paths.

    Slot 0 (teleop) and every other column are kept exactly; existing geometric slots are replaced, so the
    result has ``G' = 1 + K`` slots. Videos are hard-linked (``link_videos``; copied across filesystems or
    when False), never re-encoded. The dataset itself is written by
    `converters.feature_rewrite.replace_feature_values` (new feature shapes in ``meta/info.json``; stats of
    the goal, source and path features recomputed per episode and for the dataset with LeRobot's code, over
    the filled slots only); ``meta/limo.json`` records the labelling parameters and counts.

    Everything is written to ``.<name>.partial`` beside ``output_root`` and moved into place at the end
    (`lerobot_limo.io_utils.replace_folder`); the input is only read. ``overwrite`` replaces only an empty
    folder or a dataset (`lerobot_limo.io_utils.check_overwritable`). Frames are labelled in batches of
    ``batch_size``; frame ids are the dataset's ``index``. Raises `NothingLabelledError`, writing nothing,
    when every frame is skipped.
    """
    from tqdm import tqdm

    from converters.feature_rewrite import feature_column, replace_feature_values  # imports LeRobot

    if batch_size < 1:
        raise ValueError(f"batch_size must be >= 1, got {batch_size}")
    source = check_labelable_dataset(input_root)
    input_root = source.root
    output_root = Path(output_root)
    src_resolved, out_resolved = input_root.resolve(), output_root.resolve()
    if (
        out_resolved == src_resolved
        or src_resolved in out_resolved.parents
        or out_resolved in src_resolved.parents
    ):
        raise ValueError(
            f"output {output_root} and input {input_root} overlap; limo-label writes a new dataset elsewhere"
        )
    if output_root.exists() and not overwrite:
        raise FileExistsError(
            f"{output_root} already exists; pass --overwrite=true to replace it, or pick another output folder"
        )
    check_overwritable(output_root)
    k = labeller.goals_per_frame
    slots = 1 + k
    repo_id = output_repo_id or f"{source.limo.get('repo_id', 'local/' + input_root.name)}_geo{k}"
    new_features = {
        key: {**source.info["features"][key], "shape": list(shape)}
        for key, shape in (
            (schema.GOAL_KEY, (slots, 3)),
            (schema.GOAL_SOURCE_KEY, (slots,)),
            (schema.ACTION_KEY, (slots, schema.NUM_WAYPOINTS, 3)),
        )
    }
    g = source.num_goal_slots

    total_frames = int(source.info.get("total_frames", 0))
    progress = tqdm(total=total_frames, desc="limo-label", unit="frame", disable=not show_progress)

    def labelled_slots(table, data_file: Path) -> dict[str, np.ndarray]:
        """The 1 + K slots of one data file's rows: its teleop slot, then the labeller's K paths."""
        elevation = feature_column(table, schema.ELEVATION_KEY, schema.ELEVATION_SHAPE, data_file)
        frame_ids = table.column("index").to_numpy()
        n = len(table)
        goal = np.zeros((n, slots, 3), dtype=np.float32)
        goal_source = np.full((n, slots), schema.SOURCE_EMPTY, dtype=np.int64)
        action = np.zeros((n, slots, schema.NUM_WAYPOINTS, 3), dtype=np.float32)
        t = schema.TELEOP_SLOT
        goal[:, t] = feature_column(table, schema.GOAL_KEY, (g, 3), data_file)[:, t]
        goal_source[:, t] = feature_column(table, schema.GOAL_SOURCE_KEY, (g,), data_file)[:, t]
        action[:, t] = feature_column(table, schema.ACTION_KEY, (g, schema.NUM_WAYPOINTS, 3), data_file)[:, t]
        for a in range(0, n, batch_size):
            batch = labeller.label(elevation[a : a + batch_size], frame_ids[a : a + batch_size])
            filled = batch.filled
            goal[a : a + batch_size, 1:] = np.where(filled[..., None], batch.goals, 0.0)
            action[a : a + batch_size, 1:] = np.where(filled[..., None, None], batch.paths, 0.0)
            goal_source[a : a + batch_size, 1:] = np.where(
                filled, schema.SOURCE_GEOMETRIC, schema.SOURCE_EMPTY
            )
            progress.update(len(filled))
            s = labeller.summary
            progress.set_postfix(
                plans_per_s=f"{s.plans_per_s:.1f}", skipped=sum(s.skipped.values()), refresh=False
            )
        return {schema.GOAL_KEY: goal, schema.GOAL_SOURCE_KEY: goal_source, schema.ACTION_KEY: action}

    partial = output_root.parent / f".{output_root.name}.partial"
    if partial.exists():
        logger.warning("removing %s left by an interrupted run", partial)
        shutil.rmtree(partial)
    output_root.parent.mkdir(parents=True, exist_ok=True)
    partial.mkdir()
    try:
        replace_feature_values(input_root, partial, new_features, labelled_slots, link_videos=link_videos)
        progress.close()
        summary = labeller.summary
        if summary.frames_labelled == 0:
            reasons = ", ".join(f"{n} {r}" for r, n in summary.skipped.most_common()) or "no frames"
            raise NothingLabelledError(
                f"no frame of {input_root} could be labelled ({summary.frames} frames skipped: {reasons}); "
                "nothing written. The frame-validity rules are --geometric.sampling.max_unknown_fraction and "
                "--geometric.sampling.min_unknown_distance_cells"
            )
        limo = dict(source.limo)
        limo.update(
            repo_id=repo_id,
            num_goal_slots=slots,
            geometric_goals_per_frame=k,
            geometric_labelled=True,
            geometric_labelling={
                **labeller.metadata(),
                "tool": "limo-label",
                "created_at": datetime.now(UTC).isoformat(timespec="seconds"),
                "source_dataset": {"root": str(input_root), "repo_id": source.limo.get("repo_id")},
                "replaced_geometric_slots": g - 1,
            },
        )
        write_json(partial / LIMO_META_FILE, limo)
    except BaseException:
        progress.close()
        shutil.rmtree(partial, ignore_errors=True)
        raise
    replace_folder(partial, output_root)
    return LabelDatasetReport(output_root, repo_id, slots, total_frames, labeller.summary)
